"""The MPC's prediction model: the 5-state vehicle of eq. 17 with the linear tyres of eq. 19,
its Jacobians (the continuous-time content of Appendix A) and the forward-Euler discretisation
of eq. 20.

State x = [vx, beta, yaw_rate, phi_dot, phi] (m/s, rad, rad/s, rad/s, rad); input u = the four
wheel longitudinal forces [Fx_FL, Fx_FR, Fx_RL, Fx_RR] (N); the front steering angle delta_f is a
parameter. Signs follow `controller.types` (ISO 8855, z up): beta, yaw rate, delta_f and lateral
forces positive to the left, phi positive when the body rolls to the right (outward in a left
turn). The model equations are those of Section 2.1 (eqs. 1-4) solved for the derivatives, as in
eq. 17:

  m (vx' - yaw_rate vy) + ms hs yaw_rate phi_dot = sum Fx              (eq. 1, vy = vx beta)
  m (vy' + yaw_rate vx) - ms hs phi''          = sum Fy               (eq. 2)
  Iz yaw_rate'                                 = Mz                   (eq. 3)
  Ix phi'' = ms hs (vy' + yaw_rate vx) + ms g hs sin(phi) - K_phi phi - C_phi phi_dot   (eq. 4)

The paper's Appendix A prints the discretised Jacobians A = I + T df/dx, B = T df/du; their
layout did not survive extraction, so they are derived here from the same equations and checked
against finite differences and complex-step derivatives in `tests/test_controller_model.py`.
"""

from __future__ import annotations

import math

import numpy as np

from controller.compiled import LOOK_UP, controller_kernels
from controller.params import G, VehicleParams

N_STATE = 5
N_INPUT = 4
_EYE_STATE = np.eye(N_STATE)
VX, BETA, YAW_RATE, PHI_DOT, PHI = range(N_STATE)


def slip_angles(vx, beta, yaw_rate, delta_f, a, b):
    """Axle slip angles of the linear tyre model (eq. 19): alpha_f = beta + a*r/vx - delta_f,
    alpha_r = beta - b*r/vx (rad). With the paper's negative cornering stiffnesses, Fy = k*alpha."""
    return beta + a * yaw_rate / vx - delta_f, beta - b * yaw_rate / vx


LTR_OUTPUTS = ("paper", "loads")


def roll_axis_height(vehicle: VehicleParams) -> float:
    """Height of the roll axis, m, from Table 1's h and hs with the unsprung masses (m - ms) at
    the wheel centres (height rw): m h = ms (h_ra + hs) + (m - ms) rw (0.213 m with Table 1).
    The same geometry as the plant's default (`sim_ecu.vehicle.roll_geometry`), derived here
    from the shared parameters (the controller does not import the plant)."""
    v = vehicle
    return (v.m * v.h - (v.m - v.ms) * v.rw) / v.ms - v.hs


def direct_load_transfer_arm(vehicle: VehicleParams) -> float:
    """ms h_ra + (m - ms) rw, kg m: the moment about the ground of the lateral load transfer
    that does not pass through the springs and dampers (the sprung mass's lateral force acting
    at the roll axis, the unsprung masses' own) per unit lateral acceleration (317 kg m with
    Table 1; the springs carry K_phi phi, about 764 kg m per m/s^2 in steady cornering)."""
    v = vehicle
    return v.ms * roll_axis_height(v) + (v.m - v.ms) * v.rw


def ltr_from_load_transfer(ay, phi, phi_dot, vehicle: VehicleParams):
    """LTR from the load transfer of a vehicle with a roll axis (eq. 10 with the roll-centre and
    unsprung terms eq. 11 leaves out): LTR = 2 [K_phi phi + C_phi phi_dot + (ms h_ra + m_u rw) ay]
    / (m g bs). In steady state it equals 2 (m ay h + ms g hs sin(phi)) / (m g bs), the moment
    balance of the whole car. Not in the paper (beyond-paper option `ltr_output = "loads"`)."""
    v = vehicle
    return 2.0 * (v.k_phi * phi + v.c_phi * phi_dot + direct_load_transfer_arm(v) * ay) / (v.m * G * v.bs)


def ltr_output_row(vehicle: VehicleParams, output: str = "paper") -> np.ndarray:
    """The LTR output of the MPC (Sections 3.5.1-3.5.2): LTR = C_b x.

    "paper": C_b = [0, 0, 0, 2 C_phi/(m g bs), 2 K_phi/(m g bs)], the suspension's share of the
    load transfer only (eq. 11's roll term): it reads about 0.71 of the LTR the loads give in
    steady cornering with Table 1 (0.368 where the plant's loads give 0.481 in the default run).

    "loads" (not in the paper): the whole load transfer of `ltr_from_load_transfer`, its lateral
    acceleration term written through the steady roll relation ay = (K_phi - ms g hs) phi/(ms hs)
    (eq. 9 linearised) as a roll-angle term, so the output stays a row on the state:
    C_b[phi] = 2 [K_phi + (ms h_ra + m_u rw)(K_phi - ms g hs)/(ms hs)] / (m g bs). Exact in steady
    cornering; in transients the roll angle lags the lateral acceleration by the roll mode."""
    den = vehicle.m * G * vehicle.bs
    if output == "paper":
        k_phi = vehicle.k_phi
    elif output == "loads":
        v = vehicle
        k_phi = v.k_phi + direct_load_transfer_arm(v) * (v.k_phi - v.ms * G * v.hs) / (v.ms * v.hs)
    else:
        raise ValueError(f"LTR output must be one of {', '.join(LTR_OUTPUTS)}, not {output!r}")
    return np.array([0.0, 0.0, 0.0, 2.0 * vehicle.c_phi / den, 2.0 * k_phi / den])


def output_matrix(vehicle: VehicleParams) -> np.ndarray:
    """y = C x with y = [beta, yaw_rate, LTR] (Section 3.5.1)."""
    c = np.zeros((3, N_STATE))
    c[0, BETA] = 1.0
    c[1, YAW_RATE] = 1.0
    c[2] = ltr_output_row(vehicle)
    return c


def _floats(x) -> list:
    """The entries of a vector as Python floats (`tolist` for an array: one call, not one per entry)."""
    return x.tolist() if isinstance(x, np.ndarray) else [float(v) for v in x]


def derivatives(x, u, delta_f: float, vehicle: VehicleParams) -> np.ndarray:
    """dx/dt of the 5-state model (eq. 17) with the linear axle tyres of eq. 19."""
    vx, beta, r, p, phi = _floats(x)
    u_fl, u_fr, u_rl, u_rr = _floats(u)
    v = vehicle
    c, s = math.cos(delta_f), math.sin(delta_f)
    alpha_f, alpha_r = slip_angles(vx, beta, r, delta_f, v.a, v.b)
    fyf, fyr = v.kf * alpha_f, v.kr * alpha_r
    fx_front = u_fl + u_fr
    sum_fy = fyf * c + fyr + fx_front * s
    sum_fx = fx_front * c + u_rl + u_rr - fyf * s
    mz = (
        (u_fr - u_fl) * 0.5 * v.bs * c
        + (u_rr - u_rl) * 0.5 * v.bs
        + fx_front * v.a * s
        + fyf * v.a * c
        - fyr * v.b
    )
    roll = v.ms * G * v.hs * math.sin(phi) - v.k_phi * phi - v.c_phi * p
    den = v.m * v.ix - (v.ms * v.hs) ** 2
    return np.array(
        [
            r * vx * beta - v.ms * v.hs * r * p / v.m + sum_fx / v.m,
            (v.ix * sum_fy + v.ms * v.hs * roll) / (den * vx) - r,
            mz / v.iz,
            (v.ms * v.hs * sum_fy + v.m * roll) / den,
            p,
        ]
    )


def _jacobian_rows(x, u, delta_f: float, vehicle: VehicleParams) -> tuple[list, list]:
    """df/dx (5 rows of 5) and df/du (5 rows of 4) of `derivatives` at (x, u) as Python lists:
    the arithmetic of `jacobians`, built without per-entry array writes (the relinearisation
    runs this every refresh)."""
    vx, beta, r, p, phi = _floats(x)
    u_fl, u_fr, u_rl, u_rr = _floats(u)
    v = vehicle
    c, s = math.cos(delta_f), math.sin(delta_f)
    kf, kr, a, b = v.kf, v.kr, v.a, v.b
    m, iz, ix = v.m, v.iz, v.ix
    alpha_f, alpha_r = slip_angles(vx, beta, r, delta_f, a, b)
    fyf, fyr = kf * alpha_f, kr * alpha_r
    fx_front = u_fl + u_fr
    sum_fy = fyf * c + fyr + fx_front * s
    roll = v.ms * G * v.hs * math.sin(phi) - v.k_phi * phi - v.c_phi * p
    den = m * ix - (v.ms * v.hs) ** 2
    mshs = v.ms * v.hs

    # Partial derivatives of the slip angles with respect to (vx, beta, r).
    daf0, daf1, daf2 = -a * r / vx**2, 1.0, a / vx
    dar0, dar1, dar2 = b * r / vx**2, 1.0, -b / vx
    # Partial derivatives of the force sums with respect to (vx, beta, r).
    kfc, kfs, kfac, krb = kf * c, kf * s, kf * a * c, kr * b
    dfy0, dfy1, dfy2 = kfc * daf0 + kr * dar0, kfc * daf1 + kr * dar1, kfc * daf2 + kr * dar2
    dfx0, dfx1, dfx2 = -kfs * daf0, -kfs * daf1, -kfs * daf2
    dmz0, dmz1, dmz2 = kfac * daf0 - krb * dar0, kfac * daf1 - krb * dar1, kfac * daf2 - krb * dar2
    droll_p = -v.c_phi
    droll_phi = mshs * G * math.cos(phi) - v.k_phi

    den_vx = den * vx
    num = ix * sum_fy + mshs * roll
    jx = [
        # vx' = r vx beta - (ms hs/m) r p + sum_fx/m
        [r * beta + dfx0 / m, r * vx + dfx1 / m, vx * beta - mshs * p / m + dfx2 / m, -mshs * r / m, 0.0],
        # beta' = (Ix sum_fy + ms hs roll) / (den vx) - r
        [ix * dfy0 / den_vx - num / (den * vx * vx), ix * dfy1 / den_vx, ix * dfy2 / den_vx - 1.0,
         mshs * droll_p / den_vx, mshs * droll_phi / den_vx],
        # r' = mz / Iz
        [dmz0 / iz, dmz1 / iz, dmz2 / iz, 0.0, 0.0],
        # phi'' = (ms hs sum_fy + m roll) / den
        [mshs * dfy0 / den, mshs * dfy1 / den, mshs * dfy2 / den, m * droll_p / den, m * droll_phi / den],
        # phi' = p
        [0.0, 0.0, 0.0, 1.0, 0.0],
    ]

    half = 0.5 * v.bs
    # d/du of (sum_fx, sum_fy, mz) for u = (FL, FR, RL, RR)
    dmz_fl, dmz_fr = -half * c + a * s, half * c + a * s
    sy = v.ix * s / den_vx
    sphi = mshs * s / den
    ju = [
        [c / m, c / m, 1.0 / m, 1.0 / m],
        [sy, sy, ix * 0.0 / den_vx, ix * 0.0 / den_vx],
        [dmz_fl / iz, dmz_fr / iz, -half / iz, half / iz],
        [sphi, sphi, mshs * 0.0 / den, mshs * 0.0 / den],
        [0.0, 0.0, 0.0, 0.0],
    ]
    return jx, ju


def jacobians(x, u, delta_f: float, vehicle: VehicleParams) -> tuple[np.ndarray, np.ndarray]:
    """Continuous-time Jacobians df/dx (5x5) and df/du (5x4) of `derivatives` at (x, u).

    Appendix A's A and B are I + T*df/dx and T*df/du (see `discretize`)."""
    jx, ju = _jacobian_rows(x, u, delta_f, vehicle)
    return np.array(jx), np.array(ju)


_constants_of: tuple = (None, None)  # (vehicle, its constants for the compiled `discretize`): the last one


def _kernel_constants(kernels, vehicle: VehicleParams) -> np.ndarray:
    """The vehicle's constants in the order `kernels.fields()` names them (made once per vehicle)."""
    global _constants_of
    if _constants_of[0] is not vehicle:
        values = {**{n: getattr(vehicle, n) for n in kernels.fields() if n != "G"}, "G": G}
        _constants_of = (vehicle, np.array([float(values[n]) for n in kernels.fields()]))
    return _constants_of[1]


def discretize(x, u, delta_f: float, vehicle: VehicleParams, dt: float, *, kernels=LOOK_UP):
    """Forward-Euler discretisation about (x0, u0) (eq. 20, Appendix A):

    x[k+1] - x0 = Ad (x[k] - x0) + Bd (u[k] - u0) + dt * f(x0, u0),
    Ad = I + dt * df/dx, Bd = dt * df/du.  Returns (Ad, Bd, f0). `kernels`: the compiled twin's
    module (controller/_kernels.c) or None, looked up if not given."""
    if kernels is LOOK_UP:
        kernels = controller_kernels()
    if kernels is not None:
        ad, bd, f0 = np.empty((N_STATE, N_STATE)), np.empty((N_STATE, N_INPUT)), np.empty(N_STATE)
        if kernels.discretize(_kernel_constants(kernels, vehicle), x, u, delta_f, dt, ad, bd, f0):
            return ad, bd, f0
    jx, ju = _jacobian_rows(x, u, delta_f, vehicle)
    f0 = derivatives(x, u, delta_f, vehicle)
    # I + dt * df/dx and dt * df/du in place: the same two roundings as the expressions above
    ad = np.array(jx)
    ad *= dt
    ad += _EYE_STATE
    bd = np.array(ju)
    bd *= dt
    return ad, bd, f0


def with_measured_offset(x, f0: np.ndarray, ay: float, ax: float, vehicle: VehicleParams, *,
                         kernels=LOOK_UP) -> np.ndarray:
    """f0 + `measured_offset(x, f0, ay, ax, vehicle)`: the measured state derivative. Compiled where
    controller/_kernels.c is built (the same doubles; `kernels` as in `discretize`)."""
    if kernels is LOOK_UP:
        kernels = controller_kernels()
    if kernels is not None:
        out = np.empty(N_STATE)
        if kernels.measured_derivative(x, f0, ay, ax, vehicle.ms * vehicle.hs, vehicle.ix, out):
            return out
    return f0 + measured_offset(x, f0, ay, ax, vehicle)


def measured_offset(x, f0: np.ndarray, ay: float, ax: float, vehicle: VehicleParams) -> np.ndarray:
    """Offset d = (measured - model) state derivative at the linearisation point, for the optional
    offset-corrected prediction (`ControllerConfig.prediction_correction = "measured"`; not in the
    paper, whose eq. 19 linear tyres over-predict the lateral force once the tyres saturate).

    From the measured lateral acceleration ay (= vy' + yaw_rate vx, as in eqs. 2 and 4) and
    longitudinal acceleration ax: beta' = ay/vx - yaw_rate, and by eq. 4
    phi'' = (ms hs ay + roll moment)/Ix, so d_beta = (ay - ay_model)/vx and
    d_phi'' = ms hs (ay - ay_model)/Ix; d_vx = ax - vx'_model. The yaw acceleration is not
    measured: no offset."""
    vx, r = float(x[VX]), float(x[YAW_RATE])
    ay_model = vx * (float(f0[BETA]) + r)
    e = ay - ay_model
    return np.array([ax - float(f0[VX]), e / vx, 0.0, vehicle.ms * vehicle.hs * e / vehicle.ix, 0.0])
