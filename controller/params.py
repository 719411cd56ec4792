"""The one parameter object for the vehicle (paper Table 1) and the motor (Table 2).

Shared by the controller's prediction model, the plant in `sim_ecu` and the phase-plane analysis.
SI units throughout: m, kg, N, N*m, rad, rad/s, s.

Wheel order everywhere in this project: FL, FR, RL, RR (index 0..3).
"""

from __future__ import annotations

import functools
import json
import math
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

G = 9.81  # m/s^2

WHEELS = ("FL", "FR", "RL", "RR")


@dataclass(frozen=True)
class VehicleParams:
    """Table 1. Cornering stiffnesses are per axle and negative, as in the paper."""

    m: float = 1413.0  # total mass, kg
    ms: float = 1270.0  # sprung mass, kg
    iz: float = 1536.7  # yaw moment of inertia, kg*m^2
    ix: float = 536.6  # roll moment of inertia of the sprung mass, kg*m^2
    a: float = 1.415  # CG to front axle, m
    b: float = 1.495  # CG to rear axle, m
    bs: float = 1.675  # track width (front = rear), m
    rw: float = 0.325  # wheel rolling radius, m
    hs: float = 0.54  # CG to roll centre (roll arm), m
    h: float = 0.71  # CG height, m
    k_phi: float = 65890.1  # roll stiffness, N*m/rad
    c_phi: float = 5729.6  # roll damping, N*m*s/rad
    kf: float = -66755.0  # front axle cornering stiffness, N/rad (negative, paper convention)
    kr: float = -108530.0  # rear axle cornering stiffness, N/rad
    # Not in Table 1: steering-wheel angle / front-wheel angle. 16:1 is a typical passenger-car
    # overall steering ratio (the sim_ecu README section states the source).
    steering_ratio: float = 16.0

    # The two derived constants are made once per instance (the instance is frozen; eq. 16's
    # reference asks for both at every controller step).
    @functools.cached_property
    def l(self) -> float:  # noqa: E743  (wheelbase, the paper's l)
        return self.a + self.b

    @functools.cached_property
    def stability_factor(self) -> float:
        """K = m/l^2 * (a/kr - b/kf), s^2/m^2 (eq. 16; 1.56e-3 with Table 1)."""
        return self.m / self.l**2 * (self.a / self.kr - self.b / self.kf)

    def static_fz(self) -> tuple[float, float, float, float]:
        """Static vertical loads FL, FR, RL, RR, N."""
        front = self.m * G * self.b / self.l / 2.0
        rear = self.m * G * self.a / self.l / 2.0
        return (front, front, rear, rear)


@dataclass(frozen=True)
class MotorParams:
    """Table 2, in-wheel PMSM, and eq. 12's response parameter xi."""

    peak_torque: float = 650.0  # N*m
    peak_power: float = 30000.0  # W
    peak_speed: float = 1000.0 * 2.0 * math.pi / 60.0  # rad/s (1000 r/min)
    rated_torque: float = 480.0  # N*m
    rated_power: float = 25000.0  # W
    rated_speed: float = 500.0 * 2.0 * math.pi / 60.0  # rad/s (500 r/min)
    xi: float = 0.001  # eq. 12: G(s) = 1 / (2 xi^2 s^2 + 2 xi s + 1), s

    def torque_limit(self, omega_wheel: float) -> float:
        """Available torque magnitude at a wheel speed (rad/s): min(peak, P/omega), 0 past peak speed."""
        w = abs(omega_wheel)
        if w >= self.peak_speed:
            return 0.0
        if w <= 1e-9:
            return self.peak_torque
        return min(self.peak_torque, self.peak_power / w)


@dataclass(frozen=True)
class StabilityParams:
    """Phase-plane thresholds (Sections 3.2-3.3).

    k1(mu), c1(mu) are the quadratic fit of eq. 14 (coefficients [a2, a1, a0]); the roll rhombus of
    eq. 15 uses phi_cr, phi_dot_cr multiplied by `safety_factor`. `hil phase-plane --write-params`
    produces a JSON file with the same fields, loadable with `StabilityParams.from_json`.
    """

    k1_fit: tuple[float, float, float] = (-12.78, 26.57, 3.18)
    c1_fit: tuple[float, float, float] = (-0.39, 2.15, -0.08)
    phi_cr: float = math.radians(5.7)  # rad
    phi_dot_cr: float = math.radians(17.2)  # rad/s
    safety_factor: float = 0.5
    source: str = "paper (eq. 14, Section 3.3)"

    def k1(self, mu: float) -> float:
        a2, a1, a0 = self.k1_fit
        return a2 * mu * mu + a1 * mu + a0

    def c1(self, mu: float) -> float:
        a2, a1, a0 = self.c1_fit
        return a2 * mu * mu + a1 * mu + a0

    def to_json(self, path: str | Path) -> None:
        Path(path).write_text(json.dumps(asdict(self), indent=2) + "\n")

    @classmethod
    def from_json(cls, path: str | Path) -> "StabilityParams":
        data = json.loads(Path(path).read_text())
        known = {f for f in cls.__dataclass_fields__}
        kwargs = {k: (tuple(v) if isinstance(v, list) else v) for k, v in data.items() if k in known}
        return cls(**kwargs)


@dataclass(frozen=True)
class TyreParams:
    """Pacejka Magic Formula coefficients (pure slip) used by the plant and the phase-plane model.

    Table 1 gives only the linear cornering stiffnesses; the Magic Formula shape and curvature
    factors are not in the paper. Stiffness: BCD is set to Table 1's |kf|/2, |kr|/2 per tyre at the
    static load and scaled linearly with Fz, so the linear range reproduces the paper's 2-DOF model
    (and its stability factor K). Shape C and curvature E: the typical passenger-car values given
    by Pacejka, "Tire and Vehicle Dynamics", 3rd ed. (2012), Sec. 4.3: C_y = 1.3, C_x = 1.65; E_y =
    -1.0 (so the lateral force peaks near 10 deg of slip on a dry road and falls slowly past it),
    E_x = 0. Longitudinal slip stiffness: 20 * Fz N per unit slip, the same source's order of
    magnitude for a passenger tyre (C_Fk / Fz about 15-20). Peak force D = mu * Fz.
    """

    c_y: float = 1.3
    e_y: float = -1.0
    c_x: float = 1.65
    e_x: float = 0.0
    cx_per_fz: float = 20.0  # longitudinal slip stiffness / Fz, 1/(unit slip)
    # Load sensitivity (added for the plant, sim_ecu/tyre.py). Peak force, as a tyre property
    # file does it: about ONE nominal load FNOMIN for all four tyres, D = mu Fz (1 + pd dfz),
    # dfz = (Fz - FNOMIN)/FNOMIN, so a more heavily loaded axle has a lower friction coefficient
    # already at static load. fnomin None = the mean static wheel load m g / 4 (3465 N with
    # Table 1). Cornering stiffness: about each tyre's static load Fz0, C_alpha(Fz) = C_alpha(Fz0)
    # sin(2 atan(Fz/(pky2 Fz0))) / sin(2 atan(1/pky2)) (Magic Formula 5.2 form), so that the
    # linear range at static load stays Table 1's kf, kr exactly (and with it K of eq. 16).
    # Values of the PAC2002 passenger-car tyre file of Project Chrono
    # (data/vehicle/sedan/tire/Sedan_Pac02Tire.tir): PDY2 = -0.180, PDX2 = -0.164, PKY2 = 2.00.
    # pdy2 = pdx2 = 0 and pky2 = None give the load-linear tyre.
    pdy2: float = -0.18
    pdx2: float = -0.164
    pky2: float | None = 2.0
    fnomin: float | None = None  # N, nominal load of the peak-force load sensitivity


@dataclass(frozen=True)
class Params:
    vehicle: VehicleParams = field(default_factory=VehicleParams)
    motor: MotorParams = field(default_factory=MotorParams)
    stability: StabilityParams = field(default_factory=StabilityParams)
    tyre: TyreParams = field(default_factory=TyreParams)

    def with_stability(self, stability: StabilityParams) -> "Params":
        return replace(self, stability=stability)


DEFAULT = Params()
