"""Real-time treatment of a tick loop: what the OS can give a 2 ms loop, asked for and given back.

    report = realtime.apply(RealtimePolicy())   # in the thread that runs the loop
    print(report.note())                        # one line: what was had and what was not
    gc_ = TickGC(); gc_.start()                 # after start-up, before the first tick
    while ...:
        ... the tick's work ...
        gc_.slack(next_deadline)                # before sleeping to the next deadline
    gc_.stop(); report.restore()                # on every way out

What `apply()` asks for, each on its own, each failure noted rather than fatal:

- scheduling: `SCHED_FIFO` (or `SCHED_RR`) at `priority` for the calling thread only, with
  `SCHED_RESET_ON_FORK` so that threads and processes started from it run normally (only the
  tick thread is real time: a safety margin against starving the machine). Permitted with
  CAP_SYS_NICE (root) or an `RLIMIT_RTPRIO` (then at most that priority). Else the best
  niceness the process may take (`RLIMIT_NICE`), and a warning. The kernel's real-time
  throttling (`/proc/sys/kernel/sched_rt_runtime_us` of `sched_rt_period_us`, 0.95 s of 1 s by
  default) is read and stated: it leaves the other tasks a share even if the loop ran away.
- memory: `mlockall(MCL_CURRENT | MCL_FUTURE)` via ctypes, so no page of the process is paged
  out (no major page fault inside a tick). Needs CAP_IPC_LOCK or a large `RLIMIT_MEMLOCK`;
  without them it is not tried with MCL_FUTURE (a later allocation beyond the limit would fail),
  only noted.
- CPU affinity (`cpu`): the calling thread pinned to that CPU.

Everything is given back by `RealtimeReport.restore()` (policy and priority, niceness, affinity,
`munlockall` if we locked). The default priority, 40, sits below the kernel's threaded interrupt
handlers (50 on PREEMPT_RT kernels): the CAN adapter's interrupt must still be served before the
loop that waits for its frames.

`TickGC` keeps Python's cyclic garbage collector out of the tick: at `start()` the start-up's
objects are collected once and frozen (`gc.freeze()`: never scanned again) and automatic
collection is disabled; `slack(deadline)` runs a young-generation collection (generation 0, or
1 when due) only when at least `budget` seconds remain before the next deadline; generation 2 is
never collected during the loop (its growth is what `stop()` measures and reports). Mode "off"
disables collection for the whole loop (the garbage is bounded by the loop's length; measured by
the benchmark), "normal" leaves the collector alone.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import gc
import os
import resource
import sys
import time
from dataclasses import dataclass, field

MCL_CURRENT, MCL_FUTURE = 1, 2  # <sys/mman.h> on Linux
POLICIES = {"fifo": "SCHED_FIFO", "rr": "SCHED_RR"}
GC_MODES = ("slack", "off", "normal")
DEFAULT_PRIORITY = 40


@dataclass(frozen=True)
class RealtimePolicy:
    """What to ask the OS for. `enabled=False`: nothing (the `--no-rt` of the commands)."""

    enabled: bool = True
    policy: str = "fifo"  # "fifo" (SCHED_FIFO) or "rr" (SCHED_RR)
    priority: int = DEFAULT_PRIORITY  # 1..99; see the module docstring for the default
    lock_memory: bool = True
    cpu: int | None = None  # pin the loop's thread to this CPU
    gc: str = "slack"  # "slack", "off" or "normal" (TickGC)
    gc_budget: float = 0.001  # s of slack a young collection needs (TickGC; measured: one took up to 0.78 ms)

    def validate(self) -> None:
        from hil.errors import HilError

        if self.policy not in POLICIES:
            raise HilError(f"unknown real-time policy {self.policy!r} (fifo or rr)")
        if not 1 <= int(self.priority) <= 99:
            raise HilError(f"--rt-priority {self.priority} is outside 1..99")
        if self.gc not in GC_MODES:
            raise HilError(f"unknown GC mode {self.gc!r} (choose from {', '.join(GC_MODES)})")
        if self.cpu is not None and hasattr(os, "sched_getaffinity"):
            allowed = sorted(os.sched_getaffinity(0))
            if self.cpu not in allowed:
                raise HilError(f"--cpu {self.cpu}: not a CPU this process may use ({', '.join(map(str, allowed))})")


OFF = RealtimePolicy(enabled=False)


@dataclass
class RealtimeReport:
    """What `apply()` obtained; `note()` says it in one line, `restore()` gives it all back."""

    enabled: bool
    scheduler: str = "SCHED_OTHER"  # what the loop's thread runs under now
    priority: int | None = None  # the real-time priority obtained
    nice: int | None = None  # the niceness obtained (fallback)
    memory_locked: bool = False
    cpu: int | None = None
    throttle: str | None = None  # the kernel's RT throttling, e.g. "950000/1000000 us"
    missing: list[str] = field(default_factory=list)  # what was asked for and not had, with why
    _saved: dict = field(default_factory=dict, repr=False)
    _restored: bool = field(default=False, repr=False)

    @property
    def realtime(self) -> bool:
        return self.priority is not None

    def note(self) -> str:
        if not self.enabled:
            return "real time: off (--no-rt): normal scheduling, memory not locked, GC untouched"
        had = []
        if self.priority is not None:
            had.append(f"{self.scheduler} priority {self.priority} (loop thread only"
                       + (f"; kernel RT throttling {self.throttle})" if self.throttle else ")"))
        elif self.nice is not None:
            had.append(f"SCHED_OTHER nice {self.nice}")
        if self.memory_locked:
            had.append("memory locked")
        if self.cpu is not None:
            had.append(f"CPU {self.cpu}")
        text = ("" if self.realtime else "WARNING: ") + "real time: " + (", ".join(had) if had else "nothing obtained")
        if self.missing:
            text += "; NOT had: " + "; ".join(self.missing)
        return text

    def restore(self) -> None:
        """Give back everything `apply()` took (idempotent; call it on every way out)."""
        if self._restored or not self.enabled:
            return
        self._restored = True
        s = self._saved
        try:
            if "sched" in s:
                pol, prio = s["sched"]
                try:
                    os.sched_setscheduler(0, pol, os.sched_param(prio))
                except PermissionError:  # clearing SCHED_RESET_ON_FORK needs CAP_SYS_NICE
                    os.sched_setscheduler(0, pol | os.SCHED_RESET_ON_FORK, os.sched_param(prio))
            if "nice" in s:
                os.setpriority(os.PRIO_PROCESS, 0, s["nice"])
        except OSError:  # lowering back never needs a privilege; a failure is only possible in odd sandboxes
            pass
        if "affinity" in s:
            try:
                os.sched_setaffinity(0, s["affinity"])
            except OSError:
                pass
        if self.memory_locked:
            _libc().munlockall()


def _libc():
    return ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)


def rt_throttling() -> str | None:
    """The kernel's real-time throttling, e.g. "950000/1000000 us" (None: not readable)."""
    try:
        run = open("/proc/sys/kernel/sched_rt_runtime_us").read().strip()
        per = open("/proc/sys/kernel/sched_rt_period_us").read().strip()
    except OSError:
        return None
    return "off (-1)" if run == "-1" else f"{run}/{per} us"


def _memory_lock_allowed() -> tuple[bool, str]:
    """mlockall(MCL_FUTURE) is safe only if the lock limit cannot make later allocations fail."""
    soft, _ = resource.getrlimit(resource.RLIMIT_MEMLOCK)
    if soft == resource.RLIM_INFINITY:
        return True, ""
    if _has_capability(14):  # CAP_IPC_LOCK
        return True, ""
    return False, (f"memory lock: RLIMIT_MEMLOCK {soft // 1024} KiB and no CAP_IPC_LOCK "
                   "(raise `ulimit -l` to unlimited to lock)")


def _has_capability(bit: int) -> bool:
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("CapEff:"):
                    return bool(int(line.split()[1], 16) >> bit & 1)
    except OSError:
        pass
    return False


def apply(policy: RealtimePolicy = RealtimePolicy()) -> RealtimeReport:
    """Ask for `policy` for the calling thread (scheduling, affinity) and the process (memory).

    Never raises for what the OS refuses: the report says what was had and what not."""
    if not policy.enabled:
        return RealtimeReport(enabled=False)
    policy.validate()
    rep = RealtimeReport(enabled=True, throttle=rt_throttling())
    if not sys.platform.startswith("linux") or not hasattr(os, "sched_setscheduler"):
        rep.missing.append(f"real-time scheduling and memory locking: not on {sys.platform}")
        return rep
    # -- scheduling (this thread) --------------------------------------------------------------
    pol = os.SCHED_FIFO if policy.policy == "fifo" else os.SCHED_RR
    rep._saved["sched"] = (os.sched_getscheduler(0), os.sched_getparam(0).sched_priority)
    prio = int(policy.priority)
    try:
        os.sched_setscheduler(0, pol | os.SCHED_RESET_ON_FORK, os.sched_param(prio))
        rep.scheduler, rep.priority = POLICIES[policy.policy], prio
    except PermissionError:
        limit = resource.getrlimit(resource.RLIMIT_RTPRIO)[0]
        granted = False
        if limit == resource.RLIM_INFINITY or limit > 0:
            lower = prio if limit == resource.RLIM_INFINITY else min(prio, int(limit))
            try:
                os.sched_setscheduler(0, pol | os.SCHED_RESET_ON_FORK, os.sched_param(lower))
                rep.scheduler, rep.priority, granted = POLICIES[policy.policy], lower, True
                if lower < prio:
                    rep.missing.append(f"priority {prio}: RLIMIT_RTPRIO allows {lower}")
            except OSError:
                pass
        if not granted:
            rep.missing.append(f"{POLICIES[policy.policy]}: not permitted (needs root, CAP_SYS_NICE or an "
                               "RLIMIT_RTPRIO; e.g. `setcap cap_sys_nice+ep` on the interpreter or "
                               "an rtprio entry in /etc/security/limits.conf)")
            _best_niceness(rep)
    except OSError as exc:
        rep.missing.append(f"{POLICIES[policy.policy]}: {exc.strerror or exc}")
        _best_niceness(rep)
    # -- affinity (this thread) ----------------------------------------------------------------
    if policy.cpu is not None:
        rep._saved["affinity"] = os.sched_getaffinity(0)
        try:
            os.sched_setaffinity(0, {policy.cpu})
            rep.cpu = policy.cpu
        except OSError as exc:
            del rep._saved["affinity"]
            rep.missing.append(f"CPU {policy.cpu}: {exc.strerror or exc}")
    # -- memory (the process) ------------------------------------------------------------------
    if policy.lock_memory:
        ok, why = _memory_lock_allowed()
        if not ok:
            rep.missing.append(why)
        elif _libc().mlockall(MCL_CURRENT | MCL_FUTURE) == 0:
            rep.memory_locked = True
        else:
            err = ctypes.get_errno()
            rep.missing.append(f"memory lock: mlockall failed ({os.strerror(err)})")
    return rep


def _best_niceness(rep: RealtimeReport) -> None:
    """The lowest niceness this thread may take (RLIMIT_NICE; -20 for CAP_SYS_NICE)."""
    cur = os.getpriority(os.PRIO_PROCESS, 0)
    rep._saved["nice"] = cur
    soft = resource.getrlimit(resource.RLIMIT_NICE)[0]
    best = -20 if soft == resource.RLIM_INFINITY else max(-20, 20 - int(soft)) if soft > 0 else cur
    for n in range(min(best, cur), cur):
        try:
            os.setpriority(os.PRIO_PROCESS, 0, n)
            rep.nice = n
            return
        except OSError:
            continue
    rep.nice = cur
    rep.missing.append(f"a lower niceness than {cur} (RLIMIT_NICE {soft})")


def add_realtime_arguments(p, what: str = "the loop") -> None:
    """`--no-rt`, `--rt-priority N`, `--cpu N` for a command that runs a real-time loop."""
    p.add_argument("--no-rt", action="store_true",
                   help=f"no real-time treatment of {what} (default: SCHED_FIFO where permitted, memory "
                        "locked, garbage collector kept out of the tick; one line says what was had)")
    from hil.validate import flag

    p.add_argument("--rt-priority", type=flag(1, 99, integer=True), default=DEFAULT_PRIORITY, metavar="N",
                   help=f"SCHED_FIFO priority of {what}'s thread, 1..99 (default {DEFAULT_PRIORITY})")
    p.add_argument("--cpu", type=int, default=None, metavar="N", help=f"pin {what}'s thread to CPU N")


def policy_from_args(args) -> RealtimePolicy:
    if getattr(args, "no_rt", False):
        if getattr(args, "cpu", None) is not None:
            from hil.errors import HilError

            raise HilError("--cpu is part of the real-time treatment: give --cpu or --no-rt, not both")
        return OFF
    pol = RealtimePolicy(priority=getattr(args, "rt_priority", DEFAULT_PRIORITY), cpu=getattr(args, "cpu", None))
    pol.validate()
    return pol


class applied:  # noqa: N801 (a context manager, used as `with applied(policy) as report`)
    """`apply(policy)` on entry, `restore()` on every way out."""

    def __init__(self, policy: RealtimePolicy) -> None:
        self.policy = policy
        self.report: RealtimeReport | None = None

    def __enter__(self) -> RealtimeReport:
        self.report = apply(self.policy)
        return self.report

    def __exit__(self, *exc) -> None:
        if self.report is not None:
            self.report.restore()


@dataclass
class GCStats:
    collections: list[int] = field(default_factory=lambda: [0, 0, 0])  # per generation, in slack time
    skipped: int = 0  # young collections due but left for lack of slack
    max_s: float = 0.0  # the longest slack-time collection
    total_s: float = 0.0
    garbage_at_stop: int | None = None  # unreachable objects found by the full collection at stop()
    forced_sleeps: int = 0  # times the loop had no slack for `max_busy` and was made to sleep


class TickGC:
    """Python's garbage collector kept out of the tick (see the module docstring).

    `slack(deadline)` is called by the loop when a tick's work is done, before it sleeps to
    `deadline` (same clock as `clock`). It also guards against a runaway real-time loop: when the
    loop found no slack at all for `max_busy` seconds, it sleeps `min_sleep` once (counted), so a
    SCHED_FIFO thread never runs without bound.
    """

    def __init__(self, mode: str = "slack", budget: float = 0.001, *, clock=time.perf_counter,
                 max_busy: float = 0.1, min_sleep: float = 0.001) -> None:
        if mode not in GC_MODES:
            raise ValueError(f"unknown GC mode {mode!r}")
        self.mode = mode
        self.budget = float(budget)
        self.clock = clock
        self.max_busy = max_busy
        self.min_sleep = min_sleep
        self.stats = GCStats()
        self._was_enabled = gc.isenabled()
        self._thresholds = gc.get_threshold()
        self._busy_since: float | None = None
        self._active = False

    @classmethod
    def for_policy(cls, policy: RealtimePolicy, **kw) -> TickGC:
        return cls(policy.gc if policy.enabled else "normal", policy.gc_budget, **kw)

    def start(self) -> None:
        self._was_enabled = gc.isenabled()
        self._active = True
        if self.mode == "normal":
            return
        gc.collect()
        gc.freeze()  # the start-up's objects: never scanned again
        gc.disable()

    def slack(self, deadline: float) -> None:
        now = self.clock()
        left = deadline - now
        if left <= 0.0:
            if self._busy_since is None:
                self._busy_since = now
            elif now - self._busy_since >= self.max_busy:
                time.sleep(self.min_sleep)
                self.stats.forced_sleeps += 1
                self._busy_since = None
            return
        self._busy_since = None
        if self.mode != "slack":
            return
        c0, c1, _ = gc.get_count()
        if c0 < self._thresholds[0]:
            return
        if left < self.budget:
            self.stats.skipped += 1
            return
        gen = 1 if c1 >= self._thresholds[1] else 0
        gc.collect(gen)
        dt = self.clock() - now
        st = self.stats
        st.collections[gen] += 1
        st.total_s += dt
        if dt > st.max_s:
            st.max_s = dt

    def stop(self, measure: bool = False) -> GCStats:
        """Back to normal collection. `measure`: one full collection now, its garbage counted
        (what the loop left uncollected: the growth the "off"/"slack" modes allowed)."""
        if not self._active:
            return self.stats
        self._active = False
        if self.mode != "normal":
            gc.unfreeze()
            if self._was_enabled:
                gc.enable()
        if measure:
            self.stats.garbage_at_stop = gc.collect()
        return self.stats

    def summary(self) -> str:
        st = self.stats
        if self.mode == "normal":
            return "GC: normal"
        text = (f"GC: {self.mode}; slack collections gen0 {st.collections[0]}, gen1 {st.collections[1]} "
                f"(max {st.max_s * 1e3:.3f} ms), {st.skipped} left for lack of slack")
        if st.garbage_at_stop is not None:
            text += f"; {st.garbage_at_stop} unreachable objects at the end"
        if st.forced_sleeps:
            text += f"; {st.forced_sleeps} forced sleeps (no slack for {self.max_busy * 1e3:g} ms)"
        return text
