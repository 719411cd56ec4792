"""Nodes as separate processes: `hil node ROLE` serves nodes; `hil run --processes` starts them,
each with the run's resolved session as a JSON file (`hil node ROLE --session FILE`).

A node process prints `ready` on stdout once its buses are open, serves its nodes (lockstep: on
SYNC frames until the end-of-run SYNC; real time: on the wall clock for the duration), then shuts
them down (controller: OFF and zero torque; inverters: ramp to zero torque) and prints one JSON
line `{"summaries": [...]}`. SIGINT and SIGTERM end it the same way, with the reason on stderr.
In lockstep a node that sees no SYNC for `idle_timeout` seconds assumes the master is gone.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import sys
import time

from hil.errors import HilError
from hil.loop.drivers import RealtimeDriver, follow_lockstep


class _Stop:
    def __init__(self) -> None:
        self.reason: str | None = None

    def __call__(self, signum, frame) -> None:
        self.reason = signal.Signals(signum).name


FIRST_SYNC_TIMEOUT_S = 180.0  # s: how long a node process waits for the first SYNC (= start_node_processes' ready_timeout)


def serve_nodes(nodes, lockstep: bool, tick: float, duration: float | None, idle_timeout: float = 30.0,
                out=sys.stdout, rt_policy=None) -> int:
    stop = _Stop()
    old = {s: signal.signal(s, stop) for s in (signal.SIGINT, signal.SIGTERM)}
    error = None
    from hil.buses.bus import discard_pending

    discard_pending(b for n in nodes for b in n.buses)  # see there
    print("ready", file=out, flush=True)
    # The first SYNC comes only once every node process is ready, on a slow machine (the CI VM)
    # long after this one: wait for it as long as the master waits for the processes to start.
    ready_at = time.monotonic()
    first_wait = max(idle_timeout, FIRST_SYNC_TIMEOUT_S)
    try:
        if lockstep:
            error = follow_lockstep(nodes, idle_timeout, lambda: stop.reason is not None, first_wait=first_wait,
                                    ready_at=ready_at)
        else:
            n_steps = int(round(duration / tick)) if duration else None
            driver = RealtimeDriver(tick, nodes, steps=n_steps, stop=lambda: stop.reason is not None,
                                    policy=rt_policy)
            try:
                driver.run(note=lambda text: print(f"hil node: {text}", file=sys.stderr))
            finally:
                for n in nodes:  # one account of the process's ticks, in every node's summary
                    n.stats.late_ticks += driver.stats.late
                    n.stats.missed_ticks += driver.stats.missed
    except Exception as exc:  # a crash inside the loop: zero torque first, then report
        error = f"{type(exc).__name__}: {exc}"
    finally:
        for n in nodes:
            try:
                n.shutdown()
            except Exception as exc:
                error = error or f"{n.name} shutdown: {exc}"
        for s, h in old.items():
            signal.signal(s, h)
    summaries = [n.summary() for n in nodes]
    print(json.dumps({"summaries": summaries, "error": error, "signal": stop.reason}), file=out, flush=True)
    if stop.reason:
        print(f"hil node: stopped by {stop.reason}; nodes shut down (zero torque)", file=sys.stderr)
    if error:
        print(f"hil node: error: {error}", file=sys.stderr)
        return 1
    return 0


@contextlib.contextmanager
def one_cpu(hold: bool):
    """Hold the calling thread, and the node processes it starts (they inherit it), on one CPU
    while a `--processes` lockstep run is served on a kernel CAN interface; the CPUs given back at
    the end. None is yielded where nothing was changed (not asked, one CPU only, refused).

    Why: a frame sent on vcan is handed to the interface's sockets one after the other. A node
    process on another CPU that gets SYNC(k) first can step and send its frames while the other
    sockets are still being given SYNC(k); a node whose socket is further down that list then
    reads a step-k frame before SYNC(k), and steps on it one step early (the `--processes`
    comparison failed so in the CI's VM under load). Measured in the vcan VM with
    `benchmarks/vcan_race.py`: 397 of 80,000 answers read before their SYNC with the sender and
    the answering node on two CPUs, 0 of 80,000 on one CPU, where the handing out of a frame
    always ends before another process runs. A real bus orders frames on its wire."""
    if not hold or not hasattr(os, "sched_setaffinity"):
        yield None
        return
    try:
        before = os.sched_getaffinity(0)
        if len(before) <= 1:
            yield None
            return
        cpu = min(before)
        os.sched_setaffinity(0, {cpu})
    except OSError:  # a container that refuses it: as before
        yield None
        return
    try:
        yield cpu
    finally:
        try:
            os.sched_setaffinity(0, before)
        except OSError:
            pass


def node_argv(role: str, session_file: str) -> list[str]:
    """The `hil node` command line of a child process: the role and the session's JSON file."""
    return [sys.executable, "-m", "hil", "node", role, "--session", session_file]


def start_node_processes(session, roles=("controller", "sim-ecu"), ready_timeout: float = FIRST_SYNC_TIMEOUT_S):
    import subprocess
    import tempfile

    procs = []
    tmp = tempfile.TemporaryDirectory(prefix="hil-session-")
    path = f"{tmp.name}/session.json"
    with open(path, "w") as f:
        f.write(session.to_json())
    try:
        for role in roles:
            p = subprocess.Popen(node_argv(role, path), stdout=subprocess.PIPE, text=True)
            procs.append((role, p))
        wait_ready(procs, ready_timeout)
    except BaseException:
        abort_node_processes(procs)  # the others wait for a SYNC that will never come: end them now
        raise
    finally:
        tmp.cleanup()
    return procs


def wait_ready(procs, timeout: float, poll_s: float = 0.05) -> None:
    """Until every process said `ready`: all watched at once, so one that exits (killed, crashed)
    is seen within `poll_s`, not after the others' start-up or their SYNC timeout."""
    import select

    waiting = dict(procs)
    deadline = time.monotonic() + timeout
    while waiting:
        left = deadline - time.monotonic()
        if left <= 0:
            raise HilError(f"node process {next(iter(waiting))!r} did not say ready within {timeout:g} s")
        files = {p.stdout: role for role, p in waiting.items()}
        ready, _, _ = select.select(list(files), [], [], min(poll_s, left))
        for f in ready:
            role = files[f]
            line = f.readline()
            if line.strip() != "ready":
                p = waiting[role]
                try:
                    p.wait(timeout=1.0)
                except Exception:
                    pass
                code = p.poll()
                how = f"killed by {signal.Signals(-code).name}" if code is not None and code < 0 else f"exit {code}"
                raise HilError(f"node process {role!r} did not start ({how}; said {line.strip()!r})")
            del waiting[role]
        for role, p in list(waiting.items()):
            if p.poll() is not None and p.stdout not in ready:
                code = p.returncode
                how = f"killed by {signal.Signals(-code).name}" if code < 0 else f"exit {code}"
                raise HilError(f"node process {role!r} ended during its start-up ({how})")


def abort_node_processes(procs, grace: float = 5.0) -> None:
    """End every node process still running (SIGTERM: its nodes shut down, zero torque; SIGKILL
    after `grace` s), promptly."""
    for _, p in procs:
        if p.poll() is None:
            try:
                p.terminate()
            except OSError:
                pass
    for _, p in procs:
        try:
            p.communicate(timeout=grace)
        except Exception:
            p.kill()
            try:
                p.communicate(timeout=grace)
            except Exception:
                pass


def stop_node_processes(procs, timeout: float = 30.0) -> list[dict]:
    """Collect each process's summary line; terminate the ones that do not exit in time."""
    out = []
    for role, p in procs:
        try:
            text, _ = p.communicate(timeout=timeout)
        except Exception:
            p.terminate()
            try:
                text, _ = p.communicate(timeout=5.0)
            except Exception:
                p.kill()
                text, _ = p.communicate()
        for line in (text or "").splitlines():
            if line.startswith("{"):
                try:
                    d = json.loads(line)
                except ValueError:
                    continue
                d["role"] = role
                d["returncode"] = p.returncode
                out.append(d)
    return out
