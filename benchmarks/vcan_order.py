"""Does a kernel CAN interface deliver one sender's frames in the order sent when the sender
moves to another CPU between them? (One suspected cause of the `--processes` lockstep test's
rare failure under load, docs/vcan-and-adapters.md: Linux queues a sent frame on the sending
CPU's backlog, and a busy CPU may leave that backlog to ksoftirqd. Measured in the vcan VM, it
does not happen: see there.)

    python benchmarks/vcan_order.py [--channel vcan0] [--pairs 20000] [--busy 2] [--sinks 6] [--ways same,moved,free]

A sender sends pairs: frame A(i) (ID 0x5A0), then frame B(i) (ID 0x5A1), the way a node sends
a step's frames and then its STEP_DONE. A receiver in another process counts the pairs whose
B(i) it read before A(i), and apart from them those whose A(i) it never read (a dropped frame,
not a reordered one). Three ways of sending, in turn: the thread on one CPU throughout
(`same`), the thread moved to another CPU between A(i) and B(i) by `sched_setaffinity`
(`moved`: what a busy scheduler may do), and free (`free`: the scheduler's choice). `--busy N`
CPU-bound processes run beside it (a busy machine); `--sinks N` more processes each read every
frame on a socket of their own (a run's other nodes: more work for each frame's delivery). Needs a vcan0 (`.ci/vcan-vm -- python
benchmarks/vcan_order.py`) and two CPUs or more. Prints one line per way and exits 0.
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import struct
import sys
import time

from _vcan import FMT, busy, cpus_or_exit, frame, raw_socket

A_ID, B_ID, END_ID = 0x5A0, 0x5A1, 0x5A2


def _receiver(channel: str, ready, out) -> None:
    """Counts (B(i) read before A(i), A(i) never read though B(i) was, frames read). A B read
    first waits for its A: only an A that comes after it makes the pair reordered; one that
    never comes is a dropped frame, counted apart."""
    s = raw_socket(channel, 8 << 20)
    ready.set()
    seen_a: set[int] = set()
    b_first: set[int] = set()
    early = got = 0
    while True:
        can_id, _, data = struct.unpack(FMT, s.recv(16))
        i = int.from_bytes(data[:4], "little")
        if can_id == A_ID:
            seen_a.add(i)
            got += 1
            if i in b_first:
                b_first.discard(i)
                early += 1
        elif can_id == B_ID:
            got += 1
            if i not in seen_a:
                b_first.add(i)
        elif can_id == END_ID:
            out.put((early, len(b_first), got))
            return


def _sink(channel: str) -> None:
    s = raw_socket(channel, 8 << 20)
    while True:
        s.recv(16)


def run(channel: str, pairs: int, how: str, cpus: list[int]) -> tuple[int, int, int]:
    ready, out = mp.Event(), mp.Queue()
    rx = mp.Process(target=_receiver, args=(channel, ready, out), daemon=True)
    rx.start()
    ready.wait(10)
    s = raw_socket(channel, 8 << 20)
    allowed = os.sched_getaffinity(0)
    try:
        if how == "same":
            os.sched_setaffinity(0, {cpus[0]})
        for i in range(pairs):
            if how == "moved":
                os.sched_setaffinity(0, {cpus[i % 2]})
            s.send(frame(A_ID, i))
            if how == "moved":
                os.sched_setaffinity(0, {cpus[(i + 1) % 2]})
            s.send(frame(B_ID, i))
            if i % 64 == 63:
                time.sleep(0)  # let the receiver keep up
    finally:
        os.sched_setaffinity(0, allowed)
    time.sleep(0.2)
    s.send(frame(END_ID, 0))
    early, lost_a, got = out.get(timeout=60)
    rx.join(5)
    s.close()
    return early, lost_a, got


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--channel", default="vcan0")
    ap.add_argument("--pairs", type=int, default=20000)
    ap.add_argument("--busy", type=int, default=2, help="CPU-bound processes beside it")
    ap.add_argument("--sinks", type=int, default=6, help="processes reading every frame beside the receiver")
    ap.add_argument("--ways", default="same,moved,free", help="which ways of sending, in turn")
    args = ap.parse_args()
    cpus = cpus_or_exit("vcan_order")
    hogs = [mp.Process(target=busy, daemon=True) for _ in range(args.busy)]
    hogs += [mp.Process(target=_sink, args=(args.channel,), daemon=True) for _ in range(args.sinks)]
    for h in hogs:
        h.start()
    try:
        for how in args.ways.split(","):
            early, lost_a, got = run(args.channel, args.pairs, how, cpus[:2])
            print(f"vcan_order: {how:5s}: {early} of {args.pairs} pairs had B read before A, "
                  f"{lost_a} had B read and A never ({got} of {2 * args.pairs} frames read; {args.busy} busy processes, {args.sinks} sinks beside)", flush=True)
    finally:
        for h in hogs:
            h.terminate()
    return 0


if __name__ == "__main__":
    sys.exit(main())
