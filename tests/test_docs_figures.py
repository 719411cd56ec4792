"""The documented figures cannot drift (benchmarks/docs_figures.py).

The mechanism on a scratch document (a figure that moves fails the check, `--update` makes it
pass again, a malformed marker or a failing command is an error), then the real docs' cheap
figures (one double-lane-change row per controller, one period-study row) re-run against what
docs/ says: a plant or controller change that moves one of them fails here until the docs follow.
"""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

from tests.benchmark_module import load_benchmark

ROOT = Path(__file__).resolve().parents[1]


df = load_benchmark("docs_figures")


def _doc(tmp_path, value: str, cheap: bool = True) -> Path:
    p = tmp_path / "doc.md"
    tag = "figure cheap" if cheap else "figure"
    cmd = f"{sys.executable} -c \"print('| a |'); print('|---|'); print('| {value} |')\""
    p.write_text(f"# t\n\ntext above\n\n<!-- {tag}: {cmd} -->\n| a |\n|---|\n| 1 |\n<!-- /figure -->\n\ntext below\n")
    return p


def test_a_figure_that_matches_passes_and_one_that_moved_fails(tmp_path, capsys):
    p = _doc(tmp_path, "1")
    assert df.main(["--check", str(p)]) == 0
    p2 = _doc(tmp_path, "2")
    assert df.main(["--check", str(p2)]) == 1
    out = capsys.readouterr().out
    assert "-| 1 |" in out and "+| 2 |" in out and "1 of 1 figure(s) moved" in out


def test_update_rewrites_only_the_block_and_then_the_check_passes(tmp_path):
    p = _doc(tmp_path, "7")
    assert df.main(["--update", str(p)]) == 0
    text = p.read_text()
    assert "| 7 |" in text and "| 1 |" not in text
    assert text.startswith("# t\n\ntext above\n\n<!-- figure cheap:") and text.endswith("<!-- /figure -->\n\ntext below\n")
    assert "<sub>Output of `" in text and " on commit " in text
    assert df.main(["--check", str(p)]) == 0  # the provenance line is not part of the figure
    assert df.main(["--update", str(p)]) == 0
    assert p.read_text().count("<sub>Output of") == 1  # not stacked


@pytest.mark.parametrize("before, after, stamp", [
    ("abc1234", "abc1234", "abc1234"),  # a clean tree throughout
    ("abc1234", "abc1234+changes", "abc1234+changes"),  # code edited while the commands ran
    ("abc1234", "def5678", "abc1234+changes"),  # HEAD moved (a commit or checkout) meanwhile
    ("abc1234+changes", "abc1234", "abc1234+changes"),  # dirty at the start, committed back
])
def test_the_stamp_reads_the_tree_before_and_after_the_commands(tmp_path, monkeypatch, before, after, stamp):
    reads = iter((before, after))
    monkeypatch.setattr(df, "commit", lambda: next(reads))
    p = _doc(tmp_path, "5")
    assert df.main(["--update", str(p)]) == 0
    assert f" on commit {stamp}.</sub>" in p.read_text()


def test_cheap_selects_only_marked_figures(tmp_path):
    p = _doc(tmp_path, "2", cheap=False)  # moved, but not in the cheap subset
    assert df.main(["--check", "--cheap", str(p)]) == 2  # nothing selected
    assert df.main(["--check", str(p)]) == 1


def test_malformed_markers_and_failing_commands_are_errors(tmp_path, capsys):
    p = tmp_path / "bad.md"
    p.write_text("<!-- figure: echo x -->\n| x |\n")
    assert df.main(["--check", str(p)]) == 2
    p.write_text("<!-- figure: echo x -->\n<!-- figure: echo y -->\n<!-- /figure -->\n")
    assert df.main(["--check", str(p)]) == 2
    p.write_text(f"<!-- figure: {sys.executable} -c 'raise SystemExit(3)' -->\n| x |\n<!-- /figure -->\n")
    assert df.main(["--check", str(p)]) == 2
    assert "exited 3" in capsys.readouterr().err


def test_the_docs_have_cheap_figures_for_ci():
    figures = [f for p in df.default_files() for f in df.parse(p)]
    cheap = [f for f in figures if f.cheap]
    cmds = " ".join(f.command for f in cheap)
    assert "hil compare" in cmds and "period_study.py" in cmds
    for f in figures:
        assert f.body, f"{f.where}: empty figure"


def test_the_documented_cheap_figures_are_what_their_commands_print_now(capsys):
    """Re-runs the cheap figures (a few closed loops): fails when a plant or controller change
    moves a documented figure."""
    rc = df.main(["--check", "--cheap", "--jobs", "2"])
    captured = capsys.readouterr()
    assert rc == 0, captured.out + captured.err
