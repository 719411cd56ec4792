"""The CAN FD protocol on a real kernel vcan0 with `mtu 72` (CAN FD frames): the 1 ms lockstep
loop across processes equals the in-process one, and a `candump -L` capture of the run (FD
frames as `ID##F...` lines) decodes completely with the FD DBC.

Marked `socketcan`: run by `.ci/run` natively or inside the vcan VM
(`bash .ci/vcan-vm -- python -m pytest -m socketcan -q tests/test_socketcan_fd.py`). Selected
without a vcan0, without FD on it (mtu 16) or without can-utils these tests FAIL, never skip.
The VM runs Python 15-30x slower: short lockstep runs, no timing assertions.
"""

from __future__ import annotations

import json
import subprocess
import time
from collections import Counter, defaultdict
from pathlib import Path

import can
import pytest

from hil.protocol.codec import Codec, FrameStatus, Receiver
from hil.logs.logio import read_log
from hil.loop.runner import RunConfig, run
from test_socketcan_basic import _LineReader, require_can_utils, require_vcan0
from test_socketcan_closed_loop import ACK_TIMEOUT_S, RUN_WALL_LIMIT_S, _hil, _run_cli, per_node_counts

pytestmark = pytest.mark.socketcan

BUS = "socketcan:vcan0"
FD_DBC = "dbc/yric_hil_fd.dbc"
# The fishhook steers from t = 1.0 s: 1.03 s is 30 steps (of 1 ms) of steering after the run-up.
SCENARIO = {"scenario": "fishhook", "duration": 1.03}
PROBE_ID = 0x7E5  # candump readiness probe, an 11-bit ID outside the DBC


def require_fd_vcan0() -> str:
    """vcan0 carrying CAN FD frames (mtu 72); else the calling test FAILS with the fix."""
    vcan0 = require_vcan0()
    mtu = Path(f"/sys/class/net/{vcan0}/mtu").read_text().strip()
    if mtu != "72":
        pytest.fail(f"{vcan0} has mtu {mtu}: CAN FD needs `ip link set {vcan0} mtu 72` (while it is down)",
                    pytrace=False)
    return vcan0


def _frames(path) -> list[tuple[float, int, bool, bytes, bool, bool]]:
    return [(round(float(m.timestamp), 6), m.arbitration_id, bool(m.is_extended_id), bytes(m.data),
             bool(m.is_fd), bool(m.bitrate_switch)) for m in read_log(path)]


def _per_step(frames) -> dict:
    steps: dict = defaultdict(Counter)
    for t, *key in frames:
        steps[t][tuple(key)] += 1
    return steps


class _Candump:
    """`candump -L vcan0` into a file, started and proven ready before the run."""

    def __init__(self, path: Path) -> None:
        tools = require_can_utils()
        self.path = path
        # -r: an 8 MB socket receive queue; with the default 212 kB a candump that the slow VM
        # schedules late loses frames (seen: 217 of 14547 missing)
        self.proc = subprocess.Popen([tools["candump"], "-L", "-r", str(8 << 20), "vcan0"], stdout=subprocess.PIPE,
                                     stderr=subprocess.PIPE, text=True, bufsize=1)
        self.reader = _LineReader(self.proc.stdout)
        self.lines: list[str] = []
        with can.Bus(interface="socketcan", channel="vcan0", fd=True) as tx:
            for _ in range(100):  # candump has no "ready" signal: probe until it prints one
                tx.send(can.Message(arbitration_id=PROBE_ID, data=b"\x00", is_extended_id=False))
                try:
                    self.reader.until(lambda line: f" {PROBE_ID:03X}#" in line, timeout=0.5)
                    return
                except AssertionError:
                    assert self.proc.poll() is None, f"candump exited: {self.proc.stderr.read().strip()}"
        raise AssertionError("candump -L never printed a probe frame")

    def stop(self, expected: int, timeout: float = 120.0) -> list[str]:
        """Lines of our run (probe frames left out) once `expected` of them arrived, then stop."""
        deadline = time.monotonic() + timeout
        try:
            while time.monotonic() < deadline:
                while not self.reader.lines.empty():
                    line = self.reader.lines.get()
                    if f" {PROBE_ID:03X}#" not in line:
                        self.lines.append(line)
                if len(self.lines) >= expected:
                    break
                time.sleep(0.1)
        finally:
            self.proc.terminate()
            self.proc.wait(timeout=30)
        self.path.write_text("\n".join(self.lines) + "\n")
        return self.lines


_REF: dict = {}


def _reference(tmp_path_factory) -> dict:
    """The in-process FD lockstep run on vcan0, with a candump -L capture of it (run once)."""
    if not _REF:
        d = tmp_path_factory.mktemp("fd-reference")
        dump = _Candump(d / "candump.log")
        res = None
        try:
            res = run(RunConfig(bus=BUS, profile="yric-fd", tick=0.001, ack_timeout=ACK_TIMEOUT_S,
                                log=str(d / "inproc.log"), **SCENARIO))
        finally:
            lines = dump.stop(expected=res.can_stats["frames"] if res is not None else 0)
        assert res.error is None, res.error
        _REF.update(result=res, log=d / "inproc.log", frames=_frames(d / "inproc.log"), dump=d / "candump.log",
                    dump_lines=lines)
    return _REF


def test_fd_processes_lockstep_run_matches_the_in_process_run(tmp_path, tmp_path_factory):
    """`hil run --fd --processes` on vcan0: the metrics of the in-process FD run to the last bit,
    and per 1 ms step the same FD frames (counters and CRCs too)."""
    require_fd_vcan0()
    ref = _reference(tmp_path_factory)
    m = ref["result"].metrics
    assert m["max_abs_yaw_rate_degps"] > 0.5 and m["max_abs_beta_deg"] > 0.01, m  # it steered
    assert all(f[4] and f[5] for f in ref["frames"])  # every frame FD with BRS
    log, js = tmp_path / "procs.log", tmp_path / "procs.json"
    args = _hil("run", "--fd", "--bus", BUS, "--processes", "--scenario", SCENARIO["scenario"],
                "--duration", repr(SCENARIO["duration"]), "--ack-timeout", repr(ACK_TIMEOUT_S),
                "--log", str(log), "--json", str(js))
    proc = _run_cli(args, RUN_WALL_LIMIT_S)
    assert proc.returncode == 0, proc.stderr
    out = json.loads(js.read_text())
    assert out["error"] is None and out["profile"] == "yric-fd"
    assert json.dumps(out["metrics"], sort_keys=True) == json.dumps(m, sort_keys=True)
    for key in ("frames", "frames_sent_by_nodes", "e2e_rejected", "unknown_frames"):
        assert out["can"][key] == ref["result"].can_stats[key], key
    frames = _frames(log)
    assert len(frames) == len(ref["frames"])
    a, b = _per_step(frames), _per_step(ref["frames"])
    assert sorted(a) == sorted(b) and len(a) == round(SCENARIO["duration"] / 1e-3) + 1
    diff = [t for t in sorted(a) if a[t] != b[t]]
    assert not diff, (f"{len(diff)} steps differ, first at t = {diff[0]} s | "
                      + per_node_counts(out.get("node_frames", {}), ref["result"].node_frames()))


def test_fd_candump_capture_decodes_completely(tmp_path_factory, capsys):
    """Every frame of the run as candump -L printed it (`ID##F` FD lines), decoded with the FD
    DBC: none rejected, none unknown, the same frames as the run's own log."""
    require_fd_vcan0()
    ref = _reference(tmp_path_factory)
    lines = ref["dump_lines"]
    assert len(lines) == ref["result"].can_stats["frames"]
    # FD lines `ID##F...`, the flags nibble with BRS (1) set; a kernel that marks FD frames with
    # CANFD_FDF (4), as the CI VM's Linux 6.1 does, prints "##5"
    flags = [ln.split()[2].split("##")[1][0] for ln in lines]
    assert all(int(f, 16) & 1 for f in flags), lines[:3]
    got = list(read_log(ref["dump"]))
    assert len(got) == len(lines) and all(m.is_fd and m.bitrate_switch for m in got)
    rx = Receiver(Codec(FD_DBC, fast=True), max_consecutive_errors=1 << 30)
    assert all(rx.check(m, float(m.timestamp))[0] is FrameStatus.OK for m in got)
    # the same frames (ID, payload, counters and CRCs) as the run's own log; only the stamps differ
    assert Counter((m.arbitration_id, bytes(m.data)) for m in got) == Counter((f[1], f[3]) for f in ref["frames"])
    from hil.cli import main

    assert main(["decode", "--fd", "-q", str(ref["dump"])]) == 0
    n = len(got)
    summary = capsys.readouterr().out
    assert f"{n} frames, {n} decoded, 0 rejected" in summary and "0 not in the DBC" in summary
