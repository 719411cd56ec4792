"""hil.loop.drivers: one lateness/missed-tick account, on a scripted clock (no wall-clock dependence)."""

from __future__ import annotations

import pytest

from hil.loop.drivers import RealtimeDriver, TickStats


class ScriptedClock:
    """A clock that advances only by sleeping and by the stalls a test adds."""

    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t

    def sleep(self, s: float) -> None:
        self.t += s


def test_on_time_ticks_are_neither_late_nor_missed():
    clk = ScriptedClock()
    drv = RealtimeDriver(0.002, steps=10, clock=clk, sleep=clk.sleep)
    ticks = list(drv.ticks())
    assert [k for k, _ in ticks] == list(range(10))
    assert ticks[3][1] == pytest.approx(0.006)
    assert (drv.stats.late, drv.stats.missed) == (0, 0)


def test_a_stall_counts_late_and_missed_ticks_and_keeps_the_grid():
    clk = ScriptedClock()
    missed = []
    drv = RealtimeDriver(0.002, steps=20, clock=clk, sleep=clk.sleep,
                         on_missed=lambda k, skip, lag, now: missed.append((k, skip)))
    served = []
    for k, t in drv.ticks():
        served.append(k)
        if k == 4:
            clk.t += 0.0071  # a 7.1 ms stall in tick 4: ticks 5, 6 more than a tick late, tick 7 1.1 ms late
        if k == 12:
            clk.t += 0.0025  # 2.5 ms: tick 13 is 0.5 ms late (> 20 % of the tick), not missed
    assert missed == [(7, 2)]  # ticks 5 and 6 skipped at once, counted, reported
    assert served == [0, 1, 2, 3, 4, 7, 8, 9, 10, 11, 12, 13, 14, 15, 16, 17, 18, 19]
    assert drv.stats.missed == 2 and drv.stats.late == 2  # tick 7 (1.1 ms late) and tick 13 (0.5 ms)


def test_a_stall_at_the_end_counts_only_the_runs_own_ticks():
    """A stall in the last ticks skips to the end of the run: the ticks past its last are not the
    run's, so they are neither counted as missed nor make k overshoot (it failed under load:
    k = 523 for a 501-tick run)."""
    clk = ScriptedClock()
    drv = RealtimeDriver(0.002, steps=10, clock=clk, sleep=clk.sleep)
    served = []
    for k, t in drv.ticks():
        served.append(k)
        if k == 7:
            clk.t += 0.05  # 50 ms: 25 ticks, of which only ticks 8 and 9 were the run's
    assert served == list(range(8))
    assert drv.k == 10 and drv.stats.missed == 2


def test_lateness_summary_in_ms():
    st = TickStats(lateness=[0.0, 0.001, 0.002])
    assert st.lateness_ms() == {"median": 1.0, "p99": 2.0, "max": 2.0}


# -- lockstep on a kernel CAN bus: one CPU per serving thread ---------------------------------------
import os  # noqa: E402

from hil.loop.drivers import LockstepDriver, follow_lockstep, hold_one_cpu, is_kernel_bus  # noqa: E402

several_cpus = pytest.mark.skipif(not hasattr(os, "sched_getaffinity") or len(os.sched_getaffinity(0)) < 2,
                                  reason="needs a thread allowed on two CPUs or more")


def _kernel_bus():
    """An object python-can's SocketCAN class would be, as `is_kernel_bus` tells it (by module)."""
    cls = type("SocketcanBus", (), {"__module__": "can.interfaces.socketcan.socketcan"})
    return cls()


def test_only_socketcan_buses_count_as_kernel_buses():
    import can

    assert is_kernel_bus(_kernel_bus())
    with can.Bus(interface="virtual", channel="drivers-test") as b:
        assert not is_kernel_bus(b)


@several_cpus
def test_a_kernel_bus_holds_the_thread_on_one_of_its_cpus_until_restored():
    before = os.sched_getaffinity(0)
    restore = hold_one_cpu([_kernel_bus()])
    try:
        held = os.sched_getaffinity(0)
        assert len(held) == 1 and held <= before
    finally:
        restore()
    assert os.sched_getaffinity(0) == before


@several_cpus
def test_other_buses_leave_the_affinity_alone():
    import can

    before = os.sched_getaffinity(0)
    with can.Bus(interface="virtual", channel="drivers-test") as b:
        restore = hold_one_cpu([b])
        assert os.sched_getaffinity(0) == before
        restore()
    assert os.sched_getaffinity(0) == before


class _Master:
    def __init__(self, bus):
        self.bus = bus
        self.synced = []

    def send_sync(self, k):
        self.synced.append(k)

    def collect(self, k):
        pass


class _Node:
    def __init__(self, bus, steps_to_end=None):
        self.buses = [bus]
        self.seen = []  # the thread's affinity at each service
        self.step_index = -1
        self.last_sync_wall = 0.0
        self.steps_to_end = steps_to_end

    @property
    def ended(self):
        return self.steps_to_end is not None and self.step_index >= self.steps_to_end

    def service(self, timeout):
        self.seen.append(os.sched_getaffinity(0))
        self.step_index += 1
        return True


@several_cpus
def test_both_sides_of_lockstep_serve_on_one_cpu_and_give_the_others_back():
    before = os.sched_getaffinity(0)
    node = _Node(_kernel_bus())
    LockstepDriver(_Master(_kernel_bus()), [node]).run(5)
    assert len(node.seen) == 5 and all(len(s) == 1 for s in node.seen) and len(set(map(frozenset, node.seen))) == 1
    assert os.sched_getaffinity(0) == before

    follower = _Node(_kernel_bus(), steps_to_end=4)
    assert follow_lockstep([follower], idle_timeout=5.0, stop=lambda: False) is None
    assert len(follower.seen) == 5 and all(len(s) == 1 for s in follower.seen)
    assert os.sched_getaffinity(0) == before
