"""`hil bench`: safety by construction, against simulated inverters.

The simulated inverters run on a `local` bench bus beside the bench, ticking on their own grid;
the cross-process run against `hil node inverters` is in `test_bench_node_process.py`. The stop
tests check the order of what reached the bench bus: zero torque first, then the shutdown
sequence.

Every bench here runs on a simulated clock (`tests/simclock.py`): the bench's own real-time
loop (`RealtimeDriver`, its deadlines and its limits) with time passing only while the loop
sleeps, so the assertions (the order of the frames, zero torque, the limits, the counts, when a
stop is decided in bench time) hold on any machine at any load. A stall is a step of the
clock inside a tick. What the wall clock gives a real 2 ms loop (lateness, missed ticks, the
signal-to-zero-torque time) is measured by `benchmarks/rt_loop.py`; the real-time runs left in
the suite (marker `realtime`: `test_realtime.py`, `test_bench_node_process.py`) assert only what
holds under load.
"""

from __future__ import annotations

import os
import signal
import sys
import uuid

import can
import pytest

from hil.cli import main
from hil.protocol.codec import Receiver
from hil.bench.runtime import Bench, BenchConfig, SimulatedInverters
from hil.profiles import get_port
from simclock import SimClock, use_sim_clock

KT = 1.25  # HX-400 torque constant, N*m/A
SLOW = 5  # the real-time tests' profile: HX-400 with every cycle time x5 (see slow_hx400)


def slow_hx400(directory) -> str:
    """HX-400 with every cycle time (so the watchdog and the stale times) 5x longer: 10 ms
    commands and feedback, 50 ms heartbeat. The real-time tests run two loops (bench and
    simulated inverters) on a shared machine, where a 10-20 ms stall of one of them is ordinary;
    at 2 ms / 10 ms watchdogs that would trip the inverters and fail the test for the machine's
    sake (the cross-process test still runs on the wall clock). The logic under test does not
    depend on the period (the dry-run and SIGTERM tests use the shipped 2 ms profile)."""
    from hil.profiles.schema import shipped_profiles_dir

    src = shipped_profiles_dir()
    text = (src / "hx400.toml").read_text().replace('dbc = "hx400.dbc"', f'dbc = "{src / "hx400.dbc"}"')
    text = text.replace('name = "hx400"', f'name = "hx400-slow"\ncommand_period_ms = {2 * SLOW}')
    for name, ms in (("HX_TORQUE_GROUP_F", 2), ("HX_TORQUE_GROUP_R", 2), ("HX_HEARTBEAT", 10), ("HX_FEEDBACK", 2)):
        text = text.replace(f"[messages.{name}]\n", f"[messages.{name}]\ncycle_ms = {ms * SLOW}\n")
    p = directory / "hx400_slow.toml"
    p.write_text(text)
    return str(p)


class ClockedInverters:
    """Four simulated inverters speaking `profile` on `local:channel`, ticking on their own 2 ms
    grid on the bench's simulated clock (as a thread of their own would on the wall clock),
    stepped while the bench loop sleeps to its deadlines."""

    def __init__(self, profile: str, channel: str, clock: SimClock, stop_when=None, tick: float = 0.002) -> None:
        self.port = get_port(profile)
        self.buses: list = []

        def factory():
            b = can.Bus(interface="local", channel=channel)
            self.buses.append(b)
            return b

        self.sims = SimulatedInverters(self.port, factory, tick, wheel_speed=60.0)
        self.clock = clock
        self.stop_when = stop_when  # a callable: true -> the inverters fall silent
        self.stopped_wall: float | None = None  # the clock when they fell silent
        # half a tick after the bench's deadlines: never at the same instant as the bench loop
        clock.every(tick, self._step, offset=tick / 2)

    def _step(self, t: float) -> bool:
        if self.stop_when is not None and self.stop_when():
            self.stopped_wall = self.clock()
            return True  # the inverters fall silent
        self.sims.step(t)
        return False

    def close(self) -> None:
        for b in self.buses:
            b.shutdown()


@pytest.fixture
def clock(monkeypatch) -> SimClock:
    """Every bench of the test on a simulated clock: its ticks on time whatever the load."""
    return use_sim_clock(monkeypatch)


@pytest.fixture
def bench_bus(tmp_path, clock):
    """A bench bus channel, a sniffer on it, and simulated HX-400 inverters (started by the test)."""
    ch = f"bench-{uuid.uuid4().hex[:6]}"
    sniffer = can.Bus(interface="local", channel=ch)
    things = {"channel": ch, "sniffer": sniffer, "inverters": None, "profile": slow_hx400(tmp_path), "clock": clock}
    yield things
    if things["inverters"] is not None:
        things["inverters"].close()
    sniffer.shutdown()


def _frames(bus) -> list[can.Message]:
    out = []
    while (m := bus.recv(0.0)) is not None:
        out.append(m)
    return out


def _decode(frames, profile: str):
    codec = get_port(profile).codec()
    rx = Receiver(codec)
    out = []
    for m in frames:
        dec = rx.feed(m, 0.0)
        if dec is not None:
            out.append((dec.name, dec.signals))
    return out


def _group_torques(sig: dict) -> tuple[float, float]:
    return sig["IqSetL"] * KT, sig["IqSetR"] * KT


def _bench(bench_bus, tmp_path, **kw) -> Bench:
    cfg = dict(profile=bench_bus["profile"], bus=f"local:{bench_bus['channel']}", controller="off", duration=0.5,
               log=str(tmp_path / "bench.log"), max_missed=200, max_gap=0.2, realtime=None)
    cfg.update(kw)
    return Bench(BenchConfig(**cfg))


def _start_inverters(bench_bus, **kw) -> ClockedInverters:
    inv = ClockedInverters(bench_bus["profile"], bench_bus["channel"], bench_bus["clock"], **kw)
    bench_bus["inverters"] = inv
    return inv


def test_armed_bench_torque_only_after_the_handshake_and_within_limits(bench_bus, tmp_path):
    _start_inverters(bench_bus)
    res = _bench(bench_bus, tmp_path, arm=True, max_torque=20.0, max_torque_rate=400.0).run()
    assert res.reason == "end of the scenario" and res.exit_code == 0 and res.started
    assert res.off_t is not None and res.shutdown_failed is None
    frames = _decode(_frames(bench_bus["sniffer"]), bench_bus["profile"])
    names = [n for n, _ in frames]
    # the handshake, in order: enable low, CLOSED_LOOP requested, every heartbeat CLOSED_LOOP
    first_req = names.index("HX_SET_STATE_N1")
    assert frames[first_req][1]["RequestedState"] == 8
    enabled: set = set()
    armed_at = None
    for i, (n, s) in enumerate(frames):
        if n.startswith("HX_HEARTBEAT") and s["AxisState"] == 8:
            enabled.add(n)
            if len(enabled) == 4 and armed_at is None:
                armed_at = i
    assert armed_at is not None
    groups = [(i, s) for i, (n, s) in enumerate(frames) if n.startswith("HX_TORQUE_GROUP")]
    pre = [s for i, s in groups if i < armed_at]
    assert len(pre) >= 2 * 10  # 100 ms of enable low at 10 ms
    assert all(_group_torques(s) == (0.0, 0.0) for s in pre)
    assert all(s["EnableL"] == 0 and s["EnableR"] == 0 for i, s in groups if i < first_req)
    post = [_group_torques(s) for i, s in groups if i > armed_at]
    peak = max(abs(x) for pair in post for x in pair)
    assert 10.0 < peak <= 20.0 + 0.02  # torque flowed, within the bench limit
    # rate limit: per wheel, between consecutive group frames of the same axle, up to the stop
    # (the stop itself goes to zero at once: the rate limit never delays a zero)
    last_nonzero = max(i for i, s in groups if _group_torques(s) != (0.0, 0.0))
    for axle in ("HX_TORQUE_GROUP_F", "HX_TORQUE_GROUP_R"):
        seq = [_group_torques(s) for i, (n, s) in enumerate(frames) if n == axle and i <= last_nonzero]
        steps = [abs(b[j] - a[j]) for a, b in zip(seq, seq[1:]) for j in (0, 1)]
        assert max(steps) <= 400.0 * 0.002 * SLOW + 0.03
    # the stop: zero torque, then enable low and IDLE requests
    idle = [i for i, (n, s) in enumerate(frames) if n.startswith("HX_SET_STATE") and s["RequestedState"] == 1]
    assert len(idle) == 4 and min(idle) > last_nonzero
    assert all(s["EnableL"] == 0 for i, s in groups if i > min(idle))
    assert res.frames_logged > len(frames)  # the log has the vehicle bus too


def test_not_armed_never_enables(bench_bus, tmp_path):
    _start_inverters(bench_bus)
    res = _bench(bench_bus, tmp_path, arm=False, duration=0.3).run()
    assert res.exit_code == 0
    frames = _decode(_frames(bench_bus["sniffer"]), bench_bus["profile"])
    groups = [s for n, s in frames if n.startswith("HX_TORQUE_GROUP")]
    assert len(groups) > 2 * 20
    assert all(_group_torques(s) == (0.0, 0.0) and s["EnableL"] == s["EnableR"] == 0 for s in groups)
    assert not [s for n, s in frames if n.startswith("HX_SET_STATE") and s["RequestedState"] == 8]


def _stop_order(frames) -> tuple[int, int]:
    """(index of the last group frame with torque, index of the first IDLE request)."""
    groups = [(i, s) for i, (n, s) in enumerate(frames) if n.startswith("HX_TORQUE_GROUP")]
    last = max(i for i, s in groups if _group_torques(s) != (0.0, 0.0))
    idle = min(i for i, (n, s) in enumerate(frames) if n.startswith("HX_SET_STATE") and s["RequestedState"] == 1)
    return last, idle


def test_lost_feedback_stops_with_zero_torque(bench_bus, tmp_path):
    bench = _bench(bench_bus, tmp_path, arm=True, duration=5.0)
    c = lambda: bench.ctrl  # noqa: E731
    inv = _start_inverters(bench_bus, stop_when=lambda: c() is not None and c().started_at is not None
                           and c().now > c().started_at + 0.2)
    res = bench.run()
    assert res.fault and res.exit_code == 1
    assert res.reason.startswith("lost feedback from")
    # the inverters are gone: the shutdown's wait for READY times out, and says so
    assert res.shutdown_failed is not None and "did not report READY" in res.shutdown_failed
    frames = _decode(_frames(bench_bus["sniffer"]), bench_bus["profile"])
    last, idle = _stop_order(frames)
    assert idle > last
    detect = bench.t0 + res.stop_t - inv.stopped_wall
    print(f"\nlost feedback: detected {detect * 1e3:.1f} ms after the inverters fell silent")
    # After the silence, never before (no false trip), and within the feedback's stale time
    # (5 x its 10 ms cycle) plus two command periods (10 ms): the last frame came at most one
    # cycle before the silence, and the check runs every command period. On the simulated clock
    # this is the logic's latency, not the machine's (on the wall clock it was once bounded by
    # 100 ms here, which a loaded machine broke).
    stale = get_port(bench_bus["profile"]).codec().cycle_time("HX_FEEDBACK_N1") * 5
    assert 0.0 < detect <= stale + 2 * 0.002 * SLOW + 1e-9


def test_a_shutdown_that_does_not_complete_fails_the_run_even_at_its_normal_end(bench_bus, tmp_path):
    bench = _bench(bench_bus, tmp_path, arm=True, duration=0.3)
    c = lambda: bench.ctrl  # noqa: E731
    # the inverters fall silent the moment the shutdown sequence starts: its wait for READY times out
    _start_inverters(bench_bus, stop_when=lambda: c() is not None and c().sequence.name == "shutdown")
    res = bench.run()
    assert res.reason == "end of the scenario" and not res.fault
    assert res.shutdown_failed is not None and res.shutdown_incomplete
    assert res.exit_code == 1


def test_crash_inside_the_loop_stops_with_zero_torque(bench_bus, tmp_path, monkeypatch):
    from hil.nodes.vehicle_node import VehicleNode

    original = VehicleNode.step

    def step(self, now, dt):
        if now > 0.3:
            raise RuntimeError("plant exploded")
        return original(self, now, dt)

    monkeypatch.setattr(VehicleNode, "step", step)
    _start_inverters(bench_bus)
    res = _bench(bench_bus, tmp_path, arm=True, duration=5.0).run()
    assert res.fault and res.reason == "crash: RuntimeError: plant exploded"
    assert res.shutdown_failed is None and res.off_t is not None
    last, idle = _stop_order(_decode(_frames(bench_bus["sniffer"]), bench_bus["profile"]))
    assert idle > last


def test_missed_deadlines_stop_with_zero_torque(bench_bus, tmp_path, monkeypatch):
    from hil.nodes.vehicle_node import VehicleNode

    original = VehicleNode.step
    stalled = []

    def step(self, now, dt):
        if now > 0.3 and not stalled:
            stalled.append(now)
            bench_bus["clock"].advance(0.04)  # one 40 ms stall: beyond --max-gap 25 ms
        return original(self, now, dt)

    monkeypatch.setattr(VehicleNode, "step", step)
    _start_inverters(bench_bus)
    res = _bench(bench_bus, tmp_path, arm=True, duration=5.0, max_gap=0.025).run()
    assert res.fault and res.reason.startswith("too many missed deadlines")
    assert res.missed_ticks == 19  # the stalled tick ends 38 ms after the next deadline: 19 ticks skipped, no other
    last, idle = _stop_order(_decode(_frames(bench_bus["sniffer"]), bench_bus["profile"]))
    assert idle > last


def test_dry_run_sends_nothing_and_prints_what_it_would(tmp_path, capsys, clock):
    ch = f"dry-{uuid.uuid4().hex[:6]}"
    sniffer = can.Bus(interface="virtual", channel=ch)
    try:
        log = tmp_path / "dry.log"
        rc = main(["bench", "--profile", "hx400", "--bus", f"virtual:{ch}", "--dry-run", "--arm", "--controller", "off",
                   "--duration", "0.6", "--log", str(log), "--no-rt"])
        assert rc == 0
        assert sniffer.recv(0.2) is None  # nothing reached the bus
    finally:
        sniffer.shutdown()
    out = capsys.readouterr().out
    assert "DRY RUN, nothing is sent" in out
    lines = [ln for ln in out.splitlines() if ln.startswith("would send")]
    assert any("HX_SET_STATE_N1" in ln and "RequestedState=8" in ln for ln in lines)  # the handshake
    assert any("HX_SET_STATE_N4" in ln and "RequestedState=1" in ln for ln in lines)  # the shutdown
    assert any("HX_TORQUE_GROUP_F" in ln and "EnableL=1" in ln and "IqSetL=0 " not in ln for ln in lines)
    assert "STOP: end of the scenario; zero torque sent" in out
    assert "0 missed ticks" in out  # the bench's default deadline limits, on time on the simulated clock
    assert log.stat().st_size > 1000


@pytest.mark.skipif(sys.platform == "win32", reason="POSIX signals")
def test_sigterm_zero_torque_within_one_command_period(clock):
    """SIGTERM, delivered to this process 0.3 s (bench time) after the start-up completed, while
    the bench runs in this process's main thread (where its handlers go, as in `hil bench`)."""
    import contextlib
    import io

    buf = io.StringIO()
    sent = []

    def signal_after_startup(t: float) -> bool:
        if not sent and "start-up complete" in buf.getvalue():
            sent.append(clock())
        if sent and clock() >= sent[0] + 0.3:
            os.kill(os.getpid(), signal.SIGTERM)
            return True
        return False

    clock.every(0.002, signal_after_startup, offset=0.0007)
    with contextlib.redirect_stdout(buf):
        rc = main(["bench", "--profile", "hx400", "--bus", f"virtual:sig-{uuid.uuid4().hex[:6]}",
                   "--dry-run", "--arm", "--controller", "off", "--duration", "60", "--no-log",
                   "--print-every", "0.1", "--no-rt"])
    out = buf.getvalue()
    assert rc == 0, out
    assert "STOP: SIGTERM received; zero torque sent" in out
    assert "shutdown sequence complete" in out
    lat = [ln for ln in out.splitlines() if ln.startswith("bench: signal at")]
    assert lat, out
    ms = float(lat[0].split("zero torque ")[1].split(" ms")[0])
    # On the simulated clock: the signal came between two ticks, and the zero-torque frames left
    # in the next tick, within one command period (2 ms). The wall-clock figure of the same
    # path under load is benchmarks/rt_loop.py --sigterm's.
    assert 0.0 < ms <= 2.0, ms
    # the zero-torque frames of both axles leave in the tick that saw the signal, and torque
    # was flowing before
    lines = out.splitlines()
    at = next(i for i, ln in enumerate(lines) if "STOP: SIGTERM received" in ln)
    t_stop = lines[at].split("t=")[1].split(" s")[0].strip()
    zero = lines[at - 2:at]
    assert "HX_TORQUE_GROUP_F " in zero[0] and "HX_TORQUE_GROUP_R " in zero[1], zero
    assert all(ln.split("t=")[1].split(" s")[0].strip() == t_stop for ln in zero), zero
    assert all(" IqSetL=0 " in ln and " IqSetR=0 " in ln for ln in zero), zero
    assert any("HX_TORQUE_GROUP" in ln and " IqSetL=0 " not in ln for ln in lines[:at - 2])


def test_the_bench_log_marks_what_it_sent_tx_and_what_it_received_rx(tmp_path, clock):
    """A dry run's log: the frames the bench would have sent are Tx, the simulated inverters'
    answers and the vehicle bus are Rx (python-can's is_rx, the .asc Rx/Tx column)."""
    log = tmp_path / "dry.asc"
    assert main(["bench", "--profile", "hx400", "--bus", f"virtual:txrx-{uuid.uuid4().hex[:6]}", "--dry-run",
                 "--controller", "off", "--duration", "0.2", "--log", str(log), "--no-rt"]) == 0
    from hil.logs.logio import read_log

    codec = get_port("hx400").codec()
    by_dir: dict = {True: set(), False: set()}
    for m in read_log(log):
        name = codec.name_of(m.arbitration_id, bool(m.is_extended_id))
        by_dir[m.is_rx].add((name or "")[:12])
    assert {"HX_TORQUE_GR", "HX_SET_STATE"} <= by_dir[False]  # the bench's commands: Tx
    assert "HX_HEARTBEAT" in by_dir[True] and "HX_FEEDBACK_" in by_dir[True]  # the inverters' answers: Rx
    assert not {n for n in by_dir[False] if n.startswith(("HX_HEARTBEAT", "HX_FEEDBACK"))}
    assert " Tx " in log.read_text() and " Rx " in log.read_text()
