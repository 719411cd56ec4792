"""The real-time treatment (`hil/loop/realtime.py`) and the bench's start-up rules around it.

What the OS grants is checked against the kernel's own view (`os.sched_getscheduler`,
/proc/self/status), with the privilege present and, in a child process, taken away
(`setpriv --bounding-set`). Timing targets are not asserted here: they are measured by
`benchmarks/rt_loop.py`. The loop under load is asserted on what must hold (it completes, or
stops safely at zero torque, and says so).
"""

from __future__ import annotations

import gc
import os
import re
import shutil
import subprocess
import sys
import threading
import time
import uuid
import weakref

import pytest

from hil.loop.realtime import OFF, RealtimePolicy, TickGC, apply
from simclock import use_sim_clock

pytestmark = pytest.mark.realtime

LINUX = sys.platform.startswith("linux")
CAP_SYS_NICE = 23


def _cap(bit: int) -> bool:
    with open("/proc/self/status") as f:
        line = next(ln for ln in f if ln.startswith("CapEff:"))
    return bool(int(line.split()[1], 16) >> bit & 1)


def _vm_locked_kib() -> int:
    with open("/proc/self/status") as f:
        return int(next(ln for ln in f if ln.startswith("VmLck:")).split()[1])


def _may_rt() -> bool:
    import resource

    return _cap(CAP_SYS_NICE) or resource.getrlimit(resource.RLIMIT_RTPRIO)[0] > 0


def _policy_now() -> int:
    return os.sched_getscheduler(0) & ~os.SCHED_RESET_ON_FORK


@pytest.mark.skipif(not LINUX, reason="Linux scheduling")
def test_apply_gets_what_the_kernel_allows_and_restore_gives_it_back():
    before = (_policy_now(), os.sched_getparam(0).sched_priority, os.getpriority(os.PRIO_PROCESS, 0))
    rep = apply(RealtimePolicy(priority=30))
    try:
        if _may_rt():
            assert rep.realtime and rep.priority == 30
            assert _policy_now() == os.SCHED_FIFO and os.sched_getparam(0).sched_priority == 30
            assert "SCHED_FIFO priority 30" in rep.note() and not rep.note().startswith("WARNING")
        else:
            assert not rep.realtime and _policy_now() == os.SCHED_OTHER
            assert rep.note().startswith("WARNING: real time:") and "SCHED_FIFO: not permitted" in rep.note()
        if rep.memory_locked:
            assert _vm_locked_kib() > 1000  # the interpreter, numpy, ... all locked
    finally:
        rep.restore()
    assert (_policy_now(), os.sched_getparam(0).sched_priority, os.getpriority(os.PRIO_PROCESS, 0)) == before
    assert _vm_locked_kib() == 0
    rep.restore()  # idempotent


@pytest.mark.skipif(not LINUX, reason="Linux scheduling")
def test_only_the_loop_thread_is_real_time():
    """SCHED_RESET_ON_FORK: threads and processes started from the loop's thread run normally."""
    rep = apply(RealtimePolicy(lock_memory=False))
    try:
        if not rep.realtime:
            pytest.skip("no real-time scheduling permitted here: nothing to inherit")
        box = []
        th = threading.Thread(target=lambda: box.append(_policy_now()))
        th.start()
        th.join()
        child = subprocess.run([sys.executable, "-c", "import os; print(os.sched_getscheduler(0))"],
                               capture_output=True, text=True, timeout=300)
    finally:
        rep.restore()
    assert box == [os.SCHED_OTHER]
    assert int(child.stdout) == os.SCHED_OTHER


@pytest.mark.skipif(not (LINUX and shutil.which("setpriv") and os.geteuid() == 0),
                    reason="needs root and setpriv to take the privilege away")
def test_without_the_privilege_the_best_niceness_and_a_warning():
    code = ("import os; from hil.loop.realtime import apply; r = apply(); print(r.note()); "
            "print(os.sched_getscheduler(0)); r.restore()")
    out = subprocess.run(["setpriv", "--bounding-set=-sys_nice,-ipc_lock", sys.executable, "-c", code],
                         capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    note, sched = out.stdout.strip().splitlines()
    assert int(sched) == os.SCHED_OTHER
    assert note.startswith("WARNING: real time: SCHED_OTHER nice ")
    assert "SCHED_FIFO: not permitted" in note
    # RLIMIT_MEMLOCK is finite for this child (no CAP_IPC_LOCK): MCL_FUTURE not risked, said so
    import resource

    if resource.getrlimit(resource.RLIMIT_MEMLOCK)[0] != resource.RLIM_INFINITY:
        assert "memory lock: RLIMIT_MEMLOCK" in note


def test_off_touches_nothing():
    was = gc.isenabled()
    rep = apply(OFF)
    assert rep.note().startswith("real time: off")
    g = TickGC.for_policy(OFF)
    g.start()
    assert gc.isenabled() == was and gc.get_freeze_count() == 0
    g.stop()
    rep.restore()


class Clock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


class Cycle:
    def __init__(self) -> None:
        self.me = self


def test_tick_gc_collects_young_cycles_in_slack_time_only():
    clock = Clock()
    g = TickGC("slack", budget=0.0005, clock=clock)
    g.start()
    try:
        assert not gc.isenabled() and gc.get_freeze_count() > 0  # start-up objects frozen
        dead = []
        for _ in range(gc.get_threshold()[0] + 10):  # enough young objects for a collection
            c = Cycle()
            weakref.finalize(c, dead.append, 1)
            del c
        assert not dead  # cycles: only the collector frees them, and it is off
        g.slack(clock.t + 0.0002)  # less slack than the budget: left for later
        assert g.stats.skipped == 1 and g.stats.collections == [0, 0, 0] and not dead
        g.slack(clock.t + 0.0015)  # slack enough: a young collection
        assert sum(g.stats.collections[:2]) == 1 and g.stats.collections[2] == 0
        assert len(dead) == gc.get_threshold()[0] + 10
    finally:
        g.stop()
    assert gc.isenabled() and gc.get_freeze_count() == 0


def test_tick_gc_makes_a_runaway_loop_sleep():
    clock = Clock()
    g = TickGC("off", clock=clock, max_busy=0.1, min_sleep=0.0001)
    g.start()
    try:
        for _ in range(60):  # every tick over its deadline, 2 ms each: no slack for 120 ms
            clock.t += 0.002
            g.slack(clock.t - 0.001)
        assert g.stats.forced_sleeps == 1
        g.slack(clock.t + 0.001)  # slack again: the count of busy time restarts
        for _ in range(10):
            clock.t += 0.002
            g.slack(clock.t - 0.001)
        assert g.stats.forced_sleeps == 1
    finally:
        g.stop()


def _hil(*args, timeout=300, **kw):
    return subprocess.run([sys.executable, "-m", "hil", *args], capture_output=True, text=True, timeout=timeout,
                          stdin=kw.pop("stdin", subprocess.DEVNULL), **kw)


def _one_error_line(r):
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("hil: error: "), r.stderr
    assert "Traceback" not in r.stderr
    return lines[0]


def test_bad_cpu_is_one_line():
    r = _hil("bench", "--profile", "hx400", "--bus", "virtual", "--dry-run", "--cpu", "4096", "--no-log")
    assert r.returncode == 2 and "--cpu 4096" in _one_error_line(r)
    r = _hil("run", "--mode", "realtime", "--no-rt", "--cpu", "0", "--duration", "0.1")
    assert r.returncode == 2 and "--cpu" in _one_error_line(r)


def _competitors(n: int = 2) -> list[subprocess.Popen]:
    return [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(n)]


def test_bench_dry_run_5s_with_two_cpu_bound_competitors():
    """`hil bench --profile hx400 --bus virtual --dry-run --duration 5` on the wall clock with
    two CPU-bound processes on the two cores, beside whatever else loads the machine. What must
    hold at any load: it ends by itself, never with torque, and says how. Either it completes
    the scenario and its shutdown, or it stops on a fault (missed deadlines, lost feedback, a
    start-up the simulated inverters' watchdogs broke) with the zero-torque frames sent and the
    reason printed. Whether it completes (no missed tick under load with the real-time
    treatment) is a timing target, measured by benchmarks/rt_loop.py, not asserted here: at load
    9 on a shared 2-core machine even SCHED_FIFO loses 100 ms to the host now and then."""
    comp = _competitors(2)
    try:
        time.sleep(0.3)
        r = _hil("bench", "--profile", "hx400", "--bus", f"virtual:rt-{uuid.uuid4().hex[:6]}", "--dry-run",
                 "--duration", "5", "--no-log", timeout=600)
    finally:
        for p in comp:
            p.kill()
        for p in comp:
            p.wait()
    out = r.stdout
    print("\n" + "\n".join(ln for ln in out.splitlines() if not ln.startswith("would send")))
    assert "Traceback" not in r.stderr, r.stderr
    note = next(ln for ln in out.splitlines() if ln.startswith("bench: ") and "real time:" in ln)
    assert "SCHED_FIFO priority" in note or "WARNING: real time" in note
    assert "max |torque| commanded 0.00 N*m" in out  # not armed: zero torque, whatever happened
    stops = [ln for ln in out.splitlines() if "STOP: " in ln]
    assert len(stops) == 1 and stops[0].endswith("zero torque sent"), out
    assert r.returncode in (0, 1), out
    if r.returncode == 0:
        assert "STOP: end of the scenario; zero torque sent" in stops[0]
        assert "shutdown sequence complete" in out
    else:  # a fault stop, said why; counted in the summary
        assert "STOP: end of the scenario" not in stops[0]
        assert re.search(r"bench: stopped: \S", out), out


def test_dry_run_rehearses_the_handshake_without_arm(monkeypatch):
    """No --arm: the simulated inverters go through the profile's whole start-up and shutdown,
    the gate stays closed (zero torque in every frame), nothing reaches the bus; with
    --print-every 0 every frame that would be sent is printed. (On the simulated clock: the
    handshake's waits and the inverters' watchdogs see every tick on time at any load.)"""
    use_sim_clock(monkeypatch)
    import can

    ch = f"dry-{uuid.uuid4().hex[:6]}"
    sniffer = can.Bus(interface="virtual", channel=ch)
    try:
        from hil.cli import main

        import contextlib
        import io

        buf = io.StringIO()
        with contextlib.redirect_stdout(buf):
            rc = main(["bench", "--profile", "hx400", "--bus", f"virtual:{ch}", "--dry-run", "--controller", "yric",
                       "--duration", "0.4", "--no-log", "--print-every", "0", "--no-rt",
                       "--max-missed", "500", "--max-gap", "500"])
        assert sniffer.recv(0.2) is None  # nothing reached the bus
    finally:
        sniffer.shutdown()
    out = buf.getvalue()
    assert rc == 0, out
    assert "not armed: the start-up handshake is rehearsed, zero torque" in out
    assert "start-up: start-up complete" in out and "shutdown: shutdown complete" in out
    lines = [ln for ln in out.splitlines() if ln.startswith("would send")]
    for n in range(1, 5):  # the handshake's requests, and the shutdown's
        assert any(f"HX_SET_STATE_N{n}" in ln and "RequestedState=8" in ln for ln in lines), n
        assert any(f"HX_SET_STATE_N{n}" in ln and "RequestedState=1" in ln for ln in lines), n
    groups = [ln for ln in lines if "HX_TORQUE_GROUP" in ln]
    assert any("EnableL=1" in ln for ln in groups)  # the inverters were enabled in the rehearsal
    assert all(" IqSetL=0 " in ln and " IqSetR=0 " in ln for ln in groups)  # and never got torque
    sent = re.search(r"would have sent: (.*)", out).group(1)
    counts = dict((k, int(v)) for k, v in re.findall(r"(\w+) x(\d+)", sent))
    for name, c in counts.items():  # every frame printed
        assert sum(1 for ln in lines if f" {name} " in ln) == c, name
    assert "max |torque| commanded 0.00 N*m" in out


# ----------------------------------------------------------------------------- raised limits

BENCH = ("bench", "--profile", "hx400", "--dry-run", "--controller", "off", "--duration", "0.2", "--no-log",
         "--no-rt", "--max-missed", "500", "--max-gap", "500")


def _bench_cli(*extra, **kw):
    return _hil(*BENCH, "--bus", f"virtual:lim-{uuid.uuid4().hex[:6]}", *extra, **kw)


@pytest.mark.parametrize("extra, what", [
    (("--max-torque", "200"), "--max-torque 200 N*m is 31 % of the 650 N*m peak"),
    (("--max-torque-rate", "1e6"), "--max-torque-rate 1e+06 N*m/s is"),
    (("--max-torque", "650", "--max-torque-rate", "1e6"), "--max-torque 650 N*m is 100 %"),
])
def test_raised_limits_without_a_terminal_are_refused(extra, what):
    r = _bench_cli(*extra)
    assert r.returncode == 2
    line = _one_error_line(r)
    assert what in line and "give --yes" in line
    assert r.stdout == ""  # refused before anything ran


def _bench_main(capsys, *extra) -> tuple[int, str, str]:
    """The same bench command in this process, on the simulated clock (the caller's
    `use_sim_clock`): the run after the limits' check completes at any load."""
    from hil.cli import main

    rc = main([*BENCH, "--bus", f"virtual:lim-{uuid.uuid4().hex[:6]}", *extra])
    cap = capsys.readouterr()
    return rc, cap.out, cap.err


def test_limits_up_to_the_thresholds_need_no_confirmation_and_yes_lifts_them(monkeypatch, capsys):
    use_sim_clock(monkeypatch)
    rc, out, err = _bench_main(capsys, "--max-torque", "162.5", "--max-torque-rate", "650")  # 25 % and peak per second
    assert rc == 0, err
    assert "torque limit 162.5 N*m, rate limit 650 N*m/s" in out
    rc, out, err = _bench_main(capsys, "--max-torque", "650", "--max-torque-rate", "1e6", "--yes")  # 1e6: the flag's own bound
    assert rc == 0, err
    assert "torque limit 650 N*m, rate limit 1e+06 N*m/s" in out


@pytest.mark.skipif(not LINUX, reason="pty")
@pytest.mark.parametrize("typed, ok", [("200", True), ("20", False), ("", False)])
def test_raised_limit_on_a_terminal_asks_for_the_value_typed(typed, ok, monkeypatch, capsys):
    import pty

    use_sim_clock(monkeypatch)
    master, slave = pty.openpty()
    tty = os.fdopen(slave, "r")
    try:
        os.write(master, (typed + "\n").encode())
        monkeypatch.setattr(sys, "stdin", tty)
        rc, out, err = _bench_main(capsys, "--max-torque", "200")
    finally:
        tty.close()
        os.close(master)
    assert "type the limit (200) to confirm" in err
    if ok:
        assert rc == 0, err
        assert "torque limit 200 N*m" in out
    else:
        assert rc == 2 and out == ""
        assert "not confirmed" in err.strip().splitlines()[-1]


def test_run_realtime_has_the_treatment_by_default_and_not_with_no_rt():
    r = _hil("run", "--mode", "realtime", "--duration", "0.3", "--controller", "off")
    assert r.returncode == 0, r.stderr
    assert "real time: SCHED_FIFO priority 40" in r.stderr or "WARNING: real time:" in r.stderr
    r = _hil("run", "--mode", "realtime", "--duration", "0.3", "--controller", "off", "--no-rt")
    assert r.returncode == 0, r.stderr
    assert "real time:" not in r.stderr
    r = _hil("run", "--duration", "0.1", "--controller", "off")  # lockstep: no wall clock, nothing asked
    assert r.returncode == 0 and "real time:" not in r.stderr


def test_node_processes_get_the_runs_treatment():
    """A node process gets the run's policy and priority in the session JSON (not the CPU: one
    CPU for every node process would be no choice); --no-rt reaches it as no policy."""
    from hil.loop.runner import RunConfig
    from hil.loop.session import Session, resolve

    on = resolve(RunConfig(mode="realtime", bus="socketcan:vcan0", realtime=RealtimePolicy(priority=33, cpu=0)))
    child = Session.from_json(on.to_json()).config.realtime
    assert child is not None and child.enabled and child.priority == 33
    assert child.cpu is None
    off = resolve(RunConfig(mode="realtime", bus="socketcan:vcan0", realtime=OFF))
    assert Session.from_json(off.to_json()).config.realtime is None
