"""Results unchanged? The golden set of closed-loop runs in two checkouts, their lockstep logs
compared byte for byte and their metrics value for value.

    python benchmarks/golden_logs.py --tree BASE --tree . [--out DIR] [--run NAME ...] [--rtol 1e-9]

Every run is `hil run ARGS --log DIR/TREE/NAME.log --json DIR/TREE/NAME.json` in a child process
with the tree first on sys.path (`python golden_logs.py child TREE ARGS...`, checked to import
`hil` from the tree, as the other A/B benchmarks do), two at a time. The logs are candump text
stamped from the lockstep clock (a fixed epoch), so the same run gives the same bytes: `cmp`
equality is the test. Where logs differ, the JSON metrics say by how much: each number's relative
difference against `--rtol` (an optimisation that changes floating-point rounding must keep them
within 1e-9). Exit 0 when every run's log is identical, or (`--allow-rounding`) its metrics within
the tolerance; 1 otherwise; 2 when a run fails in a tree (an option it does not have, say: the
run is reported, not compared).

`--run` picks runs of the set by name (repeatable; default all of them):
"""

from __future__ import annotations

import argparse
import filecmp
import json
import math
import os
import runpy
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import _trees

# name: the `hil run` arguments (besides --log and --json)
RUNS = {
    "dlc-yric": ["--scenario", "dlc", "--controller", "yric"],
    "dlc-dyc": ["--scenario", "dlc", "--controller", "dyc"],
    "dlc-off": ["--scenario", "dlc", "--controller", "off"],
    "sine-yric": ["--scenario", "sine", "--controller", "yric"],
    "fishhook-yric": ["--scenario", "fishhook", "--controller", "yric"],
    "fishhook-dyc": ["--scenario", "fishhook", "--controller", "dyc"],
    "dlc-fd": ["--scenario", "dlc", "--controller", "yric", "--fd", "--tick", "1"],
    "dlc-odrive": ["--scenario", "dlc", "--controller", "yric", "--profile", "odrive"],
    "dlc-truth": ["--scenario", "dlc", "--controller", "yric", "--state", "truth"],
    "sine-truth": ["--scenario", "sine", "--controller", "yric", "--state", "truth"],
}
__doc__ += "".join(f"\n    {name:<14} hil run {' '.join(args)}" for name, args in RUNS.items()) + "\n"


def _child(tree: str, argv: list[str]) -> None:
    """`hil run argv` with the tree's own modules."""
    root = _trees.use(tree)
    sys.argv = ["hil", "run", *argv]
    import hil

    if not str(Path(hil.__file__).resolve()).startswith(root):
        sys.exit(f"{tree}: hil was imported from {hil.__file__}, not from the tree")
    runpy.run_module("hil", run_name="__main__")


def _run(tree: str, name: str, out: Path) -> dict:
    d = out / Path(tree).name
    d.mkdir(parents=True, exist_ok=True)
    log, js = d / f"{name}.log", d / f"{name}.json"
    cmd = [sys.executable, __file__, "child", tree, *RUNS[name], "--log", str(log), "--json", str(js)]
    p = subprocess.run(cmd, capture_output=True, text=True, env=dict(os.environ, PYTHONHASHSEED="0"))
    if p.returncode != 0 or not log.is_file() or not js.is_file():
        last = (p.stderr.strip().splitlines() or ["(no output)"])[-1]
        return {"ok": False, "error": f"exit {p.returncode}: {last}"}
    return {"ok": True, "log": log, "metrics": json.loads(js.read_text()).get("metrics", {})}


def _numbers(value, path=""):
    """(path, number) of every number in a metrics value (nested lists and dicts walked)."""
    if isinstance(value, bool) or value is None or isinstance(value, str):
        yield path, value
    elif isinstance(value, (int, float)):
        yield path, float(value)
    elif isinstance(value, dict):
        for k in sorted(value):
            yield from _numbers(value[k], f"{path}.{k}" if path else str(k))
    elif isinstance(value, (list, tuple)):
        for i, v in enumerate(value):
            yield from _numbers(v, f"{path}[{i}]")
    else:
        yield path, repr(value)


def compare_metrics(a: dict, b: dict) -> tuple[bool, float, str]:
    """(every entry equal, the largest relative difference of the numbers, where it is). A key in
    one and not the other, or a non-number that differs, is an infinite difference."""
    fa, fb = dict(_numbers(a)), dict(_numbers(b))
    worst, where = 0.0, ""
    for key in sorted(set(fa) | set(fb)):
        x, y = fa.get(key, KeyError), fb.get(key, KeyError)
        if x == y or (isinstance(x, float) and isinstance(y, float) and math.isnan(x) and math.isnan(y)):
            continue
        if isinstance(x, float) and isinstance(y, float) and math.isfinite(x) and math.isfinite(y):
            rel = abs(x - y) / max(abs(x), abs(y))
        else:
            rel = math.inf
        if rel > worst:
            worst, where = rel, key
    return worst == 0.0, worst, where


def main() -> int:
    if len(sys.argv) > 2 and sys.argv[1] == "child":
        _child(sys.argv[2], sys.argv[3:])
        return 0
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter, epilog=__doc__)
    ap.add_argument("--tree", action="append", required=True, metavar="PATH",
                    help="a checkout (twice: the reference first, then the one to check)")
    ap.add_argument("--out", type=Path, default=Path("/tmp/yric-golden"), metavar="DIR",
                    help="where the logs and reports go, a directory per tree (default /tmp/yric-golden)")
    ap.add_argument("--run", action="append", choices=sorted(RUNS), metavar="NAME",
                    help="a run of the set (repeatable; default all)")
    ap.add_argument("--rtol", type=float, default=1e-9, help="metrics' relative tolerance (default 1e-9)")
    ap.add_argument("--allow-rounding", action="store_true",
                    help="a log that differs passes if every metric is within --rtol")
    ap.add_argument("--jobs", type=int, default=2, help="runs at once (default 2)")
    args = ap.parse_args()
    if len(args.tree) != 2:
        ap.error("give --tree twice: the reference, then the checkout to check")
    trees = [str(Path(t).resolve()) for t in args.tree]
    if Path(trees[0]).name == Path(trees[1]).name:
        ap.error("the two trees need different directory names (their logs go into DIR/NAME)")
    names = args.run or list(RUNS)
    jobs = [(t, n) for n in names for t in trees]
    with ThreadPoolExecutor(max_workers=max(1, args.jobs)) as pool:
        done = dict(zip(jobs, pool.map(lambda j: _run(j[0], j[1], args.out), jobs)))

    status = 0
    print(f"{'run':<15}{'log bytes':>12}  {'logs':<10}{'metrics':<10}largest relative difference")
    for n in names:
        a, b = done[(trees[0], n)], done[(trees[1], n)]
        if not (a["ok"] and b["ok"]):
            for t, r in ((trees[0], a), (trees[1], b)):
                if not r["ok"]:
                    print(f"{n:<15}{'':>12}  not run in {Path(t).name}: {r['error']}")
            status = max(status, 2)
            continue
        same_log = filecmp.cmp(a["log"], b["log"], shallow=False)
        equal, worst, where = compare_metrics(a["metrics"], b["metrics"])
        size = a["log"].stat().st_size
        print(f"{n:<15}{size:>12,}  {'identical' if same_log else 'DIFFER':<10}{'equal' if equal else 'differ':<10}"
              + ("" if equal else f"{worst:.2e} ({where})"))
        if not same_log and not (args.allow_rounding and worst <= args.rtol):
            status = max(status, 1)
    print(f"logs in {args.out}/{{{Path(trees[0]).name},{Path(trees[1]).name}}}")
    return status


if __name__ == "__main__":
    sys.exit(main())
