"""`hil phase-plane`: regenerate the paper's stability regions (Sections 2.2-2.3, 3.2-3.3).

Prints our Table 3 beside the paper's, the eq.-14 fits, the static rollover point (eqs. 8-9) and
the roll rhombus (eq. 15); `--plot DIR` writes the portraits as PNG (matplotlib, imported only
then), `--json FILE` the numbers, `--write-params FILE` a `controller.params.StabilityParams` JSON
the controller loads with `StabilityParams.from_json`. The analysis is `sim_ecu.phase_plane`.
"""

from __future__ import annotations

import math
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from controller.params import DEFAULT, G, StabilityParams
from hil.errors import HilError, write_json
from sim_ecu import phase_plane as pp
from hil.validate import flag, ranged
from hil.cli._files import declare_files

NAME = "phase-plane"
HELP = "regenerate the yaw/roll phase-plane stability regions (Table 3, eq. 14, rhombus)"

GRIDS = {
    "small": pp.YawSettings(n_beta=41, n_omega=31, n_bisect=10, n_fit=21),
    "normal": pp.YawSettings(),
    "fine": pp.YawSettings(n_beta=161, n_omega=121, n_bisect=14, n_fit=81),
}
ROLL_GRIDS = {
    "small": pp.RollSettings(n_axis=61, n_refine=2),
    "normal": pp.RollSettings(),
    "fine": pp.RollSettings(dt=0.0025, n_axis=481, n_refine=4),
}
PORTRAIT_ROLL_GRID = {"small": 41, "normal": 81, "fine": 161}  # points per axis of Figures 10-11
# Section 3.2's Figures 6 and 7: speeds at mu 0.8, delta_f 0; steering angles at 80 km/h, mu 0.8.
SENS_SPEEDS_KMH = (40.0, 60.0, 80.0, 100.0)
SENS_STEER_DEG = (-4.0, -2.0, 0.0, 2.0)
FIG8_MUS = (0.2, 0.4, 0.6, 0.8)
ROLL_SWEEP = (0.0, 0.25, 0.5, 0.75, 0.8, 0.85, 0.9, 0.95, 1.0)  # fractions of ay_crit


def add_subparser(subparsers) -> None:
    p = subparsers.add_parser(NAME, help=HELP, description=__doc__.split("\n\n")[0])
    p.add_argument("--speed", "--vx-kmh", dest="vx_kmh", type=ranged("speed_kmh"), default=80.0, metavar="KMH",
                   help="speed of Table 3, km/h (default 80; --vx-kmh is the older spelling)")
    p.add_argument("--delta-deg", type=flag(-45.0, 45.0, "deg"), default=0.0, help="front wheel angle of Table 3, deg (default 0)")
    p.add_argument("--mu", default="0.1,0.2,0.3,0.4,0.5,0.6,0.7,0.8,0.9,1.0",
                   help="comma-separated road frictions of Table 3 (default 0.1..1.0)")
    p.add_argument("--grid", choices=sorted(GRIDS), default="normal",
                   help="grid/integration resolution (small: fast check, fine: convergence check)")
    p.add_argument("--roll-ay-g", type=flag(0.0, 2.0, "g", lo_open=True), default=None,
                   help="lateral acceleration of the rhombus, g (default: the static critical one, as the paper)")
    p.add_argument("--sensitivity", action="store_true",
                   help="also fit k1, c1 at 40-100 km/h and delta_f -4..2 deg (mu 0.8), Figures 6-7")
    p.add_argument("--portrait-mu", type=ranged("mu"), default=0.8, help="friction of Figures 2, 3 and 9 (default 0.8)")
    p.add_argument("--plot", metavar="DIR", help="write the figures as PNG into DIR (needs matplotlib)")
    p.add_argument("--json", metavar="FILE", help="write the table, fit and roll figures as JSON (- for standard output)")
    p.add_argument("--write-params", metavar="FILE",
                   help="write the fitted StabilityParams JSON (load with StabilityParams.from_json)")
    p.set_defaults(func=run)
    declare_files(p, inputs={}, outputs={"json": "--json", "write_params": "--write-params"}, dirs={"plot": "--plot"})


def _parse_mus(text: str) -> list[float]:
    try:
        mus = [float(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise HilError(f"--mu: not a comma-separated list of numbers: {text!r}") from None
    if len(mus) < 3:
        raise HilError("--mu: need at least three frictions for the quadratic fit of eq. 14")
    if any(not (0.05 <= m <= 1.5) for m in mus):
        raise HilError("--mu: each friction must lie in [0.05, 1.5]")
    if len(set(mus)) != len(mus):
        raise HilError("--mu: duplicate friction values")
    return mus


def _validate(args) -> None:
    if not (5.0 <= args.vx_kmh <= 250.0):
        raise HilError("--speed must lie in [5, 250] km/h")
    if abs(args.delta_deg) > 10.0:
        raise HilError("--delta-deg must lie in [-10, 10]")
    if not (0.05 <= args.portrait_mu <= 1.5):
        raise HilError("--portrait-mu must lie in [0.05, 1.5]")
    if args.roll_ay_g is not None and not (0.0 <= args.roll_ay_g <= 3.0):
        raise HilError("--roll-ay-g must lie in [0, 3]")
    if args.write_params is not None and Path(args.write_params).suffix.lower() != ".json":
        # what `hil run --stability-params` reads back: a .json file
        raise HilError(f"--write-params {args.write_params}: the parameters are JSON, which `hil run "
                       "--stability-params` reads from a *.json file; name it *.json")


@dataclass
class Result:
    table: pp.YawTable
    t_table: float
    ay_crit: float
    phi_static: float
    ix1: float
    design_ay: float
    design: pp.Rhombus
    sweep: list[pp.Rhombus]
    ay_step: float
    t_roll: float
    eq_check: float  # max |root - RK4 steady state| over the conditions, rad or rad/s
    sens_speed: list[pp.DoubleLine] = field(default_factory=list)
    sens_steer: list[pp.DoubleLine] = field(default_factory=list)
    t_sens: float = 0.0


def analyse(args) -> Result:
    vehicle, tyre = DEFAULT.vehicle, DEFAULT.tyre
    mus = _parse_mus(args.mu)
    ys, rs = GRIDS[args.grid], ROLL_GRIDS[args.grid]
    vx, delta = args.vx_kmh / 3.6, math.radians(args.delta_deg)
    from hil.progress import Progress

    stages = 4 + (1 if args.sensitivity or args.plot else 0)
    with Progress(stages, "phase plane: Table 3 (double lines)") as bar:
        return _analyse(args, mus, ys, rs, vx, delta, vehicle, tyre, bar)


def _analyse(args, mus, ys, rs, vx, delta, vehicle, tyre, bar) -> Result:
    try:
        t0 = time.perf_counter()
        table = pp.table3(mus, vx, delta, vehicle, tyre, ys)
        bar.advance()
        bar.describe("phase plane: equilibria check")
        t_table = time.perf_counter() - t0
        # The root-found equilibrium must be where the model settles (all conditions at once).
        cvx, cdf, cmu = (np.array([getattr(ln.condition, k) for ln in table.lines]) for k in ("vx", "delta_f", "mu"))
        x_ss = pp.yaw_steady_state(cvx, cdf, cmu, vehicle, tyre, x0=np.array(pp.linear_steady_state(cvx, cdf, vehicle)),
                                   t_end=10.0, dt=0.01)
        eq_check = float(np.max(np.abs(x_ss - np.array([ln.equilibrium for ln in table.lines]).T)))
        bar.advance()
        sens_speed, sens_steer, t_sens = [], [], 0.0
        if args.sensitivity or args.plot:
            bar.describe("phase plane: speed and steer sensitivity")
            t0 = time.perf_counter()
            conds = [pp.YawCondition(v / 3.6, 0.0, 0.8) for v in SENS_SPEEDS_KMH]
            conds += [pp.YawCondition(80.0 / 3.6, math.radians(d), 0.8) for d in SENS_STEER_DEG]
            lines = pp.double_lines(conds, vehicle, tyre, ys)
            sens_speed, sens_steer = lines[: len(SENS_SPEEDS_KMH)], lines[len(SENS_SPEEDS_KMH):]
            t_sens = time.perf_counter() - t0
            bar.advance()
        bar.describe("phase plane: roll rhombus")
        t0 = time.perf_counter()
        ay_crit, phi_static = pp.static_rollover(vehicle)
        design_ay = ay_crit if args.roll_ay_g is None else args.roll_ay_g * G
        ays = [f * ay_crit for f in ROLL_SWEEP] + [design_ay]
        rh = pp.roll_rhombi(ays, vehicle, phi_static, rs)
        bar.advance()
        bar.describe("phase plane: roll step threshold")
        ay_step = pp.roll_step_threshold(vehicle, phi_static, rs)
        t_roll = time.perf_counter() - t0
        bar.advance()
    except ValueError as exc:
        raise HilError(str(exc)) from None
    return Result(table, t_table, ay_crit, phi_static, pp.roll_inertia_contact(vehicle), design_ay,
                  rh[-1], rh[:-1], ay_step, t_roll, eq_check, sens_speed, sens_steer, t_sens)


def _deg(x):
    """Degrees of a float or an array."""
    return np.degrees(x)


def _fmt_rh(value_rad: float) -> str:
    return " >range" if math.isinf(value_rad) else f"{_deg(value_rad):7.2f}"


def print_report(r: Result, args, out=None) -> None:
    out = sys.stdout if out is None else out
    t = r.table
    paper = {round(m, 3): (k, c) for m, k, c in pp.PAPER_TABLE3}
    w = out.write
    w(f"Yaw plane, double-line boundary |beta_dot + k1*beta| <= c1 (eq. 13), Table 3 at "
      f"vx = {t.vx * 3.6:.0f} km/h, delta_f = {_deg(t.delta_f):.1f} deg, grid '{args.grid}'\n")
    w("   mu |  k1 ours  paper |  c1 ours  paper | c1/k1 deg ours paper | envelope deg | c1 inscribed | offset\n")
    w("  ----+-----------------+-----------------+----------------------+--------------+--------------+-------\n")
    for ln in t.lines:
        mu = ln.condition.mu
        pk, pc = paper.get(round(mu, 3), (math.nan, math.nan))
        w(f"  {mu:4.2f} | {ln.k1:7.2f} {pk:6.2f} | {ln.c1:7.3f} {pc:6.2f} |"
          f"     {_deg(ln.c1 / ln.k1):6.2f} {_deg(pc / pk) if pk == pk else math.nan:6.2f} |"
          f"       {_deg(ln.beta_intercept_up - ln.equilibrium[0]):6.2f} |"
          f"      {ln.c1_inscribed:7.3f} | {ln.offset:+.3f}\n")
    w("  (k1 1/s, c1 rad/s; c1/k1 = the double line's beta-axis intercept; envelope = where the upper\n"
      "   envelope of stable starts meets the beta axis (the saddle); 'c1 inscribed' = widest strip of\n"
      "   slope -k1 free of divergent starts; offset = midline beta_dot at the equilibrium)\n")
    bad = [ln.condition.mu for ln in t.lines if not ln.ok]
    if bad:
        w(f"  no double-line fit at mu = {bad} (stable region thinner than the grid, or not reaching the beta axis); "
          f"left out of eq. 14\n")
    fk, fc = t.k1_fit, t.c1_fit
    w(f"eq. 14 fit  k1 = {fk[0]:+.3f} mu^2 {fk[1]:+.3f} mu {fk[2]:+.3f}   "
      f"(paper {pp.PAPER_FIT_K1[0]:+.2f} mu^2 {pp.PAPER_FIT_K1[1]:+.2f} mu {pp.PAPER_FIT_K1[2]:+.2f})\n")
    w(f"            c1 = {fc[0]:+.3f} mu^2 {fc[1]:+.3f} mu {fc[2]:+.3f}   "
      f"(paper {pp.PAPER_FIT_C1[0]:+.2f} mu^2 {pp.PAPER_FIT_C1[1]:+.2f} mu {pp.PAPER_FIT_C1[2]:+.2f})\n")
    w(f"equilibrium check: root finding vs RK4 steady state, max difference {r.eq_check:.1e}\n")
    if r.sens_speed:
        w("Sensitivity at mu = 0.8 (Figures 6-7):\n")
        for ln in r.sens_speed + r.sens_steer:
            c = ln.condition
            w(f"  vx {c.vx * 3.6:5.0f} km/h  delta_f {_deg(c.delta_f):+4.1f} deg:  k1 {ln.k1:6.2f}  c1 {ln.c1:6.3f}"
              f"  offset {ln.offset:+.3f}  c1 inscribed {ln.c1_inscribed:.3f}\n")
    w("\nRoll plane (eqs. 7-9, 15)\n")
    w(f"  static rollover (eqs. 8-9): ay_crit = {r.ay_crit / G:.3f} g, phi = {_deg(r.phi_static):.2f} deg"
      f" (= phi_w, wheel lift); Ix1 = Ix + m (h^2 + (bs/2)^2) = {r.ix1:.1f} kg m^2\n")
    w(f"  upright body at rest survives an ay step up to {r.ay_step / G:.3f} g\n")
    w("   ay/ay_crit  ay g | phi_eq deg | phi axis +/- deg | phi_dot axis +/- deg/s |  phi_cr phi_dot_cr\n")
    for rh in r.sweep:
        w(f"   {rh.ay / r.ay_crit:9.2f} {rh.ay / G:5.3f} | {_deg(rh.phi_eq):10.2f} |"
          f"  {_fmt_rh(rh.phi_pos)} {_fmt_rh(rh.phi_neg)} |      {_fmt_rh(rh.phi_dot_pos)} {_fmt_rh(rh.phi_dot_neg)}"
          f" | {_fmt_rh(rh.phi_cr)}    {_fmt_rh(rh.phi_dot_cr)}\n")
    d = r.design
    state = "degenerate: no convergent start on the axes" if d.degenerate else "ok"
    w(f"  rhombus at ay = {d.ay / G:.3f} g: phi_cr = {_deg(d.phi_cr):.2f} deg, phi_dot_cr = "
      f"{_deg(d.phi_dot_cr):.2f} deg/s ({state}); paper {pp.PAPER_PHI_CR_DEG} deg, "
      f"{pp.PAPER_PHI_DOT_CR_DEG_S} deg/s\n")
    w(f"\nruntime: Table 3 ({len(t.lines)} mu values) {r.t_table:.2f} s; roll {r.t_roll:.2f} s")
    if r.sens_speed:
        w(f"; sensitivity {r.t_sens:.2f} s")
    w("\n")


def _finite(x: float):
    return None if (x is None or not math.isfinite(x)) else float(x)


def result_json(r: Result) -> dict:
    t = r.table
    return {
        "yaw": {
            "rows": [{"mu": ln.condition.mu, "k1": _finite(ln.k1), "c1": _finite(ln.c1)} for ln in t.lines],
            "fit": {"k1": list(t.k1_fit), "c1": list(t.c1_fit)},
        },
        "roll": {
            "phi_cr_deg": _finite(_deg(r.design.phi_cr)),
            "phi_dot_cr_deg_s": _finite(_deg(r.design.phi_dot_cr)),
            "ay_crit_g": r.ay_crit / G,
            "phi_static_deg": _deg(r.phi_static),
        },
    }


def stability_params(r: Result) -> tuple[StabilityParams, str | None]:
    """The StabilityParams to write, and a warning if the roll part had to keep the paper's values."""
    t = r.table
    yaw_src = f"yaw: eq. 14 fit of hil phase-plane at {t.vx * 3.6:.0f} km/h, {_deg(t.delta_f):.1f} deg"
    d = r.design
    base = StabilityParams()
    if d.degenerate or math.isinf(d.phi_cr) or math.isinf(d.phi_dot_cr):
        why = "degenerate" if d.degenerate else "unbounded in the scan range"
        warning = (f"roll rhombus at {d.ay / G:.3f} g is {why}; the paper's phi_cr, phi_dot_cr are "
                   f"kept (choose --roll-ay-g below {r.ay_step / G:.3f} g for analysed values)")
        src = f"{yaw_src}; roll: paper values kept (our rhombus at {d.ay / G:.3f} g is {why})"
        return StabilityParams(t.k1_fit, t.c1_fit, base.phi_cr, base.phi_dot_cr, base.safety_factor, src), warning
    src = f"{yaw_src}; roll: rhombus of hil phase-plane at {d.ay / G:.3f} g"
    return StabilityParams(t.k1_fit, t.c1_fit, d.phi_cr, d.phi_dot_cr, base.safety_factor, src), None


def _write(path: str, writer) -> None:
    try:
        writer(Path(path))
    except OSError as exc:
        raise HilError(f"cannot write {path}: {exc.strerror or exc}") from None


def run(args) -> int:
    _validate(args)
    if args.plot:
        try:
            import matplotlib  # noqa: F401
        except ImportError:
            raise HilError("--plot needs matplotlib: pip install 'yric-hil[plot]'") from None
    r = analyse(args)
    print_report(r, args)
    if args.json:
        write_json(args.json, result_json(r))  # `-`: standard output (the report went to stderr)
        if args.json != "-":
            print(f"wrote {args.json}")
    if args.write_params:
        params, warning = stability_params(r)
        if warning:
            print(f"hil: warning: {warning}", file=sys.stderr)
        _write(args.write_params, params.to_json)
        print(f"wrote {args.write_params}")
    if args.plot:
        files = write_plots(r, args)
        print(f"wrote {len(files)} figures to {args.plot}")
    return 0


# --------------------------------------------------------------------------------------------
# Figures (matplotlib imported here only)
# --------------------------------------------------------------------------------------------


def _yaw_trajectories(ln: pp.DoubleLine, n: int = 24, t_end: float = 3.0, dt: float = 0.01):
    """Trajectories from starts on the grid's border and on the envelope, for the portraits."""
    vehicle, tyre = DEFAULT.vehicle, DEFAULT.tyre
    c = ln.condition
    b, w = ln.betas, ln.omegas
    cols = np.linspace(0, len(b) - 1, n // 2).astype(int)
    eq_w = ln.equilibrium[1]
    inner_up = eq_w + 0.6 * (ln.omega_edge_up[cols] - eq_w)
    inner_lo = eq_w + 0.6 * (ln.omega_edge_lo[cols] - eq_w)
    starts_b = np.r_[b[cols], b[cols], b[cols], b[cols], b[cols], b[cols]]
    starts_w = np.r_[np.full(cols.size, w[-1]), np.full(cols.size, w[0]), ln.omega_edge_up[cols],
                     ln.omega_edge_lo[cols], inner_up, inner_lo]
    good = np.isfinite(starts_w)
    x0 = np.stack([starts_b[good], starts_w[good]])
    rhs = lambda x: pp.yaw_rhs(x, c.vx, c.delta_f, c.mu, vehicle, tyre)  # noqa: E731
    frozen = lambda x: np.abs(x[0]) > 2.0 * np.abs(b).max()  # noqa: E731
    _, traj = pp.rk4_integrate(rhs, x0, dt, int(t_end / dt), frozen=frozen, record_every=1)
    bd = pp.yaw_rhs(traj.transpose(1, 0, 2), c.vx, c.delta_f, c.mu, vehicle, tyre)[0]  # (T, k)
    conv = pp.classify_yaw(x0[0], x0[1], c, vehicle, tyre, equilibrium=ln.equilibrium)
    return traj[:, 0, :], traj[:, 1, :], bd, conv


def write_plots(r: Result, args) -> list[Path]:
    """Every figure of `--plot DIR` (one function each, in the paper's order); the files written."""
    out = Path(args.plot)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise HilError(f"cannot create {out}: {exc.strerror or exc}") from None
    files: list[Path] = []

    def save(fig, name):
        path = out / name
        _write(str(path), lambda p: fig.savefig(p, dpi=110))
        files.append(path)

    ys = GRIDS[args.grid]
    _plot_yaw_portraits(r, args, ys, save)
    _plot_envelopes(r, ys, save)
    _plot_table3(r, save)
    _plot_roll_portraits(r, args, save)
    _plot_rhombus_vs_ay(r, save)
    return files


def _plot_yaw_portraits(r: Result, args, ys, save) -> None:
    """Figures 2 / 9 (beta / beta-dot) and 3 (beta / omega) at the portrait friction."""
    from matplotlib.figure import Figure

    vehicle, tyre = DEFAULT.vehicle, DEFAULT.tyre
    t = r.table
    same = [ln for ln in t.lines if abs(ln.condition.mu - args.portrait_mu) < 1e-9]
    portrait = same[0] if same else pp.double_lines([pp.YawCondition(t.vx, t.delta_f, args.portrait_mu)], vehicle, tyre, ys)[0]
    tb, tw, tbd, tconv = _yaw_trajectories(portrait)
    c = portrait.condition
    title = f"vx {c.vx * 3.6:.0f} km/h, delta_f {_deg(c.delta_f):.1f} deg, mu {c.mu:.2f}"
    B, W = np.meshgrid(portrait.betas, portrait.omegas)
    BD = pp.beta_dot_of(B, W, c.vx, c.delta_f, c.mu, vehicle, tyre)
    cv = portrait.convergent

    # Figure 2 / 9: beta / beta-dot portrait with the fitted and the paper's double lines.
    fig = Figure(figsize=(7.5, 6))
    ax = fig.add_subplot()
    ax.scatter(_deg(B[cv]), BD[cv], s=3, c="tab:green", label="convergent start")
    ax.scatter(_deg(B[~cv]), BD[~cv], s=3, c="tab:red", alpha=0.25, label="divergent start")
    for j in range(tb.shape[1]):
        ax.plot(_deg(tb[:, j]), tbd[:, j], color="tab:blue" if tconv[j] else "0.4", lw=0.7)
    ax.plot(_deg(portrait.betas), portrait.env_up, "k-", lw=1.2, label="envelope (bisection)")
    ax.plot(_deg(portrait.betas), portrait.env_lo, "k-", lw=1.2)
    xs = np.linspace(portrait.betas.min(), portrait.betas.max(), 50)
    eb = portrait.equilibrium[0]
    for sgn in (+1, -1):
        ax.plot(_deg(xs), portrait.offset + sgn * portrait.c1 - portrait.k1 * (xs - eb), "m--", lw=1.5,
                label="our double line" if sgn > 0 else None)
        ax.plot(_deg(xs), sgn * StabilityParams().c1(c.mu) - StabilityParams().k1(c.mu) * xs, "c:", lw=1.5,
                label="paper eq. 14" if sgn > 0 else None)
    lim = 1.3 * max(np.nanmax(np.abs(portrait.env_up)), np.nanmax(np.abs(portrait.env_lo)))
    ax.set_ylim(-lim, lim)
    ax.set_xlim(_deg(portrait.betas.min()), _deg(portrait.betas.max()))
    ax.set_xlabel("beta (deg)")
    ax.set_ylabel("beta_dot (rad/s)")
    ax.set_title(f"beta / beta_dot phase plane (Figures 2, 9): {title}")
    ax.legend(fontsize=7, loc="upper right")
    ax.grid(alpha=0.3)
    save(fig, "fig02_beta_betadot.png")

    # Figure 3: beta / omega portrait.
    fig = Figure(figsize=(7.5, 6))
    ax = fig.add_subplot()
    ax.scatter(_deg(B[cv]), W[cv], s=3, c="tab:green", label="convergent start")
    ax.scatter(_deg(B[~cv]), W[~cv], s=3, c="tab:red", alpha=0.25, label="divergent start")
    for j in range(tb.shape[1]):
        ax.plot(_deg(tb[:, j]), tw[:, j], color="tab:blue" if tconv[j] else "0.4", lw=0.7)
    ax.plot(_deg(eb), portrait.equilibrium[1], "k*", ms=10, label="stable equilibrium")
    ax.set_xlim(_deg(portrait.betas.min()), _deg(portrait.betas.max()))
    ax.set_ylim(portrait.omegas.min(), portrait.omegas.max())
    ax.set_xlabel("beta (deg)")
    ax.set_ylabel("yaw rate omega (rad/s)")
    ax.set_title(f"beta / omega phase plane (Figure 3): {title}")
    ax.legend(fontsize=7, loc="upper left")
    ax.grid(alpha=0.3)
    save(fig, "fig03_beta_omega.png")


def _plot_envelopes(r: Result, ys, save) -> None:
    """Figures 6-8: the stable-region envelopes by speed, steering angle and friction."""
    from matplotlib.figure import Figure

    vehicle, tyre, t = DEFAULT.vehicle, DEFAULT.tyre, r.table
    fig8 = [ln for ln in t.lines if any(abs(ln.condition.mu - m) < 1e-9 for m in FIG8_MUS)]
    if len(fig8) < len(FIG8_MUS):
        fig8 = pp.double_lines([pp.YawCondition(t.vx, t.delta_f, m) for m in FIG8_MUS], vehicle, tyre, ys)
    for name, lines, label in (
        ("fig06_speed.png", r.sens_speed, lambda ln: f"{ln.condition.vx * 3.6:.0f} km/h"),
        ("fig07_steer.png", r.sens_steer, lambda ln: f"delta_f {_deg(ln.condition.delta_f):+.0f} deg"),
        ("fig08_friction.png", fig8, lambda ln: f"mu {ln.condition.mu:.1f}"),
    ):
        fig = Figure(figsize=(7.5, 6))
        ax = fig.add_subplot()
        for k, ln in enumerate(lines):
            col = f"C{k}"
            ax.plot(_deg(ln.betas), ln.env_up, color=col, lw=1.4,
                    label=f"{label(ln)}: k1 {ln.k1:.2f}, c1 {ln.c1:.2f}")
            ax.plot(_deg(ln.betas), ln.env_lo, color=col, lw=1.4)
        ax.set_xlabel("beta (deg)")
        ax.set_ylabel("beta_dot (rad/s)")
        ax.set_title(f"stable-region envelopes ({name[:5].replace('fig0', 'Figure ')})")
        ax.legend(fontsize=8)
        ax.grid(alpha=0.3)
        save(fig, name)


def _plot_table3(r: Result, save) -> None:
    """Table 3 and eq. 14: our k1, c1 against the paper's."""
    from matplotlib.figure import Figure

    t = r.table
    mus = np.array([ln.condition.mu for ln in t.lines])
    mm = np.linspace(mus.min(), mus.max(), 100)
    pmu = np.array([row[0] for row in pp.PAPER_TABLE3])
    fig = Figure(figsize=(10, 4.2))
    for k, (key, fit, pfit, col) in enumerate((("k1", t.k1_fit, pp.PAPER_FIT_K1, 1), ("c1", t.c1_fit, pp.PAPER_FIT_C1, 2))):
        ax = fig.add_subplot(1, 2, k + 1)
        ax.plot(mus, [getattr(ln, key) for ln in t.lines], "o", color="C0", label="ours")
        ax.plot(mm, np.polyval(fit, mm), "-", color="C0", label="ours, eq. 14 fit")
        ax.plot(pmu, [row[col] for row in pp.PAPER_TABLE3], "s", color="C3", label="paper Table 3")
        ax.plot(mm, np.polyval(pfit, mm), "--", color="C3", label="paper eq. 14")
        ax.set_xlabel("mu")
        ax.set_ylabel(f"{key} ({'1/s' if key == 'k1' else 'rad/s'})")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.suptitle(f"Table 3 at {t.vx * 3.6:.0f} km/h, delta_f {_deg(t.delta_f):.1f} deg")
    save(fig, "table3.png")


def _plot_roll_portraits(r: Result, args, save) -> None:
    """Figures 4, 10-12: the roll portraits at zero and at the critical lateral acceleration."""
    from matplotlib.figure import Figure

    vehicle = DEFAULT.vehicle
    rs = ROLL_GRIDS[args.grid]
    ix1 = r.ix1
    zero = r.sweep[0]
    for name, ay, rh, span_phi, span_rate in (
        ("fig11_roll_zero_ay.png", 0.0, zero, 60.0, 260.0),
        ("fig10_roll_critical_ay.png", r.design_ay, r.design, 15.0, 120.0),
    ):
        n_grid = PORTRAIT_ROLL_GRID[args.grid]
        P, PD = np.meshgrid(np.radians(np.linspace(-span_phi, span_phi, n_grid)),
                            np.radians(np.linspace(-span_rate, span_rate, n_grid)))
        conv = pp.classify_roll(P, PD, ay, vehicle, r.phi_static, ix1, rs)
        edge_p = np.radians(np.r_[np.linspace(-span_phi, span_phi, 9), np.linspace(-span_phi, span_phi, 9)])
        edge_pd = np.radians(np.r_[np.full(9, span_rate), np.full(9, -span_rate)])
        rhs = lambda x: pp.roll_rhs(x, ay, vehicle, r.phi_static, ix1)  # noqa: E731
        frozen = lambda x: np.abs(x[0]) > np.radians(1.5 * span_phi)  # noqa: E731
        _, traj = pp.rk4_integrate(rhs, np.stack([edge_p, edge_pd]), 0.005, 800, frozen=frozen, record_every=2)
        tconv = pp.classify_roll(edge_p, edge_pd, ay, vehicle, r.phi_static, ix1, rs)
        fig = Figure(figsize=(7.5, 6))
        ax = fig.add_subplot()
        ax.scatter(_deg(P[conv]), _deg(PD[conv]), s=3, c="tab:green", label="convergent start")
        ax.scatter(_deg(P[~conv]), _deg(PD[~conv]), s=3, c="tab:red", alpha=0.25, label="divergent start")
        for j in range(traj.shape[2]):
            ax.plot(_deg(traj[:, 0, j]), _deg(traj[:, 1, j]), color="tab:blue" if tconv[j] else "0.4", lw=0.7)
        for sgn in (+1, -1):
            ax.axvline(sgn * _deg(r.phi_static), color="r", ls="--", lw=1,
                       label="static rollover angle (wheel lift)" if sgn > 0 else None)
        if not rh.degenerate and math.isfinite(rh.phi_cr) and math.isfinite(rh.phi_dot_cr):
            pc, pdc = _deg(rh.phi_cr), _deg(rh.phi_dot_cr)
            ax.plot([pc, 0, -pc, 0, pc], [0, pdc, 0, -pdc, 0], "m-", lw=1.5, label="our rhombus")
        pc, pdc = pp.PAPER_PHI_CR_DEG, pp.PAPER_PHI_DOT_CR_DEG_S
        ax.plot([pc, 0, -pc, 0, pc], [0, pdc, 0, -pdc, 0], "c:", lw=1.5, label="paper rhombus")
        ax.set_xlim(-span_phi, span_phi)
        ax.set_ylim(-span_rate, span_rate)
        ax.set_xlabel("roll angle phi (deg)")
        ax.set_ylabel("roll rate phi_dot (deg/s)")
        ax.set_title(f"phi / phi_dot phase plane at ay = {ay / G:.3f} g"
                     + (" (degenerate rhombus)" if rh.degenerate else ""))
        ax.legend(fontsize=7, loc="upper right")
        ax.grid(alpha=0.3)
        save(fig, name)


def _plot_rhombus_vs_ay(r: Result, save) -> None:
    """Figure 12's companion: how the rhombus shrinks with the lateral acceleration."""
    from matplotlib.figure import Figure

    frac = np.array([rh.ay / r.ay_crit for rh in r.sweep])
    fig = Figure(figsize=(10, 4.2))
    for k, (key, paper, unit) in enumerate((("phi_cr", pp.PAPER_PHI_CR_DEG, "deg"),
                                            ("phi_dot_cr", pp.PAPER_PHI_DOT_CR_DEG_S, "deg/s"))):
        ax = fig.add_subplot(1, 2, k + 1)
        vals = np.array([getattr(rh, key) for rh in r.sweep])
        ax.plot(frac, np.where(np.isfinite(vals), _deg(vals), np.nan), "o-", label="ours")
        ax.axhline(paper, color="C3", ls="--", label="paper (at ay_crit)")
        ax.set_xlabel("ay / ay_crit (static, eqs. 8-9)")
        ax.set_ylabel(f"{key} ({unit})")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.suptitle(f"roll rhombus vertices vs lateral acceleration (ay_crit = {r.ay_crit / G:.3f} g)")
    save(fig, "fig12_rhombus_vs_ay.png")
