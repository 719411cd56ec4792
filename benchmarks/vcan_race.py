"""Can a frame sent in answer to a broadcast reach a third socket before the broadcast itself?
The suspected cause of the `--processes` lockstep test's rare failure under load
(docs/vcan-and-adapters.md), measured on a kernel vcan0.

    python benchmarks/vcan_race.py [--channel vcan0] [--rounds 2000] [--watchers 40] [--busy 0] [--same-cpu]

A "master" sends SYNC(i) (ID 0x5B0). A "node" in another process, on another CPU, reads it and at
once sends ANSWER(i) (ID 0x5B1), as a lockstep node sends its step's frames; the master waits for
the answer before the next round. Watchers (`--watchers` sockets, in a third process, opened
before the node's: Linux hands a frame to the sockets of an interface in the reverse order of
their opening, so the node gets SYNC(i) first and the watchers after it) read both and count the
rounds in which ANSWER(i) came before SYNC(i) (a node that read ANSWER(i) in the step before
SYNC(i) would step on an input one step early), and apart from them the frames never read (a
socket's queue overflowed: a drop, not a reordering). `--same-cpu` runs the master and the node on one
CPU (what a lockstep run could do). `--busy N` CPU-bound processes run beside it. Needs a vcan0
(`.ci/vcan-vm -- python benchmarks/vcan_race.py`) and two CPUs. Prints one line and exits 0.
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import select
import sys
import time

from _vcan import busy, cpus_or_exit, frame, parse, raw_socket

SYNC_ID, ANSWER_ID, END_ID = 0x5B0, 0x5B1, 0x5B2


def _watchers(channel: str, n: int, rounds: int, ready, out) -> None:
    """Per socket: an ANSWER(i) read before SYNC(i) waits for it; a SYNC(i) that then comes is a
    reordered pair, one that never comes a dropped frame (counted apart: not the same thing)."""
    socks = [raw_socket(channel, 16 << 20, True, (SYNC_ID, ANSWER_ID, END_ID)) for _ in range(n)]
    ready.set()
    synced = [set() for _ in socks]
    waiting = [set() for _ in socks]  # answers read before their SYNC
    answered = [0] * n
    reordered = [0] * n
    ended = 0
    index = {s.fileno(): j for j, s in enumerate(socks)}
    while ended < n:
        r, _, _ = select.select(socks, [], [], 30.0)
        if not r:
            break
        for s in r:
            j = index[s.fileno()]
            can_id, i = parse(s.recv(16))
            if can_id == SYNC_ID:
                synced[j].add(i)
                if i in waiting[j]:
                    waiting[j].discard(i)
                    reordered[j] += 1
            elif can_id == ANSWER_ID:
                answered[j] += 1
                if i not in synced[j]:
                    waiting[j].add(i)
            elif can_id == END_ID:
                ended += 1
    lost = sum(rounds - len(x) for x in synced) + sum(rounds - a for a in answered)
    out.put((sum(reordered), sum(1 for x in reordered if x), lost))


def _node(channel: str, cpu: int, ready) -> None:
    os.sched_setaffinity(0, {cpu})
    s = raw_socket(channel, 16 << 20, True, (SYNC_ID, END_ID))
    ready.set()
    while True:
        can_id, i = parse(s.recv(16))
        if can_id == END_ID:
            return
        s.send(frame(ANSWER_ID, i))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--channel", default="vcan0")
    ap.add_argument("--rounds", type=int, default=2000)
    ap.add_argument("--watchers", type=int, default=40)
    ap.add_argument("--busy", type=int, default=0)
    ap.add_argument("--same-cpu", action="store_true")
    args = ap.parse_args()
    cpus = cpus_or_exit("vcan_race")
    hogs = [mp.Process(target=busy, daemon=True) for _ in range(args.busy)]
    for h in hogs:
        h.start()
    try:
        w_ready, n_ready, out = mp.Event(), mp.Event(), mp.Queue()
        w = mp.Process(target=_watchers, args=(args.channel, args.watchers, args.rounds, w_ready, out), daemon=True)
        w.start()
        w_ready.wait(30)
        master_cpu = cpus[0]
        node_cpu = cpus[0] if args.same_cpu else cpus[1]
        nd = mp.Process(target=_node, args=(args.channel, node_cpu, n_ready), daemon=True)
        nd.start()  # opened after the watchers: it gets each SYNC before them
        n_ready.wait(30)
        os.sched_setaffinity(0, {master_cpu})
        s = raw_socket(args.channel, 16 << 20, True, (ANSWER_ID,))
        t0 = time.perf_counter()
        for i in range(args.rounds):
            s.send(frame(SYNC_ID, i))
            while parse(s.recv(16)) != (ANSWER_ID, i):
                pass
        wall = time.perf_counter() - t0
        s.send(frame(END_ID, 0))
        early, sockets, lost = out.get(timeout=60)
        nd.join(5)
        w.join(5)
    finally:
        for h in hogs:
            h.terminate()
    where = "master and node on one CPU" if args.same_cpu else "master and node on two CPUs"
    print(f"vcan_race: {early} answers read before their SYNC ({sockets} of {args.watchers} watcher sockets), "
          f"{lost} frames never read (dropped), {args.rounds} rounds x {args.watchers} watchers; {where}; "
          f"{args.busy} busy processes; "
          f"{1e6 * wall / args.rounds:.0f} us a round", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
