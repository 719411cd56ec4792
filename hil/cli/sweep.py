"""`hil sweep SPEC.toml`: many closed loops on Dask, one Parquet row each; `hil sweep-plot`: maps."""

from __future__ import annotations

import argparse

import sys
from pathlib import Path

from hil.errors import HilError
from hil.cli._files import declare_files

NAME = "sweep"
HELP = "run a sweep spec (grids and seeded random samples of `hil run`) on Dask; results as Parquet"
PLOT_NAME = "sweep-plot"
PLOT_HELP = "stability maps (heat maps per controller) and histograms from a sweep's Parquet results"


def _axes(text: str | None):
    if text is None:
        return None
    parts = [x.strip() for x in text.split(",") if x.strip()]
    if len(parts) != 2:
        raise HilError(f"--map-axes {text!r}: give two columns, e.g. speed_kmh,mu")
    return tuple(parts)


def cmd_sweep(args) -> int:
    from hil.sweep import load_spec, run_sweep

    spec = load_spec(args.spec)
    out = Path(args.output) if args.output else Path(Path(args.spec).stem + ".parquet")
    if out.suffix.lower() != ".parquet":
        raise HilError(f"-o {out}: the results are Parquet; name the file *.parquet")
    if args.resume and args.force:
        raise HilError("--resume keeps the results in the file and --force replaces them: give one")
    if args.workers is not None and args.workers < 1:
        raise HilError("--workers must be >= 1")
    if args.scheduler and args.workers is not None:
        raise HilError("--workers sizes the embedded cluster; an existing cluster (--scheduler) has its own")
    axes = _axes(args.map_axes)
    if args.dry_run:
        from hil.sweep.spec import describe_inputs

        pts = spec.points()
        print(f"{spec.name}: {spec.describe()}")
        for p in pts:
            print(f"  {p['index']:5d} {p['key']}  {describe_inputs(p['inputs'])}")
        return 0
    print(f"{spec.name}: {spec.describe()}", file=sys.stderr)
    try:
        summary = run_sweep(spec, out, scheduler=args.scheduler, workers=args.workers, resume=args.resume,
                            force=args.force)
    except KeyboardInterrupt:
        print(f"hil: the finished runs are kept beside {out}; go on with: hil sweep {args.spec} -o {out} --resume",
              file=sys.stderr)
        raise
    print(summary.line())
    print(f"results: {out} ({summary.rows} rows)")
    if args.plot:
        from hil.sweep.maps import plot_results

        for f in plot_results(out, args.plot, axes=axes, aggregate=args.aggregate):
            print(f"plot: {f}")
    return 1 if summary.failed else 0


def cmd_sweep_plot(args) -> int:
    from hil.sweep.maps import plot_results

    for f in plot_results(args.results, args.plot, axes=_axes(args.map_axes), aggregate=args.aggregate):
        print(f"plot: {f}")
    return 0


def _plot_options(p) -> None:
    p.add_argument("--map-axes", default=None, metavar="X,Y",
                   help="the two columns of the heat maps (default: the first two numeric grid axes)")
    p.add_argument("--aggregate", default="max", choices=("max", "mean", "median"),
                   help="how the runs of one map cell (other axes, random samples) are combined (default "
                        "max: the worst case); the spin map always shows the fraction of runs that spun")


def add_subparser(sub) -> None:
    p = sub.add_parser(NAME, help=HELP, description=HELP + ". Each point is exactly `hil run`'s closed loop "
                       "over CAN. Default engine: an embedded Dask LocalCluster, one worker process per core.")
    p.add_argument("spec", metavar="SPEC.toml", help="the sweep spec (see examples/sweep-small.toml)")
    p.add_argument("-o", "--output", default=None, metavar="RESULTS.parquet",
                   help="results file (default: the spec's name .parquet in this directory)")
    p.add_argument("--scheduler", default=None, metavar="tcp://HOST:PORT",
                   help="run on an existing Dask cluster (its workers need this package installed)")
    p.add_argument("--workers", type=int, default=None, metavar="N",
                   help="worker processes of the embedded cluster (default: one per core)")
    p.add_argument("--resume", action="store_true", help="keep the results already in the file; run the rest")
    p.add_argument("--force", action="store_true", help="replace an existing results file")
    p.add_argument("--plot", default=None, metavar="DIR", help="then draw the stability maps into DIR")
    p.add_argument("--dry-run", action="store_true", help="list the points and their keys; run nothing")
    _plot_options(p)
    p.set_defaults(func=cmd_sweep)
    declare_files(p, inputs={"spec": "SPEC.toml"}, made={"output": "-o"}, dirs={"plot": "--plot"})

    q = sub.add_parser(PLOT_NAME, help=PLOT_HELP, description=PLOT_HELP)
    q.add_argument("results", metavar="RESULTS.parquet")
    q.add_argument("--plot", dest="plot", default="sweep-maps", metavar="DIR",
                   help="directory of the PNGs (default sweep-maps), as hil sweep --plot DIR")
    q.add_argument("-o", "--output", dest="plot", help=argparse.SUPPRESS)  # the former spelling, kept for one release
    _plot_options(q)
    q.set_defaults(func=cmd_sweep_plot)
    declare_files(q, inputs={"results": "RESULTS.parquet"}, dirs={"plot": "--plot"})
