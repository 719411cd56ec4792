"""Upper-level LTV-MPC (Section 3.5): prediction over the horizon and the QP on OSQP.

Prediction (eqs. 20-21). The model of `controller.model` is linearised at the current state and
input and discretised with forward Euler, sample T (`mpc_dt`). In deviations z = x - x0 from the
linearisation point,

    z[i+1] = Ad z[i] + Bd u[i] + w,   w = T f(x0, u0) - Bd u0,

with Np samples and Nc input moves. Move j is held for `hold` samples (hold = round(period / T):
each command the controller sends is held for one controller period, so the prediction holds
it as long; with period = T this is exactly the paper's Nc moves at T followed by the last move
held to Np). The outputs predicted at the samples are the rows [beta, yaw_rate, phi_dot, phi];
LTR = C_b [.., phi_dot, phi] is a fixed combination of the last two.

All matrices are built without Python loops over the horizon: the powers Ad^n by repeated
doubling in stacked 2-D products, the input-to-output blocks from one cumulative sum (a product
with the lower-triangular ones),

    Theta[i, j] = sum_{k in move j, k < i} Cy Ad^(i-1-k) Bd = CS[i - s_j] - CS[i - min(e_j, i)],
    CS[n] = sum_{m < n} Cy Ad^m Bd,

gathered with index arrays fixed at construction.

QP (eq. 23 with the constraints of eq. 22). Decision variables are the Nc moves (in kN, for the
conditioning of the solver) and one LTR slack s >= 0:

    min  sum_i |y_i - y_d|^2_lambda_y + sum_j c_j |u_j - u_ref|^2_lambda_u + rho s^2 + rho_l s
    s.t. u_min <= u_j <= u_max,  |u_j - u_{j-1}| <= du_max,  |LTR_i| <= LTR_max + s.

In the condensed form the output term's Hessian Theta^T Q Theta is written as
sum_r q_r Theta_r^T Theta_r over the rows r = beta, yaw rate and LTR (Q weighs beta and the yaw
rate alone and the LTR as w_LTR (c . [phi_dot, phi])^2): each Gram product is made once per model
and only for the rows the mode weighs, so a mode change re-weights products already made.

c_j is the move's weight (`set_move_weights`; 1 in the paper, where every move lasts one sample T:
the controller makes it the time the move is held, so the input term is the same time integral
at every period). u_ref is the no-control allocation of the driver's demand (the paper's "minimum deviation of
the total longitudinal force from its reference", Section 3.1), so the MPC spends force only to
make the yaw moment. The LTR bound is soft and imposed at every `ltr_every`-th sample (LTR
follows the roll mode, 1.7 Hz, so 5 ms spacing loses nothing and the dense LTR rows of the
condensed QP shrink fivefold): the slack makes every QP feasible, because all other constraints
hold for the previous move clipped into the box, repeated over the horizon (see
`Controller.step`). Default rho_l = 0 (see `ControllerConfig.ltr_slack_linear`).

Settings: OSQP 1.x, iteration-based rho adaptation only (never time-based, so the same inputs
give the same outputs), no polishing, the duality-gap test off (`QPSettings`). The solver's
extension object is called directly when present (`_update`, `_solve`): the public `solve()`
builds a namespace of every info field on each call, about 20 us here.

Two formulations with the same problem: `CondensedQP` (states eliminated, 4 Nc + 1 variables)
and `SparseQP` (states kept as variables with the dynamics as equalities). Both are set up once;
each step updates only q, l, u; the matrices are updated in place (fixed sparsity pattern) only
when the model is refreshed or the weights change (a mode change). Measured with `hil perf
--formulation both`, the condensed one is faster here (see the README).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import osqp
import scipy.sparse as sp

from controller.compiled import controller_kernels
from controller.model import N_INPUT, N_STATE

# Output rows predicted for the decision layer and the cost: [beta, yaw_rate, phi_dot, phi].
OUT_STATES = (1, 2, 3, 4)
N_OUT = 4
FORCE_SCALE = 1000.0  # QP force variables are in kN
# (I - m m^T), m = [-1, 1, -1, 1]/2: the wheel-force combinations that make no yaw moment (the
# moment of eq. 3 with cos(delta_f) ~ 1). The lower allocator re-solves the forces from dM_tar and
# Fd anyway (Section 3.6), so the MPC may be regularised along these directions (see
# ControllerConfig.w_fx_null) without changing what it asks of the allocator.
_M = np.array([-1.0, 1.0, -1.0, 1.0]) / 2.0
NO_MOMENT_PROJECTOR = np.eye(4) - np.outer(_M, _M)
_EYE_INPUT = np.eye(N_INPUT)

_INF = float(osqp.constant("OSQP_INFTY"))
_OSQP_OK = {
    osqp.SolverStatus.OSQP_SOLVED: "solved",
    osqp.SolverStatus.OSQP_SOLVED_INACCURATE: "inaccurate",
    osqp.SolverStatus.OSQP_MAX_ITER_REACHED: "max_iter",
}


@dataclass(frozen=True)
class Blocking:
    """Which input move acts at each of the Np samples."""

    np_: int
    nc: int
    hold: int
    starts: np.ndarray  # first sample of move j
    ends: np.ndarray  # one past the last sample of move j
    move_of_sample: np.ndarray  # (Np,)

    @classmethod
    def uniform(cls, np_: int, nc: int, hold: int) -> "Blocking":
        if hold < 1 or (nc - 1) * hold >= np_:
            raise ValueError(f"{nc} moves held {hold} samples each do not fit a horizon of {np_} samples")
        starts = np.arange(nc) * hold
        ends = np.minimum(starts + hold, np_)
        ends[-1] = np_
        move = np.empty(np_, dtype=np.int64)
        for j in range(nc):
            move[starts[j] : ends[j]] = j
        return cls(np_, nc, hold, starts, ends, move)


def _power_plan(pw: np.ndarray) -> list:
    """The products that fill pw = [I, A, A^2, ...] (count, n, n) once pw[1] = A, by repeated
    doubling: with A^k known (k = 1, 2, 4, ...), rows [k+1, k+m] = rows [1, m] @ A^k, m = min(k,
    count-1-k): about log2(count) products, each block stack as one 2-D product (one BLAS call,
    not a batched loop over small matrices), its operands disjoint views of pw. Returns
    (source rows, destination rows, A^k) views."""
    count, n = pw.shape[0], pw.shape[1]
    plan, k = [], 1
    while k < count - 1:
        m = min(k, count - 1 - k)
        plan.append((pw[1 : 1 + m].reshape(m * n, n), pw[k + 1 : k + 1 + m].reshape(m * n, n), pw[k]))
        k += m
    return plan


def _matrix_powers(a: np.ndarray, count: int, out: np.ndarray | None = None) -> np.ndarray:
    """[I, A, A^2, ..., A^(count-1)] as a (count, n, n) array (`_power_plan`)."""
    n = a.shape[0]
    if out is None:
        pw = np.empty((count, n, n))
        pw[0] = np.eye(n)
    else:  # a caller's buffer whose block 0 already holds I (Prediction keeps it so)
        pw = out
        if not pw.flags.c_contiguous:  # its blocks are written through reshaped views
            raise ValueError("matrix powers: the output buffer must be C-contiguous")
    if count > 1:
        pw[1] = a
    for src, dst, step in _power_plan(pw):
        np.matmul(src, step, out=dst)
    return pw


class Prediction:
    """Condensed prediction of the linearised model over the horizon (eqs. 20-21)."""

    def __init__(self, blocking: Blocking, dt: float):
        self.blocking = blocking
        self.dt = dt
        np_, nc = blocking.np_, blocking.nc
        i = np.arange(1, np_ + 1)[:, None]
        s = blocking.starts[None, :]
        e = blocking.ends[None, :]
        hi = np.maximum(i - s, 0)  # (Np, Nc): Theta[i, j] = CS[hi] - CS[lo]
        lo = np.maximum(i - np.minimum(e, i), 0)
        # Flat gather indices into CS (Np+1, 4, 4) giving Theta directly in its (4 Np, 4 Nc)
        # layout: element (4 i + a, 4 j + c) is CS[hi[i, j], a, c] - CS[lo[i, j], a, c].
        a_idx = np.arange(N_OUT)[None, :, None, None]
        c_idx = np.arange(N_INPUT)[None, None, None, :]
        flat = N_OUT * N_INPUT
        self._gather_hi = (hi[:, None, :, None] * flat + a_idx * N_INPUT + c_idx).reshape(np_ * N_OUT, nc * N_INPUT)
        self._gather_lo = (lo[:, None, :, None] * flat + a_idx * N_INPUT + c_idx).reshape(np_ * N_OUT, nc * N_INPUT)
        # Theta has few distinct blocks CS[hi] - CS[lo] (Toeplitz in the samples: about 2 Np
        # pairs (hi, lo) of the Np Nc): each difference is taken once, then gathered into place.
        pairs, pair_of = np.unique(np.stack((hi.ravel(), lo.ravel()), axis=1), axis=0, return_inverse=True)
        pair_of = pair_of.reshape(np_, nc)
        self._pair_hi, self._pair_lo = pairs[:, 0].copy(), pairs[:, 1].copy()
        self._gather_pair = (pair_of[:, None, :, None] * flat + a_idx * N_INPUT + c_idx).reshape(np_ * N_OUT,
                                                                                                 nc * N_INPUT)
        self._pair_diff = np.empty((pairs.shape[0], N_OUT, N_INPUT))
        self._pair_diff_flat = self._pair_diff.reshape(-1)
        # `output_row`: per pair the row r of [beta, yaw rate, c . (phi_dot, phi)], gathered into
        # (Np, 4 Nc) (sample i and move input 4 j + c from pair_of[i, j])
        self._pair_gen = -1  # the generation `_pair_diff` was taken at
        self._pair_row = np.empty((3, pairs.shape[0], N_INPUT))
        self._pair_tmp = np.empty((pairs.shape[0], N_INPUT))
        self._gather_row = (pair_of[:, :, None] * N_INPUT + np.arange(N_INPUT)[None, None, :]).reshape(np_, nc * N_INPUT)
        self._rows = np.empty((3, np_, nc * N_INPUT))
        self._pw = np.empty((np_ + 1, N_STATE, N_STATE))
        self._pw[0] = np.eye(N_STATE)  # A^0, never overwritten (`_matrix_powers` writes blocks 1..)
        self._cs = np.zeros((np_ + 1, N_OUT, N_INPUT))
        self._gw = np.zeros((np_ + 1, N_OUT, N_STATE))
        self.x0 = np.zeros(N_STATE)
        self.u0 = np.zeros(N_INPUT)
        self.free_const = np.zeros((np_ + 1, N_OUT))
        self.free_z = np.zeros((np_ + 1, N_OUT, N_STATE))
        self.hold = self._cs  # the held-input blocks are CS itself (Theta is gathered from it)
        self.ad = np.eye(N_STATE)
        self.bd = np.zeros((N_STATE, N_INPUT))
        self.w = np.zeros(N_STATE)
        self._theta = None
        self.generation = 0  # counts `build`s: what caches a model's matrices keys them on
        # Every array `build` and `theta` write, and the views they write through, made once:
        # a refresh then runs the same products into the same memory without re-slicing.
        n = N_STATE
        self._pw_plan = _power_plan(self._pw)
        self._pw_head = self._pw[:np_].reshape(np_ * n, n)  # A^0..A^(Np-1) stacked, for Ad^n Bd
        self._m2 = np.empty((np_ * n, N_INPUT))
        self._w_rows = self._pw[:, 1:, :]  # Cy Ad^n
        self._cs_tail, self._gw_tail = self._cs[1:], self._gw[1:]
        # The cumulative sums over the samples, one numpy.cumsum each on all five state rows of
        # Ad^n Bd and Ad^n (rows 1..4 are then copied out); the same running sums the products
        # with the lower-triangular ones gave here (measured: the same bits on 1,620 refreshes of
        # the `hil perf` trajectory), cheaper compiled (controller/_kernels.c `prefix_sums`)
        self._m_flat = self._m2.reshape(np_, n * N_INPUT)
        self._pw_flat = self._pw[:np_].reshape(np_, n * n)
        self._cs_all = np.empty((np_, n * N_INPUT))
        self._gw_all = np.empty((np_, n * n))
        self._cs_all_rows = self._cs_all.reshape(np_, n, N_INPUT)[:, 1:, :]
        self._gw_all_rows = self._gw_all.reshape(np_, n, n)[:, 1:, :]
        self._gw2 = self._gw.reshape(-1, N_STATE)
        self._free_z2 = self.free_z.reshape(-1, N_STATE)
        self._hold2 = self._cs.reshape(-1, N_INPUT)
        self._free_c1 = self.free_const.reshape(-1)
        self._th = np.empty(self._gather_hi.shape)
        self._kernels = controller_kernels()

    def build(self, ad: np.ndarray, bd: np.ndarray, f0: np.ndarray, x0: np.ndarray, u0: np.ndarray) -> None:
        self.ad, self.bd, self.x0, self.u0 = ad, bd, np.array(x0, float), np.array(u0, float)
        self.w = self.dt * f0 - bd @ self.u0
        # The powers Ad^n as `_matrix_powers` computes them, through the views made at construction.
        np.copyto(self._pw[1], ad)
        for src, dst, step in self._pw_plan:
            np.matmul(src, step, out=dst)
        # Ad^n Bd, all n in one 2-D product; CS[n] = sum_(m<n) Cy Ad^m Bd and sum_(m<n) Cy Ad^m,
        # running sums over the samples (numpy.cumsum's, or their compiled twin)
        np.matmul(self._pw_head, bd, out=self._m2)
        if self._kernels is None or not self._kernels.prefix_sums(self._pw, self._m2, self._cs, self._gw, self.free_z):
            np.cumsum(self._m_flat, axis=0, out=self._cs_all)
            np.copyto(self._cs_tail, self._cs_all_rows)
            np.cumsum(self._pw_flat, axis=0, out=self._gw_all)
            np.copyto(self._gw_tail, self._gw_all_rows)
            np.copyto(self.free_z, self._w_rows)
        np.add(self.x0[1:], (self._gw2 @ self.w).reshape(-1, N_OUT), out=self.free_const)
        self._theta = None
        self.generation += 1

    def free(self, z0: np.ndarray) -> np.ndarray:
        """Outputs (Np+1, 4) at samples 0..Np with all inputs zero, from deviation z0 = x - x0."""
        return (self._free_c1 + self._free_z2 @ z0).reshape(-1, N_OUT)

    def held(self, z0: np.ndarray, u: np.ndarray) -> np.ndarray:
        """Outputs (Np+1, 4) with the input u held over the whole horizon."""
        return self.free(z0) + self.held_input_effect(u)

    def held_input_effect(self, u: np.ndarray) -> np.ndarray:
        """Contribution (Np+1, 4) of the input u held over the whole horizon."""
        return (self._hold2 @ u).reshape(-1, N_OUT)

    def theta(self) -> np.ndarray:
        """d(outputs at samples 1..Np) / d(moves): (4 Np, 4 Nc), rows sample-major."""
        if self._theta is None:
            # = flat[hi] - flat[lo]: the distinct differences CS[hi] - CS[lo] once, then placed
            # (into the buffer made at construction; "clip": the indices are in range, and unlike
            # "raise" it writes `out` unbuffered)
            cs = self._cs
            np.subtract(cs.take(self._pair_hi, axis=0), cs.take(self._pair_lo, axis=0), out=self._pair_diff)
            self._theta = self._pair_diff_flat.take(self._gather_pair, out=self._th, mode="clip")
        return self._theta

    def output_row(self, r: int, c_ltr: np.ndarray) -> np.ndarray:
        """A row of Theta the condensed QP uses, (Np, 4 Nc): d(beta) (r = 0), d(yaw rate) (1) or
        d(LTR) (2) at samples 1..Np / d(moves), LTR = c_ltr . [phi_dot, phi]. The same numbers as
        `theta()`'s rows and c_ltr[0] theta_phi_dot + c_ltr[1] theta_phi, combined on the
        distinct blocks before they are gathered (a view of a buffer this model's next row of
        the same r, or the next `build`, overwrites)."""
        d = self._pair_diff
        kernels = self._kernels  # the compiled twin of what follows (controller/_kernels.c), or None
        if self._pair_gen != self.generation:
            if kernels is None or not kernels.pair_differences(self._cs, self._pair_hi, self._pair_lo, d):
                cs = self._cs
                np.subtract(cs.take(self._pair_hi, axis=0), cs.take(self._pair_lo, axis=0), out=d)
            self._pair_gen = self.generation
        src = self._pair_row[r]
        if kernels is not None and kernels.output_row(d, r, c_ltr[0], c_ltr[1], self._gather_row, src, self._rows[r]):
            return self._rows[r]
        if r < 2:
            np.copyto(src, d[:, r])
        else:
            np.multiply(d[:, 2], c_ltr[0], out=src)
            np.multiply(d[:, 3], c_ltr[1], out=self._pair_tmp)
            np.add(src, self._pair_tmp, out=src)
        return src.reshape(-1).take(self._gather_row, out=self._rows[r], mode="clip")


@dataclass(frozen=True)
class QPSettings:
    eps_abs: float = 1e-3
    eps_rel: float = 1e-3
    max_iter: int = 200
    rho: float = 0.1
    check_termination: int = 5
    adaptive_rho_interval: int = 25
    alpha: float = 1.6
    # OSQP 1.x also stops on the duality gap; off = the residual test of OSQP 0.6. Measured on the
    # `hil perf` trajectory: no effect on the condensed QP, the sparse one otherwise stalls at
    # max_iter with residuals 1e-5.
    check_dualgap: bool = False

    def __post_init__(self) -> None:
        for name in ("max_iter", "check_termination", "adaptive_rho_interval"):
            value = getattr(self, name)
            if not (isinstance(value, int) and value >= 1):
                raise ValueError(f"controller config: solver {name} must be a positive integer, not {value!r}")
        for name in ("eps_abs", "eps_rel", "rho", "alpha"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0):
                raise ValueError(f"controller config: solver {name} must be a non-negative number, not {value!r}")


@dataclass
class QPResult:
    u0: np.ndarray  # first move, N (FL, FR, RL, RR)
    slack: float
    status: str  # "solved", "inaccurate", "max_iter", or the failure name
    ok: bool
    iterations: int
    ltr_pred: np.ndarray  # LTR at samples 1..Np for the optimal moves


class _CscBuilder:
    """Column-by-column CSC pattern with constant entries and entries taken from a data vector."""

    def __init__(self, n_rows: int, n_cols: int):
        self.n_rows, self.n_cols = n_rows, n_cols
        self.cols: list[list[tuple[int, float, int]]] = [[] for _ in range(n_cols)]

    def add(self, row: int, col: int, value: float = 0.0, source: int = -1) -> None:
        self.cols[col].append((row, value, source))

    def build(self):
        indptr = [0]
        indices, data, dyn_pos, dyn_src = [], [], [], []
        for col in self.cols:
            col.sort(key=lambda t: t[0])
            for row, value, source in col:
                if source >= 0:
                    dyn_pos.append(len(data))
                    dyn_src.append(source)
                indices.append(row)
                data.append(value)
            indptr.append(len(indices))
        mat = sp.csc_matrix(
            (np.array(data, float), np.array(indices, np.int64), np.array(indptr, np.int64)),
            shape=(self.n_rows, self.n_cols),
        )
        return mat, np.array(data, float), np.array(dyn_pos, np.int64), np.array(dyn_src, np.int64)


def _osqp_setup(p, q, a, l, u, settings: QPSettings) -> osqp.OSQP:
    solver = osqp.OSQP()
    solver.setup(
        p,
        q,
        a,
        l,
        u,
        verbose=False,
        warm_starting=True,
        polishing=False,
        eps_abs=settings.eps_abs,
        eps_rel=settings.eps_rel,
        max_iter=settings.max_iter,
        rho=settings.rho,
        alpha=settings.alpha,
        check_termination=settings.check_termination,
        adaptive_rho=1,  # iteration-based adaptation: deterministic (the time-based mode is not)
        adaptive_rho_interval=settings.adaptive_rho_interval,
        scaling=10,
        check_dualgap=settings.check_dualgap,
    )
    return solver


class _QPBase:
    """Common parts: bounds layout, cost weights, solve and status handling."""


    def _update_and_solve(self, q: np.ndarray):
        """Vectors every step, matrix values only when a refresh or a mode change left them pending."""
        kwargs = {"q": q, "l": self.l, "u": self.u}
        if self._pending_p is not None:
            kwargs["Px"] = self._pending_p
            self._pending_p = None
        if self._pending_a is not None:
            kwargs["Ax"] = self._pending_a
            self._pending_a = None
        self._update(**kwargs)
        return self._solve()
    def __init__(self, blocking: Blocking, ltr_row: np.ndarray, settings: QPSettings, ltr_every: int = 1):
        self.w_null = 0.0  # regularisation of the no-yaw-moment force directions, per N^2
        # Input weight of each move relative to W_Fx (`set_move_weights`): ones = the paper's sum
        # over the moves.
        self.move_weight = np.ones(blocking.nc)
        self.blocking = blocking
        self.settings = settings
        self.nc, self.np_ = blocking.nc, blocking.np_
        self.nu = N_INPUT * self.nc
        # The soft LTR bound is imposed at samples ltr_every, 2 ltr_every, ..., Np (0-based index
        # into the samples 1..Np), always including the last one.
        self.ltr_samples = np.arange(self.np_ - 1, -1, -ltr_every)[::-1].copy()
        self.n_ltr = self.ltr_samples.size
        self.c_ltr = np.array([ltr_row[3], ltr_row[4]])  # LTR = c . [phi_dot, phi]
        self.solver: osqp.OSQP | None = None
        self._ext_cache = None  # (solver, update extension, solve extension): `_extension`
        self._kernels = controller_kernels()  # the compiled element-wise parts (controller/_kernels.c), or None
        self._bound_views = None  # (l, u, views into them): `set_bounds`
        self._fail_next = False  # test hook: force one solver failure

    # Rows of the input part, identical in both formulations:
    # [box (nu) | rate (4 (nc-1)) | LTR upper (Np) | LTR lower (Np) | slack (1)] after `row0`.
    def _add_input_rows(self, b: _CscBuilder, row0: int, col0: int, col_s: int) -> None:
        nu = self.nu
        for k in range(nu):
            j, wh = divmod(k, N_INPUT)
            b.add(row0 + k, col0 + k, 1.0)
            if j >= 1:
                b.add(row0 + nu + N_INPUT * (j - 1) + wh, col0 + k, 1.0)
            if j <= self.nc - 2:
                b.add(row0 + nu + N_INPUT * j + wh, col0 + k, -1.0)
        r_hi = row0 + nu + N_INPUT * (self.nc - 1)
        r_lo = r_hi + self.n_ltr
        for i in range(self.n_ltr):
            b.add(r_hi + i, col_s, -1.0)
            b.add(r_lo + i, col_s, 1.0)
        b.add(r_lo + self.n_ltr, col_s, 1.0)
        self._r_box, self._r_hi, self._r_lo = row0, r_hi, r_lo

    def set_move_weights(self, weights) -> None:
        """Scale the input term of each move (eq. 23's W_Fx sum): the controller weighs a move by
        the time it is held, so the cost is the same time integral at every period (set before
        `initialize`; takes effect at the next `set_cost`)."""
        w = np.asarray(weights, dtype=float)
        if w.shape != (self.nc,) or not np.all(np.isfinite(w)) or np.any(w <= 0):
            raise ValueError(f"move weights: {self.nc} positive numbers, not {weights!r}")
        self.move_weight = w.copy()

    def _bounds_arrays(self, m: int) -> None:
        self.l = np.full(m, -np.inf)
        self.u = np.full(m, np.inf)
        self._l_c = np.empty(m)
        self._u_c = np.empty(m)
        self.l[-1], self.u[-1] = 0.0, np.inf  # slack >= 0

    def set_bounds(self, lo: np.ndarray, hi: np.ndarray, lo0: np.ndarray, hi0: np.ndarray, du_max: float) -> None:
        """Input box per wheel for all moves (N), the first move's box (box and rate window, N),
        and the per-move rate bound between moves (N)."""
        s = 1.0 / FORCE_SCALE
        views = self._bound_views
        if views is None or views[0] is not self.l or views[1] is not self.u:
            nu, rb, l, u = self.nu, self._r_box, self.l, self.u
            views = (l, u, l[rb : rb + nu].reshape(self.nc, N_INPUT), u[rb : rb + nu].reshape(self.nc, N_INPUT),
                     l[rb : rb + N_INPUT], u[rb : rb + N_INPUT], l[rb + nu : self._r_hi], u[rb + nu : self._r_hi])
            self._bound_views = views
        _, _, l_box, u_box, l_first, u_first, l_rate, u_rate = views
        l_box[:] = lo * s
        u_box[:] = hi * s
        l_first[:] = lo0 * s
        u_first[:] = hi0 * s
        l_rate[:] = -du_max * s
        u_rate[:] = du_max * s

    def input_bounds(self, limits, u_prev: np.ndarray, r0: float, du_max: float):
        """The input rows of the bounds from the wheel force limits (N, four; the box -limits ..
        limits), the previous move u_prev (N) and the rate limit per controller period r0 and
        per move du_max (N): `set_bounds` with the first move's window u_prev within the box
        +- r0. Returns (lo0, hi0, prev) of that window (N). Compiled where
        controller/_kernels.c is built (the same doubles)."""
        kernels = self._kernels
        if kernels is not None:
            lo0, hi0, prev = np.empty(N_INPUT), np.empty(N_INPUT), np.empty(N_INPUT)
            if kernels.input_bounds(limits, u_prev, r0, du_max, 1.0 / FORCE_SCALE, self.l, self.u, self._r_box,
                                    self.nu, self._r_hi, lo0, hi0, prev):
                return lo0, hi0, prev
        lo = -np.array(limits)
        hi = np.array(limits)
        prev = np.minimum(np.maximum(u_prev, lo), hi)
        lo0 = np.maximum(lo, prev - r0)
        hi0 = np.minimum(hi, prev + r0)
        self.set_bounds(lo, hi, lo0, hi0, du_max)
        return lo0, hi0, prev

    def set_ltr_bounds(self, ltr_free: np.ndarray, ltr_max: float) -> None:
        """`ltr_free`: LTR at the constrained samples without the moves' contribution."""
        self.u[self._r_hi : self._r_lo] = ltr_max - ltr_free
        self.l[self._r_lo : self._r_lo + self.n_ltr] = -ltr_max - ltr_free

    def _update(self, **kwargs) -> None:
        """solver.update(...) through the extension object when available (the wrapper's
        clipping of l/u to +-OSQP_INFTY is done once here, in place)."""
        ext = self._extension()[0]
        if ext is None:
            self.solver.update(**kwargs)
            return
        # = np.clip(x, -INF, INF), as two ufunc calls (np.clip's Python layers cost more here)
        if self._kernels is None or not self._kernels.clip_bounds(self.l, self.u, self._l_c, self._u_c, _INF):
            np.minimum(np.maximum(self.l, -_INF, out=self._l_c), _INF, out=self._l_c)
            np.minimum(np.maximum(self.u, -_INF, out=self._u_c), _INF, out=self._u_c)
        ext.update_data_vec(q=kwargs["q"], l=self._l_c, u=self._u_c)
        if "Px" in kwargs or "Ax" in kwargs:
            ext.update_data_mat(P_x=kwargs.get("Px"), P_i=None, A_x=kwargs.get("Ax"), A_i=None)

    def _extension(self):
        """(extension for the data updates or None, extension for solve/solution or None) of the
        current solver, looked up once per solver object rather than at every step."""
        solver = self.solver
        cached = self._ext_cache
        if cached is None or cached[0] is not solver:
            ext = getattr(solver, "_solver", None)
            cached = (solver, ext if hasattr(ext, "update_data_vec") else None,
                      ext if hasattr(ext, "solution") else None)
            self._ext_cache = cached
        return cached[1], cached[2]

    def _solve(self):
        """Solve; returns (x or None, status name, iterations). The extension object is called
        directly when available: the public `solve()` builds a namespace of every info field on
        each call, which costs more than a warm-started solve of this size."""
        if self._fail_next:
            self._fail_next = False
            return None, "forced_failure", 0
        ext = self._extension()[1]
        try:
            if ext is not None:
                ext.solve()
                info = ext.info
                status_val, iters, x = info.status_val, int(info.iter), ext.solution.x
                name = info.status
            else:
                res = self.solver.solve(raise_error=False)
                status_val, iters, x, name = res.info.status_val, int(res.info.iter), res.x, res.info.status
        except Exception as exc:  # noqa: BLE001  (a solver exception is a counted fallback)
            return None, f"exception:{type(exc).__name__}", 0
        status = _OSQP_OK.get(status_val)
        if status is None:
            return None, str(name), iters
        if x is None or not np.logical_and.reduce(np.isfinite(x)):  # = .all(), without its Python layer
            return None, "non_finite_solution", iters
        return np.array(x, dtype=float), status, iters

    def initialize(self, pred: "Prediction", weights, angle_scale: float, slack_weight: float,
                   slack_linear: float, lo: np.ndarray, hi: np.ndarray, du_max: float) -> None:
        """Set up OSQP once, with the matrices of a representative operating point: OSQP computes
        its (Ruiz) scaling at setup and keeps it for every later update, so the setup data should
        look like the data it will solve (not the zero placeholders of the pattern)."""
        self.set_model(pred)
        self.set_cost(weights, angle_scale, slack_weight, slack_linear)
        p_mat, a_mat = self._p_mat.copy(), self._a_mat.copy()
        p_mat.data[:] = self._pending_p
        a_mat.data[:] = self._pending_a
        self._pending_p = self._pending_a = None
        self.set_bounds(lo, hi, lo, hi, du_max)
        self.l[self._r_hi : self._r_lo] = -np.inf
        self.u[self._r_hi : self._r_lo] = 1.0
        self.l[self._r_lo : self._r_lo + self.n_ltr] = -1.0
        self.u[self._r_lo : self._r_lo + self.n_ltr] = np.inf
        self.solver = _osqp_setup(p_mat, self.q, a_mat, np.clip(self.l, -_INF, _INF), np.clip(self.u, -_INF, _INF),
                                  self.settings)

    def force_failure(self) -> None:
        """Make the next solve report a failure (for testing the fallback path)."""
        self._fail_next = True

    def reset_warm_start(self) -> None:
        if self.solver is not None:
            self.solver.warm_start(x=np.zeros(self.solver.n), y=np.zeros(self.solver.m))

    def warm_start_moves(self, u: np.ndarray) -> None:
        """Warm start from all moves equal to u (N), zero slack, and the duals of an inactive LTR
        bound: zero except the slack's bound s >= 0, whose multiplier is then -rho_l (stationarity
        in s: rho_l + y_s = 0). Used when the previous step did not solve the QP, so OSQP's own
        warm start (its last solution) is stale. (The formulations' states start at zero.)"""
        x = np.zeros(self.solver.n)
        x[self._u_col0 : self._u_col0 + self.nu].reshape(self.nc, N_INPUT)[:] = u / FORCE_SCALE
        y = np.zeros(self.solver.m)
        y[-1] = -self._slack_linear
        self.solver.warm_start(x=x, y=y)


def _cost_matrix(w_beta: float, w_yaw: float, w_ltr: float, c_ltr: np.ndarray, angle_scale: float) -> np.ndarray:
    """lambda_y of eq. 23 on the output rows [beta, yaw_rate, phi_dot, phi]: beta and yaw rate
    errors expressed in `angle_scale` units (1 for rad, 180/pi for deg), LTR = c . [phi_dot, phi]."""
    q = np.zeros((N_OUT, N_OUT))
    q[0, 0] = w_beta * angle_scale**2
    q[1, 1] = w_yaw * angle_scale**2
    q[2:, 2:] = w_ltr * np.outer(c_ltr, c_ltr)
    return q


class CondensedQP(_QPBase):
    """States eliminated: variables [moves (kN), slack]; the LTR rows are dense in the moves."""

    formulation = "condensed"

    def __init__(self, blocking: Blocking, ltr_row: np.ndarray, settings: QPSettings, ltr_every: int = 1):
        super().__init__(blocking, ltr_row, settings, ltr_every)
        nu, np_ = self.nu, self.np_
        self.n = nu + 1
        m = nu + N_INPUT * (self.nc - 1) + 2 * self.n_ltr + 1
        b = _CscBuilder(m, self.n)
        self._add_input_rows(b, 0, 0, nu)
        self._u_col0 = 0
        # LTR rows: sample i (1..Np) depends on move j only if i > start_j (causality).
        src = 0
        self._ltr_src_rows, self._ltr_src_cols = [], []
        for k in range(nu):
            j = k // N_INPUT
            for row, i in enumerate(self.ltr_samples):
                if i + 1 > blocking.starts[j]:
                    for r0 in (self._r_hi, self._r_lo):
                        b.add(r0 + row, k, 0.0, src)
                        self._ltr_src_rows.append(row)
                        self._ltr_src_cols.append(k)
                        src += 1
        self._ltr_src_rows = np.array(self._ltr_src_rows)
        self._ltr_src_cols = np.array(self._ltr_src_cols)
        a_mat, self._a_data, self._a_pos, self._a_src = b.build()
        # The A values at _a_pos straight from the (Np, nu) LTR rows of all samples: one gather
        # (sample ltr_samples[row], move variable col) instead of three.
        self._a_gather = (self.ltr_samples[self._ltr_src_rows] * nu + self._ltr_src_cols)[self._a_src]
        # P: dense upper triangle over the moves, plus the slack diagonal.
        rows, cols = np.triu_indices(nu)
        order = np.lexsort((rows, cols))  # column-major, rows ascending
        self._p_rows, self._p_cols = rows[order], cols[order]
        self._p_flat = self._p_rows * nu + self._p_cols  # into h (nu, nu) flattened
        p_rows = np.concatenate((self._p_rows, [nu]))
        p_cols = np.concatenate((self._p_cols, [nu]))
        p_mat = sp.csc_matrix((np.ones(p_rows.size), (p_rows, p_cols)), shape=(self.n, self.n))
        p_mat.sort_indices()
        p_mat.data[:] = np.where(p_mat.indices == np.repeat(np.arange(self.n), np.diff(p_mat.indptr)), 1.0, 0.0)
        self._bounds_arrays(m)
        self.q = np.zeros(self.n)
        self._p_mat, self._a_mat = p_mat, a_mat
        self._pending_p = None
        self._pending_a = None
        self._r_diag = 0.0
        self._r_mat = np.zeros((N_INPUT, N_INPUT))
        self._r_mat_key = None  # (W_Fx, w_null) that `_r_mat` was made from
        self.w_null = 0.0  # per N^2, condensed formulation only (ControllerConfig.w_fx_null)
        self._mw_cache = None  # (move weights, diagonal terms, null-space blocks): _move_weight_terms
        # Buffers `set_model` and `set_cost` write at every refresh (the OSQP wrapper copies the
        # matrix values it is given, so the pending values can live in the same arrays).
        self._ltr_a = np.empty((np_, nu))
        self._theta_l_all = self._ltr_a  # LTR rows (kN) of all samples 1..Np
        self._ax = self._a_data.copy()  # A's values: the constant entries stay, the LTR ones are rewritten
        # Rows of Theta for beta, yaw rate, LTR (Prediction.output_row) of the model `set_model`
        # was given (the LTR row at once, the others when a cost first weighs them), and
        # rows[r]^T rows[r] (nu, nu), likewise
        self._pred, self._pred_gen = None, -1
        self._rows = [None, None, None]
        self._grams = [None, None, None]
        self._gram_buf = np.empty((3, nu, nu))
        self._h = np.empty((nu, nu))
        self._h_tmp = np.empty((nu, nu))
        self._h_flat = self._h.reshape(-1)
        self._px = np.empty(self._p_rows.size + 1)
        self._px_head = self._px[:-1]
        # The gradient's rows, S q_r rows[r] (kN, the output weights q_r of the cost), stacked
        # (3 Np, nu), and the errors they multiply in `solve` (beta, yaw rate - omega_d, LTR)
        self._g_rows = np.zeros((3 * np_, nu))
        self._g_rows3 = self._g_rows.reshape(3, np_, nu)
        self._err = np.empty((3, np_))
        self._err_flat = self._err.reshape(-1)

    def set_model(self, pred: Prediction) -> None:
        """New linearisation: the LTR rows of A change (values only)."""
        ltr_rows = pred.output_row(2, self.c_ltr)
        lt = self._ltr_a
        kernels = self._kernels  # the compiled twin of the next two statements, or None
        if kernels is None or not kernels.place_scaled(ltr_rows, FORCE_SCALE, lt, self._a_gather, self._a_pos, self._ax):
            np.multiply(ltr_rows, FORCE_SCALE, out=lt)  # the LTR rows in kN
            # values in source order (the order the entries were added), placed by their CSC position
            self._ax[self._a_pos] = lt.take(self._a_gather)
        self._pending_a = self._ax
        self._pred, self._pred_gen = pred, pred.generation
        self._rows = [None, None, ltr_rows]
        self._grams = [None, None, None]

    def _row(self, r: int) -> np.ndarray:
        """Row r of Theta of the model of the last `set_model` (gathered on first use)."""
        rows = self._rows[r]
        if rows is None:
            if self._pred.generation != self._pred_gen:
                raise RuntimeError("condensed QP: the prediction was rebuilt after set_model (call set_model)")
            rows = self._rows[r] = self._pred.output_row(r, self.c_ltr)
        return rows

    def _gram(self, r: int) -> np.ndarray:
        """rows[r]^T rows[r]: Theta^T Q Theta is sum_r q_r rows[r]^T rows[r], since lambda_y of
        eq. 23 weighs beta and the yaw rate alone and the LTR as w_LTR (c . [phi_dot, phi])^2
        (`_cost_matrix`); each product is made once per model, when a cost first needs it."""
        g = self._grams[r]
        if g is None:
            a = self._row(r)
            g = self._grams[r] = np.matmul(a.T, a, out=self._gram_buf[r])
        return g

    def set_cost(self, weights, angle_scale: float, slack_weight: float, slack_linear: float) -> None:
        """New weights or a new model: P changes (values only)."""
        # the output weights of eq. 23 on beta, the yaw rate and the LTR (`_cost_matrix`'s terms)
        q_rows = (weights.w_beta * angle_scale**2, weights.w_yaw_rate * angle_scale**2, weights.w_ltr)
        s2 = FORCE_SCALE * FORCE_SCALE
        h, terms = self._h, []
        for r, q_r in enumerate(q_rows):
            if q_r == 0.0:
                self._g_rows3[r] = 0.0
                continue
            np.multiply(self._row(r), FORCE_SCALE * q_r, out=self._g_rows3[r])
            terms.append((self._gram(r), q_r))
        diag, null_blocks = self._move_weight_terms()
        kernels = self._kernels  # the compiled twin of what follows (controller/_kernels.c), or None
        if kernels is None or not kernels.hessian_values(h, tuple(terms), diag[2], weights.w_fx, null_blocks, self.w_null,
                                                     self._p_flat, 2.0 * s2, self._px_head):
            for i, (gram, q_r) in enumerate(terms):
                if i == 0:
                    np.multiply(gram, q_r, out=h)
                else:
                    h += np.multiply(gram, q_r, out=self._h_tmp)
            if not terms:
                h[:] = 0.0
            h[diag[0], diag[1]] += weights.w_fx * diag[2]
            if self.w_null:
                h += self.w_null * null_blocks
            np.multiply(self._h_flat.take(self._p_flat), 2.0 * s2, out=self._px_head)  # = h[p_rows, p_cols]
        px = self._px
        px[-1] = 2.0 * slack_weight
        self._pending_p = px
        self._r_diag = weights.w_fx * FORCE_SCALE
        key = (weights.w_fx, self.w_null)
        if self._r_mat_key != key:
            self._r_mat = (weights.w_fx * _EYE_INPUT + self.w_null * NO_MOMENT_PROJECTOR) * FORCE_SCALE
            self._r_mat_key = key
        self._slack_linear = slack_linear

    def _move_weight_terms(self):
        """What the input terms of P take from the move weights alone, worked out once per set of
        weights (they change only with `set_move_weights`, not with the model or the mode): the
        diagonal's indices and per-variable weights, and diag(move weights) kron the no-moment
        projector. The cost weights (W_Fx, w_null) multiply these at every `set_cost`."""
        mw = self.move_weight
        key = mw.tobytes()  # by value: robust to the weights being changed in place
        cached = self._mw_cache
        if cached is None or cached[0] != key:
            rows, cols = np.diag_indices(self.nu)
            cached = (key, (rows, cols, np.repeat(mw, N_INPUT)), np.kron(np.diag(mw), NO_MOMENT_PROJECTOR))
            self._mw_cache = cached
        return cached[1], cached[2]

    def solve(self, pred: Prediction, z0: np.ndarray, free: np.ndarray, yaw_rate_ref: float, u_ref: np.ndarray,
              ltr_max: float) -> QPResult:
        """`free`: outputs (Np+1, 4) with zero input (Prediction.free(z0)); `u_ref` in N."""
        err = self._err
        kernels = self._kernels  # the compiled twins of the element-wise parts (controller/_kernels.c), or None
        if kernels is None or not kernels.qp_errors(free, self.c_ltr[0], self.c_ltr[1], yaw_rate_ref,
                                                    self.ltr_samples, ltr_max, err, self.l, self.u, self._r_hi,
                                                    self._r_lo):
            y = free[1:]
            np.add(np.multiply(y[:, 2], self.c_ltr[0], out=err[2]), y[:, 3] * self.c_ltr[1], out=err[2])
            self.set_ltr_bounds(err[2][self.ltr_samples], ltr_max)
            err[0] = y[:, 0]
            np.subtract(y[:, 1], yaw_rate_ref, out=err[1])
        ltr_free_all = err[2]
        q = self.q
        qu = q[: self.nu]
        np.matmul(self._g_rows.T, self._err_flat, out=qu)  # S Theta^T Q (y - y_d)
        ur = u_ref @ self._r_mat
        if kernels is None or not kernels.qp_gradient(qu, self.move_weight, ur, self._slack_linear, q):
            # = np.outer(move_weight, u_ref @ R), written as its broadcast (what np.outer computes)
            qu.reshape(self.nc, N_INPUT)[:] -= self.move_weight[:, None] * ur[None, :]
            qu *= 2.0
            q[self.nu] = self._slack_linear
        x, status, iters = self._update_and_solve(q)
        if x is None:
            return QPResult(np.full(N_INPUT, np.nan), math.nan, status, False, iters, ltr_free_all.copy())
        u0 = x[:N_INPUT] * FORCE_SCALE
        ltr = ltr_free_all + self._theta_l_all @ x[: self.nu]
        return QPResult(u0, float(x[self.nu]), status, True, iters, ltr)


class SparseQP(_QPBase):
    """States kept: variables [z_1..z_Np, moves (kN), slack], dynamics as equality rows."""

    formulation = "sparse"

    def __init__(self, blocking: Blocking, ltr_row: np.ndarray, settings: QPSettings, ltr_every: int = 1):
        super().__init__(blocking, ltr_row, settings, ltr_every)
        nu, np_ = self.nu, self.np_
        nz = N_STATE * np_
        self.nz = nz
        self.n = nz + nu + 1
        n_eq = nz
        m = n_eq + nu + N_INPUT * (self.nc - 1) + 2 * self.n_ltr + 1
        b = _CscBuilder(m, self.n)
        # Equality rows: z_{i+1} - Ad z_i - S Bd u_{j(i)} = w (+ Ad z0 for i = 0).
        # Dynamic sources: Ad entries 0..24 (negated), Bd entries 25..44 (negated, scaled).
        for i in range(np_):
            for r in range(N_STATE):
                b.add(N_STATE * i + r, N_STATE * i + r, 1.0)  # z_{i+1} (column block i)
            if i >= 1:
                for r in range(N_STATE):
                    for c in range(N_STATE):
                        b.add(N_STATE * i + r, N_STATE * (i - 1) + c, 0.0, r * N_STATE + c)
            j = blocking.move_of_sample[i]
            for r in range(N_STATE):
                for c in range(N_INPUT):
                    b.add(N_STATE * i + r, nz + N_INPUT * j + c, 0.0, 25 + r * N_INPUT + c)
        self._add_input_rows(b, n_eq, nz, nz + nu)
        self._u_col0 = nz
        for row, i in enumerate(self.ltr_samples):
            for r0 in (self._r_hi, self._r_lo):
                b.add(r0 + row, N_STATE * i + 3, self.c_ltr[0])
                b.add(r0 + row, N_STATE * i + 4, self.c_ltr[1])
        a_mat, self._a_data, self._a_pos, self._a_src = b.build()
        # P: per sample the 4x4 upper block on [beta, yaw_rate, phi_dot, phi] (values from the
        # weights), the moves' diagonal and the slack.
        pb = _CscBuilder(self.n, self.n)
        for i in range(np_):
            base = N_STATE * i
            for c in range(1, N_STATE):
                for r in range(1, c + 1):
                    pb.add(base + r, base + c, 0.0, (r - 1) * N_OUT + (c - 1))
        for k in range(nu):
            pb.add(nz + k, nz + k, 1.0, 18 + k // N_INPUT)  # W_Fx times the move's weight
        pb.add(self.n - 1, self.n - 1, 1.0, 17)
        p_mat, self._p_data, self._p_pos, self._p_src = pb.build()
        p_mat.data[:] = np.where(p_mat.indices == np.repeat(np.arange(self.n), np.diff(p_mat.indptr)), 1.0, 0.0)
        self._bounds_arrays(m)
        self.n_eq = n_eq
        self.q = np.zeros(self.n)
        self._p_mat, self._a_mat = p_mat, a_mat
        self._pending_p = None
        self._pending_a = None

    def set_model(self, pred: Prediction) -> None:
        src = np.concatenate((-pred.ad.reshape(-1), -FORCE_SCALE * pred.bd.reshape(-1)))
        ax = self._a_data.copy()
        ax[self._a_pos] = src[self._a_src]
        self._pending_a = ax

    def set_cost(self, weights, angle_scale: float, slack_weight: float, slack_linear: float) -> None:
        q_out = _cost_matrix(weights.w_beta, weights.w_yaw_rate, weights.w_ltr, self.c_ltr, angle_scale)
        self._q_out = q_out
        w_move = 2.0 * weights.w_fx * FORCE_SCALE**2
        src = np.concatenate((2.0 * q_out.reshape(-1), [w_move, 2.0 * slack_weight], w_move * self.move_weight))
        px = self._p_data.copy()
        px[self._p_pos] = src[self._p_src]
        self._pending_p = px
        self._r_diag = weights.w_fx * FORCE_SCALE
        self._slack_linear = slack_linear

    def solve(self, pred: Prediction, z0: np.ndarray, free: np.ndarray, yaw_rate_ref: float, u_ref: np.ndarray,
              ltr_max: float) -> QPResult:
        """`z0`: deviation of the current state from the linearisation point (`free` unused)."""
        nz, np_ = self.nz, self.np_
        x0_out = pred.x0[list(OUT_STATES)]
        ltr0 = self.c_ltr[0] * pred.x0[3] + self.c_ltr[1] * pred.x0[4]
        self.set_ltr_bounds(np.full(self.n_ltr, ltr0), ltr_max)
        rhs = np.tile(pred.w, np_)
        rhs[:N_STATE] += pred.ad @ z0
        self.l[:nz] = rhs
        self.u[:nz] = rhs
        err = x0_out - np.array([0.0, yaw_rate_ref, 0.0, 0.0])
        gz = 2.0 * self._q_out @ err  # gradient of the output cost per sample on [beta, r, p, phi]
        q = self.q
        q[:nz] = 0.0
        qz = q[:nz].reshape(np_, N_STATE)
        qz[:, 1:] = gz
        q[nz : nz + self.nu] = -2.0 * self._r_diag * np.outer(self.move_weight, u_ref).reshape(-1)
        q[-1] = self._slack_linear
        x, status, iters = self._update_and_solve(q)
        if x is None:
            return QPResult(np.full(N_INPUT, np.nan), math.nan, status, False, iters, np.full(np_, np.nan))
        z = x[:nz].reshape(np_, N_STATE)
        ltr = ltr0 + z[:, 3] * self.c_ltr[0] + z[:, 4] * self.c_ltr[1]  # all samples 1..Np
        return QPResult(x[nz : nz + N_INPUT] * FORCE_SCALE, float(x[-1]), status, True, iters, ltr)
