"""Stability maps from a sweep's results: per controller, heat maps over two axes; histograms.

One PNG per quantity, one panel per controller, one colour scale across the panels (so the
controllers compare by colour): max |beta| (deg), max |LTR| (-), RMS yaw-rate error (deg/s),
time outside the yaw and the roll regions (s), and the fraction of runs that spun. A cell holds
every run at that (x, y): over other axes and random samples they are combined by `aggregate`
(default max, the worst case). For each random axis, a histogram of its samples split by status.
"""

from __future__ import annotations

from pathlib import Path

from hil.errors import HilError

MAP_METRICS = (
    ("max_abs_beta_deg", "max |sideslip angle|", "deg"),
    ("max_ltr", "max |LTR| (from Fz)", "-"),
    ("rms_yaw_rate_error_degps", "RMS yaw-rate error", "deg/s"),
    ("time_outside_yaw_region_s", "time outside the yaw region", "s"),
    ("time_outside_roll_region_s", "time outside the roll region", "s"),
    ("spin", "runs that spun (max |beta| >= the spec's limit)", "fraction"),
)
NOT_AXES = {"key", "point", "status", "error", "spin", "worker", "wall_s", "sim_s", "realtime_factor",
            "controller_trip", "sample"}


def numeric_axes(table: dict) -> list[str]:
    """Input columns with more than one numeric value, in the file's column order."""
    from hil.sweep.spec import RUN_INPUTS, is_param

    out = []
    for name, values in table.items():
        if name in NOT_AXES or not (name in RUN_INPUTS or is_param(name)):
            continue
        vals = {v for v in values if isinstance(v, (int, float)) and not isinstance(v, bool)}
        if len(vals) > 1:
            out.append(name)
    return out


def _aggregate(values, how: str) -> float:
    import numpy as np

    x = np.array([v for v in values if v is not None], dtype=float)
    x = x[np.isfinite(x)]
    if not x.size:
        return float("nan")
    return float({"max": np.max, "mean": np.mean, "median": np.median}[how](x))


def plot_results(results, out_dir, axes=None, aggregate: str = "max") -> list[Path]:
    """Draw the maps and histograms of a results file into out_dir; the PNGs written: per map
    metric one heat map over the two map axes (a panel per controller), per random axis a
    histogram of its samples by status."""
    from hil.sweep.store import read_table, sweep_meta

    arrow = read_table(results)
    meta = sweep_meta(arrow)
    table = arrow.to_pydict()
    n = len(table.get("key", []))
    if not n:
        raise HilError(f"{results}: no rows")
    from hil.report.plotting import pyplot

    plt = pyplot()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    written: list[Path] = []
    cand = numeric_axes(table)
    axes, random_axes = _map_axes(table, meta, n, cand, axes, results)
    controllers = sorted(set(table.get("controller", ["run"] * n)), key=lambda c: ("off", "dyc", "yric").index(c)
                         if c in ("off", "dyc", "yric") else 9)
    if axes is not None:
        xa, ya = axes
        for a in axes:  # a continuous (random) axis: its values into MAP_BINS bins, drawn at their centres
            table[a] = _binned(table[a])
        xs = sorted({v for v in table[xa] if v is not None})
        ys = sorted({v for v in table[ya] if v is not None})
        if len(xs) * len(ys) > 400 * 400:
            raise HilError(f"--map-axes {xa},{ya}: too many distinct values for a heat map; pick grid axes")
        for key, label, unit in MAP_METRICS:
            if key not in table:
                continue
            grids = {c: _cell_grid(table, n, key, c, xa, ya, xs, ys, aggregate) for c in controllers}
            written.append(_draw_map(plt, out / f"map_{key}.png", grids, key, label, unit, aggregate, xa, ya, xs, ys))
    for a in random_axes:
        written.append(_draw_histogram(plt, out / f"hist_{a}.png", table[a], table["status"], n, a))
    if not written:
        raise HilError(f"{results}: nothing to draw (need two numeric axes for a map, or a random axis); "
                       f"numeric inputs: {', '.join(cand) or 'none'}")
    return written


def _map_axes(table: dict, meta: dict | None, n: int, cand: list[str], axes, results):
    """(the map's two axes or None, the random axes): the axes asked for (checked), else the first
    two numeric grid axes, else random ones. Without the spec's description in the file, a random
    axis is one with about one value per run."""
    if meta:
        random_axes = [a for a in meta.get("random_axes", []) if a in table]
        grid_axes = [a for a in meta.get("grid_axes", []) if a in cand]
    else:  # a file without the spec's description: a random axis has about one value per run
        grid_axes = [a for a in cand if len(set(table[a])) <= n // 2]
        random_axes = [a for a in cand if a not in grid_axes]
    if axes is None:  # the first two numeric grid axes, else random ones (binned)
        both = grid_axes + [a for a in random_axes if a in cand]
        axes = tuple(both[:2]) if len(both) >= 2 else None
    else:
        for a in axes:
            if a not in table:
                raise HilError(f"--map-axes: no column {a!r} in {results} (numeric inputs: {', '.join(cand) or 'none'})")
            if any(v is not None and (isinstance(v, bool) or not isinstance(v, (int, float))) for v in table[a]):
                # e.g. controller: a map's axis is a number (the controllers are drawn side by side)
                raise HilError(f"--map-axes: column {a!r} of {results} is not numeric (numeric inputs: "
                               f"{', '.join(cand) or 'none'})")
        if axes[0] == axes[1]:
            raise HilError(f"--map-axes {axes[0]},{axes[1]}: give two different columns")
    return axes, random_axes


def _cell_grid(table: dict, n: int, key: str, controller: str, xa: str, ya: str, xs: list, ys: list, aggregate: str):
    """One controller's cells of one metric: the runs at each (x, y) combined by `aggregate` (the
    spin map: the fraction that spun); NaN where no run finished."""
    import numpy as np

    xi = {v: i for i, v in enumerate(xs)}
    yi = {v: i for i, v in enumerate(ys)}
    ctrl_col = table.get("controller", ["run"] * n)
    status = table["status"]
    cells: dict = {}
    for r in range(n):
        if ctrl_col[r] != controller or table[xa][r] is None or table[ya][r] is None:
            continue
        if key != "spin" and status[r] not in ("ok", "spin"):
            continue  # a failed run has no metric to draw (the spin map counts it as not spun)
        v = table[key][r]
        cells.setdefault((yi[table[ya][r]], xi[table[xa][r]]), []).append(float(bool(v)) if key == "spin" else v)
    g = np.full((len(ys), len(xs)), np.nan)
    for (iy, ix), vals in cells.items():
        g[iy, ix] = _aggregate(vals, "mean" if key == "spin" else aggregate)
    return g


def _draw_map(plt, f: Path, grids: dict, key: str, label: str, unit: str, aggregate: str, xa, ya, xs, ys) -> Path:
    """One metric's heat map, a panel per controller on one colour scale (the spin map 0..1); an
    x in each cell without a finished run."""
    import numpy as np

    finite = [g[np.isfinite(g)] for g in grids.values()]
    finite = np.concatenate(finite) if finite else np.array([])
    vmin, vmax = (0.0, 1.0) if key == "spin" else (
        (float(finite.min()), float(finite.max())) if finite.size else (0.0, 1.0))
    if vmax <= vmin:
        vmax = vmin + 1e-9
    controllers = list(grids)
    fig, axs = plt.subplots(1, len(controllers), figsize=(4.2 * len(controllers) + 1.2, 3.8),
                            squeeze=False, constrained_layout=True)
    im = None
    for ax, c in zip(axs[0], controllers):
        im = ax.pcolormesh(_cell_edges(xs), _cell_edges(ys), np.ma.masked_invalid(grids[c]),
                           vmin=vmin, vmax=vmax, cmap="Reds" if key == "spin" else "viridis",
                           shading="flat")
        ax.set_title(f"{c}")
        ax.set_xlabel(_axis_label(xa))
        ax.set_ylabel(_axis_label(ya))
        for (iy, ix), v in np.ndenumerate(grids[c]):
            if not np.isfinite(v) and len(xs) * len(ys) <= 400:
                ax.text(xs[ix], ys[iy], "x", ha="center", va="center", fontsize=7)
    agg = "fraction of runs" if key == "spin" else f"{aggregate} per cell"
    fig.suptitle(f"{label} ({unit}), {agg}; x: no finished run")
    fig.colorbar(im, ax=axs[0].tolist(), shrink=0.9, label=unit)
    fig.savefig(f, dpi=110)
    plt.close(fig)
    return f


def _draw_histogram(plt, f: Path, values: list, status: list, n: int, a: str) -> Path:
    """A random axis's samples as a histogram stacked by run status."""
    fig, ax = plt.subplots(figsize=(6, 3.6), constrained_layout=True)
    groups = {}
    for v, s in zip(values, status):
        if v is not None:
            groups.setdefault(s, []).append(v)
    order = [s for s in ("ok", "spin", "error", "timeout", "lost") if s in groups]
    ax.hist([groups[s] for s in order], bins=min(30, max(5, n // 4)), stacked=True, label=order)
    ax.set_xlabel(_axis_label(a))
    ax.set_ylabel("runs")
    ax.legend(title="status")
    ax.set_title(f"{a}: samples by status")
    fig.savefig(f, dpi=110)
    plt.close(fig)
    return f


MAP_BINS = 8


def _binned(values: list) -> list:
    """Values as they are when there are few distinct ones, else the centre of their bin."""
    import numpy as np

    vals = [v for v in values if isinstance(v, (int, float)) and not isinstance(v, bool)]
    if len(set(vals)) <= 2 * MAP_BINS:
        return values
    lo, hi = min(vals), max(vals)
    edges = np.linspace(lo, hi, MAP_BINS + 1)
    centres = (edges[1:] + edges[:-1]) / 2
    return [None if v is None else float(centres[min(MAP_BINS - 1, int(np.searchsorted(edges, v, "right")) - 1)])
            for v in values]


UNITS = {"speed_kmh": "speed (km/h)", "mu": "road friction mu (-)", "duration_s": "duration (s)",
         "controller_period_ms": "controller period (ms)", "tick_ms": "tick (ms)", "mpc_dt_ms": "MPC T (ms)"}


def _axis_label(name: str) -> str:
    return UNITS.get(name, name)


def _cell_edges(vals):
    """Cell boundaries half-way between sorted axis values (the outer cells as wide as their
    neighbours), so uneven grids are drawn where they are."""
    import numpy as np

    v = np.asarray(vals, dtype=float)
    if len(v) == 1:
        w = abs(v[0]) * 0.1 or 0.5
        return np.array([v[0] - w, v[0] + w])
    mid = (v[1:] + v[:-1]) / 2
    return np.concatenate([[v[0] - (mid[0] - v[0])], mid, [v[-1] + (v[-1] - mid[-1])]])
