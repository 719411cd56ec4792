"""Phase-plane analysis of Sections 2.2, 2.3, 3.2 and 3.3: the stability regions behind k1, c1
(eqs. 13-14, Table 3) and the roll rhombus (eq. 15), regenerated from our own models.

Yaw plane: the nonlinear two-degree-of-freedom model (eqs. 5-6) with the Magic Formula axle forces
of `sim_ecu.tyre`, integrated with fourth-order Runge-Kutta from a whole grid of initial
(beta, omega) points at once (numpy arrays; several (vx, delta_f, mu) conditions in one batch).
Roll plane: eq. 7 with wheel lift, the static rollover point of eqs. 8-9, and the rhombus from the
critically convergent trajectories.

How the boundary parameters are extracted (the paper only says "k1 by averaging the slopes of
multiple convergent phase trajectories, c1 from the distribution of initial stable phase points"):

1. Classification: a start converges when, after `t_end` seconds, it is within `tol_beta`,
   `tol_omega` of the stable equilibrium (found by root finding, `yaw_equilibrium`); otherwise it
   diverges. Starts whose |beta| passes `beta_escape` are frozen as divergent.
2. Envelope: in each beta column of the grid the convergent omegas form a band; its two edges are
   refined by bisection (`n_bisect` halvings). Mapped to the beta/beta-dot plane (beta-dot =
   f1(beta, omega), eq. 6) they are the upper and lower envelopes of the stable initial points.
   Each edge point is the start of a critically convergent trajectory, so the envelope is the path
   of those trajectories (the separatrix, i.e. the stable manifold of the saddle equilibria).
3. Window: the segment of each envelope between the two axes through the equilibrium, i.e. from
   beta = beta_eq to the point where the envelope crosses beta-dot = 0 (upper envelope: towards
   positive beta; lower: towards negative beta). This is the stretch the double lines of eq. 13
   stand for (they cross the beta-dot axis at +-c1 and the beta axis at +-c1/k1). If the stable
   band closes before its envelope reaches the axis (large steer near the friction limit), the
   window ends at the last column holding a convergent start. No window: k1 = c1 = NaN.
4. k1 = minus the least-squares slope of the envelope samples in the window, one slope common to
   both branches with one intercept per branch: the average slope of the critically convergent
   trajectories over that stretch.
5. c1 = half the distance between the two lines of slope -k1 through the envelopes, each line's
   intercept being the median of (beta-dot + k1 beta) over that branch's window samples (a robust
   fit of the envelope). The midline offset (zero for delta_f = 0 by symmetry) is reported too.
   `c1_inscribed` is the conservative alternative: the widest strip of slope -k1 around the
   midline that contains no divergent start in the window.

Table 3 is the batch of these fits for mu = 0.1 ... 1.0 at one (vx, delta_f); eq. 14 is the
quadratic least-squares fit of its columns (`fit_quadratic`). Note: with D = mu Fz and a
cornering stiffness (BCD) independent of mu, as in `sim_ecu.tyre`, eq. 5 at delta_f = 0 is exactly
self-similar in mu (beta, omega scale with mu, time does not), so k1 comes out independent of mu
and c1 proportional to it.

Roll: the wheel-lift angle phi_w of eq. 7 is the static rollover angle of eqs. 8-9. A start
converges when it returns to the suspension-branch equilibrium, diverges when |phi| passes
`phi_escape` (rolled over). The rhombus vertices (phi_cr, phi_dot_cr) are the intercepts nearest
the origin of the convergent region with the phi and phi_dot axes, for +ay and, by mirror
symmetry, -ay (`roll_rhombi`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable, Sequence

import numpy as np

from controller.params import G, TyreParams, VehicleParams
from sim_ecu.tyre import axle_lateral_force

# The paper's Table 3 (mu, k1, c1) and eq. 14 coefficients [a2, a1, a0], for comparison only.
PAPER_TABLE3 = (
    (0.1, 5.70, 0.21),
    (0.2, 7.67, 0.32),
    (0.3, 10.24, 0.47),
    (0.4, 12.32, 0.66),
    (0.5, 12.72, 0.84),
    (0.6, 14.91, 1.13),
    (0.7, 15.35, 1.32),
    (0.8, 16.02, 1.45),
    (0.9, 16.59, 1.51),
    (1.0, 17.22, 1.63),
)
PAPER_FIT_K1 = (-12.78, 26.57, 3.18)
PAPER_FIT_C1 = (-0.39, 2.15, -0.08)
PAPER_PHI_CR_DEG = 5.7
PAPER_PHI_DOT_CR_DEG_S = 17.2


# --------------------------------------------------------------------------------------------
# Integration
# --------------------------------------------------------------------------------------------


def rk4_step(rhs: Callable[[np.ndarray], np.ndarray], x: np.ndarray, dt: float) -> np.ndarray:
    """One classical fourth-order Runge-Kutta step (Section 2.2) of dx/dt = rhs(x), any array shape."""
    k1 = rhs(x)
    k2 = rhs(x + 0.5 * dt * k1)
    k3 = rhs(x + 0.5 * dt * k2)
    k4 = rhs(x + dt * k3)
    return x + (dt / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)


def rk4_integrate(
    rhs: Callable[[np.ndarray], np.ndarray],
    x0: np.ndarray,
    dt: float,
    n_steps: int,
    frozen: Callable[[np.ndarray], np.ndarray] | None = None,
    record_every: int = 0,
):
    """Integrate n_steps RK4 steps from x0 (state on axis 0, any number of points behind it).

    `frozen(x)` (optional) returns a boolean mask over the points whose state stops changing
    (used to park diverged starts). With `record_every` > 0 also returns the trajectory sampled
    every that many steps, shape (n_samples, *x0.shape), the first sample being x0.
    """
    x = np.array(x0, dtype=float)
    samples = [x.copy()] if record_every > 0 else None
    stopped = frozen(x) if frozen is not None else None
    for i in range(n_steps):
        x_new = rk4_step(rhs, x, dt)
        if stopped is not None:
            x_new = np.where(stopped, x, x_new)
            stopped = stopped | frozen(x_new)
        x = x_new
        if samples is not None and (i + 1) % record_every == 0:
            samples.append(x.copy())
    if samples is not None:
        return x, np.stack(samples)
    return x


# --------------------------------------------------------------------------------------------
# Yaw plane: eqs. 5-6
# --------------------------------------------------------------------------------------------


def slip_angles(beta, omega, vx, delta_f, vehicle: VehicleParams):
    """Axle slip angles of the 2-DOF model (Section 2.2), rad.

    alpha_f = beta + a*omega/vx - delta_f, alpha_r = beta - b*omega/vx, with beta, omega and delta_f
    positive to the left (controller/types.py). With the paper's negative cornering stiffnesses a
    positive alpha gives a negative (rightward) force, Fy = k*alpha in the linear range."""
    alpha_f = beta + vehicle.a * omega / vx - delta_f
    alpha_r = beta - vehicle.b * omega / vx
    return alpha_f, alpha_r


def yaw_rhs(x, vx, delta_f, mu, vehicle: VehicleParams, tyre: TyreParams):
    """Nonlinear 2-DOF model, eq. 5 (Section 2.2): x = [beta, omega] (axis 0), returns dx/dt.

    beta_dot = (Fyf cos(delta_f) + Fyr) / (m vx) - omega,
    omega_dot = (a Fyf cos(delta_f) - b Fyr) / Iz,
    with Fyf, Fyr the Magic Formula axle forces (`sim_ecu.tyre.axle_lateral_force`) at static axle
    load. vx, delta_f and mu may be arrays that broadcast against x[0]."""
    beta, omega = x[0], x[1]
    alpha_f, alpha_r = slip_angles(beta, omega, vx, delta_f, vehicle)
    fyf = axle_lateral_force(alpha_f, "front", mu, vehicle, tyre) * np.cos(delta_f)
    fyr = axle_lateral_force(alpha_r, "rear", mu, vehicle, tyre)
    beta_dot = (fyf + fyr) / (vehicle.m * vx) - omega
    omega_dot = (vehicle.a * fyf - vehicle.b * fyr) / vehicle.iz
    return np.stack([np.broadcast_to(beta_dot, np.shape(omega_dot)), omega_dot])


def beta_dot_of(beta, omega, vx, delta_f, mu, vehicle: VehicleParams, tyre: TyreParams):
    """beta_dot = f1(beta, omega) of eq. 6: maps a (beta, omega) point to the beta/beta-dot plane."""
    return yaw_rhs(np.stack(np.broadcast_arrays(beta, omega)), vx, delta_f, mu, vehicle, tyre)[0]


def linear_steady_state(vx, delta_f, vehicle: VehicleParams):
    """Steady state of the linear 2-DOF model (paper's negative k): (beta, omega), rad, rad/s.

    omega = vx delta_f / (l (1 + K vx^2)) (the unsaturated branch of eq. 16) and
    beta = (b/l + m a vx^2 / (l^2 kr)) delta_f / (1 + K vx^2)."""
    l = vehicle.l
    den = 1.0 + vehicle.stability_factor * vx * vx
    omega = vx * delta_f / (l * den)
    beta = (vehicle.b / l + vehicle.m * vehicle.a * vx * vx / (l * l * vehicle.kr)) * delta_f / den
    return beta, omega


def yaw_jacobian(x_eq, vx, delta_f, mu, vehicle: VehicleParams, tyre: TyreParams, h: float = 1e-7):
    """Central-difference Jacobian of eq. 5 at a point (2x2)."""
    jac = np.zeros((2, 2))
    for j in range(2):
        dx = np.zeros(2)
        dx[j] = h
        fp = yaw_rhs(np.asarray(x_eq) + dx, vx, delta_f, mu, vehicle, tyre)
        fm = yaw_rhs(np.asarray(x_eq) - dx, vx, delta_f, mu, vehicle, tyre)
        jac[:, j] = (fp - fm) / (2.0 * h)
    return jac


def yaw_equilibrium(vx, delta_f, mu, vehicle: VehicleParams, tyre: TyreParams) -> np.ndarray:
    """The stable equilibrium [beta, omega] of eq. 5 by root finding (scipy `root`, hybr).

    Starts from the linear steady state, then (if that does not land on a stable root) from points
    between it and the straight-running state. Raises ValueError if no stable equilibrium exists
    (steering too large for the friction)."""
    from scipy.optimize import root  # here, not at the top: a quarter second to import, for every `hil` command

    b_lin, w_lin = linear_steady_state(vx, delta_f, vehicle)
    fun = lambda z: yaw_rhs(np.asarray(z), vx, delta_f, mu, vehicle, tyre)  # noqa: E731
    for scale in (1.0, 0.5, 0.25, 0.0, 1.5):
        guess = np.array([b_lin * scale, w_lin * scale])
        sol = root(fun, guess, method="hybr", tol=1e-13)
        if not sol.success or np.max(np.abs(fun(sol.x))) > 1e-9:
            continue
        eig = np.linalg.eigvals(yaw_jacobian(sol.x, vx, delta_f, mu, vehicle, tyre))
        if np.all(eig.real < 0.0):
            return np.asarray(sol.x, dtype=float)
    raise ValueError(
        f"no stable yaw equilibrium at vx={vx * 3.6:.0f} km/h, delta_f={math.degrees(delta_f):.1f} deg, mu={mu}"
    )


def yaw_steady_state(vx, delta_f, mu, vehicle: VehicleParams, tyre: TyreParams, x0=None,
                     t_end: float = 20.0, dt: float = 0.005) -> np.ndarray:
    """The state eq. 5 settles to when integrated (RK4) from x0 (default: straight running)."""
    x0 = np.zeros(2) if x0 is None else np.asarray(x0, dtype=float)
    rhs = lambda x: yaw_rhs(x, vx, delta_f, mu, vehicle, tyre)  # noqa: E731
    return rk4_integrate(rhs, x0, dt, int(round(t_end / dt)))


def peak_slip_angle(mu, axle: str, vehicle: VehicleParams, tyre: TyreParams) -> float:
    """Slip angle (rad) at which the axle's Magic Formula force peaks (grid search up to 0.6 rad)."""
    alpha = np.linspace(1e-4, 0.6, 6001)
    return float(alpha[np.argmax(np.abs(axle_lateral_force(alpha, axle, mu, vehicle, tyre)))])


@dataclass(frozen=True)
class YawSettings:
    """Grid and integration settings of the yaw analysis (defaults: the table of the report)."""

    dt: float = 0.02  # RK4 step, s
    t_end: float = 5.0  # integration time, s
    n_beta: int = 81  # beta columns
    n_omega: int = 61  # omega rows of the coarse grid
    n_bisect: int = 12  # bisection halvings of each envelope point
    n_fit: int = 41  # envelope samples per branch in the fit window
    beta_span_factor: float = 2.0  # beta half-range = factor * largest axle peak slip angle
    tol_beta: float = 1e-3  # convergence tolerance, rad
    tol_omega: float = 1e-3  # convergence tolerance, rad/s
    beta_escape: float = 1.2  # |beta| beyond this (rad) is parked as divergent

    def __post_init__(self):
        if self.dt <= 0 or self.t_end <= 0 or self.t_end < 10 * self.dt:
            raise ValueError("need dt > 0 and t_end >= 10 dt")
        if self.n_beta < 11 or self.n_omega < 11 or self.n_bisect < 1 or self.n_fit < 3:
            raise ValueError("need n_beta >= 11, n_omega >= 11, n_bisect >= 1, n_fit >= 3")
        if self.n_beta % 2 == 0 or self.n_omega % 2 == 0:
            # Odd counts put a grid point on the equilibrium: the middle column always holds a
            # convergent start, however thin the stable band.
            raise ValueError("n_beta and n_omega must be odd")


@dataclass(frozen=True)
class YawCondition:
    vx: float  # m/s
    delta_f: float  # rad
    mu: float


@dataclass
class DoubleLine:
    """The double-line boundary |beta_dot + k1 (beta) - offset| <= c1 fitted for one condition."""

    condition: YawCondition
    k1: float  # 1/s
    c1: float  # rad/s
    offset: float  # rad/s, midline's beta_dot at beta = beta_eq (0 for delta_f = 0)
    c1_inscribed: float  # rad/s, widest divergence-free strip of slope -k1 in the window
    beta_intercept_up: float  # rad, where the upper envelope crosses beta_dot = 0
    beta_intercept_lo: float  # rad, where the lower envelope crosses beta_dot = 0
    n_samples: int  # envelope samples in the fit window
    ran_off_grid: bool  # an envelope neither met the beta axis nor closed inside the grid
    equilibrium: tuple[float, float]  # (beta, omega) of the stable equilibrium
    # For the portraits: the grid, its classification and the refined envelopes.
    betas: np.ndarray = field(repr=False, default=None)
    omegas: np.ndarray = field(repr=False, default=None)
    convergent: np.ndarray = field(repr=False, default=None)  # (n_omega, n_beta)
    env_up: np.ndarray = field(repr=False, default=None)  # beta_dot of the upper envelope per column
    env_lo: np.ndarray = field(repr=False, default=None)
    omega_edge_up: np.ndarray = field(repr=False, default=None)  # omega of those envelope points
    omega_edge_lo: np.ndarray = field(repr=False, default=None)

    @property
    def ok(self) -> bool:
        return bool(np.isfinite(self.k1) and np.isfinite(self.c1))


def _classify_batch(b0, w0, vx, df, mu, eq_b, eq_w, vehicle, tyre, s: YawSettings) -> np.ndarray:
    """Convergent mask for starts (b0, w0); condition arrays broadcast against them."""
    rhs = lambda x: yaw_rhs(x, vx, df, mu, vehicle, tyre)  # noqa: E731
    frozen = lambda x: np.abs(x[0]) > s.beta_escape  # noqa: E731
    x = rk4_integrate(rhs, np.stack([b0, w0]), s.dt, int(round(s.t_end / s.dt)), frozen=frozen)
    return (np.abs(x[0] - eq_b) < s.tol_beta) & (np.abs(x[1] - eq_w) < s.tol_omega)


def classify_yaw(beta0, omega0, condition: YawCondition, vehicle: VehicleParams, tyre: TyreParams,
                 settings: YawSettings = YawSettings(), equilibrium=None) -> np.ndarray:
    """True where a start (beta0, omega0) converges to the stable equilibrium of `condition`."""
    c = condition
    eq = yaw_equilibrium(c.vx, c.delta_f, c.mu, vehicle, tyre) if equilibrium is None else equilibrium
    b0, w0 = np.broadcast_arrays(np.asarray(beta0, float), np.asarray(omega0, float))
    return _classify_batch(b0, w0, c.vx, c.delta_f, c.mu, eq[0], eq[1], vehicle, tyre, settings)


def _window_end(x, y, start: int, step: int) -> float:
    """Walking from index `start` in direction `step`: the first x where the envelope y crosses
    zero (linear interpolation), or, if the stable band closes first (y turns NaN: no convergent
    start in the next column), the last column that still has one. NaN if neither happens."""
    i = start
    if not np.isfinite(y[i]):
        return math.nan
    while 0 <= i + step < len(x):
        j = i + step
        if y[i] == 0.0:
            return float(x[i])
        if not np.isfinite(y[j]):
            return float(x[i])
        if np.sign(y[i]) != np.sign(y[j]):
            return float(x[i] + (x[j] - x[i]) * y[i] / (y[i] - y[j]))
        i = j
    return math.nan


def double_lines(conditions: Sequence[YawCondition], vehicle: VehicleParams, tyre: TyreParams,
                 settings: YawSettings = YawSettings()) -> list[DoubleLine]:
    """Fit the double-line boundary for every condition; all grids are integrated in one batch.

    See the module docstring for the exact procedure (classification, envelope, window, k1, c1).
    The beta half-range starts at `beta_span_factor` x the larger axle peak slip angle (the
    saddles, hence the window, lie near the tyre saturation slip angles); conditions whose window
    runs off the grid (at low speed the saddles move out) are redone with the range doubled, up to
    three times, as long as it stays inside `beta_escape`."""
    conditions = list(conditions)
    if not conditions:
        return []
    if any(c.vx <= 0 or c.mu <= 0 for c in conditions):
        raise ValueError("vx and mu must be positive")
    eq = np.array([yaw_equilibrium(c.vx, c.delta_f, c.mu, vehicle, tyre) for c in conditions])
    spans = np.array([
        settings.beta_span_factor * max(peak_slip_angle(c.mu, "front", vehicle, tyre),
                                        peak_slip_angle(c.mu, "rear", vehicle, tyre))
        for c in conditions
    ])
    out: list[DoubleLine | None] = [None] * len(conditions)
    todo = list(range(len(conditions)))
    for attempt in range(4):
        lines = _double_lines_once([conditions[i] for i in todo], eq[todo], spans[todo], vehicle, tyre, settings)
        retry = []
        for i, ln in zip(todo, lines):
            out[i] = ln
            wider = 2.0 * spans[i] + abs(eq[i, 0])
            if ln.ran_off_grid and attempt < 3 and wider < 0.9 * settings.beta_escape:
                spans[i] *= 2.0
                retry.append(i)
        todo = retry
        if not todo:
            break
    return out


def _double_lines_once(conditions, eq, spans, vehicle, tyre, s: YawSettings) -> list[DoubleLine]:
    """One pass of `double_lines` with given equilibria (n, 2) and beta half-ranges (n,)."""
    n = len(conditions)
    vx = np.array([c.vx for c in conditions], float)
    df = np.array([c.delta_f for c in conditions], float)
    mu = np.array([c.mu for c in conditions], float)
    u = np.linspace(-1.0, 1.0, s.n_beta)
    betas = eq[:, 0:1] + spans[:, None] * u[None, :]  # (n, n_beta)
    v = np.linspace(-1.0, 1.0, s.n_omega)
    w_span = 4.0 * mu * G / vx + 0.2  # initial omega half-range, widened until the band fits
    pending = np.ones(n, bool)
    conv = np.zeros((n, s.n_omega, s.n_beta), bool)
    omegas = np.zeros((n, s.n_omega))
    for _ in range(6):
        idx = np.flatnonzero(pending)
        if idx.size == 0:
            break
        om = eq[idx, 1:2] + w_span[idx, None] * v[None, :]  # (k, n_omega)
        B = np.broadcast_to(betas[idx, None, :], (idx.size, s.n_omega, s.n_beta))
        W = np.broadcast_to(om[:, :, None], (idx.size, s.n_omega, s.n_beta))
        cv = _classify_batch(B, W, vx[idx, None, None], df[idx, None, None], mu[idx, None, None],
                             eq[idx, 0, None, None], eq[idx, 1, None, None], vehicle, tyre, s)
        conv[idx] = cv
        omegas[idx] = om
        touches = cv[:, 0, :].any(axis=1) | cv[:, -1, :].any(axis=1)
        w_span[idx[touches]] *= 2.0
        pending[:] = False
        pending[idx[touches]] = True
    if pending.any():
        raise ValueError("stable band does not fit in the omega grid (widened 6 times)")

    # Brackets for the envelope: per column the top-most and bottom-most convergent rows.
    has = conv.any(axis=1)  # (n, n_beta)
    top = np.where(has, s.n_omega - 1 - np.argmax(conv[:, ::-1, :], axis=1), 0)
    bot = np.where(has, np.argmax(conv, axis=1), 0)
    rows = np.arange(n)[:, None]
    w_top_in = omegas[rows, top]
    w_top_out = omegas[rows, np.minimum(top + 1, s.n_omega - 1)]
    w_bot_in = omegas[rows, bot]
    w_bot_out = omegas[rows, np.maximum(bot - 1, 0)]
    # Bisection on both edges of every column of every condition at once.
    lo_in = np.stack([w_top_in, w_bot_in])  # (2, n, n_beta): the convergent side
    lo_out = np.stack([w_top_out, w_bot_out])
    Bb = np.broadcast_to(betas[None], lo_in.shape)
    cvx, cdf, cmu = (np.broadcast_to(a[None, :, None], lo_in.shape) for a in (vx, df, mu))
    ceb = np.broadcast_to(eq[None, :, 0, None], lo_in.shape)
    cew = np.broadcast_to(eq[None, :, 1, None], lo_in.shape)
    for _ in range(s.n_bisect):
        mid = 0.5 * (lo_in + lo_out)
        ok = _classify_batch(Bb, mid, cvx, cdf, cmu, ceb, cew, vehicle, tyre, s)
        lo_in = np.where(ok, mid, lo_in)
        lo_out = np.where(ok, lo_out, mid)
    w_edge_top, w_edge_bot = lo_in[0], lo_in[1]
    # d(beta_dot)/d(omega) < 0 (the -omega term dominates), so the top omega edge is the lower
    # beta_dot envelope and vice versa. Columns without any convergent start get NaN.
    bd_top = np.where(has, beta_dot_of(betas, w_edge_top, vx[:, None], df[:, None], mu[:, None], vehicle, tyre), np.nan)
    bd_bot = np.where(has, beta_dot_of(betas, w_edge_bot, vx[:, None], df[:, None], mu[:, None], vehicle, tyre), np.nan)
    env_up = np.maximum(bd_top, bd_bot)
    env_lo = np.minimum(bd_top, bd_bot)
    w_up = np.where(bd_bot >= bd_top, w_edge_bot, w_edge_top)
    w_lo = np.where(bd_bot >= bd_top, w_edge_top, w_edge_bot)

    out = []
    i0 = s.n_beta // 2  # the column through the equilibrium
    for i, c in enumerate(conditions):
        bcol = betas[i]
        b_up = _window_end(bcol, env_up[i], i0, +1)
        b_lo = _window_end(bcol, env_lo[i], i0, -1)
        k1 = c1 = off = c1_in = math.nan
        n_s = 0
        if np.isfinite(b_up) and np.isfinite(b_lo) and b_up > eq[i, 0] and b_lo < eq[i, 0]:
            # Resample both envelopes uniformly over their windows (linear interpolation between
            # the refined columns), so the fit does not depend on where the grid columns fall.
            good_up = np.isfinite(env_up[i])
            good_lo = np.isfinite(env_lo[i])
            x_up = np.linspace(eq[i, 0], b_up, s.n_fit)
            x_lo = np.linspace(b_lo, eq[i, 0], s.n_fit)
            y_up = np.interp(x_up, bcol[good_up], env_up[i][good_up])
            y_lo = np.interp(x_lo, bcol[good_lo], env_lo[i][good_lo])
            n_s = 2 * s.n_fit
            x = np.r_[x_up, x_lo] - eq[i, 0]
            y = np.r_[y_up, y_lo]
            design = np.c_[x, np.r_[np.ones(s.n_fit), np.zeros(s.n_fit)],
                           np.r_[np.zeros(s.n_fit), np.ones(s.n_fit)]]
            k1 = -float(np.linalg.lstsq(design, y, rcond=None)[0][0])
            c_up = float(np.median(y_up + k1 * (x_up - eq[i, 0])))
            c_lo = float(np.median(y_lo + k1 * (x_lo - eq[i, 0])))
            c1 = 0.5 * (c_up - c_lo)
            off = 0.5 * (c_up + c_lo)
            # Widest strip of slope -k1 about the midline that holds no divergent start between
            # the two beta-axis intercepts: limited by the envelopes column by column.
            xs = np.linspace(b_lo, b_up, 4 * s.n_fit)
            mid_line = off - k1 * (xs - eq[i, 0])
            e_up = np.interp(xs, bcol[good_up], env_up[i][good_up])
            e_lo = np.interp(xs, bcol[good_lo], env_lo[i][good_lo])
            c1_in = max(0.0, float(np.min(np.minimum(e_up - mid_line, mid_line - e_lo))))
        out.append(DoubleLine(
            condition=c, k1=k1, c1=c1, offset=off, c1_inscribed=c1_in,
            beta_intercept_up=b_up, beta_intercept_lo=b_lo, n_samples=n_s,
            ran_off_grid=bool(np.isnan(b_up) or np.isnan(b_lo)),
            equilibrium=(float(eq[i, 0]), float(eq[i, 1])),
            betas=bcol, omegas=omegas[i], convergent=conv[i], env_up=env_up[i], env_lo=env_lo[i],
            omega_edge_up=w_up[i], omega_edge_lo=w_lo[i],
        ))
    return out


def fit_quadratic(mu: Sequence[float], values: Sequence[float]) -> tuple[float, float, float]:
    """Least-squares quadratic fit of eq. 14: values ~ a2 mu^2 + a1 mu + a0; returns (a2, a1, a0)."""
    mu = np.asarray(mu, float)
    values = np.asarray(values, float)
    good = np.isfinite(mu) & np.isfinite(values)
    if good.sum() < 3:
        raise ValueError("need at least three finite points for a quadratic fit")
    a2, a1, a0 = np.polyfit(mu[good], values[good], 2)
    return float(a2), float(a1), float(a0)


@dataclass
class YawTable:
    """Table 3 regenerated: one DoubleLine per mu at one (vx, delta_f), and the eq.-14 fits."""

    vx: float
    delta_f: float
    lines: list[DoubleLine]
    k1_fit: tuple[float, float, float]
    c1_fit: tuple[float, float, float]


def table3(mus: Sequence[float], vx: float, delta_f: float, vehicle: VehicleParams, tyre: TyreParams,
           settings: YawSettings = YawSettings()) -> YawTable:
    """Table 3 and eq. 14 for the frictions `mus` at one speed and steering angle.

    Rows without a fit (k1 = c1 = NaN, see `double_lines`) are left out of the eq.-14 fit."""
    lines = double_lines([YawCondition(vx, delta_f, float(m)) for m in mus], vehicle, tyre, settings)
    good = [ln for ln in lines if ln.ok]
    if len(good) < 3:
        bad = [ln.condition.mu for ln in lines if not ln.ok]
        raise ValueError(f"no double-line fit at mu = {bad} (stable region thinner than "
                         f"the grid, or not reaching the beta axis), fewer than three rows left for eq. 14")
    mu_arr = [ln.condition.mu for ln in good]
    return YawTable(vx, delta_f, lines,
                    fit_quadratic(mu_arr, [ln.k1 for ln in good]),
                    fit_quadratic(mu_arr, [ln.c1 for ln in good]))


# --------------------------------------------------------------------------------------------
# Roll plane: eqs. 7-9 and the rhombus of eq. 15
# --------------------------------------------------------------------------------------------


def static_rollover(vehicle: VehicleParams) -> tuple[float, float]:
    """Static rollover point, eqs. 8 and 9 (Section 2.3) solved together: (ay_crit m/s^2, phi rad).

    Eq. 8: ay = (bs/2 - hs sin(phi)) g / h; eq. 9: phi = ms ay hs / (K_phi - ms g hs). Substituting
    eq. 8 into eq. 9 leaves one equation in phi, solved by Brent's method on [0, pi/2)."""
    v = vehicle
    k_eff = v.k_phi - v.ms * G * v.hs
    if k_eff <= 0:
        raise ValueError("roll stiffness does not exceed ms*g*hs: the body is statically unstable")

    def residual(phi):
        ay = (v.bs / 2.0 - v.hs * math.sin(phi)) * G / v.h
        return phi - v.ms * ay * v.hs / k_eff

    from scipy.optimize import brentq

    phi = brentq(residual, 0.0, math.pi / 2 - 1e-9, xtol=1e-14)
    return (v.bs / 2.0 - v.hs * math.sin(phi)) * G / v.h, phi


def roll_inertia_contact(vehicle: VehicleParams) -> float:
    """Ix1 of eq. 7: roll inertia about the outer wheel contact point, parallel-axis theorem.

    Ix1 = Ix + m d^2 with d^2 = h^2 + (bs/2)^2 the squared distance from the centre of gravity
    (height h, half-track bs/2 inboard of the contact point) to the contact point. Table 1's Ix is
    taken as the inertia about an axis through the centre of gravity and the whole mass m is
    transferred (the unsprung masses' own inertia is neglected)."""
    v = vehicle
    return v.ix + v.m * (v.h ** 2 + (v.bs / 2.0) ** 2)


def roll_rhs(x, ay, vehicle: VehicleParams, phi_w: float, ix1: float):
    """Eq. 7 (Section 2.3): x = [phi, phi_dot] (axis 0), returns dx/dt; ay may broadcast.

    |phi| < phi_w: Ix phi_dd = ms ay hs + ms g hs sin(phi) - K_phi phi - C_phi phi_dot (suspension);
    phi >= phi_w (inner wheel lifted, rotation about the outer contact point):
        Ix1 phi_dd = m ay h + m g h sin(phi) - m g (bs/2) cos(phi);
    phi <= -phi_w: the mirror image (the other wheel lifts), + m g (bs/2) cos(phi).
    Signs: phi and ay as in controller/types.py (ay > 0 rolls the body to phi > 0)."""
    v = vehicle
    phi, phi_dot = x[0], x[1]
    susp = (v.ms * ay * v.hs + v.ms * G * v.hs * np.sin(phi) - v.k_phi * phi - v.c_phi * phi_dot) / v.ix
    grav_r = v.m * G * v.bs / 2.0 * np.cos(phi)
    tip = (v.m * ay * v.h + v.m * G * v.h * np.sin(phi)) / ix1
    phi_dd = np.where(phi >= phi_w, tip - grav_r / ix1, np.where(phi <= -phi_w, tip + grav_r / ix1, susp))
    return np.stack([np.broadcast_to(phi_dot, np.shape(phi_dd)), phi_dd])


def roll_equilibrium(ay, vehicle: VehicleParams) -> float:
    """Stable equilibrium roll angle of eq. 7's suspension branch: K phi - ms g hs sin(phi) = ms ay hs."""
    v = vehicle
    f = lambda p: v.k_phi * p - v.ms * G * v.hs * math.sin(p) - v.ms * ay * v.hs  # noqa: E731
    from scipy.optimize import brentq

    return brentq(f, -1.0, 1.0, xtol=1e-14)


@dataclass(frozen=True)
class RollSettings:
    dt: float = 0.005  # RK4 step, s
    t_end: float = 6.0  # s
    tol_phi: float = 1e-3  # rad
    tol_phi_dot: float = 1e-3  # rad/s
    phi_escape: float = math.radians(90.0)  # |phi| beyond this: rolled over (parked)
    axis_phi_max: float = math.radians(60.0)  # scan range on the phi axis
    axis_phi_dot_max: float = math.radians(400.0)  # scan range on the phi_dot axis
    n_axis: int = 241  # scan points per half-axis
    n_sub: int = 15  # interior points per refinement round
    n_refine: int = 3  # refinement rounds (bracket shrinks (n_sub + 1)-fold per round)

    def __post_init__(self):
        if self.dt <= 0 or self.t_end < 10 * self.dt or self.n_axis < 3 or self.n_sub < 1 or self.n_refine < 1:
            raise ValueError("bad roll settings")


def classify_roll(phi0, phi_dot0, ay, vehicle: VehicleParams, phi_w: float, ix1: float,
                  settings: RollSettings = RollSettings()) -> np.ndarray:
    """True where a start (phi0, phi_dot0) returns to the stable equilibrium at lateral accel. ay.

    ay may be an array broadcasting against the starts (one equilibrium per ay value)."""
    s = settings
    ay_arr = np.asarray(ay, float)
    uniq, inverse = np.unique(ay_arr, return_inverse=True)
    phi_eq = np.array([roll_equilibrium(float(a), vehicle) for a in uniq])[inverse].reshape(ay_arr.shape)
    p0, pd0 = np.broadcast_arrays(np.asarray(phi0, float), np.asarray(phi_dot0, float), ay_arr)[:2]
    rhs = lambda x: roll_rhs(x, ay_arr, vehicle, phi_w, ix1)  # noqa: E731
    frozen = lambda x: np.abs(x[0]) > s.phi_escape  # noqa: E731
    x = rk4_integrate(rhs, np.stack([p0, pd0]), s.dt, int(round(s.t_end / s.dt)), frozen=frozen)
    return (np.abs(x[0] - phi_eq) < s.tol_phi) & (np.abs(x[1]) < s.tol_phi_dot)


@dataclass
class Rhombus:
    """Roll rhombus of eq. 15 at one lateral acceleration (both turn directions).

    The four half-axis intercepts of the convergent region nearest the origin (rad, rad/s): where
    the critically convergent trajectories cross the phi axis (phi_dot = 0) and the phi_dot axis
    (phi = 0). phi_cr / phi_dot_cr are the smaller of each pair: by mirror symmetry the region for
    -ay is the point reflection of that for +ay, so the origin-centred rhombus with these vertices
    is the one both turn directions respect. Zero when the origin itself does not converge."""

    ay: float
    phi_pos: float
    phi_neg: float
    phi_dot_pos: float
    phi_dot_neg: float
    phi_eq: float

    @property
    def phi_cr(self) -> float:
        return min(self.phi_pos, self.phi_neg)

    @property
    def phi_dot_cr(self) -> float:
        return min(self.phi_dot_pos, self.phi_dot_neg)

    @property
    def degenerate(self) -> bool:
        return self.phi_cr <= 0.0 or self.phi_dot_cr <= 0.0


def roll_rhombi(ays: Sequence[float], vehicle: VehicleParams, phi_w: float | None = None,
                settings: RollSettings = RollSettings()) -> list[Rhombus]:
    """The rhombus (Section 3.3) at each lateral acceleration, all scans in one batch.

    On each half-axis, n_axis starts from the origin outward are classified; the first divergent
    one and the convergent one before it bracket the intercept, refined by multisection. phi_w defaults
    to the static rollover angle of eqs. 8-9 (the red dashed lines of Figure 11). If the origin is
    divergent all four intercepts are 0; if a half-axis has no divergent start in range, the
    intercept is reported as inf."""
    s = settings
    if phi_w is None:
        phi_w = static_rollover(vehicle)[1]
    ix1 = roll_inertia_contact(vehicle)
    ays = np.asarray(list(ays), float)
    na = ays.size
    r = np.linspace(0.0, 1.0, s.n_axis)
    # Four half-axes: +phi, -phi, +phi_dot, -phi_dot; shape (4, na, n_axis).
    scale = np.array([s.axis_phi_max, -s.axis_phi_max, s.axis_phi_dot_max, -s.axis_phi_dot_max])
    is_phi = np.array([True, True, False, False])

    def starts(t):  # t: (4, na, k) in units of `scale`
        vals = scale[:, None, None] * t
        zero = np.zeros_like(vals)
        return np.where(is_phi[:, None, None], vals, zero), np.where(is_phi[:, None, None], zero, vals)

    t = np.broadcast_to(r[None, None, :], (4, na, s.n_axis))
    p0, pd0 = starts(t)
    ay_b = np.broadcast_to(ays[None, :, None], t.shape)
    conv = classify_roll(p0, pd0, ay_b, vehicle, phi_w, ix1, s)
    first_bad = np.where(~conv.all(axis=2), np.argmin(conv, axis=2), -1)  # (4, na)
    t_in = np.where(first_bad > 0, r[np.maximum(first_bad - 1, 0)], 0.0)
    t_out = np.where(first_bad > 0, r[np.maximum(first_bad, 0)], 0.0)
    # Refine each bracket by multisection (n_sub interior points per round, all at once): the
    # first divergent point and the convergent one before it become the new bracket.
    sub = np.arange(1, s.n_sub + 1) / (s.n_sub + 1)
    ay_k = np.broadcast_to(ays[None, :, None], (4, na, s.n_sub))
    for _ in range(s.n_refine):
        pts = t_in[..., None] + (t_out - t_in)[..., None] * sub
        p0, pd0 = starts(pts)
        ok = classify_roll(p0, pd0, ay_k, vehicle, phi_w, ix1, s)
        # Index of the first divergent sub-point (n_sub if all converge).
        k = np.where(ok.all(axis=2), s.n_sub, np.argmin(ok, axis=2))
        ext = np.concatenate([t_in[..., None], pts, t_out[..., None]], axis=2)
        t_in = np.take_along_axis(ext, k[..., None], axis=2)[..., 0]
        t_out = np.take_along_axis(ext, (k + 1)[..., None], axis=2)[..., 0]
    value = np.abs(scale)[:, None] * t_in
    value = np.where(first_bad < 0, np.inf, value)  # no divergent start in range
    value = np.where(first_bad == 0, 0.0, value)  # origin divergent
    return [Rhombus(float(a), float(value[0, j]), float(value[1, j]), float(value[2, j]),
                    float(value[3, j]), roll_equilibrium(float(a), vehicle)) for j, a in enumerate(ays)]


def roll_step_threshold(vehicle: VehicleParams, phi_w: float | None = None,
                        settings: RollSettings = RollSettings(), n_scan: int = 33) -> float:
    """Largest lateral acceleration (m/s^2) at which the upright body at rest (phi = phi_dot = 0)
    still converges under eq. 7, i.e. the step-input rollover threshold; below the static one
    because the suspension mode overshoots its equilibrium. Scan of [0, ay_crit], then multisection."""
    ay_crit, phi_static = static_rollover(vehicle)
    if phi_w is None:
        phi_w = phi_static
    ix1 = roll_inertia_contact(vehicle)
    ays = np.linspace(0.0, ay_crit, n_scan)
    ok = classify_roll(np.zeros_like(ays), np.zeros_like(ays), ays, vehicle, phi_w, ix1, settings)
    if ok.all():
        return float(ay_crit)
    if not ok[0]:
        return 0.0
    k = int(np.argmin(ok))
    lo, hi = float(ays[k - 1]), float(ays[k])
    for _ in range(settings.n_refine):
        pts = np.linspace(lo, hi, settings.n_sub + 2)[1:-1]
        ok = classify_roll(np.zeros_like(pts), np.zeros_like(pts), pts, vehicle, phi_w, ix1, settings)
        j = settings.n_sub if ok.all() else int(np.argmin(ok))
        ext = np.r_[lo, pts, hi]
        lo, hi = float(ext[j]), float(ext[j + 1])
    return lo


__all__ = [
    "PAPER_TABLE3", "PAPER_FIT_K1", "PAPER_FIT_C1", "PAPER_PHI_CR_DEG", "PAPER_PHI_DOT_CR_DEG_S",
    "rk4_step", "rk4_integrate", "slip_angles", "yaw_rhs", "beta_dot_of", "linear_steady_state",
    "yaw_jacobian", "yaw_equilibrium", "yaw_steady_state", "peak_slip_angle", "YawSettings",
    "YawCondition", "DoubleLine", "classify_yaw", "double_lines", "fit_quadratic", "YawTable",
    "table3", "static_rollover", "roll_inertia_contact", "roll_rhs", "roll_equilibrium",
    "RollSettings", "classify_roll", "Rhombus", "roll_rhombi", "roll_step_threshold",
]
