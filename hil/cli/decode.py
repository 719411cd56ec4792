"""`hil decode`: decode any log python-can reads, one line per frame, E2E checked."""

from __future__ import annotations

import csv
import fnmatch
import sys
from decimal import Decimal
from typing import Any

from hil.errors import HilError
from hil.validate import ranged
from hil.cli._files import declare_files

NAME = "decode"
MAX_GAP_ROWS = 10_000_000  # --csv-step rows one gap in the log may produce
HELP = "decode a log file with the DBC: one line per frame, E2E failures shown, --csv for signals"


def _decimals(scale: float, offset: float) -> int:
    """Digits after the point that show every value of a signal with this scale exactly (<= 9)."""
    d = 0
    for x in (scale, offset):
        exp = Decimal(repr(float(x))).normalize().as_tuple().exponent
        d = max(d, -int(exp) if isinstance(exp, int) else 0)
    return min(d, 9)


class _Selection:
    """Which signals `--signals GLOB[,GLOB...]` selects (matched on SIGNAL and MESSAGE.SIGNAL)."""

    def __init__(self, pattern: str | None) -> None:
        self.globs = [g.strip().lower() for g in pattern.split(",") if g.strip()] if pattern else None

    def __call__(self, msg_name: str, sig_name: str) -> bool:
        if self.globs is None:
            return True
        a, b = sig_name.lower(), f"{msg_name}.{sig_name}".lower()
        return any(fnmatch.fnmatchcase(a, g) or fnmatch.fnmatchcase(b, g) for g in self.globs)


class _MsgFormat:
    """Per message, precompiled: the label, a format template for its line, the CSV columns."""

    __slots__ = ("label", "parts", "csv_idx", "names", "template", "choice_cols")

    def __init__(self, codec, name: str, select: _Selection, columns: dict[str, int]) -> None:
        msg = codec.message(name)
        self.label = f"0x{msg.frame_id:03X} {name}"
        self.parts: list[str] = []
        self.csv_idx: list[tuple[str, int, int]] = []
        self.names: list[str] = []
        self.choice_cols: list[tuple[int, dict, int]] = []
        pieces = []
        for s in msg.signals:
            if not select(name, s.name):
                continue
            dec = _decimals(s.scale, s.offset)
            unit = f" {s.unit}" if s.unit else ""
            if s.choices:
                choices = {int(k): str(v) for k, v in s.choices.items()}
                self.choice_cols.append((len(self.names), choices, dec))
                pieces.append(f"{s.name}={{}}")
            else:
                pieces.append(f"{s.name}={{:.{dec}f}}{unit}")
            self.names.append(s.name)
            self.parts.append(s.name)
            col = columns.get(f"{name}.{s.name}")
            if col is not None:
                self.csv_idx.append((s.name, dec, col))
        self.template = " ".join(pieces)

    def line(self, signals: dict[str, Any]) -> str:
        vals = [signals[n] for n in self.names]
        for idx, choices, dec in self.choice_cols:
            v = vals[idx]
            text = choices.get(v)
            vals[idx] = text if text is not None else f"{v:.{dec}f}"
        return self.template.format(*vals)


def run(args) -> int:
    """Decode the log frame by frame: the codec (the DBCs, a profile's), the CSV's columns, each
    frame's line (remote requests and error frames shown and counted, never decoded; frames the
    receiver rejects shown with their E2E status), the CSV rows, then the summary. Ctrl-C on a
    stream keeps what was decoded and still prints the summary."""
    from hil.protocol.codec import Receiver
    from hil.logs.logio import LogReadStats, read_log, report_problems

    codec = _codec_of(args)
    select = _Selection(args.signals)
    columns = _csv_columns(codec, select, args.signals) if args.csv else {}
    stats = LogReadStats()
    frames = read_log(args.file, stats)
    rx = Receiver(codec, max_consecutive_errors=1 << 30)  # count everything, never give up
    # With --csv the file is the output: the terminal gets the summary, not every frame
    # (`--print` brings the frame lines back).
    quiet = args.quiet or (args.csv is not None and not args.print_frames)
    out = _CsvOut(args.csv, codec, columns, args.csv_step, getattr(args, "time", "absolute")) if args.csv else None
    if args.file == "-" and not _stdin_is_a_file():
        # each frame's line as soon as its input line arrived (`candump -L vcan0 | hil decode -`);
        # a file redirected in (`< run.log`) is all there already: block-buffered, faster
        try:
            sys.stdout.reconfigure(line_buffering=True)
        except (AttributeError, ValueError):
            pass
    special = {"remote": 0, "error": 0}  # remote requests and error frames: shown and counted, never decoded
    n, interrupted = 0, False
    try:
        n, interrupted = _decode_frames(frames, codec, rx, select, columns, quiet, out, special)
    finally:
        if out is not None:
            out.close()
    _summary(args.file, n, rx, stats, special)
    if interrupted:
        part = f": {args.csv} holds only the {n} frames read before it (partial)" if args.csv else ""
        print(f"hil: interrupted{part}", file=sys.stderr)
        return 130
    if args.csv:
        print(f"# csv: {args.csv} ({len(columns)} signal columns" + (f", one row per {args.csv_step:g} s"
              if args.csv_step else ", one row per accepted frame") + ")")
    return 1 if report_problems(args.file, stats) else 0  # a partial decode is not a clean one


def _codec_of(args):
    """One codec over the DBCs asked for (--dbc, several; --fd: the shipped CAN FD protocol) and
    a profile's frames; a profile's wheels without measured torque are said first."""
    from hil.protocol.canfd import dbc_from_args
    from hil.profiles.multidb import combined_codec

    dbcs = args.dbc or ([dbc_from_args(args)] if args.fd else None)  # --fd: the shipped CAN FD protocol
    codec = combined_codec(dbcs, args.profile)  # one DBC, several (--dbc A --dbc B), or + a profile's
    if args.profile is not None:
        from hil.profiles import get_port

        prof = get_port(args.profile).profile
        unmeasured = [w.wheel for w in prof.wheels if w.fb_torque is None]
        if unmeasured and not args.quiet:
            print(f"# profile {prof.name}: torque of {', '.join(unmeasured)} NOT MEASURED (the device reports neither "
                  "torque nor current; only its commands are on the bus)")
    return codec


def _csv_columns(codec, select: _Selection, pattern: str | None) -> dict[str, int]:
    """CSV columns: every selected signal of the DBC (counter/CRC only if asked for by name)."""
    columns: dict[str, int] = {}
    for name in codec.names:
        sch = codec.scheme(name)
        e2e = {sch.counter_signal, sch.crc_signal} if sch else set()
        for s in codec.message(name).signals:
            if select(name, s.name) and (s.name not in e2e or select.globs is not None):
                columns[f"{name}.{s.name}"] = len(columns)
    if not columns:
        raise HilError(f"--signals {pattern!r} selects no signal of the DBC")
    return columns


def _ident(msg) -> str:
    return f"0x{msg.arbitration_id:08X}x" if msg.is_extended_id else f"0x{msg.arbitration_id:03X}"


def _decode_frames(frames, codec, rx, select: _Selection, columns: dict, quiet: bool, out, special: dict):
    """Each frame through the receiver: its line (unless quiet) and its CSV row. (frames read,
    interrupted by Ctrl-C)."""
    from hil.protocol.codec import FrameStatus

    write = sys.stdout.write
    formats: dict[str, _MsgFormat] = {}
    unknown_shown = select.globs is None
    n = 0
    try:
        for msg in frames:
            n += 1
            t = msg.timestamp
            if out is not None:
                out.first_frame(t)
            if msg.is_remote_frame or msg.is_error_frame:
                kind = "remote" if msg.is_remote_frame else "error"
                special[kind] += 1
                if not quiet:
                    what = (f"{_ident(msg)} {codec.name_of(msg.arbitration_id, bool(msg.is_extended_id)) or '(not in DBC)'}"
                            f"  remote request [{msg.dlc}]" if kind == "remote" else "error frame")
                    write(f"{t:14.6f}  {what}\n")
                continue
            status, dec = rx.check(msg, t)
            if status is FrameStatus.OK or dec is not None:
                fmt = formats.get(dec.name)
                if fmt is None:
                    fmt = formats[dec.name] = _MsgFormat(codec, dec.name, select, columns)
                if not quiet and fmt.parts:
                    tail = "" if status is FrameStatus.OK else f"  [E2E {status.value.upper()}: rejected]"
                    write(f"{t:14.6f}  {fmt.label}  {fmt.line(dec.signals)}{tail}\n")
                if out is not None and status is FrameStatus.OK and fmt.csv_idx:
                    out.frame(t, fmt, dec.signals)
            elif status is FrameStatus.UNKNOWN:
                if not quiet and unknown_shown:
                    write(f"{t:14.6f}  {_ident(msg)} (not in DBC)  {bytes(msg.data).hex(' ').upper()}\n")
            elif not quiet and status is not FrameStatus.IGNORED:  # length / decode errors
                write(f"{t:14.6f}  0x{msg.arbitration_id:03X} {codec.name_of(msg.arbitration_id) or '?'}"
                      f"  {bytes(msg.data).hex(' ').upper()}  [E2E {status.value.upper()}: rejected]\n")
        if out is not None:
            out.finish()
    except KeyboardInterrupt:  # Ctrl-C on a stream: what was decoded stays printed, then the summary
        return n, True
    return n, False


class _CsvOut:
    """The --csv file: a header with units, then one row per accepted frame or, with --csv-step,
    one row per step on a grid holding the values before each frame (--time relative: the times
    from the log's first frame)."""

    def __init__(self, path: str, codec, columns: dict[str, int], step: float | None, time: str) -> None:
        try:
            self.file = open(path, "w", newline="")
        except OSError as exc:
            raise HilError(f"cannot write {path}: {exc.strerror or exc}") from None
        self.writer = csv.writer(self.file)
        self.relative = time == "relative"
        when = "time from the first frame (s)" if self.relative else "time (s)"
        self.writer.writerow([when, *(_with_unit(codec, c) for c in columns)])
        self.row = [""] * len(columns)
        self.step = step
        self.next_t = None
        self.t_first = None

    def first_frame(self, t: float) -> None:
        if self.t_first is None:
            self.t_first = t

    def frame(self, t: float, fmt: _MsgFormat, signals: dict) -> None:
        tc = t - self.t_first if self.relative else t  # the CSV's time
        step = self.step
        if step:
            if self.next_t is None:
                self.next_t = tc
            if (tc - self.next_t) / step > MAX_GAP_ROWS:  # a jump in the log's time: no runaway file
                raise HilError(f"--csv-step {step:g} s: the log jumps from {self.next_t:.6f} s to {tc:.6f} s, "
                               f"more than {MAX_GAP_ROWS:,} rows; use a larger step")
            while self.next_t < tc:  # rows on the grid hold the values before this frame
                self.writer.writerow([f"{self.next_t:.6f}", *self.row])
                self.next_t += step
        for sname, d, col in fmt.csv_idx:
            self.row[col] = f"{signals[sname]:.{d}f}"
        if not step:
            self.writer.writerow([f"{tc:.6f}", *self.row])

    def finish(self) -> None:
        """The last grid row (--csv-step)."""
        if self.step and self.next_t is not None:
            self.writer.writerow([f"{self.next_t:.6f}", *self.row])

    def close(self) -> None:
        self.file.close()


def _stdin_is_a_file() -> bool:
    import os
    import stat

    try:
        return stat.S_ISREG(os.fstat(sys.stdin.fileno()).st_mode)
    except (OSError, ValueError, AttributeError):
        return False


def _with_unit(codec, column: str) -> str:
    """A CSV header cell: MESSAGE.SIGNAL with the DBC's unit, e.g. `VEH_IMU.YawRate (rad/s)`."""
    name, _, sig = column.partition(".")
    unit = codec.message(name).get_signal_by_name(sig).unit
    return f"{column} ({unit})" if unit else column


def _summary(path: str, n: int, rx, stats, special: dict | None = None) -> None:
    tot = rx.stats.total
    special = special or {}
    errors = special.get("error", 0) + stats.error_frames
    print(f"# {path}: {n + stats.error_frames} frames, {tot.accepted} decoded, {tot.rejected} rejected by E2E/length"
          f" (crc {tot.crc_errors}, counter repeat {tot.counter_repeats}, sequence {tot.sequence_errors},"
          f" length {tot.length_errors}, decode {tot.decode_errors}, resync {tot.sync_frames}, bad time {tot.time_errors},"
          f" range {tot.range_errors}),"
          f" {tot.lost} lost by counter,"
          f" {rx.stats.unknown} not in the DBC ({len(rx.stats.unknown_ids)} IDs),"
          f" {special.get('remote', 0)} remote requests, {errors} error frames", flush=True)
    for e in stats.error_examples:
        print(f"# error frame at {e}")
    if rx.stats.unknown_ids:
        top = ", ".join(
            (f"0x{i:08X}x" if ext else f"0x{i:03X}") + f" x{c}" for (i, ext), c in rx.stats.unknown_ids.most_common(8)
        )
        print(f"# unknown IDs: {top}")
    if stats.problems:
        print(f"# log problems: {stats.bad_lines} bad lines, {stats.skipped_lines} skipped lines"
              + (", file truncated/corrupt at the end" if stats.truncated else ""))
        for e in stats.examples:
            print(f"#   {e}")


def add_subparser(subparsers) -> None:
    from hil.loop.options import profile_file_help

    p = subparsers.add_parser(NAME, help=HELP, description=HELP + ".")
    p.add_argument("file", metavar="FILE", help="log file (.log .asc .blf .trc .csv .db .mf4, text formats also .gz); "
                   "- reads standard input (candump, candump -L or ASC text, e.g. `candump -L vcan0 | hil decode -`); "
                   ".txt and unknown suffixes are read by their content")
    p.add_argument("--dbc", metavar="FILE", action="append", default=None,
                   help="DBC file (default: the shipped dbc/yric_hil.dbc); repeat to decode several in one pass")
    p.add_argument("--fd", action="store_true", help="without --dbc: the shipped CAN FD protocol dbc/yric_hil_fd.dbc")
    p.add_argument("--profile", metavar="PROFILE", default=None,
                   help="also decode an inverter profile's frames (its DBC, node-addressed copies, E2E schemes): "
                        + profile_file_help())
    p.add_argument("--csv", metavar="OUT", default=None, help="write the selected signals as columns, one row per accepted frame")
    p.add_argument("--time", choices=("absolute", "relative"), default="absolute",
                   help="with --csv: the time column as the log's own timestamps (absolute, default; epoch s for a "
                        "capture) or seconds since the log's first frame (relative)")
    p.add_argument("--csv-step", type=ranged("csv_step_s"), metavar="S", default=None,
                   help="with --csv: one row every S seconds (values held) instead of one per frame")
    p.add_argument("--signals", metavar="GLOB", default=None,
                   help="only these signals, e.g. 'Torque*' or 'INV_*_STATUS.*,VEH_IMU.YawRate' (comma-separated)")
    p.add_argument("-q", "--quiet", action="store_true", help="no per-frame lines, only the summary")
    p.add_argument("--print", dest="print_frames", action="store_true",
                   help="with --csv: also print every frame (by default --csv prints only the summary)")
    p.set_defaults(func=run)
    declare_files(p, inputs={"file": "LOG", "dbc": "--dbc", "profile": "--profile"}, outputs={"csv": "--csv"})
