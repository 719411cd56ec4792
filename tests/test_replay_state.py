"""`hil replay --state auto` (the default): the state source decided once, from the start of the
log (CTRL_EST_STATE within its first 100 DBC cycles, 1 s), then the replay's own pass."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def hil(*argv):
    return subprocess.run([sys.executable, "-m", "hil", *map(str, argv)], capture_output=True, text=True, cwd=ROOT,
                          timeout=600, env={**__import__("os").environ, "HIL_NO_PROGRESS": "1"})


@pytest.fixture(scope="module")
def logs(tmp_path_factory):
    d = tmp_path_factory.mktemp("replay-state")
    out = {}
    for state in ("truth", "estimated"):
        out[state] = d / f"{state}.log"
        r = hil("run", "--duration", "2.5", "--state", state, "--log", out[state])
        assert r.returncode == 0, r.stderr
    return out


@pytest.mark.parametrize("state", ["truth", "estimated"])
def test_auto_replays_truth_fed_and_estimated_logs_with_no_difference(logs, state):
    r = hil("replay", logs[state])  # --state auto, the default
    assert r.returncode == 0, r.stdout + r.stderr
    assert r.stdout.strip().splitlines()[-1] == (
        f"1250 steps replayed with a fresh 'yric' controller on {state} states: 0 difference(s) from the commands "
        "in the log")
    other = {"truth": "estimated", "estimated": "truth"}[state]
    r = hil("replay", logs[state], "--state", other)  # the wrong source is seen, so auto's choice mattered
    assert r.returncode == 1 and f"on {other} states" in r.stdout


def test_the_state_source_is_read_from_the_first_second_only(logs, monkeypatch):
    """A truth-fed log: `logged_state` stops after 1 s of log time (100 cycles of CTRL_EST_STATE's
    10 ms), not at the end of the 2.5 s log; an estimated one at its first CTRL_EST_STATE."""
    import hil.logs.logio as logio
    from hil.cli.replay import logged_state
    from hil.profiles import get_port

    seen: list[float] = []
    real = logio.read_log

    def counting(path, stats=None):
        for m in real(path, stats):
            seen.append(m.timestamp)
            yield m

    monkeypatch.setattr(logio, "read_log", counting)
    port = get_port(None)
    assert logged_state(logs["truth"], port) == "truth"
    assert 1.0 < seen[-1] - seen[0] < 1.01 and len(seen) < 0.5 * sum(1 for _ in real(logs["truth"]))
    seen.clear()
    assert logged_state(logs["estimated"], port) == "estimated"
    assert seen[-1] - seen[0] <= 0.0105  # the first estimate: the controller's first 10 ms cycle
