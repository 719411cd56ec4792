"""Buses: `--bus INTERFACE[:CHANNEL]` specs, opened only through `can.Bus(...)`.

Without `--bus`, python-can's own configuration decides (`can.rc`, the `CAN_INTERFACE` /
`CAN_CHANNEL` / `CAN_BITRATE` / `CAN_CONFIG` environment variables, `~/can.conf`), exactly as
bench users of python-can expect. Any failure to open is a one-line `HilError`.
"""

from __future__ import annotations

import argparse
import logging
import socket
from typing import Any

import can

from hil.errors import HilError
from hil.validate import ranged

DEFAULT_VIRTUAL_CHANNEL = "hil"
# Interfaces whose CHANNEL@N suffix is a serial baud rate (python-can's `ttyBaudrate`).
SERIAL_INTERFACES = {"slcan", "serial", "robotell", "seeedstudio"}


def parse_bus_spec(spec: str) -> tuple[str, str | None, dict[str, Any]]:
    """`INTERFACE[:CHANNEL]` -> (interface, channel or None, extra can.Bus kwargs).

    `virtual`, `virtual:ch1`, `socketcan:vcan0`, `pcan:PCAN_USBBUS1`, `slcan:/dev/ttyACM0@115200`
    (the `@N` of a serial interface becomes `ttyBaudrate=N`), `slcan:COM3@115200`.
    """
    if not isinstance(spec, str) or not spec.strip():
        raise HilError("empty bus spec (expected INTERFACE[:CHANNEL], e.g. virtual or socketcan:vcan0)")
    spec = spec.strip()
    interface, sep, channel = spec.partition(":")
    interface = interface.strip().lower()
    if not interface:
        raise HilError(f"bus spec {spec!r}: no interface (expected INTERFACE[:CHANNEL])")
    chan: str | None = channel.strip() if sep else None
    if chan == "":
        raise HilError(f"bus spec {spec!r}: empty channel after ':'")
    extra: dict[str, Any] = {}
    if chan and interface in SERIAL_INTERFACES and "@" in chan:
        chan, _, baud = chan.rpartition("@")
        try:
            extra["ttyBaudrate"] = int(baud)
        except ValueError:
            raise HilError(f"bus spec {spec!r}: serial baud rate {baud!r} is not an integer") from None
        if not chan:
            raise HilError(f"bus spec {spec!r}: empty serial port before '@'")
    return interface, chan, extra


def _quiet_python_can():
    """python-can logs import warnings of vendor backends; the one-line error says enough."""
    from hil.validate import quiet_logger

    return quiet_logger("can", logging.CRITICAL)


def open_bus(spec: str | None, bitrate: int | None = None, /, **kwargs: Any) -> can.BusABC:
    """Open a bus through `can.Bus`. `spec` None: python-can's configuration picks everything.

    `virtual` without a channel gets `DEFAULT_VIRTUAL_CHANNEL`, so every in-process node meets
    on the same virtual bus. Extra keyword arguments go to `can.Bus` unchanged.
    """
    config: dict[str, Any] = dict(kwargs)
    if bitrate is not None:
        if config.get("bitrate", bitrate) != bitrate:
            raise HilError(f"-b/--bitrate {bitrate} and --bus-kwargs bitrate={config['bitrate']} disagree: give one")
        config["bitrate"] = int(bitrate)
    if spec is not None:
        interface, channel, extra = parse_bus_spec(spec)
        if "interface" in config and config["interface"] != interface:
            raise HilError(f"--bus {spec} and --bus-kwargs interface={config['interface']} disagree: give the "
                           "interface once, in --bus")
        if channel is not None and config.get("channel", channel) != channel:
            raise HilError(f"--bus {spec} and --bus-kwargs channel={config['channel']} disagree: give the "
                           "channel once, in --bus INTERFACE:CHANNEL")
        if interface not in can.VALID_INTERFACES:
            known = ", ".join(sorted(can.VALID_INTERFACES))
            raise HilError(f"unknown CAN interface {interface!r} (python-can knows: {known})")
        if channel is None and interface == "virtual":
            channel = DEFAULT_VIRTUAL_CHANNEL
        config.update(extra)
        config["interface"] = interface
        if channel is not None:
            config["channel"] = channel
        where = f"{interface}:{channel}" if channel is not None else interface
    else:
        where = "the bus from python-can's configuration (can.rc, CAN_INTERFACE, ~/can.conf)"
    try:
        with _quiet_python_can():
            return can.Bus(**config)
    except can.CanInterfaceNotImplementedError as exc:
        msg = " ".join(str(exc).split())
        if spec is None and "None" in msg:
            raise HilError("no --bus given and python-can has no interface configured "
                           "(set CAN_INTERFACE/CAN_CHANNEL or ~/can.conf, or pass --bus)") from None
        raise HilError(f"cannot open {where}: {msg}") from None
    except (can.CanError, OSError, ImportError, ValueError, TypeError, KeyError, AttributeError, NameError) as exc:
        msg = " ".join(str(exc).split()) or type(exc).__name__
        if spec is not None and config.get("channel") is None:
            msg += " (no channel given: use INTERFACE:CHANNEL)"
        raise HilError(f"cannot open {where}: {msg}") from None
    except Exception as exc:  # vendor backends raise anything; never a traceback for the user
        msg = " ".join(str(exc).split()) or type(exc).__name__
        raise HilError(f"cannot open {where}: {type(exc).__name__}: {msg}") from None


def discard_pending(buses, limit: int = 100_000) -> int:
    """Read and drop the frames queued now on each bus of `buses` (at most `limit` per bus).

    A socket receives every frame from the moment it is opened until its filters are set; on a
    busy bus (other ECUs, a `cangen` flood) that fills its receive buffer (about 370 frames with
    Linux's default 212 kB) while a slow process builds its nodes, and a full buffer drops what
    comes next: the first SYNC of a lockstep run. Nodes call this once, filters set, just before
    the run starts. Returns the number of frames dropped.
    """
    n = 0
    for bus in {id(b): b for b in buses}.values():
        for _ in range(limit):
            if bus.recv(0.0) is None:
                break
            n += 1
    return n


def enlarge_receive_buffer(bus: can.BusABC, nbytes: int = 8 << 20) -> int | None:
    """Best effort: a bigger kernel receive queue for a bus that must not lose frames (the
    lockstep master, which logs every frame and waits for the STEP_DONEs).

    A process that reads a SocketCAN socket only now and then (the in-process lockstep master
    does not read while the nodes step) loses frames once the queue is full: about 370 frames
    with Linux's default 212 kB, 0.4 s of a 1000 frame/s flood. SO_RCVBUFFORCE (needs
    CAP_NET_ADMIN) goes past `net.core.rmem_max`, SO_RCVBUF is capped by it. Other interfaces:
    nothing done, None. Returns the size the kernel granted, bytes.
    """
    sock = getattr(bus, "socket", None)
    if not isinstance(sock, socket.socket):
        return None
    for opt in (getattr(socket, "SO_RCVBUFFORCE", 33), socket.SO_RCVBUF):
        try:
            sock.setsockopt(socket.SOL_SOCKET, opt, int(nbytes))
            break
        except OSError:
            continue
    return sock.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF)


def _bus_option(text: str) -> tuple[str, Any]:
    key, sep, value = text.partition("=")
    if not sep or not key:
        hint = "" if sep else " (it takes every KEY=VALUE after it, as python -m can.logger's: give a positional " \
                              "argument before it, or end the list with --)"
        raise argparse.ArgumentTypeError(f"expected KEY=VALUE, got {text!r}{hint}")
    low = value.lower()
    if low in ("true", "yes", "on"):
        return key, True
    if low in ("false", "no", "off"):
        return key, False
    for conv in (int, float):
        try:
            return key, conv(value)
        except ValueError:
            pass
    return key, value


def add_fd_arguments(parser: argparse.ArgumentParser, fd_help: str | None = None) -> None:
    """`--fd` and `--data-bitrate` (CAN FD), spelled the same in every command that opens a bus."""
    parser.add_argument("--fd", action="store_true",
                        help=fd_help or "CAN FD: the bus opened with python-can's fd=True")
    parser.add_argument("--data-bitrate", type=ranged("bitrate"), default=None, metavar="B",
                        help="CAN FD data-phase bit/s passed to the adapter (python-can's data_bitrate)")


def fd_bus_options(args: argparse.Namespace) -> dict:
    """python-can keywords for `--fd` / `--data-bitrate`: {"fd": True[, "data_bitrate": B]}."""
    out: dict = {}
    rate = getattr(args, "data_bitrate", None)
    if getattr(args, "fd", False):
        out["fd"] = True
    if rate is not None:
        if not out:
            raise HilError("--data-bitrate needs --fd (a CAN FD bus)")
        out["data_bitrate"] = int(rate)
    return out


OMITTED_BUS = "python-can's configuration (CAN_INTERFACE, ~/can.conf)"


def add_bus_arguments(parser: argparse.ArgumentParser, *, required: bool = False, default: str | None = None,
                      fd_help: str | None = None, omitted: str = OMITTED_BUS) -> None:
    """The bus options, spelled the same in every command.

    `--bus INTERFACE[:CHANNEL]`, or python-can's own flags (`-i/--interface`, `-c/--channel`,
    `-b/--bitrate`, `--bus-kwargs KEY=VALUE`, as `python -m can.logger` takes them);
    `--bus-opt` is the same as `--bus-kwargs`. `merge_bus_flags` folds -i/-c into `--bus`.
    CAN FD: `--fd` (python-can's fd=True; `fd_help` says what else it selects in a command) and
    `--data-bitrate B` (`fd_bus_options`). `omitted`: what the command does without a bus (its
    help says so).
    """
    parser.add_argument(
        "--bus",
        metavar="SPEC",
        default=default,
        help="INTERFACE[:CHANNEL], e.g. virtual, socketcan:vcan0, pcan:PCAN_USBBUS1, "
        f"slcan:/dev/ttyACM0@115200; omitted: {omitted}"
        + (" (required, or -i/-c)" if required else ""),
    )
    parser.add_argument("-i", "--interface", metavar="INTERFACE", default=None,
                        help="python-can interface, as python -m can.logger (with -c: the same as --bus I:C)")
    parser.add_argument("-c", "--channel", metavar="CHANNEL", default=None, help="python-can channel")
    parser.add_argument("-b", "--bitrate", type=ranged("bitrate"), metavar="B", default=None,
                        help="bit rate in bit/s passed to the adapter (default: adapter/python-can config)")
    # nargs="+" as python -m can.logger's --bus-kwargs (`--bus-kwargs app_name=X serial=1234`), and
    # repeatable as before: "extend" collects both spellings
    parser.add_argument("--bus-opt", "--bus-kwargs", dest="bus_opt", type=_bus_option, action="extend", nargs="+",
                        default=[], metavar="KEY=VALUE",
                        help="extra keywords for can.Bus, as python -m can.logger's: one or more after the flag, "
                             "the flag repeatable, e.g. --bus-kwargs receive_own_messages=true fd=false")
    add_fd_arguments(parser, fd_help)
    parser.set_defaults(_bus_required=required, _bus_default=default)


def merge_bus_flags(args: argparse.Namespace) -> None:
    """Fold python-can's -i/-c into `args.bus` (one spec for every consumer); one-line errors."""
    if not hasattr(args, "interface"):
        return
    iface, chan = args.interface, args.channel
    if iface is not None or chan is not None:
        if getattr(args, "bus", None) not in (None, getattr(args, "_bus_default", None)):
            raise HilError("give --bus SPEC or -i/-c, not both")
        if iface is None:
            # python-can's configuration picks the interface; the channel goes to can.Bus as given.
            args.bus_opt = list(args.bus_opt or []) + [("channel", chan)]
            args.bus = None
        else:
            if not iface.strip() or ":" in iface:
                raise HilError(f"-i/--interface {iface!r}: an interface name, e.g. virtual, socketcan, pcan")
            args.bus = f"{iface}:{chan}" if chan is not None else iface
    if getattr(args, "_bus_required", False) and args.bus is None and not any(k == "channel" for k, _ in args.bus_opt or []):
        raise HilError("no bus given: --bus INTERFACE[:CHANNEL], or -i INTERFACE -c CHANNEL")


def check_bus_options(spec: str | None, opts: dict) -> None:
    """Refuse a `--bus-opt` key the interface does not take (see `hil.validate.bus_options`)."""
    from hil.validate import bus_options

    bus_options(parse_bus_spec(spec)[0] if spec else None, opts)


def merge_bus_options(user: dict, ours: dict, what: str) -> dict:
    """`--bus-kwargs` (`user`) with the options a command or profile sets (`ours`, e.g. fd=True
    for `--fd`): a key both give with different values is refused (one line), never overridden
    silently."""
    for k, v in ours.items():
        if k in user and user[k] != v:
            raise HilError(f"--bus-kwargs {k}={user[k]!r} contradicts {what} ({k}={v!r}): drop one")
    return {**user, **ours}


def open_bus_from_args(args: argparse.Namespace, **kwargs: Any) -> can.BusABC:
    """Open the bus described by `add_bus_arguments`' options (`--fd` / `--data-bitrate` too)."""
    opts = dict(getattr(args, "bus_opt", None) or [])
    check_bus_options(getattr(args, "bus", None), opts)
    opts = merge_bus_options(opts, fd_bus_options(args), "--fd")
    opts.update(kwargs)
    return open_bus(getattr(args, "bus", None), getattr(args, "bitrate", None), **opts)
