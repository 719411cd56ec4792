"""Lower-level torque allocation (Section 3.6) and the wheel force limits.

    min  sum_ij Fx_ij^2 / (mu Fz_ij)^2
    s.t. (Fx_FL + Fx_FR) cos(delta_f) + Fx_RL + Fx_RR = Fd                       (total force)
         ((Fx_FR - Fx_FL) cos(delta_f) + Fx_RR - Fx_RL) * bs/2 = dM_tar           (yaw moment)
         |Fx_ij| <= min(mu Fz_ij, Fd_max(omega_wheel_ij))

The yaw-moment equality is written with the sign of `controller.types` (ISO 8855, z up): more
force on the right wheels turns the car left, i.e. a positive dM_tar. (The paper prints
(Fx_FL - Fx_FR), the opposite axis convention; its yaw equation, eq. 3, has (Fx_FR - Fx_FL)
with the same positive-left yaw rate, which is what is used here.)

Exact solution. Write g_L = cos(delta_f) Fx_FL + Fx_RL and g_R = cos(delta_f) Fx_FR + Fx_RR. The
two equalities are equivalent to g_L = (Fd - 2 dM/bs)/2 and g_R = (Fd + 2 dM/bs)/2, and the cost
and the bounds are separable per wheel, so the problem splits into one two-wheel problem per
side: minimise Fa^2/ca + Fb^2/cb on the segment cos(delta_f) Fa + Fb = g inside the box. On that
segment the cost is a convex parabola in Fa, so the optimum is its vertex clipped to the
feasible interval: closed form, no iteration, exact to rounding.

When the demand cannot be met within the limits, the yaw moment has priority by default
(priority="yaw"): dM_tar is clipped to the achievable range, then Fd to the range achievable
with that moment. Reason: dM_tar is what keeps the car inside the stable regions, while a
shortfall of total force only costs acceleration (the same choice as production ESC, which
reduces drive torque to hold the yaw moment). priority="force" reverses the order. The
residuals (demand minus achieved) are returned.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from controller.compiled import LOOK_UP, controller_kernels
from controller.params import MotorParams

Quad = tuple[float, float, float, float]


@dataclass(frozen=True)
class Allocation:
    fx: Quad  # wheel longitudinal forces FL, FR, RL, RR, N
    fx_total: float  # achieved (Fx_FL + Fx_FR) cos(delta_f) + Fx_RL + Fx_RR, N
    mz: float  # achieved yaw moment of the equality, N*m
    residual_fx: float  # Fd - fx_total, N
    residual_mz: float  # dM_tar - mz, N*m
    limited: bool  # True when the demand had to be clipped (infeasible)


def wheel_force_limits(fz, mu: float, wheel_speed, motor: MotorParams, rw: float, available=None, *,
                       kernels=LOOK_UP) -> Quad:
    """|Fx_ij| <= min(mu Fz_ij, T_max(omega_ij)/rw) (Section 3.6; T_max from Table 2's peak torque
    and peak power at the wheel speed, `MotorParams.torque_limit`). Zero for an unavailable wheel
    or a wheel without load. Compiled where controller/_kernels.c is built (the same doubles;
    `kernels` as in `controller.model.discretize`)."""
    if kernels is LOOK_UP:
        kernels = controller_kernels()
    if kernels is not None:
        r = kernels.wheel_force_limits(fz, mu, wheel_speed, available, float(motor.peak_speed),
                                       float(motor.peak_torque), float(motor.peak_power), rw)
        if r is not None:
            return r
    out = []
    for i in range(4):
        if available is not None and not available[i]:
            out.append(0.0)
            continue
        friction = mu * fz[i]
        if not friction > 0.0:
            out.append(0.0)
            continue
        out.append(min(friction, motor.torque_limit(wheel_speed[i]) / rw))
    return (out[0], out[1], out[2], out[3])


def yaw_moment(fx, delta_f: float, bs: float) -> float:
    """dM = ((Fx_FR - Fx_FL) cos(delta_f) + Fx_RR - Fx_RL) * bs/2 (Section 3.6, ISO sign), N*m."""
    return ((fx[1] - fx[0]) * math.cos(delta_f) + fx[3] - fx[2]) * 0.5 * bs


def total_force(fx, delta_f: float) -> float:
    """(Fx_FL + Fx_FR) cos(delta_f) + Fx_RL + Fx_RR (Section 3.6), N."""
    return (fx[0] + fx[1]) * math.cos(delta_f) + fx[2] + fx[3]


def _clip(x: float, lo: float, hi: float) -> float:
    return lo if x < lo else hi if x > hi else x


def _side(g: float, c: float, h_front: float, h_rear: float, w_front: float, w_rear: float) -> tuple[float, float]:
    """min F1^2/w1 + F2^2/w2 s.t. c F1 + F2 = g, |F1| <= h1, |F2| <= h2 (one side of the car).

    w = (mu Fz)^2. F2 = g - c F1; the feasible F1 interval is [-h1, h1] intersected with
    [(g - h2)/c, (g + h2)/c]; the vertex of the parabola is c g w1 / (w2 + c^2 w1)."""
    lo = max(-h_front, (g - h_rear) / c)
    hi = min(h_front, (g + h_rear) / c)
    den = w_rear + c * c * w_front
    f1 = c * g * w_front / den if den > 0.0 else 0.0
    if lo > hi:  # only by rounding when g is at the end of its achievable range
        lo = hi = 0.5 * (lo + hi)
    f1 = _clip(_clip(f1, lo, hi), -h_front, h_front)  # the outer clip only removes rounding
    f2 = _clip(g - c * f1, -h_rear, h_rear)
    return f1, f2


def allocate(
    fd: float,
    dm: float,
    delta_f: float,
    fz,
    mu: float,
    limits: Quad,
    bs: float,
    priority: str = "yaw",
    *,
    kernels=LOOK_UP,
) -> Allocation:
    """Section 3.6: distribute the total force Fd and the yaw moment dM over the four wheels,
    minimising the sum of squared tyre utilisations within `limits` (see module docstring).
    Compiled where controller/_kernels.c is built (the same doubles; `kernels` as in
    `controller.model.discretize`)."""
    if kernels is LOOK_UP:
        kernels = controller_kernels()
    if kernels is not None and (priority == "yaw" or priority == "force"):
        r = kernels.allocate(fd, dm, delta_f, fz, mu, limits, bs, priority == "force")
        if r is not None:
            return Allocation(r[:4], r[4], r[5], r[6], r[7], r[8])
    c = math.cos(delta_f)
    h_fl, h_fr, h_rl, h_rr = limits
    gl_max = c * h_fl + h_rl  # |g_L| <= gl_max
    gr_max = c * h_fr + h_rr
    m = 2.0 * dm / bs  # required g_R - g_L
    if priority == "yaw":
        m_ach = _clip(m, -(gl_max + gr_max), gl_max + gr_max)
        f_lo = max(m_ach - 2.0 * gl_max, -m_ach - 2.0 * gr_max)  # total forces possible with m_ach
        f_hi = min(m_ach + 2.0 * gl_max, 2.0 * gr_max - m_ach)
        f_ach = _clip(fd, f_lo, f_hi)
    elif priority == "force":
        f_ach = _clip(fd, -(gl_max + gr_max), gl_max + gr_max)
        m_lo = max(-2.0 * gr_max - f_ach, f_ach - 2.0 * gl_max)  # moments possible with f_ach
        m_hi = min(2.0 * gr_max - f_ach, f_ach + 2.0 * gl_max)
        m_ach = _clip(m, m_lo, m_hi)
    else:
        raise ValueError(f"allocator priority must be 'yaw' or 'force', not {priority!r}")
    g_left = 0.5 * (f_ach - m_ach)
    g_right = 0.5 * (f_ach + m_ach)
    mu2 = mu * mu  # w = mu^2 Fz^2, evaluated as (mu mu) Fz Fz
    fz_fl, fz_fr, fz_rl, fz_rr = fz
    f_fl, f_rl = _side(g_left, c, h_fl, h_rl, mu2 * fz_fl * fz_fl, mu2 * fz_rl * fz_rl)
    f_fr, f_rr = _side(g_right, c, h_fr, h_rr, mu2 * fz_fr * fz_fr, mu2 * fz_rr * fz_rr)
    fx = (float(f_fl), float(f_fr), float(f_rl), float(f_rr))
    fx_total = (f_fl + f_fr) * c + f_rl + f_rr
    mz = ((f_fr - f_fl) * c + f_rr - f_rl) * 0.5 * bs
    return Allocation(fx, float(fx_total), float(mz), float(fd - fx_total), float(dm - mz),
                      bool(m_ach != m or f_ach != fd))


def equal_split(fd: float, limits: Quad) -> Quad:
    """The no-control baseline (Section 4): the driver's demand split equally over the four wheels,
    no yaw moment; each wheel clipped to its limit (an unavailable wheel, limit 0, gets zero and
    its share is not redistributed: redistributing is control)."""
    q = 0.25 * fd
    return tuple(_clip(q, -h, h) for h in limits)  # type: ignore[return-value]
