"""What the raw-socket vcan benchmarks (`vcan_race.py`, `vcan_order.py`) share: a CAN_RAW socket,
the 8-byte frames they send (a round number in the first four bytes), a busy loop to load a CPU,
and the checks that the kernel has CAN sockets and the process two CPUs."""

from __future__ import annotations

import os
import socket
import struct
import sys

FMT = "=IB3x8s"  # struct can_frame: can_id, len, padding, data


def raw_socket(channel: str, rcvbuf: int, force: bool = False, ids=None) -> socket.socket:
    """A CAN_RAW socket bound to `channel` with a receive buffer of `rcvbuf` bytes (`force`:
    past net.core.rmem_max, as root, so that a reader that falls behind drops nothing) and, with
    `ids`, a filter passing those standard identifiers only."""
    s = socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW)
    if force:
        try:
            s.setsockopt(socket.SOL_SOCKET, getattr(socket, "SO_RCVBUFFORCE", 33), rcvbuf)
        except OSError:
            s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, rcvbuf)
    else:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, rcvbuf)
    if ids:
        flt = b"".join(struct.pack("=II", i, 0x7FF) for i in ids)
        s.setsockopt(socket.SOL_CAN_RAW, socket.CAN_RAW_FILTER, flt)
    s.bind((channel,))
    return s


def frame(can_id: int, i: int) -> bytes:
    return struct.pack(FMT, can_id, 4, i.to_bytes(4, "little") + bytes(4))


def parse(raw: bytes) -> tuple[int, int]:
    can_id, _, data = struct.unpack(FMT, raw)
    return can_id, int.from_bytes(data[:4], "little")


def busy() -> None:
    """A CPU-bound process (the load beside a measurement)."""
    while True:
        pass


def cpus_or_exit(name: str) -> list[int]:
    """The CPUs this process may use; exits with one line without CAN sockets or two CPUs."""
    try:  # the constant exists wherever Python was built with CAN; the kernel may still lack it
        socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW).close()
    except (AttributeError, OSError):
        sys.exit(f"{name}: this kernel has no CAN sockets (run it under .ci/vcan-vm)")
    cpus = sorted(os.sched_getaffinity(0))
    if len(cpus) < 2:
        sys.exit(f"{name}: needs two CPUs or more")
    return cpus
