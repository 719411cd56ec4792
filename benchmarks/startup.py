"""Start-up of the `hil` command: what each command imports before it works, and what that costs.

    python benchmarks/startup.py [--tree PATH ...] [--repeat N] [--modules] [--markdown -]

For each checkout (`--tree`, default this one; with several, a column names each one's commit; e.g. a `git worktree add --detach` of another
commit) and each command below, run as a fresh process from the checkout's root with this
interpreter (so `-c`/`-m` import that checkout's `hil`; its dependencies are this environment's):

- `import hil.cli`: the entry point's own imports (and `python -X importtime -c "import hil.cli"`'s
  cumulative time of `hil.cli`, from one run);
- `hil log --help`: building the whole command line, no run (every subcommand's module is
  imported to register it);
- `hil run --duration 0.01`: the default run (lockstep, the yric profile, 5 ticks), almost all
  of it start-up.

Then, per checkout, the CPU time of importing pydantic and the profile models in a process that
has built the command line already (in-process `time.process_time()`, so the rest of start-up
and its noise do not enter): what a command that loads no profile saves.

Printed per command: whether pydantic was imported and how many modules (one `-X importtime`
run: deterministic), and the process's CPU time (user + system, `getrusage` of the child: less
sensitive to other load than wall-clock, not immune to it) and wall-clock time, median and 90th
percentile of `--repeat` runs without `-X importtime` (which adds its own cost).
`--modules` prints only the deterministic part (pydantic imported, number of the project's own
modules imported; the count of all modules depends on the installed packages' versions, 267 and
261 for `import hil.cli` in two venvs of one commit, and is printed only without `--modules`):
that is the figure docs/performance.md keeps under a `docs_figures.py` marker; the times depend on
the machine and its load and are quoted there with the command and the commit instead.

Note: with PYTHONDONTWRITEBYTECODE set (as on the development machine) each process compiles the
project's own modules anew; the figures are for the environment the command runs in.
"""

from __future__ import annotations

import argparse
import os
import resource
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
# The project's own top-level packages: how many of their modules a command imports depends on the
# commit alone; the count of all modules also depends on the installed packages' versions.
PROJECT = ("hil", "controller", "sim_ecu")

COMMANDS = (
    ("import hil.cli", ["-c", "import hil.cli"]),
    ("hil log --help", ["-m", "hil", "log", "--help"]),
    ("hil run --duration 0.01", ["-m", "hil", "run", "--duration", "0.01"]),
)


def _once(tree: Path, args: list[str], importtime: bool) -> tuple[float, float, dict[str, int]]:
    """(cpu s, wall s, {module: cumulative us} with `importtime`, else {}) of one process."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    flags = ["-X", "importtime"] if importtime else []
    proc = subprocess.run([sys.executable, *flags, *args], cwd=tree, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if proc.returncode != 0:
        sys.exit(f"startup: {' '.join(args)} in {tree} exited {proc.returncode}: "
                 f"{proc.stderr.strip().splitlines()[-1] if proc.stderr.strip() else ''}")
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    modules: dict[str, int] = {}
    for line in proc.stderr.splitlines():
        if line.startswith("import time:") and "|" in line:
            _, cumulative, name = line[len("import time:"):].split("|")
            if cumulative.strip().isdigit():
                modules[name.strip()] = int(cumulative)
    return cpu, wall, modules


MODELS_COST = ("import sys, time, hil.cli; hil.cli.build_parser(); t = time.process_time(); "
               "before = 'hil.profiles.models' in sys.modules; "
               "import hil.profiles.models; print('loaded' if before else time.process_time() - t)")


def _models_cost(tree: Path, repeat: int) -> list[float] | None:
    """CPU s of importing pydantic and the profile models (`hil.profiles.models`, whose classes
    build their validators on import) in a process that has built the command line already: what
    a command that loads no profile no longer pays. None: building the command line imported them."""
    out = []
    for _ in range(repeat):
        proc = subprocess.run([sys.executable, "-c", MODELS_COST], cwd=tree, capture_output=True, text=True)
        if proc.returncode != 0:
            sys.exit(f"startup: the models' import failed in {tree}")
        if proc.stdout.strip() == "loaded":
            return None
        out.append(float(proc.stdout.strip()))
    return out


def _pct(values: list[float], q: float) -> float:
    s = sorted(values)
    return s[min(len(s) - 1, round(q * (len(s) - 1)))]


def _commit(tree: Path) -> str:
    out = subprocess.run(["git", "-C", str(tree), "rev-parse", "--short", "HEAD"], capture_output=True, text=True)
    dirty = subprocess.run(["git", "-C", str(tree), "status", "--porcelain", "--untracked-files=no"],
                           capture_output=True, text=True).stdout.strip()
    return (out.stdout.strip() or "?") + ("+changes" if dirty else "")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--tree", action="append", type=Path, help="a checkout of this repository (repeatable)")
    ap.add_argument("--repeat", type=int, default=7)
    ap.add_argument("--modules", action="store_true", help="only the deterministic columns (one run each)")
    ap.add_argument("--markdown", metavar="FILE", help="'-' for standard output (the default)")
    args = ap.parse_args(argv)
    trees = [t.resolve() for t in (args.tree or [ROOT])]
    repeat = max(1, args.repeat)
    rows = []
    for tree in trees:
        label = _commit(tree)
        for name, cmd in COMMANDS:
            mods = _once(tree, cmd, importtime=True)[2]
            runs = [] if args.modules else [_once(tree, cmd, importtime=False) for _ in range(repeat)]
            own = sum(n.split(".")[0] in PROJECT for n in mods)
            row = ([label] if len(trees) > 1 else []) + [f"`{name}`", "yes" if "pydantic" in mods else "no", str(own)]
            if not args.modules:
                row.append(str(len(mods)))
            if not args.modules:
                cpu = [r[0] for r in runs]
                wall = [r[1] for r in runs]
                row += [f"{statistics.median(cpu):.2f} / {_pct(cpu, 0.9):.2f}",
                        f"{statistics.median(wall):.2f} / {_pct(wall, 0.9):.2f}"]
                row.append(f"{mods.get('hil.cli', 0) / 1e6:.2f}" if name == "import hil.cli" else "")
            rows.append(row)
    head = (["commit"] if len(trees) > 1 else []) + ["command", "pydantic imported", "the project's modules imported"]
    if not args.modules:
        head += ["all modules imported", f"CPU s, median / p90 of {repeat}", f"wall s, median / p90 of {repeat}", "`-X importtime` of hil.cli, s"]
    out = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    out += ["| " + " | ".join(r) + " |" for r in rows]
    if not args.modules:
        out.append("")
        for tree in trees:
            cost = _models_cost(tree, repeat)
            what = ("already imported by building the command line" if cost is None else
                    f"CPU {statistics.median(cost):.3f} s median, {_pct(cost, 0.9):.3f} s p90 of {repeat}")
            out.append(f"{_commit(tree)}: importing pydantic and the profile models after the command line is built: {what}")
    print("\n".join(out))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
