"""The closed loop on a real kernel vcan0 (issue 7): nodes as separate processes, a foreign-ID
flood, a node killed mid-run, SIGTERM to the simulated ECU.

Marked `socketcan`: run by `.ci/run` natively or inside the vcan VM
(`bash .ci/vcan-vm -- python -m pytest -m socketcan -q tests`). Selected without a vcan0 these
tests FAIL (never skip). Python in the VM is 15-30x slower than on the host, so the runs are short
and lockstep (no timing assertions); the bounds below only keep a broken run from hanging CI.

The tests share vcan0 and run one after the other; every process a test starts is ended by it.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from collections import Counter, defaultdict
from pathlib import Path

import can
import pytest

from hil.buses.bus import open_bus
from hil.protocol.codec import Codec
from hil.loop.lockstep import BusObserver, LockstepMaster
from hil.logs.logio import read_log
from hil.ports import yric
from hil.loop.lockstep import LOCKSTEP_LOG_EPOCH
from hil.loop.procs import node_argv
from hil.loop.session import resolve
from hil.loop.runner import RunConfig, run
from test_socketcan_basic import require_vcan0

pytestmark = pytest.mark.socketcan

BUS = "socketcan:vcan0"
# The fishhook steers from t = 1.0 s (720 deg/s): 1.04 s is 20 steps of steering after the
# straight run-up, so sideslip, yaw rate and load transfer are not zero when runs are compared.
SCENARIO = {"scenario": "fishhook", "duration": 1.04}
ACK_TIMEOUT_S = 60.0  # generous: the VM is slow and the machine shared
# Wall-clock bounds that only stop a broken run from hanging CI (not timing assertions).
RUN_WALL_LIMIT_S = 900.0
NODE_START_LIMIT_S = 300.0


def _dbc_keys() -> set[tuple[int, bool]]:
    codec = Codec()
    return {(codec.frame_id(n), codec.message(n).is_extended_frame) for n in codec.names}


DBC_KEYS = _dbc_keys()  # (ID, extended) of every message of our DBC


def _metrics_json(metrics: dict) -> str:
    """Metrics as canonical JSON: floats exact (repr), NaN equal to NaN, key order irrelevant."""
    return json.dumps(metrics, sort_keys=True)


def _frames(path) -> list[tuple[float, int, bool, bytes]]:
    return [(round(float(m.timestamp), 6), m.arbitration_id, bool(m.is_extended_id), bytes(m.data))
            for m in read_log(path)]


def _hil(*args: str) -> list[str]:
    return [sys.executable, "-m", "hil", *args]


def _cli_run_args(log: Path, js: Path, **kw) -> list[str]:
    args = ["run", "--bus", BUS, "--scenario", kw.get("scenario", SCENARIO["scenario"]),
            "--duration", repr(kw.get("duration", SCENARIO["duration"])),
            "--ack-timeout", repr(kw.get("ack_timeout", ACK_TIMEOUT_S)), "--log", str(log), "--json", str(js)]
    if kw.get("processes"):
        args.append("--processes")
    return _hil(*args)


# The flood test compares frames one by one; the straight run-up is enough for that (torque,
# speeds, counters in every frame), and 0.3 s keeps the run under a flood short in the VM.
FLOOD_SCENARIO = {"scenario": "fishhook", "duration": 0.3}

_REFERENCES: dict = {}


def _reference(tmp_path_factory, scenario: dict = SCENARIO) -> dict:
    """The in-process lockstep run of `scenario` on vcan0 (every node its own socket), run once."""
    key = tuple(sorted(scenario.items()))
    if key not in _REFERENCES:
        log = tmp_path_factory.mktemp("reference") / "inproc.log"
        res = run(RunConfig(bus=BUS, ack_timeout=ACK_TIMEOUT_S, log=str(log), **scenario))
        assert res.error is None, res.error
        _REFERENCES[key] = {"result": res, "log": log, "frames": _frames(log)}
    return _REFERENCES[key]


def _stop(proc: subprocess.Popen | None) -> None:
    """Kill a process this test started, and its process group (a `hil run` started with
    `start_new_session=True` takes its node processes with it)."""
    if proc is None:
        return
    if proc.poll() is None:
        proc.kill()
    try:
        os.killpg(proc.pid, signal.SIGKILL)  # its group, if it led one (node processes left over)
    except (ProcessLookupError, PermissionError):
        pass
    proc.wait(timeout=30)


def _run_cli(args: list[str], timeout: float) -> subprocess.CompletedProcess:
    """Run a `hil` command line in its own process group; on timeout the whole group is killed."""
    proc = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)
    try:
        out, err = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        _stop(proc)
        raise
    finally:
        _stop(proc)
    return subprocess.CompletedProcess(args, proc.returncode, out, err)


def test_processes_lockstep_run_matches_the_in_process_run(tmp_path, tmp_path_factory):
    """`hil run --processes` on vcan0: the same metrics, to the last bit, as the in-process run of
    the same scenario on vcan0, and a log with the same frames in every step."""
    require_vcan0()
    ref = _reference(tmp_path_factory)
    m = ref["result"].metrics
    # the comparison is not one of zeros: the steering has started
    assert m["max_abs_yaw_rate_degps"] > 0.5 and m["max_abs_beta_deg"] > 0.01 and m["max_ltr"] > 0.01, m

    log, js = tmp_path / "procs.log", tmp_path / "procs.json"
    proc = _run_cli(_cli_run_args(log, js, processes=True), RUN_WALL_LIMIT_S)
    assert proc.returncode == 0, proc.stderr
    out = json.loads(js.read_text())
    assert out["error"] is None
    assert _metrics_json(out["metrics"]) == _metrics_json(m)
    ref_can = ref["result"].can_stats
    for key in ("frames", "frames_sent_by_nodes", "e2e_rejected", "unknown_frames"):
        assert out["can"][key] == ref_can[key], key
    assert out["can"]["e2e_rejected"] == 0

    frames = _frames(log)
    assert len(frames) == len(ref["frames"]) == ref_can["frames"]
    # Within one step the two processes' frames interleave in any order; per step (the log's
    # timestamp is the simulated time of the step) the frames are the same, counters and CRCs too.
    def per_step(fr):
        steps = defaultdict(Counter)
        for t, *key in fr:
            steps[t][tuple(key)] += 1
        return steps

    a, b = per_step(frames), per_step(ref["frames"])
    assert sorted(a) == sorted(b)
    diff = [t for t in sorted(a) if a[t] != b[t]]
    assert not diff, (f"{len(diff)} steps differ, first at t = {diff[0]} s: " + _explain(a[diff[0]], b[diff[0]])
                      + " | " + per_node_counts(out.get("node_frames", {}), ref["result"].node_frames()))


def per_node_counts(processes: dict, in_process: dict) -> str:
    """Each node's frames read and frames missing by its counters (`node_frames` of the run's
    JSON), processes / in-process: a frame a node's socket dropped shows here, one delivered out
    of order does not."""
    keys = sorted({*processes, *in_process})
    return "; ".join(f"{n}: read {processes.get(n, {}).get('read')} / {in_process.get(n, {}).get('read')}, "
                     f"lost {processes.get(n, {}).get('lost')} / {in_process.get(n, {}).get('lost')}" for n in keys)


def _explain(a: Counter, b: Counter) -> str:
    """The frames of one step only in `a` (processes) or only in `b` (in-process), decoded."""
    codec = Codec()

    def show(key):
        name, sig = codec.decode(can.Message(arbitration_id=key[0], is_extended_id=key[1], data=key[2]))
        return f"{name} {sig}"

    return ("processes only: " + "; ".join(show(k) for k in (a - b)) +
            " | in-process only: " + "; ".join(show(k) for k in (b - a)))


def _cangen(args: list[str]) -> subprocess.Popen:
    exe = subprocess.run(["which", "cangen"], capture_output=True, text=True).stdout.strip()
    if not exe:
        pytest.fail("SocketCAN test needs can-utils (cangen not on PATH): apt-get install can-utils", pytrace=False)
    return subprocess.Popen([exe, "vcan0", *args], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)


def _wait_for_foreign_frames(n: int, timeout: float = 60.0) -> int:
    """Block until `n` frames with IDs outside our DBC have been seen on vcan0 (the flood is on)."""
    seen = 0
    deadline = time.monotonic() + timeout
    with can.Bus(interface="socketcan", channel="vcan0") as bus:
        while seen < n and time.monotonic() < deadline:
            msg = bus.recv(1.0)
            if msg is not None and (msg.arbitration_id, bool(msg.is_extended_id)) not in DBC_KEYS:
                seen += 1
    return seen


def test_run_survives_a_cangen_flood_of_foreign_ids(tmp_path, tmp_path_factory):
    """`cangen vcan0 -g 2 -e` (random 29-bit IDs) and `cangen -g 20 -I 7FF` (an 11-bit ID not in
    our DBC) flooding vcan0 for the whole in-process run: no error, metrics identical to the run
    without the flood, every frame the nodes and the master sent in the log in the same order at
    the same simulated time, and every foreign frame logged and counted as unknown."""
    require_vcan0()
    ref = _reference(tmp_path_factory, FLOOD_SCENARIO)
    assert all(not ext for _, _, ext, _ in ref["frames"]) and ref["result"].can_stats["unknown_frames"] == 0

    # the flood (random 29-bit IDs every 2 ms) and a lighter one on an 11-bit ID (every
    # 20 ms): in the VM Python handles ~1000 frames/s at best, a second 2 ms flood saturates it
    floods = [_cangen(["-g", "2", "-e"]), _cangen(["-g", "20", "-I", "7FF", "-L", "8"])]
    try:
        assert _wait_for_foreign_frames(20) == 20, "cangen is not flooding vcan0"
        log = tmp_path / "flood.log"
        res = run(RunConfig(bus=BUS, ack_timeout=ACK_TIMEOUT_S, log=str(log), **FLOOD_SCENARIO))
        alive = [p.poll() is None for p in floods]
    finally:
        for p in floods:
            _stop(p)
    assert all(alive), "a cangen flood ended before the run did: " + " | ".join(
        (p.stderr.read() or "").strip() for p in floods)
    assert res.error is None, res.error

    assert _metrics_json(res.metrics) == _metrics_json(ref["result"].metrics)
    frames = _frames(log)
    ours = [f for f in frames if (f[1], f[2]) in DBC_KEYS]
    foreign = [f for f in frames if (f[1], f[2]) not in DBC_KEYS]
    assert ours == ref["frames"], "the nodes' frames in the log differ from the run without the flood"
    cs, ref_cs = res.can_stats, ref["result"].can_stats
    assert cs["frames_sent_by_nodes"] == ref_cs["frames_sent_by_nodes"]
    assert cs["frames"] == len(frames) == ref_cs["frames"] + len(foreign)
    assert cs["unknown_frames"] == len(foreign)
    assert cs["e2e_rejected"] == 0
    kinds = Counter("ext" if ext else f"0x{i:03X}" for _, i, ext, _ in foreign)
    assert set(kinds) == {"ext", "0x7FF"}, kinds
    # the flood ran through the run: 29-bit frames logged in its first and in its last quarter
    # (stamped with the step's simulated time; the shutdown after the last step is stamped T)
    T = FLOOD_SCENARIO["duration"]
    ext_t = [t - LOCKSTEP_LOG_EPOCH for t, _, ext, _ in foreign if ext]  # logs are stamped from a fixed epoch
    assert any(t < 0.25 * T for t in ext_t) and any(0.75 * T <= t < T - 1e-6 for t in ext_t), kinds


def _children(pid: int) -> dict[int, str]:
    """pid -> command line of the live children of `pid` (from /proc)."""
    out = {}
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            stat = (d / "stat").read_text()
            ppid = int(stat.rpartition(")")[2].split()[1])
            if ppid == pid:
                out[int(d.name)] = (d / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
        except (OSError, ValueError, IndexError):
            continue
    return out


def _status_torques(codec: Codec, msg: can.Message) -> tuple[str, float] | None:
    dec = codec.decode(msg)
    if dec is None or dec[0] not in yric.STATUS:
        return None
    return dec[0], float(dec[1]["TorqueAct"])


def test_killed_controller_process_ends_the_run_with_a_clear_error_and_zero_torque(tmp_path):
    """SIGKILL the controller process of `hil run --processes` while torque flows: the run ends
    with a one-line error naming CTRL within the ack timeout (plus start/stop margins), exit
    status 2, the error in the JSON too; the sim-ecu process gets the end-of-run SYNC and its
    inverters ramp to zero torque (the last status frame of each wheel in the log says 0 N*m)."""
    require_vcan0()
    ack_timeout = 10.0
    log, js = tmp_path / "killed.log", tmp_path / "killed.json"
    codec = Codec()
    status_ids = [codec.frame_id(n) for n in yric.STATUS]
    listener = can.Bus(interface="socketcan", channel="vcan0",
                       can_filters=[{"can_id": i, "can_mask": 0x7FF, "extended": False} for i in status_ids])
    out_f, err_f = open(tmp_path / "stdout", "w+"), open(tmp_path / "stderr", "w+")
    proc = subprocess.Popen(_cli_run_args(log, js, processes=True, ack_timeout=ack_timeout, duration=2.0),
                            stdout=out_f, stderr=err_f, text=True, start_new_session=True)
    killed = None
    try:
        # wait until the inverters report torque: the run is in progress
        torque_seen = False
        deadline = time.monotonic() + NODE_START_LIMIT_S
        while not torque_seen and time.monotonic() < deadline and proc.poll() is None:
            msg = listener.recv(1.0)
            st = _status_torques(codec, msg) if msg is not None else None
            torque_seen = st is not None and abs(st[1]) > 1.0
        assert torque_seen, f"no inverter torque seen (hil run exit {proc.poll()})"
        kids = _children(proc.pid)
        ctrl = [pid for pid, cmd in kids.items() if " node controller " in f" {cmd} "]
        others = [pid for pid in kids if pid not in ctrl]
        assert len(ctrl) == 1 and len(others) == 1, kids
        killed = ctrl[0]
        os.kill(killed, signal.SIGKILL)
        t_kill = time.monotonic()
        rc = proc.wait(timeout=ack_timeout + 180.0)  # the bound: ack timeout + the stop margins
        waited = time.monotonic() - t_kill
        # checked before the clean-up below kills what is left of the process group
        sim_ecu_gone = not Path(f"/proc/{others[0]}").exists() or _is_zombie(others[0])
    finally:
        listener.shutdown()
        _stop(proc)
    out_f.seek(0), err_f.seek(0)
    stdout, stderr = out_f.read(), err_f.read()
    out_f.close(), err_f.close()
    assert rc == 2, (rc, stderr)
    err_lines = [ln for ln in stderr.splitlines() if ln.startswith("hil: error:")]
    assert len(err_lines) == 1 and "node(s) CTRL did not acknowledge step" in err_lines[0], stderr
    assert f"within {ack_timeout:g} s" in err_lines[0]
    assert "Traceback" not in stderr
    assert waited >= ack_timeout * 0.9  # it waited for the acknowledgement, then gave up
    assert json.loads(js.read_text())["error"] in err_lines[0]
    assert sim_ecu_gone, "the sim-ecu process outlived the run"

    last, peak = {}, Counter()
    for msg in read_log(log):
        st = _status_torques(codec, msg)
        if st is not None:
            last[st[0]] = st[1]
            peak[st[0]] = max(peak[st[0]], abs(st[1]))
    assert set(last) == set(yric.STATUS)
    assert all(peak[n] > 1.0 for n in yric.STATUS), peak  # torque flowed before the kill
    assert all(last[n] == 0.0 for n in yric.STATUS), last  # and was ramped to zero after it


def _is_zombie(pid: int) -> bool:
    try:
        return Path(f"/proc/{pid}/stat").read_text().rpartition(")")[2].split()[0] == "Z"
    except OSError:
        return True


def test_sigterm_to_sim_ecu_process_exits_cleanly_with_zero_torque(tmp_path):
    """`hil node sim-ecu` in lockstep, this test as time master and as the controller (valid
    ENABLE commands of 100 N*m): once torque flows, SIGTERM. The process ramps its inverters to
    zero torque, prints its summary JSON (torque 0, the signal named, no error) and exits 0."""
    require_vcan0()
    cfg = RunConfig(bus=BUS, mode="lockstep", duration=SCENARIO["duration"], scenario=SCENARIO["scenario"])
    err_f = open(tmp_path / "stderr", "w+")
    session_file = tmp_path / "session.json"  # what `hil run --processes` hands its children
    session_file.write_text(resolve(cfg).to_json())
    proc = subprocess.Popen(node_argv("sim-ecu", str(session_file)), stdout=subprocess.PIPE, stderr=err_f, text=True)
    bus = None
    try:
        line = proc.stdout.readline()
        assert line.strip() == "ready", f"sim-ecu did not start: {line!r} (exit {proc.poll()})"
        bus = open_bus(BUS, receive_own_messages=False)
        codec = Codec()
        observer = BusObserver(codec)
        nodes = yric.INVERTER_NODES + ("VEH_ECU",)
        master = LockstepMaster(bus, codec, cfg.tick, nodes, observer, ACK_TIMEOUT_S)

        def torques():
            out = []
            for name in yric.STATUS:
                s = observer.receiver.latest(name)
                out.append(None if s is None else float(s["TorqueAct"]))
            return out

        flowing = False
        for k in range(200):
            mode = yric.MODE_OFF if k < 2 else yric.MODE_ENABLE  # OFF -> READY, then ENABLE
            for name in yric.CMD:
                bus.send(codec.encode(name, yric.command_signals(100.0 if k >= 2 else 0.0, mode)))
            master.send_sync(k)
            master.collect(k)
            if all(t is not None and t > 50.0 for t in torques()):
                flowing = True
                break
        assert flowing, f"the inverters never produced torque: {torques()}"
        proc.send_signal(signal.SIGTERM)
        # the process shuts down: watch its status frames until it has exited
        deadline = time.monotonic() + 120.0
        while proc.poll() is None and time.monotonic() < deadline:
            msg = bus.recv(0.05)
            if msg is not None:
                observer.observe(msg, None)
        master.drain(None)
        rest = proc.stdout.read()
        rc = proc.wait(timeout=30)
    finally:
        if bus is not None:
            bus.shutdown()
        _stop(proc)
    err_f.seek(0)
    stderr = err_f.read()
    err_f.close()
    assert rc == 0, stderr
    assert "stopped by SIGTERM" in stderr and "zero torque" in stderr and "Traceback" not in stderr
    summary = json.loads(next(ln for ln in rest.splitlines() if ln.startswith("{")))
    assert summary["signal"] == "SIGTERM" and summary["error"] is None
    inv = {s["node"]: s for s in summary["summaries"] if s["node"].startswith("INV_")}
    assert set(inv) == set(yric.INVERTER_NODES)
    assert all(s["torque"] == 0.0 for s in inv.values()), inv
    assert all(s["state"] == "READY" for s in inv.values()), inv  # commanded OFF, not faulted
    assert torques() == [0.0] * 4  # the last status frame of every wheel on the bus
