"""The state estimator: what the controller needs and no production sensor measures.

Knows no frames (like the rest of `controller`): `StateEstimator.step(SensorInputs)` -> `Estimate`,
every controller step. From the IMU (yaw rate, roll rate, ax, ay), the steering angle, the
reference speed and the inverters' torque feedback it estimates:

- roll angle and rate (`RollFilter`): a linear Kalman filter on the paper's roll equation (eq. 4,
  Section 2.1) driven by the body-fixed lateral accelerometer, whose reading is the specific force
  f_y = ay + g sin(phi), so that eq. 4 reads Ix phi'' = ms hs f_y - K_phi phi - C_phi phi'. The roll
  gyroscope is its measurement, with its offset as a third state. This is the model-based roll
  observer of the paper's reference [26] family (roll dynamics + roll-rate sensor), not a copy of it.
- sideslip, yaw rate and road friction (`LateralEKF`): an extended Kalman filter on the controller's
  own vehicle model (eqs. 2-3 of Section 2.1: lateral and yaw motion of the two-track vehicle) with
  the Magic Formula tyres of `controller.params.TyreParams` (per wheel, load sensitivity, friction
  ellipse for the drive force), states [vy, r, mu, b_r, b_ay] (the yaw-gyro and lateral-accelerometer
  offsets), measurements [yaw rate, ay]. The friction coefficient is observable only where the
  tyres' force leaves the linear range: there the EKF moves it; below (tyre utilisation low) the
  Jacobian is near zero and mu holds its last value (at the start the prior `mu_prior`, the stated
  fallback: see `EstimatorConfig`). The sideslip comes from the tyre model where the tyres are
  linear (the lateral acceleration says the slip angles) and from the kinematics where they
  saturate (vy' = ay - r vx integrated), weighted by the filter.
- the four vertical loads (`vertical_loads`): static + longitudinal transfer from ax + lateral
  transfer through the suspension (K_phi phi + C_phi phi', split front/rear by the roll-stiffness
  distribution) and the roll centres (the axle lateral forces), the plant's quasi-static equations
  with the estimated states.

Every output has its standard deviation (the filters' covariances; the loads' propagated from the
roll state's). Units SI; signs as `controller.types`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from controller.compiled import load_extension, pure_python
from controller.params import G, Params
from controller.types import VehicleState

Quad = tuple[float, float, float, float]

# `LateralEKF.forces` compiled (controller/_ekf_forces.c, built by setup.py where a C compiler is):
# the same results bit for bit; else the Python method alone
_ekf_forces = load_extension("controller._ekf_forces", Path(__file__).with_name("_ekf_forces.c"),
                             "the estimator's tyre forces run in Python (the same results, slower)")


@dataclass(frozen=True)
class EstimatorConfig:
    """Settings of the estimator (SI units; standard deviations, continuous-time densities per sqrt(s)).

    mu_prior: the friction coefficient before the tyres have been excited, and its standard
        deviation mu_prior_sigma. 0.85 (a dry road) is our stated fallback: until the tyres'
        utilisation says otherwise the controller assumes the high-friction road (the friction
        stays at the last estimate when the excitation ends).
    mu_excitation: acceleration sqrt(ax^2 + ay^2)/g above which the friction is reported as
        excited (`Estimate.mu_excited`).
    mu_gate: the friction state is updated only while sqrt(ax^2 + ay^2) / (mu g) is above this
        (half the estimated grip): below it the tyres are nearly linear, the friction carries no
        information and the filter would only move it with the model's error.
    roll_stiffness_front_share, unsprung_cg_height: vehicle data the paper's Table 1 does not give
        (the front share of K_phi and C_phi; the unsprung masses' height, None = rw): the
        suspension's design values, the same the plant is built with (`sim_ecu.vehicle.PlantConfig`,
        a test keeps them equal).
    accelerometer_gravity: the lateral accelerometer reads ay + g sin(phi) (a body-fixed sensor);
        False for the ideal sensors (`--sensors ideal`), which give the kinematic ay.
    """

    mu_prior: float = 0.85
    mu_prior_sigma: float = 0.25
    mu_min: float = 0.15
    mu_max: float = 1.3
    mu_excitation: float = 0.3
    mu_gate: float = 0.5  # the friction is updated only above this tyre utilisation |a| / (mu g)
    roll_stiffness_front_share: float = 0.60
    unsprung_cg_height: float | None = None
    accelerometer_gravity: bool = True
    # lateral EKF: process noise (model error), measurement noise, initial offsets
    q_vy: float = 0.08  # m/s^2 / sqrt(Hz): lateral-force model error / m
    q_r: float = 0.05  # rad/s^2 / sqrt(Hz): yaw-moment model error / Iz
    q_mu: float = 0.25  # 1/sqrt(s): friction random walk (a road can change)
    q_br: float = 0.0005  # rad/s/sqrt(s): yaw-gyro offset drift
    q_bay: float = 0.002  # m/s^2/sqrt(s): accelerometer offset drift
    r_yaw: float = 0.003  # rad/s: yaw-rate measurement
    r_ay: float = 0.25  # m/s^2: lateral acceleration measurement incl. the tyre model's error
    br_sigma0: float = math.radians(10.0 / 3.0)  # rad/s: the gyroscope's zero-rate offset (a third of the data sheet's 10 deg/s limit)
    bay_sigma0: float = 0.26  # m/s^2: the accelerometer's zero-g offset (a third of the data sheet's 80 mg limit)
    # roll filter
    q_roll: float = 0.5  # rad/s^2/sqrt(Hz): roll-moment model error / Ix
    q_bp: float = 0.0005  # rad/s/sqrt(s): roll-gyro offset drift
    r_roll_rate: float = 0.004  # rad/s
    bp_sigma0: float = math.radians(10.0 / 3.0)
    min_speed: float = 3.0  # m/s: below it the lateral filter holds (slip angles undefined)
    max_gap: float = 0.05  # s between steps beyond which the inputs count as lost (`StateEstimator.reacquire`)

    def validate(self) -> None:
        if not (0.0 < self.mu_min < self.mu_prior < self.mu_max):
            raise ValueError("estimator: need 0 < mu_min < mu_prior < mu_max")
        if not 0.0 <= self.roll_stiffness_front_share <= 1.0:
            raise ValueError("estimator: roll_stiffness_front_share must be in [0, 1]")


@dataclass(frozen=True)
class SensorInputs:
    """What the controller node hands the estimator each step (decoded from the sensor frames)."""

    t: float
    vx: float  # reference speed, m/s
    yaw_rate: float  # gyroscope, rad/s
    roll_rate: float  # gyroscope, rad/s
    ax: float  # accelerometer, m/s^2
    ay: float  # accelerometer, m/s^2 (specific force, see EstimatorConfig.accelerometer_gravity)
    delta_f: float  # front wheel angle from the steering-angle sensor, rad
    wheel_torque: Quad  # the inverters' torque feedback, N*m


@dataclass(frozen=True)
class Estimate:
    """The estimated state and its standard deviations (SI)."""

    t: float
    beta: float
    yaw_rate: float
    phi: float
    phi_dot: float
    ay: float  # kinematic lateral acceleration (vy' + r vx), offset and gravity removed
    ax: float
    mu: float
    fz: Quad
    sigma_beta: float
    sigma_yaw_rate: float
    sigma_phi: float
    sigma_phi_dot: float
    sigma_mu: float
    sigma_fz: float
    yaw_rate_bias: float
    ay_bias: float
    roll_rate_bias: float
    mu_excited: bool  # the tyres have been excited (utilisation above mu_excitation) at least once


# ------------------------------------------------------------------------------- the models
def roll_axis_height(params: Params, unsprung_cg_height: float | None) -> float:
    """Height of the roll axis, m: m h = ms (h_ra + hs) + (m - ms) h_u (the plant's geometry)."""
    v = params.vehicle
    h_u = unsprung_cg_height if unsprung_cg_height is not None else v.rw
    return (v.m * v.h - (v.m - v.ms) * h_u) / v.ms - v.hs


def vertical_loads(params: Params, chi: float, h_ra: float, h_u: float, phi: float, phi_dot: float,
                   fx_total: float, fy_front: float, fy_rear: float, ay: float) -> Quad:
    """Vertical loads FL, FR, RL, RR (N) from the roll state and the body forces (Sections 2.1, 2.3):

    H_f = m g b/(2 l) - FX h/(2 l), H_r = m g a/(2 l) + FX h/(2 l) per wheel (quasi-static pitch);
    dF_axle = [share (K_phi phi + C_phi phi') + h_ra FY_axle + (m - ms)/2 ay (h_u - h_ra)] / bs, right
    minus left halves. The same quasi-static balance as the plant's, with estimated inputs."""
    v = params.vehicle
    l = v.l
    hf = v.m * G * v.b / l / 2.0 - fx_total * v.h / l / 2.0
    hr = v.m * G * v.a / l / 2.0 + fx_total * v.h / l / 2.0
    msusp = v.k_phi * phi + v.c_phi * phi_dot
    muh = 0.5 * (v.m - v.ms) * (h_u - h_ra) * ay
    dff = (chi * msusp + h_ra * fy_front + muh) / v.bs
    dfr = ((1.0 - chi) * msusp + h_ra * fy_rear + muh) / v.bs
    return (max(0.0, hf - dff), max(0.0, hf + dff), max(0.0, hr - dfr), max(0.0, hr + dfr))


def magic_formula_peak_input(c: float, e: float) -> float:
    """The Magic Formula's input u = B x at its peak: (1 - E) u + E atan(u) = tan(pi / (2 C)) (Newton)."""
    target = math.tan(math.pi / (2.0 * c))
    u = target
    for _ in range(60):
        g = (1.0 - e) * u + e * math.atan(u) - target
        du = g / ((1.0 - e) + e / (1.0 + u * u))
        u -= du
        if abs(du) < 1e-14 * max(1.0, abs(u)):
            break
    return u


class _Tyres:
    """The lateral force of each wheel: the Magic Formula of `controller.params.TyreParams` with
    Table 1's stiffness at the static load, the load sensitivity (pdy2, pdx2 about FNOMIN, pky2
    about the static load) and combined slip by normalised slip (Pacejka, Tire and Vehicle
    Dynamics, 3rd ed., Sec. 4.3.3), the slip ratio taken from the drive force (the pure-slip
    longitudinal curve inverted at Fx = T / rw): the tyre model of the controller's parameters."""

    def __init__(self, params: Params) -> None:
        v, ty = params.vehicle, params.tyre
        fz0 = v.static_fz()
        self.fz0 = fz0
        self.c_per_fz = (abs(v.kf) / 2.0 / fz0[0],) * 2 + (abs(v.kr) / 2.0 / fz0[2],) * 2
        self.fnom = ty.fnomin if ty.fnomin is not None else v.m * G / 4.0
        self.cy, self.ey, self.cx, self.ex = ty.c_y, ty.e_y, ty.c_x, ty.e_x
        self.cxf = ty.cx_per_fz
        self.pdy2, self.pdx2, self.pky2 = ty.pdy2, ty.pdx2, ty.pky2
        self.s0 = math.sin(2.0 * math.atan(1.0 / ty.pky2)) if ty.pky2 is not None else 1.0
        self.ux_peak = magic_formula_peak_input(ty.c_x, ty.e_x)
        self.uy_peak = magic_formula_peak_input(ty.c_y, ty.e_y)

    def fy(self, i: int, alpha: float, fz: float, mu: float, fx: float) -> float:
        if fz <= 1.0:
            return 0.0
        fz0, fnom = self.fz0[i], self.fnom
        dfz = (fz - fnom) / fnom
        fy_fac = max(0.1, 1.0 + self.pdy2 * dfz)
        fx_fac = max(0.1, 1.0 + self.pdx2 * dfz)
        kk = (fz0 / fz) * math.sin(2.0 * math.atan(fz / (self.pky2 * fz0))) / self.s0 if self.pky2 else 1.0
        # normalised longitudinal slip from the drive force (pure-slip inverse, E_x = 0 form)
        ratio = fx / (mu * fz * fx_fac)
        ratio = max(-0.99, min(0.99, ratio))
        sx = math.tan(math.asin(ratio) / self.cx) / self.ux_peak
        sy = alpha * self.c_per_fz[i] * kk / (self.cy * mu * self.uy_peak) / fy_fac
        s = math.hypot(sx, sy)
        if s < 1e-12:
            return -self.c_per_fz[i] * kk * fz * alpha
        uy = self.uy_peak * s
        return -mu * fz / s * fy_fac * math.sin(self.cy * math.atan(uy - self.ey * (uy - math.atan(uy)))) * sy


def _sym3(a: float, b: float, c: float) -> dict:
    """A 3x3 matrix as a dict of (row, column) -> float, diagonal (a, b, c): indexable as P[i, j]
    (a plain dict: a method call per element was a third of the roll filter's step)."""
    m = {(i, j): 0.0 for i in range(3) for j in range(3)}
    m[0, 0], m[1, 1], m[2, 2] = a, b, c
    return m


class RollFilter:
    """Linear Kalman filter on eq. 4: x = [phi, phi_dot, b_p], input the lateral specific force
    f_y (ay + g sin(phi)), measurement the roll gyroscope p_m = phi_dot + b_p."""

    def __init__(self, params: Params, cfg: EstimatorConfig) -> None:
        v = params.vehicle
        self.k, self.c, self.msh, self.ix = v.k_phi, v.c_phi, v.ms * v.hs, v.ix
        self.cfg = cfg
        self.x = [0.0, 0.0, 0.0]
        self.P = _sym3(1e-6, 1e-6, cfg.bp_sigma0 ** 2)
        self.started = False
        self.phi_ddot = 0.0

    def step(self, dt: float, f_y: float, p_m: float) -> None:
        # 3 states, one scalar measurement: written out (a small numpy matrix costs more per call)
        x, P, cfg = self.x, self.P, self.cfg
        if not self.started:
            self.started = True
            x[1] = 0.0
            x[2] = p_m  # standing or straight: the gyro reads its offset
        else:
            ix = self.ix
            a10, a11 = -self.k / ix * dt, 1.0 - self.c / ix * dt  # A = [[1, dt, 0], [a10, a11, 0], [0, 0, 1]]
            phi_dd = (self.msh * f_y - self.k * x[0] - self.c * x[1]) / ix
            self.phi_ddot = phi_dd
            x[0] += dt * x[1]
            x[1] += dt * phi_dd
            p00, p01, p02, p11, p12, p22 = P[0, 0], P[0, 1], P[0, 2], P[1, 1], P[1, 2], P[2, 2]
            # A P A^T + Q
            n00 = p00 + 2.0 * dt * p01 + dt * dt * p11
            n01 = a10 * (p00 + dt * p01) + a11 * (p01 + dt * p11)
            n02 = p02 + dt * p12
            n11 = a10 * a10 * p00 + 2.0 * a10 * a11 * p01 + a11 * a11 * p11 + cfg.q_roll ** 2 * dt
            n12 = a10 * p02 + a11 * p12
            n22 = p22 + cfg.q_bp ** 2 * dt
            P[0, 0], P[0, 1], P[0, 2], P[1, 1], P[1, 2], P[2, 2] = n00, n01, n02, n11, n12, n22
            P[1, 0], P[2, 0], P[2, 1] = n01, n02, n12
        # update with the roll gyroscope: H = [0, 1, 1]
        ph0 = P[0, 1] + P[0, 2]
        ph1 = P[1, 1] + P[1, 2]
        ph2 = P[1, 2] + P[2, 2]
        s = ph1 + ph2 + cfg.r_roll_rate ** 2
        k0, k1, k2 = ph0 / s, ph1 / s, ph2 / s
        innov = p_m - x[1] - x[2]
        x[0] += k0 * innov
        x[1] += k1 * innov
        x[2] += k2 * innov
        P[0, 0] -= k0 * ph0
        P[0, 1] -= k0 * ph1
        P[0, 2] -= k0 * ph2
        P[1, 1] -= k1 * ph1
        P[1, 2] -= k1 * ph2
        P[2, 2] -= k2 * ph2
        P[1, 0], P[2, 0], P[2, 1] = P[0, 1], P[0, 2], P[1, 2]


class LateralEKF:
    """Extended Kalman filter on the lateral/yaw model (eqs. 2-3), x = [vy, r, mu, b_r, b_ay],
    z = [r_m, ay_m]; see the module docstring."""

    VY, R, MU, BR, BAY = range(5)

    def __init__(self, params: Params, cfg: EstimatorConfig) -> None:
        v = params.vehicle
        self.v = v
        self.cfg = cfg
        self.tyres = _Tyres(params)
        self.pos = ((v.a, v.bs / 2.0), (v.a, -v.bs / 2.0), (-v.b, v.bs / 2.0), (-v.b, -v.bs / 2.0))
        self.x = np.array([0.0, 0.0, cfg.mu_prior, 0.0, 0.0])
        self.P = np.diag([0.05 ** 2, 0.01 ** 2, cfg.mu_prior_sigma ** 2, cfg.br_sigma0 ** 2, cfg.bay_sigma0 ** 2])
        self.started = False
        self.fy_axles = (0.0, 0.0)
        self.fy_body = 0.0
        self._q_dt = None
        self._q2 = np.array([cfg.q_vy ** 2, cfg.q_r ** 2, cfg.q_mu ** 2, cfg.q_br ** 2, cfg.q_bay ** 2])
        self._Q = np.zeros((5, 5))
        self._q_diag = self._Q.reshape(-1)[::6]  # a view of Q's diagonal
        self._R = np.diag([cfg.r_yaw ** 2, cfg.r_ay ** 2])
        self._I = np.eye(5)
        self._H = np.zeros((2, 5))
        self._H[0, 1] = self._H[0, 3] = self._H[1, 4] = 1.0
        self._forces = compiled_forces(self)

    def forces(self, vy: float, r: float, mu: float, vx: float, delta: float, fz, fx) -> tuple:
        """Sum of the body-frame lateral forces, yaw moment, front and rear axle lateral forces,
        and the gradients of the first two in (vy, r, mu): (fy, mz, fyf, fyr, dfy, dmz)."""
        cd, sd = math.cos(delta), math.sin(delta)
        fy_sum = mz = fyf = fyr = 0.0
        gfy = [0.0, 0.0, 0.0]
        gmz = [0.0, 0.0, 0.0]
        tyre = self.tyres.fy
        h_a, h_mu = 1e-5, 1e-4
        for i, (xi, yi) in enumerate(self.pos):
            ux = vx - yi * r
            uy = vy + xi * r
            if i < 2:
                c, sn = cd, sd
            else:
                c, sn = 1.0, 0.0
            vxw = ux * c + uy * sn
            vyw = -ux * sn + uy * c
            if vxw < 1.0:
                vxw = 1.0
            alpha = math.atan(vyw / vxw)
            fzi, fxi = fz[i], fx[i]
            fyw = tyre(i, alpha, fzi, mu, fxi)
            dfa = (tyre(i, alpha + h_a, fzi, mu, fxi) - fyw) / h_a
            dfm = (tyre(i, alpha, fzi, mu + h_mu, fxi) - fyw) / h_mu
            # d alpha / d vy and d r (alpha = atan(vyw / vxw))
            k = 1.0 / (vxw * vxw + vyw * vyw)
            da_vy = (c * vxw - vyw * sn) * k
            da_r = ((yi * sn + xi * c) * vxw - vyw * (-yi * c + xi * sn)) * k
            fxb = fxi * c - fyw * sn
            fyb = fxi * sn + fyw * c
            if i < 2:
                fyf += fyb
            else:
                fyr += fyb
            fy_sum += fyb
            mz += xi * fyb - yi * fxb
            arm = xi * c + yi * sn  # d mz / d fyw
            for j, d in enumerate((dfa * da_vy, dfa * da_r, dfm)):
                gfy[j] += c * d
                gmz[j] += arm * d
        return fy_sum, mz, fyf, fyr, gfy, gmz

    def step(self, dt: float, vx: float, delta: float, fz, fx, r_m: float, ay_m: float,
             gravity: float, phi_ddot: float, excited: bool = True) -> None:
        """One predict + update. gravity: the accelerometer's g sin(phi) (0 for ideal sensors);
        phi_ddot: the roll filter's roll acceleration (eq. 2's ms hs phi'' term); excited: the
        tyres are used enough for the friction to be updated (`EstimatorConfig.mu_gate`)."""
        v, cfg, x, P = self.v, self.cfg, self.x, self.P
        if not self.started:
            self.started = True
            x[self.R] = r_m - x[self.BR]
        msh = v.ms * v.hs
        m, iz = v.m, v.iz
        # predict (forward Euler) with the analytic Jacobian of the tyre forces
        fy, mz, fyf, fyr, gfy, gmz = self._forces(x[0], x[1], x[2], vx, delta, fz, fx)
        F = self._I.copy()  # = np.eye(5)
        F[0, 0] += dt * gfy[0] / m
        F[0, 1] += dt * (gfy[1] / m - vx)
        F[0, 2] += dt * gfy[2] / m
        F[1, 0] += dt * gmz[0] / iz
        F[1, 1] += dt * gmz[1] / iz
        F[1, 2] += dt * gmz[2] / iz
        dvy = (fy + msh * phi_ddot) / m - x[1] * vx
        dr = mz / iz
        x0, x1 = x[0], x[1]
        x[0] += dt * dvy
        x[1] += dt * dr
        if dt != self._q_dt:  # Q = diag(q^2 dt), written into its diagonal (dt moves in its last bits)
            self._q_dt = dt
            np.multiply(self._q2, dt, out=self._q_diag)
        P[:] = F @ P @ F.T + self._Q
        # update: z = [r_m, ay_m], h = [r + b_r, (sum Fy + ms hs phi'')/m + g sin(phi) + b_ay]; the
        # force at the predicted state from its linearisation (mu is not moved by the prediction)
        fy_pred = fy + gfy[0] * (x[0] - x0) + gfy[1] * (x[1] - x1)
        H = self._H
        H[1, 0], H[1, 1], H[1, 2] = gfy[0] / m, gfy[1] / m, gfy[2] / m
        y = np.array([r_m - x[1] - x[3], ay_m - ((fy_pred + msh * phi_ddot) / m + gravity + x[4])])
        PHt = P @ H.T
        S = H @ PHt + self._R
        K = PHt @ np.linalg.inv(S)
        if not excited:
            # below the excitation gate the friction carries no information, only the model's
            # error: its row of the gain is zeroed (the estimate holds; its variance still grows)
            K[2, :] = 0.0
        x += K @ y
        I_KH = self._I - K @ H
        P[:] = I_KH @ P @ I_KH.T + K @ self._R @ K.T
        x[2] = min(max(x[2], cfg.mu_min), cfg.mu_max)
        self.fy_axles = (fyf, fyr)
        self.fy_body = fy_pred


def compiled_forces(ekf: LateralEKF):
    """The compiled twin of `ekf.forces` (its tyres' and wheel positions' constants bound), or
    the method itself where the extension is not built or YRIC_PURE_PYTHON=1. The same results
    bit for bit (tests/test_ekf_compiled.py); it hands to the method what Python would raise or
    warn on (a friction of zero) and a result that is not finite."""
    if _ekf_forces is None or pure_python():
        return ekf.forces
    t = ekf.tyres
    values = {"fnom": t.fnom, "cy": t.cy, "ey": t.ey, "cx": t.cx, "pdy2": t.pdy2, "pdx2": t.pdx2,
              "has_pky2": 1.0 if t.pky2 else 0.0, "pky2": t.pky2 or 0.0, "s0": t.s0,
              "ux_peak": t.ux_peak, "uy_peak": t.uy_peak}
    for i in range(4):
        values[f"fz0_{i}"], values[f"c_per_fz_{i}"] = t.fz0[i], t.c_per_fz[i]
        values[f"x_{i}"], values[f"y_{i}"] = ekf.pos[i]
    names = _ekf_forces.fields()
    if sorted(names) != sorted(values):  # an extension built from another version
        return ekf.forces
    return _ekf_forces.forces(tuple(float(values[n]) for n in names), ekf.forces)


class StateEstimator:
    """Roll filter + lateral EKF + vertical loads, one `step` per controller step."""

    def __init__(self, params: Params, config: EstimatorConfig | None = None) -> None:
        self.params = params
        self.config = config if config is not None else EstimatorConfig()
        self.config.validate()
        self.roll = RollFilter(params, self.config)
        self.lateral = LateralEKF(params, self.config)
        v = params.vehicle
        self.h_u = self.config.unsprung_cg_height if self.config.unsprung_cg_height is not None else v.rw
        self.h_ra = roll_axis_height(params, self.config.unsprung_cg_height)
        self.fz = v.static_fz()
        self.t: float | None = None
        self.dt_nominal: float | None = None
        self.gaps = 0  # input gaps longer than EstimatorConfig.max_gap (re-acquisitions)
        self.excited = False
        self.last: Estimate | None = None
        chi = self.config.roll_stiffness_front_share
        # load standard deviation per unit roll-angle / roll-rate standard deviation (front axle, the larger)
        self._dfz_dphi = max(chi, 1.0 - chi) * v.k_phi / v.bs
        self._dfz_dphid = max(chi, 1.0 - chi) * v.c_phi / v.bs

    def reacquire(self, f_y: float, m: SensorInputs) -> None:
        """After a gap in the inputs: roll angle from the steady roll equation (eq. 9's balance,
        K_phi phi = ms hs f_y), roll rate and yaw rate from the gyroscopes less their offsets,
        sideslip 0, with the covariances of these guesses; the lateral filter finds the sideslip
        again from the lateral acceleration within a few steps."""
        v = self.params.vehicle
        rf, lat = self.roll, self.lateral
        rf.x[0] = v.ms * v.hs * f_y / v.k_phi
        rf.x[1] = m.roll_rate - rf.x[2]
        P = rf.P
        for i in range(3):
            for j in range(3):
                if i != j and (i < 2 or j < 2):
                    P[i, j] = 0.0
        P[0, 0], P[1, 1] = math.radians(0.5) ** 2, math.radians(2.0) ** 2
        lat.x[0] = 0.0
        lat.x[1] = m.yaw_rate - lat.x[3]
        for i in (0, 1):
            lat.P[i, :] = 0.0
            lat.P[:, i] = 0.0
        lat.P[0, 0], lat.P[1, 1] = 1.0, 0.02 ** 2

    def step(self, m: SensorInputs) -> Estimate:
        cfg, p = self.config, self.params
        v = p.vehicle
        dt = 0.0 if self.t is None else max(0.0, m.t - self.t)
        self.t = m.t
        lat = self.lateral
        b_ay = float(lat.x[4])
        # roll: eq. 4 driven by the specific force (offset removed); ideal sensors give the
        # kinematic ay, to which g sin(phi) is added back
        phi_prev = float(self.roll.x[0])
        f_y = m.ay - b_ay + (0.0 if cfg.accelerometer_gravity else G * math.sin(phi_prev))
        if dt > cfg.max_gap and self.dt_nominal is not None:
            # the inputs were missing (a lost frame stream): no prediction over the gap (the
            # stale inputs say nothing of it); the motion states are re-acquired from the
            # measurements (`reacquire`), the offsets and the friction kept
            self.gaps += 1
            self.reacquire(f_y, m)
            dt = self.dt_nominal
        elif dt > 0.0:
            self.dt_nominal = dt
        self.roll.step(dt, f_y, m.roll_rate)
        phi, phid = float(self.roll.x[0]), float(self.roll.x[1])
        gravity = G * math.sin(phi) if cfg.accelerometer_gravity else 0.0
        fx = tuple(tq / v.rw for tq in m.wheel_torque)
        if m.vx >= cfg.min_speed and dt > 0.0:
            utilisation = math.hypot(m.ax, m.ay - b_ay - gravity) / (G * float(lat.x[2]))
            lat.step(dt, m.vx, m.delta_f, self.fz, fx, m.yaw_rate, m.ay, gravity, self.roll.phi_ddot,
                     excited=utilisation >= cfg.mu_gate)
        elif not lat.started:
            lat.x[1] = m.yaw_rate
        vy, r, mu = float(lat.x[0]), float(lat.x[1]), float(lat.x[2])
        ay_kin = m.ay - b_ay - gravity
        fyf, fyr = lat.fy_axles
        self.fz = vertical_loads(p, cfg.roll_stiffness_front_share, self.h_ra, self.h_u, phi, phid,
                                 v.m * m.ax, fyf, fyr, ay_kin)
        if math.hypot(m.ax, ay_kin) >= cfg.mu_excitation * G:
            self.excited = True
        P, Pr = lat.P, self.roll.P
        vxd = max(m.vx, 1.0)
        sphi, sphid = math.sqrt(max(Pr[0, 0], 0.0)), math.sqrt(max(Pr[1, 1], 0.0))
        est = Estimate(
            t=m.t, beta=math.atan2(vy, vxd), yaw_rate=r, phi=phi, phi_dot=phid, ay=ay_kin, ax=m.ax, mu=mu,
            fz=self.fz, sigma_beta=math.sqrt(max(P[0, 0], 0.0)) / vxd, sigma_yaw_rate=math.sqrt(max(P[1, 1], 0.0)),
            sigma_phi=sphi, sigma_phi_dot=sphid, sigma_mu=math.sqrt(max(P[2, 2], 0.0)),
            sigma_fz=math.hypot(self._dfz_dphi * sphi, self._dfz_dphid * sphid),
            yaw_rate_bias=float(lat.x[3]), ay_bias=b_ay, roll_rate_bias=float(self.roll.x[2]),
            mu_excited=self.excited,
        )
        self.last = est
        return est


def estimated_state(est: Estimate, vx: float, delta_f: float, wheel_speed: Quad, fx_demand: float,
                    wheel_available=(True, True, True, True)) -> VehicleState:
    """The controller's `VehicleState` from an estimate and the directly measured inputs."""
    return VehicleState(t=est.t, vx=vx, beta=est.beta, yaw_rate=est.yaw_rate, phi=est.phi, phi_dot=est.phi_dot,
                        ay=est.ay, delta_f=delta_f, mu=est.mu, fz=est.fz, wheel_speed=wheel_speed,
                        fx_demand=fx_demand, wheel_available=tuple(wheel_available), ax=est.ax)


__all__ = ["EstimatorConfig", "SensorInputs", "Estimate", "StateEstimator", "RollFilter", "LateralEKF",
           "vertical_loads", "roll_axis_height", "estimated_state"]
