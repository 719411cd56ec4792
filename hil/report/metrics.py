"""The metrics of a run (Tables 5-7 and more), computed from a `RunRecord` rebuilt from the bus.

Definitions (also in the README):
- rms_beta_deg: RMS of the sideslip angle over the run, deg.
- rms_yaw_rate_degps: RMS of the yaw rate over the run, deg/s.
- rms_yaw_rate_error_degps: RMS of (yaw_rate - omega_d), deg/s, omega_d from eq. 16 evaluated on
  the logged vx, front-wheel angle and mu. Non-negative by definition.
- yaw_rate_rms_diff_degps: RMS(yaw_rate) - RMS(omega_d), deg/s: our reading of the paper's signed
  "RMS error of yaw rate" (Tables 5-7 print negative values, which a true RMS cannot be).
- max_abs_beta_deg, max_abs_yaw_rate_degps: peaks.
- max_ltr: max |LTR| with LTR = (Fz_right - Fz_left)/(Fz_right + Fz_left) from the four vertical
  loads (the plant's truth); max_ltr_eq11 is the same from eq. 11's estimate (ay, phi).
- max_wheel_torque_nm: max |actual torque| reported by the four inverters (torque_measured False:
  some device reports none, its wheels' torque is the commanded torque through eq. 12).
- wheel_lift: whether any wheel's load reached zero.
- time_outside_yaw_region_s: time with YI >= c1(mu) (eq. 13; beta_dot by central differences
  of beta); time_outside_roll_region_s: time with RI >= 1 (eq. 15).
- Roll, beside the paper's definition: max_roll_index (max RI, eq. 15 with the 0.5 safety
  factor); time_ri_ge_1_s (= time_outside_roll_region_s, RI >= 1 with the factor: the rhombus
  2.85 deg / 8.6 deg/s); time_ri_ge_1_no_factor_s (RI without the factor >= 1, i.e. RI >= 2:
  the rhombus 5.7 deg / 17.2 deg/s); time_ltr_above_s (|LTR| from the loads >= LTR_LEVEL).
"""

from __future__ import annotations

import math

import numpy as np

from controller.params import Params
from controller.reference import yaw_rate_reference
from controller.stability import ltr_estimate, roll_index, yaw_index
from hil.logs.record import RunRecord

DEG = 180.0 / math.pi
LTR_LEVEL = 0.4  # time_ltr_above_s: |LTR| >= this (our plant's uncontrolled peaks are 0.45-0.75)


def _rms(x: np.ndarray) -> float:
    x = x[np.isfinite(x)]
    return float(np.sqrt(np.mean(x * x))) if x.size else float("nan")


def _max_abs(x: np.ndarray) -> float:
    x = x[np.isfinite(x)]
    return float(np.max(np.abs(x))) if x.size else float("nan")


def yaw_rate_reference_series(rec: RunRecord, params: Params) -> np.ndarray:
    """omega_d (eq. 16) at every sample; zero below 1 m/s where eq. 16's cap is undefined."""
    veh = params.vehicle
    out = np.zeros(len(rec))
    isfinite = math.isfinite
    # as Python floats (the same values), without numpy's per-scalar calls
    for i, (vx, dsw, mu) in enumerate(zip(rec["vx"].tolist(), rec["delta_sw"].tolist(), rec["mu"].tolist())):
        if not (isfinite(vx) and isfinite(dsw) and isfinite(mu)) or vx < 1.0:
            continue
        out[i] = yaw_rate_reference(vx, dsw / veh.steering_ratio, mu, veh)
    return out


def ltr_from_loads(fz: np.ndarray) -> np.ndarray:
    """LTR = (Fz_right - Fz_left) / (Fz_right + Fz_left) (eq. 10, sign of eq. 11), per sample."""
    left = fz[:, 0] + fz[:, 2]
    right = fz[:, 1] + fz[:, 3]
    total = left + right
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(total > 0, (right - left) / total, np.nan)


def beta_dot_series(rec: RunRecord) -> np.ndarray:
    return np.gradient(rec["beta"], rec.t) if len(rec) > 2 else np.zeros(len(rec))


def _time_where(mask: np.ndarray, t: np.ndarray) -> float:
    if len(t) < 2:
        return 0.0
    dt = np.diff(t, append=t[-1] + (t[-1] - t[-2]))
    return float(np.sum(dt[mask]))


def compute_metrics(rec: RunRecord, params: Params) -> dict:
    st = params.stability
    yaw_rate = rec["yaw_rate"]
    omega_d = yaw_rate_reference_series(rec, params)
    beta = rec["beta"]
    beta_dot = beta_dot_series(rec)
    mu = rec["mu"]
    k1 = np.array([st.k1(m) for m in mu])
    c1 = np.array([st.c1(m) for m in mu])
    yi = yaw_index(beta, beta_dot, k1)
    ri = roll_index(rec["phi"], rec["phi_dot"], st)
    ltr = ltr_from_loads(rec["fz"])
    ltr11 = ltr_estimate(rec["ay"], rec["phi"], params.vehicle)
    fz = rec["fz"]
    torque = rec["torque_act"] if "torque_act" in rec else np.zeros((len(rec), 4))
    return {
        "rms_beta_deg": _rms(beta) * DEG,
        "rms_yaw_rate_degps": _rms(yaw_rate) * DEG,
        "rms_yaw_rate_error_degps": _rms(yaw_rate - omega_d) * DEG,
        "yaw_rate_rms_diff_degps": (_rms(yaw_rate) - _rms(omega_d)) * DEG,
        "max_abs_beta_deg": _max_abs(beta) * DEG,
        "max_abs_yaw_rate_degps": _max_abs(yaw_rate) * DEG,
        "max_ltr": _max_abs(ltr),
        "max_ltr_eq11": _max_abs(ltr11),
        "max_wheel_torque_nm": _max_abs(torque),
        "wheel_lift": bool(np.any(fz[np.isfinite(fz)] <= 0.0)),
        "time_outside_yaw_region_s": _time_where(yi >= c1, rec.t),
        "time_outside_roll_region_s": _time_where(ri >= 1.0, rec.t),
        "max_roll_index": _max_abs(ri),
        "time_ri_ge_1_s": _time_where(ri >= 1.0, rec.t),
        # RI without the 0.5 safety factor is RI * 0.5 (eq. 15 is linear in 1/phi_cr, 1/phi_dot_cr)
        "time_ri_ge_1_no_factor_s": _time_where(ri * st.safety_factor >= 1.0, rec.t),
        "time_ltr_above_s": _time_where(np.abs(np.nan_to_num(ltr)) >= LTR_LEVEL, rec.t),
        # False when a profile's device reports neither torque nor current: torque_act (and
        # max_wheel_torque_nm) of those wheels is the commanded torque through eq. 12
        "torque_measured": not ("torque_act_modelled" in rec and bool(np.nanmax(rec["torque_act_modelled"]) > 0)),
    }
