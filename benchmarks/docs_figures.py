"""Figures in docs/ that cannot drift: every marked table is the output of the command named on it.

    python benchmarks/docs_figures.py --check [--cheap] [--only TEXT] [--jobs N] [FILE ...]
    python benchmarks/docs_figures.py --update [--cheap] [--only TEXT] [--jobs N] [FILE ...]
    python benchmarks/docs_figures.py --list [FILE ...]

A figure in a Markdown file is the text between an opening and a closing marker:

    <!-- figure: COMMAND -->
    | the | table | COMMAND printed |
    ...
    <!-- /figure -->

    <!-- figure cheap: COMMAND -->   (the same, and part of the `--cheap` subset CI re-runs)

COMMAND is a shell command run from the repository root with this interpreter's `bin/` first on
PATH (so `hil` and `python` are this environment's). Its standard output, stripped of trailing
blank lines, is the figure; it must print only the figure (`hil compare --markdown -`,
`python benchmarks/period_study.py --markdown -`, ...) and only figures that do not depend on the
machine (no wall-clock timings). A command that exits non-zero is an error, never a figure.

Directly after the figure, inside the markers, `--update` writes one provenance line,

    <sub>Output of `COMMAND` on commit abc1234[+changes].</sub>

(the commit checked out when it ran; "+changes" when tracked files other than docs/ differed
from it before or after the commands ran, or HEAD moved meanwhile). `--check` ignores that
line: it compares the figure alone.

--update   re-runs the selected figures' commands and rewrites their blocks in place.
--check    re-runs them and diffs against the files: prints a unified diff per figure that
           moved and exits 1; exits 0 when every selected figure is what its command prints.
--cheap    only the figures marked `figure cheap:` (the CI subset: seconds to minutes).
--only     only figures whose file path or command contains TEXT (repeatable).
--jobs     distinct commands run in parallel (each runs once even if several figures name it).
FILE       Markdown files to scan (default: every docs/*.md and README.md).

To add figures to another document, put the markers around its table and run `--update` on it;
nothing here knows which documents or commands exist. Exit 2 on a malformed marker (an opening
without its closing marker, a nested one) or a command that fails.
"""

from __future__ import annotations

import argparse
import difflib
import os
import re
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
OPEN = re.compile(r"^<!-- figure(?P<cheap> cheap)?: (?P<cmd>.+?) -->\s*$")
CLOSE = re.compile(r"^<!-- /figure -->\s*$")
PROVENANCE = re.compile(r"^<sub>Output of `.*` on commit [0-9a-f]+(\+changes)?\.</sub>\s*$")


class FigureError(Exception):
    """A malformed marker or a failed command (one line)."""


@dataclass
class Figure:
    path: Path
    start: int  # line index of the opening marker
    end: int  # line index of the closing marker
    command: str
    cheap: bool
    body: list[str]  # the figure's lines (without the provenance line)

    @property
    def where(self) -> str:
        return f"{self.path.relative_to(ROOT) if self.path.is_relative_to(ROOT) else self.path}:{self.start + 1}"


def parse(path: Path) -> list[Figure]:
    lines = path.read_text().split("\n")
    figures, current = [], None
    for i, line in enumerate(lines):
        m = OPEN.match(line)
        if m:
            if current is not None:
                raise FigureError(f"{path}:{i + 1}: a figure opens inside the figure of line {current[0] + 1}")
            current = (i, m.group("cmd"), bool(m.group("cheap")))
        elif CLOSE.match(line):
            if current is None:
                raise FigureError(f"{path}:{i + 1}: a closing figure marker without an opening one")
            start, cmd, cheap = current
            body = [ln for ln in lines[start + 1 : i] if not PROVENANCE.match(ln)]
            while body and not body[-1].strip():
                body.pop()
            while body and not body[0].strip():
                body.pop(0)
            figures.append(Figure(path, start, i, cmd, cheap, body))
            current = None
    if current is not None:
        raise FigureError(f"{path}:{current[0] + 1}: figure marker never closed (<!-- /figure -->)")
    return figures


def run_command(command: str) -> list[str]:
    env = dict(os.environ)
    env["PATH"] = str(Path(sys.executable).parent) + os.pathsep + env.get("PATH", "")
    env.setdefault("PYTHONHASHSEED", "0")
    proc = subprocess.run(command, shell=True, cwd=ROOT, env=env, capture_output=True, text=True)
    if proc.returncode != 0:
        tail = (proc.stderr.strip().splitlines() or ["(no output)"])[-1]
        raise FigureError(f"`{command}` exited {proc.returncode}: {tail}")
    out = proc.stdout.rstrip("\n").split("\n")
    while out and not out[-1].strip():
        out.pop()
    return out


def commit() -> str:
    def git(*args):
        return subprocess.run(("git",) + args, cwd=ROOT, capture_output=True, text=True).stdout.strip()

    head = git("rev-parse", "--short", "HEAD") or "0000000"
    dirty = git("status", "--porcelain", "--untracked-files=no", "--", ".", ":(exclude)docs", ":(exclude)README.md")
    return head + ("+changes" if dirty else "")


def default_files() -> list[Path]:
    return sorted((ROOT / "docs").glob("*.md")) + [ROOT / "README.md"]


def select(figures: list[Figure], cheap: bool, only: list[str]) -> list[Figure]:
    out = []
    for f in figures:
        if cheap and not f.cheap:
            continue
        if only and not any(t in str(f.path) or t in f.command for t in only):
            continue
        out.append(f)
    return out


def _keys(figures: list[Figure]) -> list[tuple[str, int]]:
    """(command, occurrence) per figure: a block's identity that survives edits elsewhere in the
    file while its command runs (line numbers do not)."""
    seen: dict[str, int] = {}
    out = []
    for f in figures:
        seen[f.command] = seen.get(f.command, -1) + 1
        out.append((f.command, seen[f.command]))
    return out


def _keys_by_file(figures: list[Figure]) -> list[tuple[str, int]]:
    by_path = {}
    for f in figures:
        by_path.setdefault(f.path, []).append(f)
    index = {id(f): k for fs in by_path.values() for f, k in zip(fs, _keys(fs))}
    return [index[id(f)] for f in figures]


def rewrite(path: Path, new_bodies: dict, provenance: dict) -> None:
    """Replace the blocks keyed (command, occurrence) in the file as it is now (bottom-up)."""
    lines = path.read_text().split("\n")
    figures = parse(path)
    for f, key in sorted(zip(figures, _keys(figures)), key=lambda fk: -fk[0].start):
        if key in new_bodies:
            lines[f.start + 1 : f.end] = new_bodies[key] + ["", provenance[key]]
    path.write_text("\n".join(lines))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    mode = ap.add_mutually_exclusive_group(required=True)
    mode.add_argument("--check", action="store_true", help="re-run and diff; exit 1 if a figure moved")
    mode.add_argument("--update", action="store_true", help="re-run and rewrite the figures in place")
    mode.add_argument("--list", action="store_true", help="list the figures and their commands")
    ap.add_argument("--cheap", action="store_true", help="only figures marked `figure cheap:`")
    ap.add_argument("--only", action="append", default=[], metavar="TEXT",
                    help="only figures whose file or command contains TEXT (repeatable)")
    ap.add_argument("--jobs", type=int, default=1, help="distinct commands run in parallel (default 1)")
    ap.add_argument("files", nargs="*", type=Path)
    a = ap.parse_args(argv)
    files = [p.resolve() for p in a.files] or default_files()
    try:
        figures = [f for p in files if p.exists() for f in parse(p)]
    except FigureError as exc:
        print(f"docs_figures: {exc}", file=sys.stderr)
        return 2
    chosen = select(figures, a.cheap, a.only)
    if a.list:
        for f in chosen:
            print(f"{f.where}  {'cheap ' if f.cheap else ''}{f.command}")
        return 0
    if not chosen:
        print("docs_figures: no figure selected", file=sys.stderr)
        return 2
    commands = list(dict.fromkeys(f.command for f in chosen))
    rev_before = commit() if a.update else None
    outputs: dict[str, list[str]] = {}
    try:
        with ThreadPoolExecutor(max(1, a.jobs)) as ex:
            for cmd, out in zip(commands, ex.map(run_command, commands)):
                outputs[cmd] = out
    except FigureError as exc:
        print(f"docs_figures: {exc}", file=sys.stderr)
        return 2
    if a.update:
        # the tree read before and after the commands: an edit or a checkout made while they ran
        # (they can take an hour) must not be stamped as the clean commit
        rev = commit()
        if rev != rev_before:
            rev = rev_before.removesuffix("+changes") + "+changes"
        by_file: dict[Path, tuple[dict, dict]] = {}
        keys = dict(zip(map(id, figures), _keys_by_file(figures)))
        for f in chosen:
            bodies, prov = by_file.setdefault(f.path, ({}, {}))
            bodies[keys[id(f)]] = outputs[f.command]
            prov[keys[id(f)]] = f"<sub>Output of `{f.command}` on commit {rev}.</sub>"
        for path, (bodies, prov) in by_file.items():
            rewrite(path, bodies, prov)
        print(f"docs_figures: {len(chosen)} figure(s) updated from {len(commands)} command(s), commit {rev}")
        return 0
    moved = 0
    for f in chosen:
        new = outputs[f.command]
        if new != f.body:
            moved += 1
            sys.stdout.writelines(difflib.unified_diff([ln + "\n" for ln in f.body], [ln + "\n" for ln in new],
                                                       f"{f.where} (documented)", f"`{f.command}` (now)"))
    if moved:
        print(f"docs_figures: {moved} of {len(chosen)} figure(s) moved; "
              f"`python benchmarks/docs_figures.py --update` rewrites them (then review and commit)")
        return 1
    print(f"docs_figures: {len(chosen)} figure(s) match their commands")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
