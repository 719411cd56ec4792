"""`hil busload`: worst-case bus load of the cyclic messages of a DBC (classic CAN and CAN FD)."""

from __future__ import annotations

from typing import Any

from hil.protocol.canfd import brs_of, classic_frame_bits, fd_frame_bits
from hil.errors import HilError, write_json
from hil.validate import ranged
from hil.cli._files import declare_files

NAME = "busload"
HELP = "worst-case CAN / CAN FD bus load of a DBC's cyclic messages"


def worst_case_bits(length: int, extended: bool = False) -> int:
    """Worst-case bits of a classic data frame incl. stuff bits, EOF and intermission.

    11-bit ID: 55 + 10 n (n data bytes); 29-bit ID: 80 + 10 n (the same bound, 25 more bits).
    """
    return classic_frame_bits(length, extended)


def _db_attr(db: Any, name: str) -> Any:
    attr = getattr(db, "dbc", None)
    if attr is None or name not in attr.attributes:
        return None
    return attr.attributes[name].value


def compute_busload(db: Any, bitrate: int | None = None, data_bitrate: int | None = None) -> dict[str, Any]:
    """{"bitrate", "total_percent", "messages": [{name, frame_id, length, cycle_ms, bits_worst, percent}]}.

    Event messages (no GenMsgCycleTime) are listed with cycle_ms None and 0 % (not in the budget).
    `bitrate` None: the DBC's `BA_ "Baudrate"` (for CAN FD the nominal, arbitration rate).

    CAN FD messages (`VFrameFormat` StandardCAN_FD / ExtendedCAN_FD) are timed by
    `hil.protocol.canfd.fd_frame_bits`: their arbitration-phase bits at `bitrate`, their data-phase bits
    at `data_bitrate` (None: the DBC's `BA_ "BaudrateCANFD"`) when `CANFD_BRS` is 1; their rows
    also give `bits_nominal`, `bits_data`, `brs` and `time_us`, and the result `data_bitrate`.
    """
    if bitrate is None:
        value = _db_attr(db, "Baudrate")
        if value is None:
            raise HilError("the DBC declares no Baudrate (BA_ \"Baudrate\"): give --bitrate")
        bitrate = int(value)
    if bitrate <= 0:
        raise HilError(f"bitrate must be positive, got {bitrate}")
    has_fd = any(m.is_fd for m in db.messages)
    if has_fd and data_bitrate is None:
        value = _db_attr(db, "BaudrateCANFD")
        if value is None:
            raise HilError("the DBC has CAN FD frames but declares no data bit rate "
                           "(BA_ \"BaudrateCANFD\"): give --data-bitrate")
        data_bitrate = int(value)
    if data_bitrate is not None and data_bitrate <= 0:
        raise HilError(f"data bit rate must be positive, got {data_bitrate}")
    rows = []
    total = 0.0
    for m in sorted(db.messages, key=lambda m: (m.frame_id, m.is_extended_frame)):
        cycle = m.cycle_time or None
        if m.is_fd:
            try:
                fb = fd_frame_bits(m.length, m.is_extended_frame)
            except ValueError as exc:
                raise HilError(f"{m.name}: {exc}") from None
            brs = brs_of(db, m)
            seconds = fb.seconds(bitrate, data_bitrate, brs)
            pct = 100.0 * seconds * 1000.0 / cycle if cycle else 0.0
            row = {"name": m.name, "frame_id": m.frame_id, "length": m.length, "cycle_ms": cycle,
                   "bits_worst": fb.nominal + fb.data, "percent": round(pct, 4), "fd": True, "brs": brs,
                   "bits_nominal": fb.nominal, "bits_data": fb.data, "time_us": round(seconds * 1e6, 4)}
        else:
            if m.length > 8:
                raise HilError(f"{m.name}: {m.length} bytes is not a classic CAN frame "
                               "(declare it CAN FD: BA_ \"VFrameFormat\" BO_ <id> 14)")
            bits = worst_case_bits(m.length, m.is_extended_frame)
            pct = 100.0 * bits * 1000.0 / (cycle * bitrate) if cycle else 0.0
            row = {"name": m.name, "frame_id": m.frame_id, "length": m.length, "cycle_ms": cycle,
                   "bits_worst": bits, "percent": round(pct, 4)}
            if has_fd:
                row.update(fd=False, time_us=round(bits / bitrate * 1e6, 4))
        total += pct
        rows.append(row)
    out: dict[str, Any] = {"bitrate": bitrate, "total_percent": round(total, 4), "messages": rows}
    if has_fd:
        out["data_bitrate"] = data_bitrate
    return out


def run(args) -> int:
    from hil.protocol.codec import load_dbc

    dbc = args.dbc
    if dbc is None and getattr(args, "fd", False):
        import dbc as dbc_pkg

        dbc = dbc_pkg.dbc_path(dbc_pkg.FD_DBC)
    db = load_dbc(dbc)
    result = compute_busload(db, args.bitrate, getattr(args, "data_bitrate", None))
    fd = "data_bitrate" in result
    if fd:
        print(f"CAN FD: nominal {result['bitrate']} bit/s, data {result['data_bitrate']} bit/s; worst case per FD "
              "frame (11-bit ID): 33 bits at the nominal rate + 34 + 10*n (n <= 16, CRC-17) or 39 + 10*n "
              "(CRC-21) at the data rate; classic frames 55 + 10*n bits")
        print(f"{'ID':>6}  {'message':<20} {'len':>3} {'cycle':>8} {'nom.':>5} {'data':>5} {'us':>8} {'load %':>8}")
        for r in result["messages"]:
            cyc = f"{r['cycle_ms']} ms" if r["cycle_ms"] else "event"
            nom = r.get("bits_nominal", r["bits_worst"])
            dat = r.get("bits_data", 0)
            print(f"0x{r['frame_id']:03X}  {r['name']:<20} {r['length']:>3} {cyc:>8} {nom:>5} {dat:>5} "
                  f"{r['time_us']:>8.2f} {r['percent']:>8.3f}")
    else:
        print(f"bitrate {result['bitrate']} bit/s, worst case 55 + 10*n bits per 11-bit frame")
        print(f"{'ID':>6}  {'message':<20} {'DLC':>3} {'cycle':>8} {'bits':>5} {'load %':>8}")
        for r in result["messages"]:
            cyc = f"{r['cycle_ms']} ms" if r["cycle_ms"] else "event"
            print(f"0x{r['frame_id']:03X}  {r['name']:<20} {r['length']:>3} {cyc:>8} {r['bits_worst']:>5} {r['percent']:>8.3f}")
    print(f"total cyclic load: {result['total_percent']:.3f} %")
    if args.json:
        write_json(args.json, result)
    return 0


def add_subparser(subparsers) -> None:
    p = subparsers.add_parser(NAME, help=HELP, description=HELP + " (event frames listed, not counted).")
    p.add_argument("--dbc", metavar="FILE", default=None, help="DBC file (default: the shipped dbc/yric_hil.dbc)")
    p.add_argument("--fd", action="store_true", help="without --dbc: the shipped CAN FD protocol dbc/yric_hil_fd.dbc")
    p.add_argument("--bitrate", type=ranged("bitrate"), metavar="B", default=None,
                   help="bit/s, for CAN FD the nominal (arbitration) rate (default: the DBC's Baudrate)")
    p.add_argument("--data-bitrate", type=ranged("bitrate"), metavar="B", default=None,
                   help="CAN FD data-phase bit/s (default: the DBC's BaudrateCANFD)")
    p.add_argument("--json", metavar="FILE", default=None, help="also write the table as JSON")
    p.set_defaults(func=run)
    declare_files(p, inputs={"dbc": "--dbc"}, outputs={"json": "--json"})
