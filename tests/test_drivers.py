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
