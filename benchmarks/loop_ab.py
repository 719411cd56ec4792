"""Two checkouts side by side in one run: CPU per simulated second of the lockstep closed loop
(the default double lane change at 2 ms, and `--fd` at 1 ms) and the controller's step
percentiles as `hil perf --controller-only` measures them (T = 1 ms, Np 50, Nc 10, refresh 5,
the states of a recorded double lane change).

    python benchmarks/loop_ab.py --tree BASE --tree . [--repeat 5] [--duration S] [--instructions]
                                 [--state estimated]

Every measurement is a child process (`python loop_ab.py workload TREE MODE ...`, the tree first
on sys.path, as `benchmarks/codec_instructions.py` does), and the trees take turns in every
repeat, so a busy spell of a shared machine hits both. Times are CPU times, never wall time:
per run, the child's own `time.process_time()` over the run (`hil.loop.runner.run`; start-up
excluded) and `resource.getrusage(RUSAGE_CHILDREN)` of the whole child (imports and DBC parsing
included; each tree's packages are byte-compiled first, as an installed package is); per
controller step, `time.thread_time_ns`. The table gives the median over the repeats (and
the range). `--instructions` adds the closed loop's instructions per 2 ms step by valgrind
callgrind (a count, not a time: load does not enter): the run at D (`--instructions-duration`)
and at 0.1 s, the difference over the steps between. The default D = 0.6 s counts the straight
run-in before the lane change, where the controller solves no QP (no control needed): the frame
path, the plant and the prediction; D = 8.1 counts the whole run, the QP's steps included (about
ten minutes on two cores).

The controller's states are recorded once (by the first tree, 8099 steps at 1 ms, as
`hil perf`) and pickled in the temporary directory (`yric-loop-ab-states.pkl`; delete it to
record anew), so both trees time the same inputs. The loops are truth-fed in every tree, as the
baselines' were; `--state estimated` runs them on the state estimator (trees that have one). Each tree's layout (today's `hil/loop`, or
the flat `hil/` before it) is told by its files, and a run checks that its runner came from its
tree. `--json FILE` is written after every repeat; `--report FILE` prints its table.
"""

from __future__ import annotations

import argparse
import json
import os
import pickle
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import _trees

STATES = Path(tempfile.gettempdir()) / "yric-loop-ab-states.pkl"


def _workload(tree: str, mode: str, arg: str) -> None:
    _trees.use(tree)
    if mode in ("loop", "fd"):
        RunConfig, run = _trees.runner(tree)

        duration = float(arg) if arg != "-" else None
        kw = {"duration": duration}
        if mode == "fd":
            kw.update(profile="yric-fd", tick=0.001)
        state = os.environ.get("LOOP_AB_STATE", "truth")
        if state != "truth":
            if not _trees.has_estimator(tree):
                raise SystemExit(f"{tree}: --state {state}: this tree's loop has no state estimator")
            kw["state"] = state
        c0 = time.process_time()
        res = run(RunConfig(**kw))
        cpu = time.process_time() - c0
        print(json.dumps({"cpu_s": cpu, "sim_s": res.timing["sim_s"], "error": res.error,
                          "file": __import__("hil").__file__}))
        return
    if mode == "states":
        from controller.params import DEFAULT
        if _trees.new_layout(tree):
            from hil.cli.perf import recorded_trajectory
        else:
            from hil.commands.perf import recorded_trajectory

        with open(arg, "wb") as f:
            pickle.dump(recorded_trajectory(DEFAULT), f)
        return
    if mode == "controller":
        from controller import ControllerConfig, make_controller
        from controller.params import DEFAULT

        with open(arg, "rb") as f:
            states = pickle.load(f)
        cfg = ControllerConfig(kind="yric", period=0.001, mpc_dt=0.001, np=50, nc=10, refresh_every=5,
                               formulation="condensed")
        ctl = make_controller(DEFAULT, cfg)
        cpu, refreshed, torque = [], [], []
        clock = time.thread_time_ns
        for st in states:
            c0 = clock()
            out = ctl.step(st)
            cpu.append(clock() - c0)
            refreshed.append(bool(out.diagnostics.get("refreshed")))
            torque.append(out.torque)
        print(json.dumps({"cpu_ns": cpu, "refreshed": refreshed, "torque_hash": hash(repr(torque))}))
        return
    raise SystemExit(f"unknown workload {mode}")


def _child(tree: str, mode: str, arg: str, valgrind: bool = False) -> tuple[dict, float, int | None]:
    """(the child's JSON, the child's CPU seconds by getrusage, instructions under valgrind)."""
    cmd = [sys.executable, __file__, "workload", tree, mode, arg]
    if valgrind:
        cmd = ["valgrind", "--tool=callgrind", "--callgrind-out-file=/dev/null"] + cmd
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    out = subprocess.run(cmd, capture_output=True, text=True, env=dict(os.environ, PYTHONHASHSEED="0"))
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if out.returncode != 0:
        sys.exit(f"workload {mode} in {tree} failed: {out.stderr.strip().splitlines()[-3:]}")
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    instr = None
    if valgrind:
        for line in out.stderr.splitlines():
            if "refs:" in line:
                instr = int(line.split("refs:")[1].replace(",", "").strip())
    lines = [ln for ln in out.stdout.splitlines() if ln.startswith("{")]
    return (json.loads(lines[-1]) if lines else {}), cpu, instr


def _byte_compile(tree: str) -> None:
    """Write the tree's packages' .pyc files first, as an installed package has them: where
    PYTHONDONTWRITEBYTECODE is set (this machine sets it) a module changed since its last .pyc
    would otherwise be compiled again in every child, a start-up cost of the checkout's history,
    not of its code."""
    import compileall

    for pkg in ("hil", "controller", "sim_ecu", "dbc"):
        if (Path(tree) / pkg).is_dir():
            compileall.compile_dir(str(Path(tree) / pkg), quiet=2)


def _pct(sorted_vals, q):
    if not sorted_vals:
        return float("nan")
    k = (len(sorted_vals) - 1) * q
    lo = int(k)
    hi = min(lo + 1, len(sorted_vals) - 1)
    return sorted_vals[lo] + (sorted_vals[hi] - sorted_vals[lo]) * (k - lo)


def _controller_stats(d: dict) -> dict:
    ms = [x / 1e6 for x in d["cpu_ns"]]
    s = sorted(ms)
    ref = sorted(x for x, r in zip(ms, d["refreshed"]) if r)
    oth = sorted(x for x, r in zip(ms, d["refreshed"]) if not r)
    return {"median": _pct(s, 0.5), "p99": _pct(s, 0.99), "p99.9": _pct(s, 0.999), "max": s[-1],
            "refresh median": _pct(ref, 0.5), "other median": _pct(oth, 0.5),
            "refresh / other": _pct(ref, 0.5) / _pct(oth, 0.5), "torque_hash": d["torque_hash"]}


def _report(trees: list, results: dict, repeats: int, skip=()) -> None:
    """The side-by-side table: medians over the repeats and their ranges; with two trees or more,
    the ratio last/first of the medians, the median of the repeats' own ratios (the two trees of a
    repeat run back to back, so a slow spell of the machine that lasts longer than a pair moves
    both) and the ratio of the minima."""
    names = [Path(t).name for t in trees]

    def med(t, mode, key):
        vals = [r[key] for r in results[t][mode]]
        return statistics.median(vals), min(vals), max(vals)

    w = max(14, *(len(n) + 2 for n in names))
    print()
    print(f"{'median of ' + str(repeats) + ' (range)':<44}" + "".join(f"{n:>{w + 16}}" for n in names)
          + ("   ratio last/first: medians, pairs, minima" if len(trees) > 1 else ""))
    rows = [("loop", "cpu per sim s", "2 ms loop: CPU s per simulated s"),
            ("loop", "child cpu per sim s", "  same, whole process (start-up included)"),
            ("loop", "realtime factor (cpu)", "  real-time factor on CPU time"),
            ("fd", "cpu per sim s", "--fd 1 ms loop: CPU s per simulated s"),
            ("fd", "child cpu per sim s", "  same, whole process (start-up included)"),
            ("controller", "median", "controller step CPU median, ms"),
            ("controller", "p99", "  p99, ms"),
            ("controller", "p99.9", "  p99.9, ms"),
            ("controller", "max", "  max, ms"),
            ("controller", "refresh median", "  relinearisation steps' median, ms"),
            ("controller", "other median", "  other steps' median, ms"),
            ("controller", "refresh / other", "  ratio of the two medians")]
    for mode, key, label in rows:
        if mode in skip or not all(results[t][mode] for t in trees):
            continue
        cells = [med(t, mode, key) for t in trees]
        line = f"{label:<44}" + "".join(f"{m:>{w}.4f} ({lo:.3f}-{hi:.3f})" for m, lo, hi in cells)
        if len(trees) > 1:
            first = [r[key] for r in results[trees[0]][mode]]
            last = [r[key] for r in results[trees[-1]][mode]]
            pairs = statistics.median(b / a for a, b in zip(first, last))
            line += f"   {cells[-1][0] / cells[0][0]:.3f}  {pairs:.3f}  {cells[-1][1] / cells[0][1]:.3f}"
        print(line)
    if all(results[t]["controller"] for t in trees):
        hashes = [{r["torque_hash"] for r in results[t]["controller"]} for t in trees]
        print(f"controller outputs identical in every run and tree: {len(set().union(*hashes)) == 1}")
    if all("instructions per 2 ms step" in results[t] for t in trees):
        cells = [results[t]["instructions per 2 ms step"] for t in trees]
        print(f"{'instructions per 2 ms step (callgrind)':<44}" + "".join(f"{c:>{w + 16},.0f}" for c in cells)
              + (f"   {cells[-1] / cells[0]:.3f}" if len(trees) > 1 else ""))


def main() -> None:
    if len(sys.argv) > 1 and sys.argv[1] == "workload":
        _workload(*sys.argv[2:5])
        return
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tree", action="append", default=None, metavar="PATH",
                    help="a checkout to measure (repeat to compare; the first is the reference)")
    ap.add_argument("--repeat", type=int, default=5, help="runs per tree and measurement, interleaved (default 5; "
                                                         "0 with --instructions: the counts alone)")
    ap.add_argument("--duration", type=float, default=None, help="simulated s of the closed loops (default: the "
                                                                   "scenario's 8.1 s)")
    ap.add_argument("--state", choices=("truth", "estimated"), default="truth",
                    help="what feeds the controller in the closed loops: the plant's states (default, as in "
                         "every tree) or the estimator on the sensor frames (today's `hil run` default; trees "
                         "that have it)")
    ap.add_argument("--skip", action="append", default=[], choices=("loop", "fd", "controller"),
                    help="leave a measurement out")
    ap.add_argument("--instructions", action="store_true", help="also count instructions per 2 ms step (valgrind)")
    ap.add_argument("--instructions-duration", type=float, default=0.6, metavar="S",
                    help="the instruction count's longer run, s (default 0.6: the run-in, no QP solved yet; 8.1: "
                         "the whole run; the difference to 0.1 s is taken)")
    ap.add_argument("--json", metavar="FILE", help="write every figure as JSON (after every repeat too)")
    ap.add_argument("--report", metavar="FILE", help="print the table of a JSON file written by --json, and stop")
    args = ap.parse_args()
    if args.report:
        d = json.loads(Path(args.report).read_text())
        _report(d["trees"], d["results"], d.get("repeats_done", args.repeat))
        return
    trees = [str(Path(t).resolve()) for t in (args.tree or [str(Path(__file__).resolve().parents[1])])]
    os.environ["LOOP_AB_STATE"] = args.state  # read by every workload child
    dur = "-" if args.duration is None else repr(args.duration)
    results: dict = {t: {"loop": [], "fd": [], "controller": []} for t in trees}
    for t in trees:
        _byte_compile(t)
    if "controller" not in args.skip and not STATES.exists():
        print(f"recording the controller's states with {trees[0]} ...", flush=True)
        _child(trees[0], "states", str(STATES))
    for rep in range(args.repeat):
        for mode in ("loop", "fd", "controller"):
            if mode in args.skip:
                continue
            for t in (trees if rep % 2 == 0 else trees[::-1]):  # alternate who goes first
                d, child_cpu, _ = _child(t, mode, str(STATES) if mode == "controller" else dur)
                if mode == "controller":
                    results[t][mode].append(_controller_stats(d))
                else:
                    if d.get("error"):
                        sys.exit(f"{mode} run in {t}: {d['error']}")
                    if not d["file"].startswith(t):
                        sys.exit(f"{t}: imported hil from {d['file']}, not from the tree")
                    results[t][mode].append({"cpu per sim s": d["cpu_s"] / d["sim_s"],
                                             "child cpu per sim s": child_cpu / d["sim_s"],
                                             "realtime factor (cpu)": d["sim_s"] / d["cpu_s"]})
        print(f"repeat {rep + 1}/{args.repeat} done", flush=True)
        if args.json:  # what is measured so far survives an interrupted run
            Path(args.json).write_text(json.dumps({"trees": trees, "results": results, "repeats_done": rep + 1}))
    if args.instructions:
        from concurrent.futures import ThreadPoolExecutor

        jobs = [(t, d) for t in trees for d in (args.instructions_duration, 0.1)]
        with ThreadPoolExecutor(max_workers=len(jobs)) as pool:  # one valgrind process each
            counts = dict(zip(jobs, pool.map(lambda j: _child(j[0], "loop", repr(j[1]), valgrind=True)[2], jobs)))
        steps = round((args.instructions_duration - 0.1) / 0.002)
        for t in trees:
            results[t]["instructions per 2 ms step"] = (counts[(t, args.instructions_duration)] - counts[(t, 0.1)]) / steps

    _report(trees, results, args.repeat, args.skip)
    if args.json:
        Path(args.json).write_text(json.dumps({"trees": trees, "results": results, "repeats_done": args.repeat},
                                              indent=1))


if __name__ == "__main__":
    if shutil.which("valgrind") is None and "--instructions" in sys.argv:
        sys.exit("valgrind is needed for --instructions (apt-get install valgrind)")
    main()
