"""`hil compare`: no control, DYC and YRIC over the paper's cases 1-4, Tables 5-7 in its layout.

A preset of `hil sweep`: the grid maneuver x case (speed and mu linked) x controller, run on the
sweep's engine (an embedded Dask cluster, or --scheduler), one `hil run` per cell.
"""

from __future__ import annotations

import argparse

import sys
from pathlib import Path

from hil.errors import HilError, write_json, write_output
from hil.validate import flag, ranged
from hil.cli._files import declare_files

NAME = "compare"
HELP = "regenerate the paper's Tables 5-7 (no control / DYC / YRIC, cases 1-4), optionally beside the paper's"
CONTROLLERS = ("off", "dyc", "yric")
DYC_OF_READING = {"paper": "dyc", "gated": "dyc-gated"}


def _parse_list(text: str, allowed, what: str, conv=str):
    items = [x.strip() for x in text.split(",") if x.strip()]
    out = []
    for x in items:
        try:
            v = conv(x)
        except ValueError:
            raise HilError(f"--{what}: {x!r} is not valid") from None
        if v not in allowed:
            raise HilError(f"--{what}: {x!r} is not one of {', '.join(map(str, allowed))}")
        out.append(v)
    if not out:
        raise HilError(f"--{what}: nothing given")
    return out


def _fmt(v) -> str:
    if v is None or v != v:  # none, or nan (e.g. a friction error where nothing excited the tyres)
        return "-"
    if abs(v) < 0.1 and v != 0:
        return f"{v:.3f}"
    return f"{v:.2f}"


ESTIMATION_ROWS = (
    ("rms_beta_err_deg", "RMS sideslip est. error (deg)"),
    ("rms_phi_err_deg", "RMS roll-angle est. error (deg)"),
    ("rms_fz_err_pct", "RMS load est. error (% static)"),
    ("max_mu_err_settled", "max friction error, settled"),
)


def tables(results: list[dict], maneuvers, cases, with_paper: bool, state: str = "truth") -> tuple[str, str]:
    """(terminal text, markdown) of Tables 5-7; with estimated states, each table twice (the
    truth-fed runs, then the estimated ones) and the estimation errors."""
    if state == "estimated":
        t1, m1 = tables([r for r in results if r.get("state", "truth") == "truth"], maneuvers, cases, with_paper)
        est = [r for r in results if r.get("state") == "estimated"]
        t2, m2 = tables(est, maneuvers, cases, with_paper)
        t3, m3 = _table_rows(est, maneuvers, cases, ESTIMATION_ROWS, "estimation", "estimation errors")
        return ("truth-fed (SIM_TRUTH frames):\n" + t1 + "\nestimated states (sensor frames and the estimator):\n"
                + t2 + "\n" + t3, "## Truth-fed\n\n" + m1 + "\n## Estimated states\n\n" + m2 + "\n" + m3)
    return _table_rows(results, maneuvers, cases, None, "metrics", None, with_paper)


def _table_rows(results, maneuvers, cases, rows_of, section, what, with_paper=False) -> tuple[str, str]:
    from hil.report.paper import PAPER, ROWS, TABLE_OF

    ROWS = rows_of or ROWS
    # the DYC column is whichever reading ran (dyc or dyc-gated)
    by = {(r["scenario"]["name"], r["case"], "dyc" if r["controller"].startswith("dyc") else r["controller"]): r
          for r in results}
    text, md = [], []
    for m in maneuvers:
        title = f"Table {TABLE_OF[m]} ({m}" + (f", {what}" if what else "") + "): no control / DYC / YRIC per cell" + (
            "; paper's values in brackets" if with_paper else "")
        text.append(title)
        md.append(f"### {title}\n")
        header = ["Metric"] + [f"Case {c}" for c in cases]
        md.append("| " + " | ".join(header) + " |")
        md.append("|" + "---|" * len(header))
        rows = []
        for key, label in ROWS:
            cells = []
            for c in cases:
                ours = [(by.get((m, c, k), {}).get(section) or {}).get(key) for k in CONTROLLERS]
                cell = " ".join(_fmt(v) for v in ours)
                if with_paper:
                    cell += " [" + " ".join(_fmt(v) for v in PAPER[m][key][c]) + "]"
                cells.append(cell)
            rows.append((label, cells))
            md.append(f"| {label} | " + " | ".join(cells) + " |")
        width = max(len(cell) for _, cells in rows for cell in cells) + 3
        text.append(f"{'':<32}" + "".join(f"{'Case ' + str(c):<{width}}" for c in cases))
        for label, cells in rows:
            text.append(f"{label:<32}" + "".join(f"{cell:<{width}}" for cell in cells))
        text.append("")
        md.append("")
    return "\n".join(text), "\n".join(md)


def parse_params(items) -> dict[str, float]:
    """`--param GROUP.FIELD=VALUE` settings (a plant and controller-model parameter, as a sweep
    axis names it: vehicle.kr, tyre.c_y, ...) as {name: value}; one line for a bad one."""
    from hil.sweep.spec import canonical, check_name, is_param

    out: dict[str, float] = {}
    for item in items:
        name, sep, value = item.partition("=")
        name = name.strip()
        if not sep or not name:
            raise HilError(f"--param {item!r}: GROUP.FIELD=VALUE is needed (e.g. vehicle.kr=-79868.6)")
        check_name(name, "--param")  # an unknown name or group: its own line
        if not is_param(name):  # a run input (speed_kmh, mu, ...): those have their own flags
            raise HilError(f"--param {name!r}: a parameter such as vehicle.kr is needed (run settings have their own flags)")
        try:
            number = float(value)
        except ValueError:
            raise HilError(f"--param {name}={value!r}: a number is needed") from None
        out[name] = canonical(name, number)
    return out


def car_label(params: dict[str, float]) -> str:
    """The line above the tables of a what-if car: each parameter's value exactly as run (repr,
    so that it can be given back to `--param` and runs the same car)."""
    return ("not Table 1's car: " + ", ".join(f"{k} = {v!r}" for k, v in params.items())
            + " (plant and controller model alike; the paper's values are its own car's)")


def compare_spec(maneuvers, cases, duration=None, dyc_reading="paper", controller_options=(), horizon_ms=None,
                 timeout_s=3600.0, yrics=("yric",), state: str = "truth", params=None):
    """The sweep spec of the comparison: maneuver x case x controller (x state: truth and
    estimated, with `state="estimated"`), in the tables' order.
    `dyc_reading`: the DYC baseline's reading ("paper" or "gated", ControllerConfig.dyc_reading);
    `controller_options`: KEY=VALUE settings of both MPC controllers (DYC and YRIC); `yrics`: the
    YRIC controllers to run (named presets, `controller.controller.PRESETS`); `params`:
    {"vehicle.kr": value, ...} over Table 1's, for the plant and the controller's model alike."""
    from hil.report.paper import CASES
    from hil.sweep import Spec

    # the paper's tables assume the states known: the truth-fed run is always there, pinned (the
    # library's default is the estimator); `state="estimated"` adds the estimated run beside it
    base = {"state": "truth"} if duration is None else {"duration_s": float(duration), "state": "truth"}
    if controller_options:
        base["controller_options"] = tuple(controller_options)
    if horizon_ms is not None:
        base["horizon_ms"] = float(horizon_ms)
    base.update(params or {})
    readings = tuple(DYC_OF_READING) if dyc_reading == "both" else (dyc_reading,)
    controllers = []
    for c in CONTROLLERS:
        controllers += ([DYC_OF_READING[r] for r in readings] if c == "dyc" else list(yrics) if c == "yric" else [c])
    grid = [("scenario", {"scenario": list(maneuvers)}),
            ("case", {"case": list(cases), "speed_kmh": [CASES[c][0] for c in cases],
                      "mu": [CASES[c][1] for c in cases]}),
            ("controller", {"controller": controllers})]
    if state != "truth":
        base.pop("state")
        grid.append(("state", {"state": ["truth", state]}))
    return Spec(name="compare", base=base, timeout_s=float(timeout_s), grid=grid)


def run_compare(maneuvers, cases, duration=None, workers=None, scheduler=None, output=None,
                client=None, progress=True, dyc_reading="paper", controller_options=(), horizon_ms=None,
                timeout_s=3600.0, yrics=("yric",), state: str = "truth", params=None) -> list[dict]:
    """Every cell's `RunResult.to_json()` with its "case", in the tables' order."""
    from hil.sweep import run_sweep

    spec = compare_spec(maneuvers, cases, duration, dyc_reading, controller_options, horizon_ms, timeout_s, yrics, state,
                        params)
    summary = run_sweep(spec, output, scheduler=scheduler, workers=workers,
                        force=True, detail=True, client=client, progress=progress, quiet=True)
    return [dict(r["_json"], case=r["case"]) for r in summary.results]


def cmd_compare(args) -> int:
    from hil.report.paper import CASES

    maneuvers = _parse_list(args.scenario, ("dlc", "sine", "sine-implied", "fishhook"), "scenario")
    cases = _parse_list(args.cases, tuple(CASES), "cases", int)
    if args.workers is not None and args.workers < 1:
        raise HilError("--workers must be >= 1")
    if args.output is not None and Path(args.output).suffix.lower() != ".parquet":  # as `hil sweep -o`
        raise HilError(f"-o {args.output}: the results are Parquet; name the file *.parquet")
    if args.duration is not None and not args.duration > 0:
        raise HilError("--duration must be a positive number of seconds")
    from controller.controller import PRESETS

    yrics = _parse_list(args.yric, tuple(k for k, v in PRESETS.items() if v["kind"] == "yric"), "yric")
    params = parse_params(args.param)
    results = run_compare(maneuvers, cases, args.duration, workers=args.workers, scheduler=args.scheduler,
                          output=args.output, progress=args.markdown != "-", dyc_reading=args.dyc_reading,
                          controller_options=tuple(args.controller_option), horizon_ms=args.horizon,
                          timeout_s=args.timeout, yrics=yrics, state=args.state, params=params)
    errors = [r for r in results if r.get("error")]
    readings = tuple(DYC_OF_READING) if args.dyc_reading == "both" else (args.dyc_reading,)
    text_parts, md_parts = [], []
    pairs = [(reading, y) for y in yrics for reading in readings]
    for reading, yric in pairs:
        dyc = DYC_OF_READING[reading]
        # the tables' DYC and YRIC columns: this pair's controllers
        part = [dict(r, controller={dyc: "dyc", yric: "yric"}.get(r["controller"], r["controller"]))
                for r in results if r["controller"] in ("off", dyc, yric)]
        t, m = tables(part, maneuvers, cases, args.paper, args.state)
        if len(pairs) > 1:
            t = f"DYC: the {reading} reading ({dyc}); YRIC: {yric}\n\n" + t
            m = f"#### DYC: the {reading} reading (`{dyc}`); YRIC: `{yric}`\n\n" + m
        if args.agreement:
            from hil.report.paper import agreement_markdown

            m = m + "\n" + agreement_markdown(part, maneuvers, cases) + "\n"
            t = t + "\n" + agreement_markdown(part, maneuvers, cases) + "\n"
        text_parts.append(t)
        md_parts.append(m)
    text, md = "\n".join(text_parts), "\n".join(md_parts)
    if params:  # not Table 1's car: say so above the tables
        car = car_label(params)
        text, md = car + "\n\n" + text, f"*{car}*\n\n" + md
    if args.markdown != "-":  # `--markdown -`: the Markdown alone on standard output
        print(text)
    for r in errors:
        print(f"warning: {r['scenario']['name']} case {r['case']} {r['controller']}: {r['error']}", file=sys.stderr)
    if args.json:
        write_json(args.json, results)
    if args.markdown:
        write_output(args.markdown, md + "\n")
    return 1 if errors else 0


def add_subparser(sub) -> None:
    p = sub.add_parser(NAME, help=HELP, description=HELP)
    p.add_argument("--scenario", "--scenarios", dest="scenario", default="dlc,sine,sine-implied,fishhook",
                   help="comma list of dlc, sine, sine-implied (the sine amplitude Table 6 implies), fishhook "
                        "(the scenarios of hil run --scenario)")
    # the former spelling, kept for one release (CHANGELOG)
    p.add_argument("--maneuvers", dest="scenario", help=argparse.SUPPRESS)
    p.add_argument("--cases", default="1,2,3,4", help="comma list of the paper's cases 1-4")
    p.add_argument("--paper", action="store_true", help="show the paper's values beside ours")
    p.add_argument("--dyc-reading", default="paper", choices=tuple(DYC_OF_READING) + ("both",),
                   help="the DYC baseline: paper (yaw weights at every step, default), gated (only where "
                        "YRIC's decision layer applies them) or both (the tables once per reading)")
    p.add_argument("--yric", default="yric", metavar="NAME[,NAME]",
                   help="the YRIC controllers (named presets; default yric, the paper's design): the tables "
                        "once per YRIC and DYC reading, the no-control and DYC runs shared")
    p.add_argument("--controller-option", action="append", default=[], metavar="KEY=VALUE",
                   help="a controller setting for DYC and YRIC (repeatable; as hil run --controller-option)")
    p.add_argument("--horizon", type=ranged("horizon_ms"), default=None, metavar="MS",
                   help="MPC prediction horizon of DYC and YRIC, ms (default: the paper's 50)")
    p.add_argument("--param", action="append", default=[], metavar="GROUP.FIELD=VALUE",
                   help="a what-if car: a plant and controller-model parameter over Table 1's for every run "
                        "(repeatable; the names of a hil sweep axis, e.g. vehicle.kr=-79868.6, SI units)")
    p.add_argument("--timeout", type=flag(1.0, 86400.0, "s"), default=3600.0, metavar="S",
                   help="wall-time limit of one run (default 3600 s: a loaded machine runs them slowly; a "
                        "hung run still ends)")
    p.add_argument("--agreement", action="store_true",
                   help="also count, per metric and cell, where the strict order none > DYC > YRIC holds in ours "
                        "and in the paper's tables, and YRIC's max-LTR reduction against the paper's")
    p.add_argument("--duration", type=ranged("duration_s"), default=None, metavar="S", help="override every run's duration")
    p.add_argument("--workers", type=flag(1, 256, integer=True), default=None, metavar="N",
                   help="worker processes of the embedded Dask cluster (default: one per core), as hil sweep --workers")
    p.add_argument("--jobs", dest="workers", type=flag(1, 256, integer=True), help=argparse.SUPPRESS)  # former spelling
    p.add_argument("--scheduler", default=None, metavar="tcp://HOST:PORT",
                   help="run the cells on an existing Dask cluster instead (as `hil sweep --scheduler`)")
    p.add_argument("-o", "--output", default=None, metavar="RESULTS.parquet",
                   help="also write the runs as a sweep results file (replaced if it exists)")
    p.add_argument("--state", default="truth", choices=("truth", "estimated"),
                   help="estimated: every cell also with the controller on estimated states (production sensors "
                        "and the estimator), its tables and estimation errors beside the truth-fed ones")
    p.add_argument("--json", default=None, metavar="FILE")
    p.add_argument("--markdown", default=None, metavar="FILE")
    p.set_defaults(func=cmd_compare)
    declare_files(p, inputs={"scenario": "--scenario"}, outputs={"json": "--json", "markdown": "--markdown"}, made={"output": "-o"})
