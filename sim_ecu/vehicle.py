"""The vehicle plant: body (longitudinal, lateral, yaw, roll) + four wheel spins, Magic Formula tyres.

Pure model: no `can`, no `cantools`. Richer than the controller's 4-DOF model (Section 2.1):

- Body equations from Lagrange's equations for a body frame whose origin lies, in plan view, at
  the vehicle's centre of gravity at zero roll, carrying a sprung mass that rolls about a roll axis
  hs below its centre of gravity (Ix of Table 1 taken about that axis, as eq. 4 uses it). For
  small roll they reduce to the paper's eqs. 1-4 (see `body_accelerations`); the extra terms
  (roll angle in the yaw/longitudinal coupling, centripetal terms) make the model
  energy-consistent, which a test checks. No pitch or heave: longitudinal load transfer is
  quasi-static. No tyre relaxation length, no aligning moment, no steering compliance.
- Tyres: Pacejka Magic Formula (`sim_ecu.tyre`), combined slip by normalised slip, peak mu*Fz
  with load sensitivity about the static load (`TyreParams.pdy2/pdx2/pky2`), wheel-frame slip
  definitions finite at standstill.
- Vertical loads: static + longitudinal transfer + lateral transfer through the suspension
  (K_phi phi + C_phi phi_dot) and the roll centres; a wheel whose load reaches zero is lifted and
  reported; when both wheels of one side lift the roll dynamics switch to rotation about the
  outer contact line (eq. 7). The equations are the functions `body_accelerations`,
  `vertical_loads`, `lifted_roll_moment` and `tyre_forces`, bound with the constants by
  `VehiclePlant._build` and exposed as attributes of the plant.
- Wheels: J omega_dot = T - rw Fx - M_rr - brake. Rolling resistance and aerodynamic drag are on
  by default (see `PlantConfig`); the paper's controller model neglects drag (assumption 3).
- Integration: RK4 with sub-steps chosen each step from the stiffest wheel-slip and tyre-lateral
  eigenvalue estimates, so any dt is stable, including a standing start and locked wheels.

Conventions (controller/types.py): ISO 8855, x forward, y left, z up; yaw rate, beta, ay, delta
positive to the left; roll phi positive when the body rolls to the right (outward in a left turn);
LTR = (Fz_right - Fz_left) / (Fz_right + Fz_left). Wheel order FL, FR, RL, RR.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from pathlib import Path

from controller.compiled import load_extension, pure_python
from controller.params import G, Params
from sim_ecu.tyre import cornering_stiffness_per_fz, magic_formula_peak_input, nominal_load

# the derivative compiled (sim_ecu/_plant_deriv.c, built by setup.py where a C compiler is); else
# the Python derivative, the same results bit for bit
_plant_deriv = load_extension("sim_ecu._plant_deriv", Path(__file__).with_name("_plant_deriv.c"),
                              "the plant runs its Python derivative (the same results, slower)")

Quad = tuple[float, float, float, float]


@dataclass(frozen=True)
class PlantConfig:
    """Plant values Table 1 does not give (sources in the README / module report).

    wheel_inertia: spin inertia of one wheel with tyre and in-wheel motor rotor, kg*m^2.
    rolling_resistance: coefficient f_r (M_rr = f_r Fz rw), passenger radial tyres on a hard road.
    cd_a, air_density: aerodynamic drag area (Cd * A, m^2) and air density (kg/m^3); 0 = off.
    v_slip_min: floor of the slip-definition speed (m/s) so slips stay finite at standstill.
    max_substep: longest integration sub-step, s.
    stability_margin: largest (eigenvalue estimate) * sub-step allowed (RK4 is stable to 2.78).
    roll_stiffness_front_share: front share of K_phi and C_phi (Table 1 gives only the total).
        Default 0.60, front-biased as in production passenger cars: their front anti-roll bar
        puts more of the roll stiffness, hence of the lateral load transfer, on the front axle
        than its static load share (0.514 here), so that with tyre load sensitivity the front
        saturates first and the car ploughs at the limit (Gillespie, Fundamentals of Vehicle
        Dynamics, SAE 1992, Ch. 6, roll moment distribution; Milliken & Milliken, Race Car
        Vehicle Dynamics, SAE 1995, on lateral load transfer distribution: front share some
        percentage points above the front weight share). 0.60 is our choice in that front-biased
        range, not read from either book's table. None = b/l (the static front load share: both
        axles carry the same relative load transfer, no handling bias; the earlier default).
    unsprung_cg_height: height of the unsprung masses, m; None = rw (wheel centres).
    rr_speed_scale: contact speed (m/s) below which rolling resistance fades linearly to zero.
    """

    wheel_inertia: float = 1.2
    rolling_resistance: float = 0.012
    cd_a: float = 0.65
    air_density: float = 1.2
    v_slip_min: float = 1.0
    max_substep: float = 0.001
    stability_margin: float = 2.0
    roll_stiffness_front_share: float | None = 0.60
    unsprung_cg_height: float | None = None
    rr_speed_scale: float = 0.1

    def validate(self) -> None:
        checks = (
            ("wheel_inertia", self.wheel_inertia > 0.0),
            ("rolling_resistance", self.rolling_resistance >= 0.0),
            ("cd_a", self.cd_a >= 0.0),
            ("air_density", self.air_density >= 0.0),
            ("v_slip_min", self.v_slip_min > 0.0),
            ("max_substep", self.max_substep > 0.0),
            ("stability_margin", 0.0 < self.stability_margin <= 2.7),
            ("rr_speed_scale", self.rr_speed_scale > 0.0),
        )
        for name, ok in checks:
            if not ok:
                raise ValueError(f"PlantConfig.{name} out of range: {getattr(self, name)}")
        share = self.roll_stiffness_front_share
        if share is not None and not 0.0 <= share <= 1.0:
            raise ValueError(f"PlantConfig.roll_stiffness_front_share must be in [0, 1], got {share}")


@dataclass(slots=True)
class PlantOutputs:
    """Everything the sensor, driver-demand and truth frames need, plus diagnostics. SI units.

    ax, ay: kinematic accelerations of the body-frame origin (vx_dot - r vy, vy_dot + r vx); a
    body-fixed accelerometer would read ay + g sin(phi). fx, fy: tyre forces in the wheel frame.
    wheel_lifted: wheel load zero. ltr: true LTR from the loads. lift_side: 0, +1 left wheels in
    the air (rotation about the right contact line), -1 right wheels in the air.
    """

    t: float
    x: float
    y: float
    psi: float
    vx: float
    vy: float
    beta: float
    beta_dot: float
    yaw_rate: float
    ax: float
    ay: float
    phi: float
    phi_dot: float
    wheel_speed: Quad
    fz: Quad
    wheel_lifted: tuple[bool, bool, bool, bool]
    delta_f: float
    delta_sw: float
    mu: float
    ltr: float
    kappa: Quad
    alpha: Quad
    fx: Quad
    fy: Quad
    wheel_torque: Quad
    lift_side: int = 0
    rolled_over: bool = False


@dataclass
class EnergyLedger:
    """Work and losses integrated with the same RK4 weights as the states, J."""

    motor: float = 0.0  # sum T omega
    tyre_slip: float = 0.0
    rolling: float = 0.0
    aero: float = 0.0
    roll_damper: float = 0.0
    brake: float = 0.0

    @property
    def losses(self) -> float:
        return self.tyre_slip + self.rolling + self.aero + self.roll_damper + self.brake


@dataclass(frozen=True)
class _Geometry:
    """Derived constants (from Table 1 and PlantConfig)."""

    m: float
    ms: float
    mu_mass: float  # unsprung mass
    h: float
    hs: float
    h_ra: float  # roll axis height
    h_u: float
    chi: float  # front share of roll stiffness / damping
    ix1: float  # roll inertia about the outer contact line after lift (eq. 7), at zero roll
    ix_total_cg: float


def roll_geometry(params: Params, config: PlantConfig) -> _Geometry:
    """Heights and inertias the load-transfer and lift models need.

    Table 1's h is the height of the total centre of gravity; the unsprung masses (m - ms) sit at
    `unsprung_cg_height` (default rw); the sprung centre of gravity is hs above the roll axis, so
    the roll axis height follows from m h = ms (h_ra + hs) + m_u h_u (0.213 m with Table 1).
    Ix in eq. 4 is the sprung mass's roll inertia about the roll axis (eq. 4 has no separate
    ms hs^2 term); the whole vehicle's roll inertia about the outer contact line (Ix1 of eq. 7)
    follows by the parallel-axis theorem with the unsprung masses at the wheel centres.
    """
    v = params.vehicle
    m, ms = v.m, v.ms
    mu_mass = m - ms
    h_u = config.unsprung_cg_height if config.unsprung_cg_height is not None else v.rw
    h_ra = (m * v.h - mu_mass * h_u) / ms - v.hs
    if h_ra < 0.0:
        raise ValueError(f"roll axis below ground ({h_ra:.3f} m): check h, hs, unsprung_cg_height")
    chi = config.roll_stiffness_front_share if config.roll_stiffness_front_share is not None else v.b / v.l
    h_s_cg = h_ra + v.hs
    ix_sprung_cg = v.ix - ms * v.hs**2
    if ix_sprung_cg <= 0.0:
        raise ValueError("Ix must exceed ms*hs^2 (Ix is about the roll axis in eq. 4)")
    ix_total_cg = ix_sprung_cg + mu_mass * (v.bs / 2.0) ** 2 + ms * mu_mass / m * (h_s_cg - h_u) ** 2
    ix1 = ix_total_cg + m * (v.h**2 + (v.bs / 2.0) ** 2)
    return _Geometry(m, ms, mu_mass, v.h, v.hs, h_ra, h_u, chi, ix1, ix_total_cg)


def static_rollover_threshold(params: Params) -> float:
    """Steady lateral acceleration (m/s^2) at which the inner wheels of this plant unload.

    Solves m ay h + ms g hs sin(phi) = m g bs/2 with the plant's steady roll angle (eq. 9 with
    its sin); compare eqs. 8-9 of the paper (1.09 g with its reading).
    """
    v = params.vehicle
    ay = G
    for _ in range(50):
        phi = steady_roll_angle(params, ay)
        ay_new = (v.m * G * v.bs / 2.0 - v.ms * G * v.hs * math.sin(phi)) / (v.m * v.h)
        if abs(ay_new - ay) < 1e-10:
            break
        ay = ay_new
    return ay


def steady_roll_angle(params: Params, ay: float) -> float:
    """Steady roll angle (rad) at lateral acceleration ay from the roll equation (eq. 4/eq. 9).

    Solves K_phi phi = ms hs (ay cos(phi) + g sin(phi)); its small-angle form is eq. 9,
    phi = ms hs ay / (K_phi - ms g hs).
    """
    v = params.vehicle
    phi = v.ms * v.hs * ay / (v.k_phi - v.ms * G * v.hs)
    for _ in range(50):
        g = v.k_phi * phi - v.ms * v.hs * (ay * math.cos(phi) + G * math.sin(phi))
        dg = v.k_phi - v.ms * v.hs * (-ay * math.sin(phi) + G * math.cos(phi))
        d = g / dg
        phi -= d
        if abs(d) < 1e-14:
            break
    return phi


@dataclass(frozen=True)
class _PlantConstants:
    """Every constant the plant's derivative uses, worked out once per vehicle, configuration and
    road friction (`plant_constants`); SI units, names as in the equations they enter."""

    m: float
    ms: float
    hs: float
    a: float
    b: float
    bs: float
    rw: float
    iz: float
    ix: float
    kphi: float
    cphi: float
    J: float
    half: float
    MSH: float
    MSH2: float
    MSG: float
    HF0: float
    HR0: float
    HL: float
    chi: float
    HRA: float
    MUH: float
    inv_bs: float
    IX1: float
    MR: float
    cf: float
    cr: float
    mu: float
    ux_peak: float
    uy_peak: float
    CX: float
    EX: float
    CY: float
    EY: float
    CXF: float
    KX: float
    KYF: float
    KYR: float
    FZ0F: float
    FZ0R: float
    FNOM: float
    PDY2: float
    PDX2: float
    PKY2: float
    INV_S0: float
    VMIN: float
    FRR: float
    VRR: float
    AERO: float
    HALF_D: float
    HC: float
    LOADSENS_K: bool


def plant_constants(p: Params, cfg: PlantConfig, gm: _Geometry, mu: float) -> _PlantConstants:
    """The plant's constants for road friction `mu` (step 1 of `VehiclePlant._build`)."""
    v, ty = p.vehicle, p.tyre
    m, ms, hs = v.m, v.ms, v.hs
    a, b, bs, rw = v.a, v.b, v.bs, v.rw
    l = v.l
    iz, ix = v.iz, v.ix
    kphi, cphi = v.k_phi, v.c_phi
    J = cfg.wheel_inertia
    half = bs / 2.0
    MSH = ms * hs
    MSH2 = ms * hs * hs
    MSG = ms * G * hs
    HF0 = m * G * b / l / 2.0
    HR0 = m * G * a / l / 2.0
    HL = v.h / l / 2.0  # per-wheel longitudinal transfer per N of total Fx
    chi = gm.chi
    HRA = gm.h_ra
    MUH = 0.5 * gm.mu_mass * (gm.h_u - gm.h_ra)
    inv_bs = 1.0 / bs
    IX1 = gm.ix1
    MR = ms / m
    cf, cr = cornering_stiffness_per_fz(v)
    ux_peak = magic_formula_peak_input(ty.c_x, ty.e_x)
    uy_peak = magic_formula_peak_input(ty.c_y, ty.e_y)
    CX, EX, CY, EY = ty.c_x, ty.e_x, ty.c_y, ty.e_y
    CXF = ty.cx_per_fz
    KX = CXF / (CX * mu * ux_peak)  # kappa -> normalised slip
    KYF = cf / (CY * mu * uy_peak)
    KYR = cr / (CY * mu * uy_peak)
    FZ0F = m * G * b / l / 2.0  # static wheel loads, the cornering-stiffness reference
    FZ0R = m * G * a / l / 2.0
    FNOM = nominal_load(v, ty)  # FNOMIN, the peak-force reference of all four tyres
    PDY2, PDX2 = ty.pdy2, ty.pdx2
    LOADSENS_K = ty.pky2 is not None
    PKY2 = ty.pky2 if ty.pky2 is not None else 1.0
    INV_S0 = 1.0 / math.sin(2.0 * math.atan(1.0 / PKY2))
    VMIN = cfg.v_slip_min
    FRR = cfg.rolling_resistance * rw
    VRR = cfg.rr_speed_scale
    AERO = 0.5 * cfg.air_density * cfg.cd_a
    HALF_D = bs / 2.0
    HC = v.h
    return _PlantConstants(
        m=m, ms=ms, hs=hs, a=a, b=b, bs=bs, rw=rw, iz=iz, ix=ix, kphi=kphi, cphi=cphi, J=J, half=half,
        MSH=MSH, MSH2=MSH2, MSG=MSG, HF0=HF0, HR0=HR0, HL=HL, chi=chi, HRA=HRA, MUH=MUH, inv_bs=inv_bs,
        IX1=IX1, MR=MR, cf=cf, cr=cr, mu=mu, ux_peak=ux_peak, uy_peak=uy_peak, CX=CX, EX=EX, CY=CY,
        EY=EY, CXF=CXF, KX=KX, KYF=KYF, KYR=KYR, FZ0F=FZ0F, FZ0R=FZ0R, FNOM=FNOM, PDY2=PDY2, PDX2=PDX2,
        LOADSENS_K=LOADSENS_K, PKY2=PKY2, INV_S0=INV_S0, VMIN=VMIN, FRR=FRR, VRR=VRR, AERO=AERO,
        HALF_D=HALF_D, HC=HC)


def _tyre_model(k: _PlantConstants):
    """The combined-slip tyre of one wheel, bound to the constants (`VehiclePlant.tyre_forces`)."""
    (CX, CXF, CY, EX, EY, FNOM, INV_S0, KX, LOADSENS_K, PDX2, PDY2, PKY2, VMIN, mu, rw, ux_peak, uy_peak) = (
        k.CX, k.CXF, k.CY, k.EX, k.EY, k.FNOM, k.INV_S0, k.KX, k.LOADSENS_K, k.PDX2, k.PDY2, k.PKY2,
        k.VMIN, k.mu, k.rw, k.ux_peak, k.uy_peak)
    atan, sin, sqrt = math.atan, math.sin, math.sqrt

    def tyre(vxw, vyw, w, fz, ky0, cpf, fz0):
        """Combined-slip Magic Formula of one wheel: (fx, fy, kappa, alpha) in the wheel frame.

        Slips from the wheel-frame contact velocity, finite at standstill:
        kappa = (omega rw - vxw) / max(|vxw|, v_slip_min), alpha = atan(vyw / max(|vxw|, v_slip_min)).
        Forces: `sim_ecu.tyre.combined_slip_forces` with the load sensitivity of
        `sim_ecu.tyre.load_factors` (peak about FNOMIN, stiffness about the static load
        fz0), inlined for speed (a test checks the two agree).
        """
        vden = vxw if vxw > 0.0 else -vxw
        if vden < VMIN:
            vden = VMIN
        kappa = (w * rw - vxw) / vden
        alpha = atan(vyw / vden)
        if fz <= 0.0:
            return 0.0, 0.0, kappa, alpha
        dfz = (fz - FNOM) / FNOM
        fy_fac = 1.0 + PDY2 * dfz
        if fy_fac < 0.1:
            fy_fac = 0.1
        fx_fac = 1.0 + PDX2 * dfz
        if fx_fac < 0.1:
            fx_fac = 0.1
        kk = (fz0 / fz) * sin(2.0 * atan(fz / (PKY2 * fz0))) * INV_S0 if LOADSENS_K else 1.0
        sx = kappa * KX / fx_fac
        sy = alpha * ky0 * kk / fy_fac
        s = sqrt(sx * sx + sy * sy)
        if s < 1e-12:
            return CXF * fz * kappa, -cpf * kk * fz * alpha, kappa, alpha
        dd = mu * fz / s
        ux = ux_peak * s
        if EX == 0.0:
            fx = dd * fx_fac * sin(CX * atan(ux)) * sx
        else:
            fx = dd * fx_fac * sin(CX * atan(ux - EX * (ux - atan(ux)))) * sx
        uy = uy_peak * s
        fy = -dd * fy_fac * sin(CY * atan(uy - EY * (uy - atan(uy)))) * sy
        return fx, fy, kappa, alpha

    return tyre


def _vertical_load_model(k: _PlantConstants):
    """The four vertical loads, bound to the constants (`VehiclePlant.vertical_loads`)."""
    (HF0, HL, HR0, HRA, MUH, chi, cphi, inv_bs, kphi) = (
        k.HF0, k.HL, k.HR0, k.HRA, k.MUH, k.chi, k.cphi, k.inv_bs, k.kphi)


    def vertical_loads(q, qd, fxs, fyf, fyr, ay, side):
        """Vertical loads FL, FR, RL, RR (N); Section 2.3 (eqs. 7, 10), Section 2.1 assumptions.

        Per-wheel halves of the axle loads with longitudinal transfer (quasi-static, no pitch):
          H_f = m g b/(2 l) - FX h/(2 l),   H_r = m g a/(2 l) + FX h/(2 l);
        lateral transfer per axle (half of right minus left) from the moment balance of the
        unsprung masses about the ground line:
          dF_f = [chi (K_phi phi + C_phi phi_dot) + h_ra FY_f + m_u/2 ay (h_u - h_ra)] / bs,
          dF_r = [(1 - chi)(K_phi phi + C_phi phi_dot) + h_ra FY_r + m_u/2 ay (h_u - h_ra)] / bs,
        so that in steady state (dF_f + dF_r) bs = m ay h + ms g hs sin(phi). FX, FY_f, FY_r, ay
        are the means over the previous sub-step (no algebraic loop). An axle's excess
        transfer goes to the other axle; with both inner wheels at zero the vehicle is lifted
        (side = +1: left wheels in the air, -1: right) and the outer wheels carry everything.
        """
        hf = HF0 - fxs * HL
        hr = HR0 + fxs * HL
        if hf < 0.0:
            hf = 0.0
        if hr < 0.0:
            hr = 0.0
        if side == 1:
            return 0.0, 2.0 * hf, 0.0, 2.0 * hr
        if side == -1:
            return 2.0 * hf, 0.0, 2.0 * hr, 0.0
        msusp = kphi * q + cphi * qd
        dff = (chi * msusp + HRA * fyf + MUH * ay) * inv_bs
        dfr = ((1.0 - chi) * msusp + HRA * fyr + MUH * ay) * inv_bs
        total = dff + dfr
        if dff > hf:
            dff, dfr = hf, total - hf
        elif dff < -hf:
            dff, dfr = -hf, total + hf
        if dfr > hr:
            dfr = hr
            dff = min(total - hr, hf)
        elif dfr < -hr:
            dfr = -hr
            dff = max(total + hr, -hf)
        return hf - dff, hf + dff, hr - dfr, hr + dfr

    return vertical_loads


def _lifted_roll_model(k: _PlantConstants):
    """Eq. 7's moment after wheel lift, bound to the constants."""
    HALF_D, HC, MR, hs, m = k.HALF_D, k.HC, k.MR, k.hs, k.m
    cos, sin = math.cos, math.sin

    def lifted_roll_moment(theta_out, ay_out, sin_phis_out):
        """Eq. 7 after wheel lift (phi >= phi_w): moment about the outer contact line, N*m.

        Ix1 theta_ddot = M(theta), theta the lift angle about the outer contact line (measured
        toward the outer side), the suspension roll frozen at its value at lift. With
        d_c = bs/2 - (ms/m) hs sin(phi_s) and h_c = h, the centre of gravity's horizontal and
        vertical distance from the contact line at theta = 0:
          M = m ay (h cos(theta) + d_c sin(theta)) - m g (d_c cos(theta) - h sin(theta)),
        the paper's m ay h + m g h sin(phi) - m g (bs/2) cos(phi) written about the lift angle
        and with the sprung mass's lateral offset. All arguments signed toward the outer side.
        """
        dc = HALF_D - MR * hs * sin_phis_out
        ct = cos(theta_out)
        st = sin(theta_out)
        return m * ay_out * (HC * ct + dc * st) - m * G * (dc * ct - HC * st)

    return lifted_roll_moment


def _body_model(k: _PlantConstants):
    """Eqs. 1-4's body accelerations, bound to the constants."""
    MSG, MSH, MSH2, cphi, ix, iz, kphi, m = k.MSG, k.MSH, k.MSH2, k.cphi, k.ix, k.iz, k.kphi, k.m
    cos, sin = math.cos, math.sin

    def body_accelerations(vx, vy, r, phi, phi_dot, FX, FY, MZ, lifted, sin_phis):
        """Section 2.1, eqs. 1-4 in the plant's (Lagrangian) form: (vx_dot, vy_dot, r_dot, phi_ddot).

        With s = sin(phi), c = cos(phi), FX, FY the body-frame force sums (FX with drag) and MZ
        the yaw moment:
          eq. 1: m vx_dot + ms hs s r_dot = FX + m r vy - 2 ms hs r c phi_dot
          eq. 3: ms hs s vx_dot + (Iz + ms hs^2 s^2) r_dot = MZ + ms hs s r vy - 2 ms hs^2 r s c phi_dot
          eq. 2: m vy_dot - ms hs c phi_ddot = FY - m r vx - ms hs s (phi_dot^2 + r^2)
          eq. 4: -ms hs c vy_dot + Ix phi_ddot = ms hs c r vx + ms hs^2 r^2 s c + ms g hs s
                                                 - K_phi phi - C_phi phi_dot
        For small phi, eqs. 2 and 4 are the paper's m (vy_dot + r vx) - ms hs phi_ddot = FY and
        Ix phi_ddot = ms hs (vy_dot + r vx) + ms g hs sin(phi) - K_phi phi - C_phi phi_dot;
        eqs. 1 and 3 keep the paper's roll-yaw coupling (factor 2 from the derivation). When
        lifted, the suspension roll is frozen (sin_phis) and phi_ddot is eq. 7's (returned 0
        here; see `lifted_roll_moment`). Two 2x2 blocks, (vx, r) and (vy, phi), closed form.
        """
        if lifted:
            sp = sin_phis
            a12 = MSH * sp
            a22 = iz + MSH2 * sp * sp
            b1 = FX + m * r * vy
            b2 = MZ + MSH * sp * r * vy
            det = m * a22 - a12 * a12
            return ((b1 * a22 - a12 * b2) / det, (FY - m * r * vx - MSH * sp * r * r) / m,
                    (m * b2 - a12 * b1) / det, 0.0)
        sp = sin(phi)
        cp = cos(phi)
        a12 = MSH * sp
        a22 = iz + MSH2 * sp * sp
        b1 = FX + m * r * vy - 2.0 * MSH * r * cp * phi_dot
        b2 = MZ + MSH * sp * r * vy - 2.0 * MSH2 * r * sp * cp * phi_dot
        det = m * a22 - a12 * a12
        mc = MSH * cp
        c1 = FY - m * r * vx - MSH * sp * (phi_dot * phi_dot + r * r)
        c2 = mc * r * vx + MSH2 * r * r * sp * cp + MSG * sp - kphi * phi - cphi * phi_dot
        det2 = m * ix - mc * mc
        return ((b1 * a22 - a12 * b2) / det, (c1 * ix + mc * c2) / det2,
                (m * b2 - a12 * b1) / det, (m * c2 + mc * c1) / det2)

    return body_accelerations


def _derivative_model(k: _PlantConstants, tyre, vertical_loads, body_accelerations, lifted_roll_moment, locknet):
    """The state derivative of one RK4 stage, bound to the constants and the part models
    (`locknet`: the plant's list of the locked wheels' net torques, written in place)."""
    (AERO, FRR, FZ0F, FZ0R, IX1, J, KYF, KYR, VRR, a, b, cf, cphi, cr, half, m, rw) = (
        k.AERO, k.FRR, k.FZ0F, k.FZ0R, k.IX1, k.J, k.KYF, k.KYR, k.VRR, k.a, k.b, k.cf, k.cphi,
        k.cr, k.half, k.m, k.rw)
    sin = math.sin

    def deriv(vx, vy, r, q, qd, w0, w1, w2, w3, u, detail=None):
        """State derivatives, load-transfer means and powers at one state (RK4 stage)."""
        (t0, t1, t2, t3, cd, sd, fxs_l, fyf_l, fyr_l, ay_l, side, phis, brk) = u
        fz0, fz1, fz2, fz3 = vertical_loads(q, qd, fxs_l, fyf_l, fyr_l, ay_l, side)
        rh = r * half
        vyf = vy + r * a
        vyr = vy - r * b
        vl = vx - rh
        vr = vx + rh
        # wheel-frame contact velocities (front wheels rotated by delta_f)
        vx0w = vl * cd + vyf * sd
        vy0w = -vl * sd + vyf * cd
        vx1w = vr * cd + vyf * sd
        vy1w = -vr * sd + vyf * cd
        fx0, fy0, k0, a0 = tyre(vx0w, vy0w, w0, fz0, KYF, cf, FZ0F)
        fx1, fy1, k1, a1 = tyre(vx1w, vy1w, w1, fz1, KYF, cf, FZ0F)
        fx2, fy2, k2, a2 = tyre(vl, vyr, w2, fz2, KYR, cr, FZ0R)
        fx3, fy3, k3, a3 = tyre(vr, vyr, w3, fz3, KYR, cr, FZ0R)
        # body-frame forces and yaw moment
        fxb0 = fx0 * cd - fy0 * sd
        fyb0 = fx0 * sd + fy0 * cd
        fxb1 = fx1 * cd - fy1 * sd
        fyb1 = fx1 * sd + fy1 * cd
        fxs = fxb0 + fxb1 + fx2 + fx3
        fyf = fyb0 + fyb1
        fyr = fy2 + fy3
        faero = -AERO * vx * (vx if vx > 0.0 else -vx)
        FY = fyf + fyr
        MZ = a * fyf - b * fyr + half * (fxb1 - fxb0 + fx3 - fx2)
        # wheels: J omega_dot = T - rw Fx - M_rr (- brake)
        rr0 = w0 * rw / VRR
        rr1 = w1 * rw / VRR
        rr2 = w2 * rw / VRR
        rr3 = w3 * rw / VRR
        m0 = FRR * fz0 * (1.0 if rr0 > 1.0 else (-1.0 if rr0 < -1.0 else rr0))
        m1 = FRR * fz1 * (1.0 if rr1 > 1.0 else (-1.0 if rr1 < -1.0 else rr1))
        m2 = FRR * fz2 * (1.0 if rr2 > 1.0 else (-1.0 if rr2 < -1.0 else rr2))
        m3 = FRR * fz3 * (1.0 if rr3 > 1.0 else (-1.0 if rr3 < -1.0 else rr3))
        n0 = t0 - rw * fx0 - m0
        n1 = t1 - rw * fx1 - m1
        n2 = t2 - rw * fx2 - m2
        n3 = t3 - rw * fx3 - m3
        pbrake = 0.0
        if brk is not None:
            tb, locked = brk
            nets = [n0, n1, n2, n3]
            ws = (w0, w1, w2, w3)
            for i in range(4):
                if tb[i] > 0.0:
                    if locked[i]:
                        locknet[i] = nets[i]
                        nets[i] = 0.0
                    else:
                        wi = ws[i]
                        sg = 1.0 if wi > 0.0 else (-1.0 if wi < 0.0 else (1.0 if nets[i] > 0.0 else -1.0))
                        nets[i] -= sg * tb[i]
                        pbrake += tb[i] * (wi if wi > 0.0 else -wi)
            n0, n1, n2, n3 = nets
        if side == 0:
            dvx, dvy, dr, qdd = body_accelerations(vx, vy, r, q, qd, fxs + faero, FY, MZ, False, 0.0)
            pdamp = cphi * qd * qd
        else:
            sps = sin(phis)
            dvx, dvy, dr, _ = body_accelerations(vx, vy, r, 0.0, 0.0, fxs + faero, FY, MZ, True, sps)
            qdd = side * lifted_roll_moment(side * q, side * FY / m, side * sps) / IX1
            pdamp = 0.0
        ay = dvy + r * vx
        if detail is not None:
            detail.extend(((fz0, fz1, fz2, fz3), (k0, k1, k2, k3), (a0, a1, a2, a3),
                           (fx0, fx1, fx2, fx3), (fy0, fy1, fy2, fy3), dvx - r * vy, ay))
        pmotor = t0 * w0 + t1 * w1 + t2 * w2 + t3 * w3
        pslip = (fx0 * (w0 * rw - vx0w) - fy0 * vy0w + fx1 * (w1 * rw - vx1w) - fy1 * vy1w
                 + fx2 * (w2 * rw - vl) - fy2 * vyr + fx3 * (w3 * rw - vr) - fy3 * vyr)
        prr = m0 * w0 + m1 * w1 + m2 * w2 + m3 * w3
        return (dvx, dvy, dr, qd, qdd, n0 / J, n1 / J, n2 / J, n3 / J,
                fxs, fyf, fyr, ay, pmotor, pslip, prr, -faero * vx, pdamp, pbrake)

    return deriv


def compiled_derivative(k: _PlantConstants, deriv):
    """The compiled twin of `deriv` (the Python derivative of the same constants `k`), or `deriv`
    itself where it is not built or YRIC_PURE_PYTHON=1. The same signature and the same results
    bit for bit (tests/test_plant_compiled.py); it hands to `deriv` what it does not compute
    itself (friction brakes, `detail`, a result that is not finite)."""
    if _plant_deriv is None or pure_python():
        return deriv
    names = _plant_deriv.fields()
    if sorted(names) != sorted(f.name for f in fields(k)):  # an extension built from another version
        return deriv
    return _plant_deriv.derivative(tuple(getattr(k, n) for n in names), G, deriv)


class VehiclePlant:
    """The simulated vehicle. `step(dt, wheel_torque, delta_sw)`, then `outputs()`.

    wheel_torque: the inverters' actual torques (N*m, FL FR RL RR, positive drives forward).
    delta_sw: steering-wheel angle (rad, positive left); delta_f = delta_sw / steering_ratio on
    both front wheels (no steering dynamics, no Ackermann, as the paper's assumption 4).
    brake_torque (optional): friction brake torque magnitudes (N*m) that can lock the wheels.
    """

    def __init__(self, params: Params, mu: float, vx0: float, config: PlantConfig | None = None,
                 *, x0: float = 0.0, y0: float = 0.0, psi0: float = 0.0):
        if not (math.isfinite(mu) and mu > 0.0):
            raise ValueError(f"road friction mu must be > 0, got {mu}")
        if not math.isfinite(vx0):
            raise ValueError(f"initial speed must be finite, got {vx0}")
        self.params = params
        self.config = config if config is not None else PlantConfig()
        self.config.validate()
        self.geometry = roll_geometry(params, self.config)
        v = params.vehicle
        if not v.steering_ratio > 0.0:
            raise ValueError(f"steering_ratio must be > 0, got {v.steering_ratio}")
        self.mu = float(mu)
        self.t = 0.0
        self.X, self.Y, self.psi = float(x0), float(y0), float(psi0)
        self.vx, self.vy, self.r = float(vx0), 0.0, 0.0
        self.q, self.qd = 0.0, 0.0  # roll DOF: suspension roll (phi), or lift angle theta when lifted
        self.phi_s = 0.0  # suspension roll angle frozen while lifted
        self.lift_side = 0
        self.rolled_over = False
        w0 = vx0 / v.rw
        self.w = [w0, w0, w0, w0]
        self.torque: Quad = (0.0, 0.0, 0.0, 0.0)
        self.brake: Quad = (0.0, 0.0, 0.0, 0.0)
        self.delta_sw = 0.0
        # lagged load-transfer inputs (RK4 means over the previous sub-step)
        self._fxs = 0.0  # sum of tyre longitudinal forces, body frame
        self._fyf = 0.0  # front axle lateral force, body frame
        self._fyr = 0.0
        self._ay = 0.0
        self._locked = [False, False, False, False]
        self._locknet = [0.0, 0.0, 0.0, 0.0]
        self.energy_ledger = EnergyLedger()
        self.substeps_last = 0
        self._out: PlantOutputs | None = None
        self._build()

    # ------------------------------------------------------------------ setup
    def set_mu(self, mu: float) -> None:
        """Change the road friction (e.g. a mu step); takes effect at the next step."""
        if not (math.isfinite(mu) and mu > 0.0):
            raise ValueError(f"road friction mu must be > 0, got {mu}")
        self.mu = float(mu)
        self._build()
        self._out = None

    def _build(self) -> None:
        """Bind the constants into the derivative's closures (fast local access), in named steps:
        the constants for this road friction, the part models (tyre, loads, lifted roll, body),
        the derivative that combines them."""
        k = plant_constants(self.params, self.config, self.geometry, self.mu)
        tyre = _tyre_model(k)
        vertical_loads = _vertical_load_model(k)
        lifted_roll_moment = _lifted_roll_model(k)
        body_accelerations = _body_model(k)
        self._deriv = compiled_derivative(k, _derivative_model(k, tyre, vertical_loads, body_accelerations,
                                                              lifted_roll_moment, self._locknet))
        # the sub-step loop compiled too, where the derivative is (`step`)
        self._rk4 = getattr(_plant_deriv, "rk4_step", None) if isinstance(self._deriv, type(len)) else None
        self.vertical_loads = vertical_loads
        self.lifted_roll_moment = lifted_roll_moment
        self.body_accelerations = body_accelerations
        self.tyre_forces = tyre
        # eigenvalue estimate constants for the sub-step choice
        v = self.params.vehicle
        self._lam_wheel = k.rw * k.rw * k.CXF / k.J
        self._lam_lat = (abs(v.kf) + abs(v.kr)) / k.m + (k.a * k.a * abs(v.kf) + k.b * k.b * abs(v.kr)) / k.iz
        self._half = k.half
        self._a, self._b = k.a, k.b

    # ------------------------------------------------------------------ stepping
    def _substeps(self, dt: float, cd: float, sd: float) -> int:
        cfg = self.config
        vx, vy, r = self.vx, self.vy, self.r
        rh = r * self._half
        vyf = vy + r * self._a
        vxs = (abs((vx - rh) * cd + vyf * sd), abs((vx + rh) * cd + vyf * sd), abs(vx - rh), abs(vx + rh))
        fz = self.vertical_loads(self.q, self.qd, self._fxs, self._fyf, self._fyr, self._ay, self.lift_side)
        vmin = cfg.v_slip_min
        lam = 0.0
        vden_min = math.inf
        for i in range(4):
            vd = vxs[i] if vxs[i] > vmin else vmin
            if vd < vden_min:
                vden_min = vd
            li = self._lam_wheel * fz[i] / vd
            if li > lam:
                lam = li
        lam = max(lam, self._lam_lat / vden_min)
        n = math.ceil(dt / cfg.max_substep - 1e-9)
        if lam > 0.0:
            n = max(n, math.ceil(dt * lam / cfg.stability_margin - 1e-9))
        return max(1, min(n, 100000))

    def step(self, dt: float, wheel_torque, delta_sw: float, brake_torque=None) -> None:
        """Advance dt seconds with the torques and the steering-wheel angle held."""
        if not (dt > 0.0 and math.isfinite(dt)):
            raise ValueError(f"plant step dt must be > 0 s, got {dt}")
        t0, t1, t2, t3 = (float(x) for x in wheel_torque)
        if not all(math.isfinite(x) for x in (t0, t1, t2, t3, delta_sw)):
            raise ValueError("plant inputs must be finite (wheel torques, steering-wheel angle)")
        self.torque = (t0, t1, t2, t3)
        self.delta_sw = float(delta_sw)
        brk = None
        if brake_torque is not None:
            tb = tuple(abs(float(x)) for x in brake_torque)
            if len(tb) != 4 or not all(math.isfinite(x) for x in tb):
                raise ValueError("brake_torque must be four finite values")
            self.brake = tb  # type: ignore[assignment]
            if any(tb):
                brk = (tb, self._locked)
            else:
                self._locked[:] = [False] * 4
        else:
            self._locked[:] = [False] * 4
        df = self.delta_sw / self.params.vehicle.steering_ratio
        cd, sd = math.cos(df), math.sin(df)
        f = self._deriv
        if brk is None and self.lift_side == 0 and not self.rolled_over and self._rk4 is not None:
            # the usual case compiled (sim_ecu/_plant_deriv.c `rk4_step`: `_substeps` and this
            # loop's statements, the same doubles); None where the lines below must run
            cfg = self.config
            res = self._rk4(f, dt, self._lam_wheel, self._lam_lat, cfg.v_slip_min, cfg.max_substep,
                            cfg.stability_margin, t0, t1, t2, t3, cd, sd, self._fxs, self._fyf, self._fyr, self._ay,
                            self.phi_s, self.vx, self.vy, self.r, self.q, self.qd, *self.w, self.psi, self.X, self.Y)
            if res is not None:
                n, v = res
                self.substeps_last = n
                (self.vx, self.vy, self.r, self.q, self.qd, w0, w1, w2, w3, self.psi, self.X, self.Y,
                 self._fxs, self._fyf, self._fyr, self._ay) = v[:16]
                self.w = [w0, w1, w2, w3]
                self._finish_step(dt, dt / n / 6.0, v[16:])
                return
        n = self._substeps(dt, cd, sd)
        self.substeps_last = n
        h = dt / n
        h2 = 0.5 * h
        h6 = h / 6.0
        sums = [0.0] * 6  # energy ledger increments
        vx, vy, r, q, qd = self.vx, self.vy, self.r, self.q, self.qd
        w0, w1, w2, w3 = self.w
        psi = self.psi
        c0, s0 = math.cos(psi), math.sin(psi)
        X, Y = self.X, self.Y
        for _ in range(n):
            if self.rolled_over:
                qd = 0.0
            u = (t0, t1, t2, t3, cd, sd, self._fxs, self._fyf, self._fyr, self._ay,
                 self.lift_side, self.phi_s, brk)
            k1 = f(vx, vy, r, q, qd, w0, w1, w2, w3, u)
            k2 = f(vx + h2 * k1[0], vy + h2 * k1[1], r + h2 * k1[2], q + h2 * k1[3], qd + h2 * k1[4],
                   w0 + h2 * k1[5], w1 + h2 * k1[6], w2 + h2 * k1[7], w3 + h2 * k1[8], u)
            k3 = f(vx + h2 * k2[0], vy + h2 * k2[1], r + h2 * k2[2], q + h2 * k2[3], qd + h2 * k2[4],
                   w0 + h2 * k2[5], w1 + h2 * k2[6], w2 + h2 * k2[7], w3 + h2 * k2[8], u)
            k4 = f(vx + h * k3[0], vy + h * k3[1], r + h * k3[2], q + h * k3[3], qd + h * k3[4],
                   w0 + h * k3[5], w1 + h * k3[6], w2 + h * k3[7], w3 + h * k3[8], u)
            (d0, d1, d2, d3, d4, d5, d6, d7, d8, m0, m1, m2, m3, p0, p1, p2, p3, p4, p5) = [
                x1 + 2.0 * (x2 + x3) + x4 for x1, x2, x3, x4 in zip(k1, k2, k3, k4)]
            nvx = vx + h6 * d0
            nvy = vy + h6 * d1
            nr = r + h6 * d2
            nq = q + h6 * d3
            nqd = qd + h6 * d4
            nw = [w0 + h6 * d5, w1 + h6 * d6, w2 + h6 * d7, w3 + h6 * d8]
            self._fxs, self._fyf, self._fyr, self._ay = m0 / 6.0, m1 / 6.0, m2 / 6.0, m3 / 6.0
            sums[0] += p0
            sums[1] += p1
            sums[2] += p2
            sums[3] += p3
            sums[4] += p4
            sums[5] += p5
            if brk is not None:
                self._update_locks(brk[0], (w0, w1, w2, w3), nw)
            # planar kinematics (trapezoid on the global velocity)
            npsi = psi + h2 * (r + nr)
            c1, s1 = math.cos(npsi), math.sin(npsi)
            X += h2 * ((vx * c0 - vy * s0) + (nvx * c1 - nvy * s1))
            Y += h2 * ((vx * s0 + vy * c0) + (nvx * s1 + nvy * c1))
            psi, c0, s0 = npsi, c1, s1
            vx, vy, r = nvx, nvy, nr
            w0, w1, w2, w3 = nw
            self.q, self.qd = nq, nqd
            self._update_lift()  # may switch the roll DOF (q, qd)
            q, qd = self.q, self.qd
        self.vx, self.vy, self.r = vx, vy, r
        self.w = [w0, w1, w2, w3]
        self.X, self.Y, self.psi = X, Y, psi
        self._finish_step(dt, h6, sums)

    def _finish_step(self, dt: float, h6: float, sums) -> None:
        """The end of `step`: the time, the energy ledger's increments (`sums`: the sub-steps'
        summed RK4 combinations of the six powers), the outputs to be evaluated anew."""
        self.t += dt
        led = self.energy_ledger
        led.motor += h6 * sums[0]
        led.tyre_slip += h6 * sums[1]
        led.rolling += h6 * sums[2]
        led.aero += h6 * sums[3]
        led.roll_damper += h6 * sums[4]
        led.brake += h6 * sums[5]
        self._out = None

    def _update_locks(self, tb, w_old, w_new) -> None:
        """Friction brakes: a wheel whose speed crosses zero under a brake stops and sticks there
        until the net torque on it exceeds the brake torque."""
        for i in range(4):
            if tb[i] <= 0.0:
                self._locked[i] = False
                continue
            if self._locked[i]:
                if abs(self._locknet[i]) > tb[i]:
                    self._locked[i] = False
                else:
                    w_new[i] = 0.0
                continue
            if (w_old[i] > 0.0 and w_new[i] <= 0.0) or (w_old[i] < 0.0 and w_new[i] >= 0.0):
                w_new[i] = 0.0
                self._locked[i] = True

    def _update_lift(self) -> None:
        """Switch the roll dynamics at wheel lift and touch-down (eq. 7).

        Lift starts when both wheels of one side carry no load and either the rigid vehicle tips
        (eq. 7 moment > 0) or the body still rolls outward (its roll rate carries over to the lift
        angle, as eq. 7's phi is one continuous state). Touch-down when the lift angle returns to
        zero (the roll rate carries back to the suspension). Past the tipping angle
        atan(d_c / h) the vehicle has rolled over: the roll state is frozen, `rolled_over` set.
        """
        v = self.params.vehicle
        if self.lift_side == 0:
            fz = self.vertical_loads(self.q, self.qd, self._fxs, self._fyf, self._fyr, self._ay, 0)
            left_off = fz[0] <= 0.0 and fz[2] <= 0.0
            right_off = fz[1] <= 0.0 and fz[3] <= 0.0
            if not (left_off or right_off):
                return
            side = 1 if left_off else -1
            ay_tot = (self._fyf + self._fyr) / v.m
            moment = self.lifted_roll_moment(0.0, side * ay_tot, side * math.sin(self.q))
            if moment > 0.0 or side * self.qd > 0.0:
                self.lift_side = side
                self.phi_s = self.q
                self.q = 0.0  # now the lift angle theta about the outer contact line
                self.qd = self.qd if side * self.qd > 0.0 else 0.0
        else:
            side = self.lift_side
            if side * self.q <= 0.0:
                self.q = self.phi_s
                self.lift_side = 0
                return
            gm = self.geometry
            dc = v.bs / 2.0 - gm.ms / gm.m * v.hs * side * math.sin(self.phi_s)
            tip = math.atan2(dc, v.h)
            if side * self.q >= tip:
                self.rolled_over = True
                self.q = side * tip
                self.qd = 0.0

    # ------------------------------------------------------------------ outputs
    @property
    def phi(self) -> float:
        return self.q if self.lift_side == 0 else self.phi_s + self.q

    def outputs(self) -> PlantOutputs:
        """The plant's outputs at the current time (tyre forces and accelerations evaluated here)."""
        if self._out is not None:
            return self._out
        v = self.params.vehicle
        df = self.delta_sw / v.steering_ratio
        cd, sd = math.cos(df), math.sin(df)
        u = (*self.torque, cd, sd, self._fxs, self._fyf, self._fyr, self._ay, self.lift_side, self.phi_s,
             (self.brake, self._locked) if any(self.brake) else None)
        detail: list = []
        k = self._deriv(self.vx, self.vy, self.r, self.q, self.qd, *self.w, u, detail)
        fz, kappa, alpha, fx, fy, ax, ay = detail
        vx, vy = self.vx, self.vy
        vden = max(abs(vx), self.config.v_slip_min)
        beta = math.atan2(vy, vden)
        v2 = vx * vx + vy * vy
        beta_dot = (k[1] * vx - vy * k[0]) / v2 if v2 > 1e-6 else 0.0
        right = fz[1] + fz[3]
        left = fz[0] + fz[2]
        ltr = (right - left) / (right + left) if right + left > 0.0 else 0.0
        phi_dot = self.qd
        out = PlantOutputs(
            t=self.t, x=self.X, y=self.Y, psi=self.psi, vx=vx, vy=vy, beta=beta, beta_dot=beta_dot,
            yaw_rate=self.r, ax=ax, ay=ay, phi=self.phi, phi_dot=phi_dot,
            wheel_speed=tuple(self.w), fz=fz, wheel_lifted=tuple(f <= 0.0 for f in fz),
            delta_f=df, delta_sw=self.delta_sw, mu=self.mu, ltr=ltr, kappa=kappa, alpha=alpha,
            fx=fx, fy=fy, wheel_torque=self.torque, lift_side=self.lift_side, rolled_over=self.rolled_over,
        )
        self._out = out
        return out

    def mechanical_energy(self) -> float:
        """Kinetic + potential energy of the model (J), consistent with `body_accelerations`.

        T = 1/2 m (vx^2 + vy^2) + ms hs (vx r sin(phi) - vy cos(phi) phi_dot)
            + 1/2 ms hs^2 r^2 sin^2(phi) + 1/2 Iz r^2 + 1/2 Ix phi_dot^2 + 1/2 J sum(omega^2),
        V = ms g hs cos(phi) + 1/2 K_phi phi^2. Only meaningful while no wheel is lifted.
        """
        v = self.params.vehicle
        phi, phid, r = self.q, self.qd, self.r
        sp, cp = math.sin(phi), math.cos(phi)
        msh = v.ms * v.hs
        t = (0.5 * v.m * (self.vx**2 + self.vy**2) + msh * (self.vx * r * sp - self.vy * cp * phid)
             + 0.5 * msh * v.hs * r * r * sp * sp + 0.5 * v.iz * r * r + 0.5 * v.ix * phid * phid
             + 0.5 * self.config.wheel_inertia * sum(w * w for w in self.w))
        pot = msh * G * cp + 0.5 * v.k_phi * phi * phi
        return t + pot


__all__ = [
    "EnergyLedger",
    "PlantConfig",
    "PlantOutputs",
    "VehiclePlant",
    "roll_geometry",
    "static_rollover_threshold",
    "steady_roll_angle",
]
