"""The one place nodes are stepped: a lockstep driver and a real-time driver.

Not to be confused with the human driver model (`sim_ecu.driver.Driver`): a driver here drives
CAN nodes through their steps. Every loop of the project that steps nodes is one of these:

- `LockstepDriver`: the run's time master sends SYNC(k, t_k), the nodes in this process serve it
  (`Node.service`: frames up to the SYNC, the step, STEP_DONE), the master collects every
  acknowledgement, then step k+1. Deterministic, on simulated time.
- `follow_lockstep(nodes, ...)`: the other side of it in a node process (`hil node`): serve
  SYNC frames until the end-of-run SYNC.
- `RealtimeDriver`: absolute deadlines t0 + k*tick on the wall clock; each tick every node takes
  the frames waiting (`Node.drain`) and runs its step (`Node.run_step`). `hil run --mode
  realtime`, the node processes in real time, the bench and its simulated inverters use it.

The real-time treatment (`hil.loop.realtime`: SCHED_FIFO where permitted, memory locked, the garbage
collector kept out of the tick) is applied here too, for every real-time loop: `RealtimeDriver(
..., policy=...)`, `apply_realtime()` before the first tick, `TickGC.slack` after each tick's
work, `restore_realtime()` on every way out (`run()` does all three).

Lateness and missed ticks are counted in one way (`TickStats`): a tick served more than
`late_fraction` of a tick after its deadline is late; a tick whose deadline passed by more than a
whole tick is skipped (the grid stays absolute) and every skipped tick counts as missed.
"""

from __future__ import annotations

import math
import statistics
import time
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass, field

from hil.errors import HilError


def sleep_until(deadline: float, clock: Callable[[], float] = time.perf_counter,
                sleep: Callable[[float], None] = time.sleep) -> tuple[float, float]:
    """Sleep until `deadline` (on `clock`); returns (now, lateness)."""
    now = clock()
    if now < deadline:
        sleep(deadline - now)
        now = clock()
    return now, now - deadline


def percentile(xs: Sequence[float], p: float) -> float:
    """The p-th percentile (nearest rank) of xs; NaN for none."""
    if not xs:
        return float("nan")
    s = sorted(xs)
    k = min(len(s) - 1, max(0, int(math.ceil(p / 100.0 * len(s))) - 1))
    return s[k]


@dataclass
class TickStats:
    """Late and missed ticks of one real-time loop, and the lateness of every tick served (s)."""

    late: int = 0
    missed: int = 0
    lateness: list[float] = field(default_factory=list)

    def lateness_ms(self) -> dict:
        ms = [x * 1e3 for x in self.lateness]
        return {"median": statistics.median(ms) if ms else 0.0, "p99": percentile(ms, 99.0),
                "max": max(ms, default=0.0)}


class RealtimeDriver:
    """Ticks on the wall clock, deadlines t0 + k*tick, optionally stepping `nodes` each tick.

    `ticks()` yields (k, t) for every tick served, t = k*tick the node time; it sleeps to each
    deadline, counts lateness, and skips (and counts) the ticks missed entirely, then calls
    `on_missed(k, skipped, lag, now)` (a bench decides there whether to stop). `steps`: how many
    ticks (None: until the caller stops iterating). `stop()` returning True ends the loop.

    `policy`: the `hil.loop.realtime.RealtimePolicy` of the loop (None: none). Once applied
    (`apply_realtime`), `report` is the `hil.loop.realtime.RealtimeReport` and `gc` the `TickGC`
    called in each tick's slack; `work` holds each served tick's work, s (wake-up to done).
    """

    def __init__(self, tick: float, nodes: Iterable = (), *, steps: int | None = None,
                 late_fraction: float = 0.2, on_missed: Callable[[int, int, float, float], None] | None = None,
                 stop: Callable[[], bool] | None = None, clock: Callable[[], float] = time.perf_counter,
                 sleep: Callable[[float], None] = time.sleep, policy=None) -> None:
        if not tick > 0:
            raise HilError("the tick must be a positive number of seconds")
        self.tick = tick
        self.nodes = list(nodes)
        self.steps = steps
        self.late_fraction = late_fraction
        self.on_missed = on_missed
        self.stop = stop
        self.clock = clock
        self.sleep = sleep
        self.stats = TickStats()
        self.t0: float | None = None
        self.k = 0
        self.policy = policy
        self.report = None  # hil.loop.realtime.RealtimeReport, once applied
        self.gc = None  # hil.loop.realtime.TickGC, once applied
        self.work: list[float] = []

    # -- the real-time treatment (hil.loop.realtime) ------------------------------------------------
    def apply_realtime(self):
        """Ask the OS for the policy's treatment and keep the GC out of the tick; the report.
        Call it before the first tick (locking the memory takes tens of ms)."""
        from hil.loop import realtime

        policy = self.policy or realtime.OFF
        self.report = realtime.apply(policy)
        self.gc = realtime.TickGC.for_policy(policy)
        self.gc.start()
        return self.report

    def restore_realtime(self, measure: bool = False) -> None:
        """Back to normal scheduling and collection (`measure`: one full collection counted)."""
        if self.gc is not None:
            self.gc.stop(measure=measure)
        if self.report is not None:
            self.report.restore()

    def ticks(self, t0: float | None = None) -> Iterator[tuple[int, float]]:
        """The ticks from `t0` (on the driver's clock; default now)."""
        tick = self.tick
        stats = self.stats
        self.t0 = t0 = self.clock() if t0 is None else t0
        self.k = k = 0
        while (self.steps is None or k < self.steps) and not (self.stop is not None and self.stop()):
            now, lag = sleep_until(t0 + k * tick, self.clock, self.sleep)
            stats.lateness.append(lag)
            if lag > tick:
                # More than a period behind: skip the missed ticks, keep the absolute grid (ticks
                # past the run's last are not the run's: not counted as missed)
                skip = int(lag // tick)
                if self.steps is not None:
                    skip = min(skip, self.steps - k)
                stats.missed += skip
                k += skip
                self.k = k
                if self.on_missed is not None:
                    self.on_missed(k, skip, lag, now)
                continue
            if lag > self.late_fraction * tick:
                stats.late += 1
            self.k = k
            yield k, k * tick
            k += 1
            self.work.append(self.clock() - now)
            if self.gc is not None:
                self.gc.slack(t0 + k * tick)
        self.k = k

    def step_nodes(self, k: int, t: float, nodes: Iterable | None = None) -> None:
        """One tick of real-time nodes: each takes what is waiting, then runs its step at t."""
        for n in (self.nodes if nodes is None else nodes):
            n.now = t
            n.drain()
            n.run_step(k, t)

    def run(self, before: Callable[[int, float], None] | None = None,
            after: Callable[[int, float], None] | None = None,
            note: Callable[[str], None] | None = None) -> None:
        """Every tick: `before(k, t)`, the nodes' step, `after(k, t)`; the real-time treatment
        applied first (`note(text)` gets its one line when it is on) and restored on every way out."""
        report = self.apply_realtime()
        try:
            if note is not None and report.enabled:
                note(report.note())
            for k, t in self.ticks():
                if before is not None:
                    before(k, t)
                self.step_nodes(k, t)
                if after is not None:
                    after(k, t)
        finally:
            self.restore_realtime()

    def elapsed(self) -> float:
        """Wall seconds since the first deadline."""
        return 0.0 if self.t0 is None else self.clock() - self.t0


class LockstepDriver:
    """The run's side of lockstep: the master's SYNC, the in-process nodes served, the
    acknowledgements collected. `before(k)` runs after SYNC(k) and before the nodes (flood
    sources); `progress(k)` every step."""

    def __init__(self, master, nodes: Iterable = (), *, before: Callable[[int], None] | None = None,
                 progress: Callable[[int], None] | None = None) -> None:
        self.master = master
        self.nodes = list(nodes)
        self.before = before
        self.progress = progress
        self.k = 0

    def run(self, steps: int) -> None:
        master, nodes, before, progress = self.master, self.nodes, self.before, self.progress
        for k in range(steps):
            self.k = k
            master.send_sync(k)
            if before is not None:
                before(k)
            for node in nodes:
                node.service(0.0)
            master.collect(k)
            if progress is not None:
                progress(k)

    def end(self) -> None:
        """The end-of-run SYNC: nodes in other processes shut down and exit."""
        self.master.send_end()


def follow_lockstep(nodes: Sequence, idle_timeout: float, stop: Callable[[], bool], *,
                    first_wait: float | None = None, ready_at: float | None = None) -> str | None:
    """A node process's lockstep loop: serve SYNC frames until the end-of-run SYNC (or `stop()`).
    Returns an error text when no SYNC came for `idle_timeout` seconds (the master is gone).

    Before the first SYNC the wait is `first_wait` seconds from `ready_at` (monotonic; default
    now): the master sends it only once every node process is ready, on a slow machine long
    after this one (`hil.loop.procs.FIRST_SYNC_TIMEOUT_S`)."""
    ready_at = time.monotonic() if ready_at is None else ready_at
    first_wait = idle_timeout if first_wait is None else max(idle_timeout, first_wait)
    while not stop() and not all(n.ended for n in nodes):
        progressed = False
        for n in nodes:
            if not n.ended and n.service(0.0):
                progressed = True
        if not progressed:
            synced = any(n.step_index >= 0 for n in nodes)
            last = max(n.last_sync_wall for n in nodes) if synced else ready_at
            if time.monotonic() - last > (idle_timeout if synced else first_wait):
                return f"no SYNC for {idle_timeout:g} s: the lockstep master is gone"
            time.sleep(0.0001)
    return None
