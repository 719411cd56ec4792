"""`hil log`: record every frame on a bus to a file (format from the suffix). Never sends.

A drop-in for `python -m can.logger`: the same options with the same meaning (`-f/--file_name`,
`-a/--append`, `-v`, `-s/--file_size` through python-can's `SizedRotatingLogger`, `--filter ID:MASK`
and `ID~MASK` in hex, `--active/--passive`, `-i/-c/-b/--bus-kwargs`), no file: every frame
printed to standard output (python-can's `Printer`). The frames are written as python-can
received them (Rx, or Tx for a frame this host sent where the interface tells, e.g. SocketCAN).
"""

from __future__ import annotations

import argparse
import sys
import time

from hil.buses.bus import add_bus_arguments, open_bus_from_args
from hil.errors import HilError
from hil.validate import ranged
from hil.logs.logio import FORMATS, ROTATING_FORMATS, open_log_writer

NAME = "log"
HELP = "record every frame on a bus to a log file (.log .asc .blf .trc .csv .db .mf4, text formats also .gz)"
CAN_INV_FILTER = 0x20000000  # SocketCAN's flag for an inverted filter


def parse_filter(text: str) -> dict:
    """One `--filter`: `ID:MASK` (a frame matches when id & MASK == ID & MASK) or `ID~MASK`
    (matches when they differ), hex, as python -m can.logger's; a python-can filter dict."""
    sep = ":" if ":" in text else "~" if "~" in text else None
    if sep is None:
        raise argparse.ArgumentTypeError(f"{text!r}: ID:MASK or ID~MASK in hex, e.g. 100:7FC")
    a, _, b = text.partition(sep)
    try:
        can_id, mask = int(a, 16), int(b, 16)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: ID and MASK are hex numbers, e.g. 100:7FC") from None
    if not (0 <= can_id <= 0x1FFFFFFF and 0 <= mask <= 0x1FFFFFFF):
        raise argparse.ArgumentTypeError(f"{text!r}: ID and MASK are 29-bit at most (0..1FFFFFFF)")
    return {"can_id": can_id, "can_mask": mask, "inverted": sep == "~"}


def _matches(msg, filters: list[dict]) -> bool:
    for f in filters:
        same = (msg.arbitration_id & f["can_mask"]) == (f["can_id"] & f["can_mask"])
        if same != f["inverted"]:
            return True
    return False


def _set_can_logging(verbose: int) -> None:
    """`-v`, as python -m can.logger's: python-can's own log messages from "info" (-v) or "debug"
    (-vv) on, on standard error (its default is "warning")."""
    if not verbose:
        return
    import logging

    import can

    can.set_logging_level(["warning", "info", "debug", "subdebug"][min(3, verbose)])
    logger = logging.getLogger("can")
    if not logger.handlers:
        handler = logging.StreamHandler(sys.stderr)
        handler.setFormatter(logging.Formatter("%(name)s: %(levelname)s: %(message)s"))
        logger.addHandler(handler)


def run(args) -> int:
    _set_can_logging(args.verbose)
    if args.duration is not None and args.duration <= 0:
        raise HilError("--duration must be positive")
    if args.output is not None and args.file_name is not None:
        raise HilError("give -o/--output or -f/--file_name, not both")
    out = args.output if args.output is not None else args.file_name
    if args.file_size and out is None:
        raise HilError("-s/--file_size rotates a log file: give -f FILE")
    filters = [f for group in (args.filter or []) for f in group]
    bus_kw = {}
    if filters and not any(f["inverted"] for f in filters):
        # the adapter (or python-can) filters: what it cannot match never reaches us
        bus_kw["can_filters"] = [{"can_id": f["can_id"], "can_mask": f["can_mask"]} for f in filters]
    if args.app_name is not None:
        bus_kw["app_name"] = args.app_name
    bus = open_bus_from_args(args, **bus_kw)  # --fd / --data-bitrate: a CAN FD bus
    try:
        if args.passive or args.active:
            _set_state(bus, "PASSIVE" if args.passive else "ACTIVE")
        if out is not None:
            writer = open_log_writer(out, append=args.append, max_bytes=args.file_size or 0)
        else:
            import can

            writer = can.Printer(file=sys.stdout)  # the current stdout (its default is the one at import)
    except BaseException:
        bus.shutdown()
        raise
    _say_where(bus, args, out, filters)
    n = 0
    t0 = time.monotonic()
    end = t0 + args.duration if args.duration is not None else None
    interrupted = False
    try:
        while True:
            timeout = 0.2 if end is None else min(0.2, end - time.monotonic())
            if timeout <= 0:
                break
            msg = bus.recv(timeout=timeout)
            if msg is not None:
                if filters and not _matches(msg, filters):
                    continue
                writer(msg)
                n += 1
                if args.max_frames and n >= args.max_frames:
                    break
    except KeyboardInterrupt:
        interrupted = True
    finally:
        bus.shutdown()
        writer.stop()
    dt = time.monotonic() - t0
    rotated = f", {writer.rollover_count} rotations" if getattr(writer, "rollover_count", 0) else ""
    print(f"hil log: {n} frames in {dt:.1f} s to {out or 'standard output'}{rotated}"
          + (" (interrupted)" if interrupted else ""), file=sys.stderr)
    return 0


def _set_state(bus, state: str) -> None:
    """--active / --passive: python-can's `bus.state`, where the interface supports it."""
    import can

    try:
        bus.state = getattr(can.BusState, state)
    except (NotImplementedError, AttributeError, can.CanError, ValueError, TypeError) as exc:
        why = " ".join(str(exc).split()) or "not supported"
        raise HilError(f"--{state.lower()}: {type(bus).__name__} cannot be set {state.lower()} ({why})") from None


def _say_where(bus, args, out, filters) -> None:
    """Which bus is recorded; a warning where python-can's virtual bus cannot see another process."""
    iface = type(bus).__name__
    spec = getattr(args, "bus", None)
    where = spec or f"python-can's configuration ({iface})"
    info = getattr(bus, "channel_info", "") or ""
    shown = " ".join(f"{f['can_id']:X}{'~' if f['inverted'] else ':'}{f['can_mask']:X}" for f in filters)
    print(f"hil log: recording {where}" + (f" [{info}]" if info and info not in where else "")
          + (f", filters {shown}" if shown else ""), file=sys.stderr)
    if iface in ("VirtualBus", "LocalBus"):
        print("hil log: warning: this bus is process-local: only frames sent in this process are seen, "
              "so a `hil run` in another shell records nothing here; use a shared bus such as "
              "socketcan:vcan0 (or udp_multicast) to log another process", file=sys.stderr)


def add_subparser(subparsers) -> None:
    p = subparsers.add_parser(NAME, help=HELP, description=HELP + ". Stops after --duration, --max-frames, or Ctrl-C. "
                              "Takes python -m can.logger's options with the same meaning.")
    add_bus_arguments(p)
    p.add_argument("-f", "--file_name", "--file-name", dest="file_name", metavar="LOG_FILE", default=None,
                   help=f"log file, suffix one of {' '.join(FORMATS)} (text formats also .gz); "
                        "omitted: every frame printed to standard output, as python -m can.logger")
    p.add_argument("-o", "--output", metavar="FILE", default=None, help="the same as -f")
    p.add_argument("-v", dest="verbose", action="count", default=0,
                   help="python-can's own messages on standard error: -v from info on, -vv from debug on "
                        "(as python -m can.logger)")
    p.add_argument("-a", "--append", action="store_true", help="append to the log file if it already exists")
    p.add_argument("-s", "--file_size", "--file-size", dest="file_size", type=ranged("count"), metavar="BYTES", default=0,
                   help=f"rotate the log file when it reaches BYTES (python-can's SizedRotatingLogger: "
                        f"{' '.join(ROTATING_FORMATS)}; the full files get a timestamp and a count in their name)")
    p.add_argument("--filter", type=parse_filter, nargs="+", action="append", metavar="ID:MASK",
                   help="only frames with id & MASK == ID & MASK (ID:MASK) or != (ID~MASK), hex, space-separated, "
                        "e.g. --filter 100:7FC 200:7F0; a frame matching any filter is recorded")
    state = p.add_mutually_exclusive_group()
    state.add_argument("--active", action="store_true", help="start the bus as active (the adapter's default)")
    state.add_argument("--passive", action="store_true", help="start the bus as passive (listen-only), where supported")
    p.add_argument("--app-name", metavar="NAME", default=None,
                   help="the application name for adapters that take one (python-can's app_name, Vector); "
                        "the same as --bus-kwargs app_name=NAME")
    p.add_argument("--duration", type=ranged("record_s"), metavar="S", default=None, help="stop after S seconds (default: until Ctrl-C)")
    p.add_argument("--max-frames", type=ranged("count"), metavar="N", default=0, help="stop after N frames")
    p.set_defaults(func=run)
