"""Log files through python-can's own writers and readers; the suffix picks the format.

`open_log_writer(path)` -> a `can.Listener` (`can.Logger`); `read_log(path)` -> frames
(`can.LogReader`'s readers). Formats: .log (candump), .asc, .blf, .trc, .csv, .db (sqlite),
.mf4 (needs asammdf), each optionally gzip-compressed for text formats (`.log.gz`).

A missing, unreadable or unknown-format file is a one-line `HilError`. A garbled or truncated
line inside a text log is counted in `LogReadStats` and reading goes on with the next line; a
corrupt binary log (.blf/.mf4) ends at the corruption, also counted.
"""

from __future__ import annotations

import gzip
import importlib.util
import logging
import re
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import can
from can.io.logger import MESSAGE_WRITERS
from can.io.player import MESSAGE_READERS

from hil.errors import HilError

TEXT_FORMATS = {".log", ".asc", ".trc", ".csv"}
BINARY_FORMATS = {".blf", ".mf4", ".db"}
FORMATS = sorted((TEXT_FORMATS | BINARY_FORMATS) & set(MESSAGE_WRITERS) & set(MESSAGE_READERS))


def log_formats_help() -> str:
    """The log formats that work here, for a --log help: python-can's writers that also read,
    .gz for the text ones, .mf4 only where asammdf is installed."""
    shown = [f for f in FORMATS if f != ".mf4"]
    mf4 = ".mf4" in FORMATS and importlib.util.find_spec("asammdf") is not None
    return " ".join(shown) + ", text formats also .gz (run.log.gz)" + (", .mf4" if mf4 else ", .mf4 with asammdf")


def log_format(path: str | Path) -> tuple[str, bool]:
    """(suffix, gzip-compressed) of a log path, e.g. ('.log', True) for x.log.gz."""
    p = Path(path)
    suffixes = [s.lower() for s in p.suffixes]
    if suffixes and suffixes[-1] == ".gz":
        if len(suffixes) < 2:
            raise HilError(f"{p}: a .gz log needs the format before it (e.g. run.log.gz)")
        return suffixes[-2], True
    return (suffixes[-1] if suffixes else ""), False


def _check_format(path: Path, fmt: str, gz: bool) -> None:
    if fmt not in FORMATS:
        raise HilError(f"{path}: unknown log format {fmt or '(no suffix)'!r}; use one of {' '.join(FORMATS)}")
    if gz and fmt not in TEXT_FORMATS:
        raise HilError(f"{path}: only text logs ({' '.join(sorted(TEXT_FORMATS))}) can be .gz")
    if fmt == ".mf4" and importlib.util.find_spec("asammdf") is None:
        raise HilError(f"{path}: .mf4 needs asammdf (pip install 'yric-hil[mf4]')")


def check_log_format(path: str | Path) -> None:
    """A one-line HilError unless a log can be written at `path` in a format its suffix names
    (checked before a run opens its buses, so that a bad name fails before anything starts)."""
    p = Path(path)
    fmt, gz = log_format(p)
    _check_format(p, fmt, gz)


ROTATING_FORMATS = (".asc", ".blf", ".csv", ".log")  # python-can's SizedRotatingLogger writes these


def open_log_writer(path: str | Path, *, append: bool = False, max_bytes: int = 0) -> can.Listener:
    """A python-can writer for `path` (format from the suffix). Call `.stop()` to close it.

    `append`: add to an existing file (python-can's `append`, the writers that support it);
    `max_bytes` > 0: python-can's `SizedRotatingLogger`, a new file each time the current one
    reaches that size (as `python -m can.logger -s`)."""
    p = Path(path)
    fmt, gz = log_format(p)
    _check_format(p, fmt, gz)
    if not p.parent.is_dir():
        raise HilError(f"cannot write log {p}: directory {p.parent} does not exist")
    if max_bytes and (gz or fmt not in ROTATING_FORMATS):
        raise HilError(f"{p}: size rotation (-s) writes {' '.join(ROTATING_FORMATS)} (python-can's SizedRotatingLogger), "
                       f"not {fmt}{'.gz' if gz else ''}")
    try:
        if max_bytes:
            return can.SizedRotatingLogger(str(p), max_bytes=int(max_bytes), append=append)
        return can.Logger(str(p), append=append) if append else can.Logger(str(p))
    except (OSError, ValueError, NotImplementedError, ImportError, TypeError) as exc:
        raise HilError(f"cannot write log {p}: {' '.join(str(exc).split())}") from None


@dataclass
class LogReadStats:
    """What reading a log skipped: bad lines (text), skipped non-frame lines, a corrupt tail."""

    frames: int = 0
    bad_lines: int = 0  # lines python-can's reader failed on (garbled, truncated)
    skipped_lines: int = 0  # lines the reader passed over silently that are no header/comment
    truncated: bool = False  # a binary or compressed log ended in corrupt data
    error_frames: int = 0  # candump text: error frames (CAN_ERR_FLAG IDs), counted, not given as frames
    examples: list[str] = field(default_factory=list)  # the first few problems, "line N: ..."
    error_examples: list[str] = field(default_factory=list)  # the first few error frames, "line N: ID#DATA"

    def note(self, where: str, what: str) -> None:
        if len(self.examples) < 5:
            self.examples.append(f"{where}: {' '.join(what.split())[:120]}")

    @property
    def problems(self) -> int:
        return self.bad_lines + self.skipped_lines + int(self.truncated)


# Lines of each text format that are legitimately not frames (headers, comments, markers).
_IGNORABLE = {
    ".log": re.compile(r"^\s*$"),
    ".csv": re.compile(r"^\s*$|^timestamp,"),
    ".asc": re.compile(
        r"^\s*$|^\s*//|^date |^base |^internal events|^no internal events|^Begin Triggerblock|"
        r"^End TriggerBlock|^\s*\d+\.\d+\s+Start of measurement",
        re.IGNORECASE,
    ),
    ".trc": re.compile(r"^\s*$|^\s*;"),
}


_CANDUMP_FRAME = re.compile(r"^\s*\(\s*[^)]*\)\s+\S+\s+[0-9A-Fa-f]+#(#[0-9A-Fa-f])?([0-9A-Fa-f]*)(\s|$)")


_CAN_ERR_FLAG = 0x20000000


def _candump_line(line: str) -> str | None:
    """Why a candump line is garbled where python-can would still read a frame from it: an
    odd number of hex digits (`101#9800000` would become 98 00 00 00), or none. An error frame
    (an 8-digit ID with CAN_ERR_FLAG, as candump prints them) is "error frame ...": counted as
    one, since python-can would read most of them as a data frame of the ID's low bits."""
    m = _CANDUMP_FRAME.match(line)
    if m is None:
        return None
    if len(m.group(2)) % 2:
        return f"odd number of hex digits in the data ({len(m.group(2))}): {line.strip()!r}"
    fid = m.group(0).split("#")[0].split()[-1]
    if len(fid) == 8 and int(fid, 16) & _CAN_ERR_FLAG:
        return f"error frame {fid}#{m.group(2)}"
    return None


class _AscLines:
    """Why an ASC frame line is garbled where python-can's reader would still make a frame of it,
    or None: a data byte that is not two hex digits (`4C 00 00 1`, a line cut short, would give
    01), fewer data bytes than the DLC gives, more bytes than that before the line's trailer
    (python-can drops them), or an identifier wider than its format (29 bits extended, 11
    standard). The lines are split as python-can splits them (classic `TIME CH ID DIR d DLC
    DATA...`, CAN FD `TIME CANFD CH DIR ID [NAME] BRS ESI DLC LEN DATA...`). Sees every line, so it
    follows the header's `base hex|dec` (decimal bytes: 1-3 digits, 0-255)."""

    _BASE = re.compile(r"^\s*base\s+(hex|dec)\b", re.IGNORECASE)

    def __init__(self) -> None:
        self.base = 16

    def __call__(self, line: str) -> str | None:
        if (m := self._BASE.match(line)) is not None:
            self.base = 10 if m.group(1).lower() == "dec" else 16
            return None
        tok = line.split()
        if len(tok) < 5 or "errorframe" in line.lower():
            return None
        try:
            float(tok[0])
        except ValueError:
            return None
        if tok[1].upper() == "CANFD":
            if len(tok) < 9 or tok[3] not in ("Rx", "Tx"):
                return None
            rest = tok[5:] if tok[5].isdigit() else tok[6:]  # BRS first, or a frame name before it
            if len(rest) < 4 or not rest[3].isdigit():
                return None
            where, ident, n, data = "CAN FD", tok[4], int(rest[3]), rest[4:]
            trailer_ok = True  # python-can's and CANoe's trailers are decimal counts after the data
        elif tok[1].isdigit() and tok[3] in ("Rx", "Tx") and tok[4].lower() == "d" and len(tok) >= 6:
            try:
                n = min(8, _DLC_LEN[int(tok[5], self.base)])
            except (ValueError, IndexError):
                return None  # python-can refuses it itself (a bad line, counted)
            where, ident, data = "classic", tok[2], tok[6:]
            trailer_ok = False
        else:
            return None
        ext = ident[-1:].lower() == "x"
        try:
            fid = int(ident[:-1] if ext else ident, self.base)
        except ValueError:
            return None
        if fid > (0x1FFFFFFF if ext else 0x7FF):
            return f"{where} identifier {ident} wider than {29 if ext else 11} bits: {line.strip()!r}"
        if len(data) < n:
            return f"{len(data)} data bytes where the DLC gives {n} (a line cut short?): {line.strip()!r}"
        for b in data[:n]:
            if not self._byte(b):
                return f"data byte {b!r} is not one byte in base {self.base}: {line.strip()!r}"
        if not trailer_ok and len(data) > n and self._byte(data[n]):
            return f"more data bytes than the DLC gives ({n}): {line.strip()!r}"
        return None

    def _byte(self, b: str) -> bool:
        if self.base == 16:
            return len(b) == 2 and all(c in "0123456789abcdefABCDEF" for c in b)
        return b.isdigit() and len(b) <= 3 and int(b) <= 255


_DLC_LEN = (0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64)

# format -> a factory of the line check (a fresh one per file: the ASC check follows its header)
_REJECT = {".log": lambda: _candump_line, ".asc": _AscLines}


class _Lines:
    """A text file as lines for a python-can reader.

    Remembers the header (the lines before the first frame) so that after a bad line a fresh
    reader can re-read it, and the lines consumed since the last frame, to count the ones a
    reader skipped silently.
    """

    def __init__(self, fh, reject=None, stats: "LogReadStats | None" = None) -> None:
        self._fh = fh
        # line -> reason it is garbled (counted, never given to the reader), or None; a reason
        # starting with "error frame" counts an error frame instead (candump text)
        self._reject = reject
        self._stats = stats
        self._replay: list[str] = []
        self.header: list[str] = []
        self.in_header = True
        self.pending: list[tuple[int, str]] = []
        self.lineno = 0

    def __iter__(self):
        return self

    def __next__(self) -> str:
        if self._replay:
            return self._replay.pop(0)
        line = next(self._fh)
        self.lineno += 1
        while self._reject is not None and (why := self._reject(line)) is not None:
            if why.startswith("error frame"):
                self._stats.error_frames += 1
                if len(self._stats.error_examples) < 5:
                    self._stats.error_examples.append(f"line {self.lineno}: {why}")
            else:
                self._stats.bad_lines += 1
                self._stats.note(f"line {self.lineno}", why)
            line = next(self._fh)
            self.lineno += 1
        self.pending.append((self.lineno, line))
        if self.in_header:
            self.header.append(line)
        return line

    def readline(self) -> str:
        try:
            return next(self)
        except StopIteration:
            return ""

    def close(self) -> None:
        self._fh.close()


def _account(lines: _Lines, stats: LogReadStats, ignorable: re.Pattern, keep_last: bool) -> None:
    """Classify the lines consumed since the last frame (all but the frame's own line)."""
    pend = lines.pending
    if len(pend) > 1 or (pend and not keep_last):
        for lineno, text in pend[:-1] if keep_last else pend:
            if not ignorable.match(text):
                stats.skipped_lines += 1
                stats.note(f"line {lineno}", f"skipped: {text.strip()!r}")
    pend.clear()


# candump's default output (no -L): `  vcan0  123   [4]  DE AD BE EF`, with -t a/d/z/A a
# parenthesised time first; with -x the direction and the FD flags after the interface
# (`vcan0  RX - -  101   [4]  98 00 00 00`, `TX B E` for a CAN FD frame with BRS and ESI);
# `[12]` or `[64]` for FD frames, `remote request` for RTR frames, trailing text (candump -a's
# ASCII in quotes, -e's ERRORFRAME explanation) after the data.
_CANDUMP_PLAIN = re.compile(
    r"^\s*(?:\((?P<ts>[^)]*)\)\s+)?(?P<if>\S+)\s+(?:(?P<dir>RX|TX)\s+(?P<brs>[-B])\s+(?P<esi>[-E])\s+)?"
    r"(?P<id>[0-9A-Fa-f]{1,8})\s+\[(?P<len>\d{1,2})\]\s*(?P<rest>.*?)\s*$")
_CANDUMP_L = re.compile(r"^\s*\(\s*[-+0-9.eE]+\s*\)\s+\S+\s+[0-9A-Fa-f]+#")
_ASC_START = re.compile(r"^\s*(date\s|base\s+(hex|dec)\b)", re.IGNORECASE)
_DATE_STAMP = re.compile(r"\s*\d{4}-\d\d-\d\d \d\d:\d\d:\d\d(\.\d+)?\s*")
_HEX2 = re.compile(r"[0-9A-Fa-f]{2}")
_CONTENT_SUFFIXES = ("", ".txt")  # read by their content, as an unknown suffix is
_SNIFF_LINES = 5  # significant lines looked at to tell the format
TIME_WINDOW = 8  # stamped lines after the first that tell -t d from -t z at most


def _plain_candump_to_l(line: str, state: dict) -> str | None:
    """One line of candump's default output (with or without -t, -x) as the -L line python-can
    reads, or None if it is not one. `state["delta"]`: the times are -t d deltas, accumulated
    here into state["t"]."""
    m = _CANDUMP_PLAIN.match(line)
    if m is None:
        return None
    ts, iface, fid, n, rest = m.group("ts"), m.group("if"), m.group("id"), int(m.group("len")), m.group("rest")
    if ts is None:
        t = state.get("k", 0) * 1e-6  # no time in the line: keep the order, 1 us apart
    elif _DATE_STAMP.fullmatch(ts):  # -t A: local date and time
        import datetime as _dt

        t = _dt.datetime.fromisoformat(ts.strip()).timestamp()
    else:
        try:
            t = float(ts)
        except ValueError:
            return None
        if state.get("delta"):
            t = state["t"] = state.get("t", 0.0) + t
    state["k"] = state.get("k", 0) + 1
    direction = {"RX": " R", "TX": " T"}.get(m.group("dir") or "", "")
    if rest.lower().startswith("remote request"):
        return f"({t:.6f}) {iface} {fid}#R{n if n else ''}{direction}\n"
    tokens = rest.split("'")[0].split()[:n]  # candump -a's ASCII, -e's explanation: not data
    if len(tokens) != n or not all(_HEX2.fullmatch(x) for x in tokens):
        return None
    data = "".join(tokens)
    flags = int(m.group("brs") == "B") | 2 * int(m.group("esi") == "E")
    if n > 8 or flags:  # an FD frame (longer than 8 bytes, or -x's BRS/ESI shown)
        return f"({t:.6f}) {iface} {fid}##{flags:X}{data}{direction}\n"
    return f"({t:.6f}) {iface} {fid}#{data}{direction}\n"


def _time_kind(stamps: list[str], final: bool) -> str | None:
    """How candump's -t column counts, from the stamps so far: "a" absolute (-t a/A: the first is
    not zero), "d" deltas (-t d: some time below the one before it, or a steady stream: every
    nonzero time about the same, none zero), "z" since the first frame (-t z: never decreasing,
    growing); None while the first stamps cannot tell (at most TIME_WINDOW lines)."""
    vals = []
    for x in stamps:
        try:
            vals.append(float(x))
        except ValueError:
            return "a"  # -t A's date and time
    if not vals or vals[0] != 0.0:
        return "a"
    if any(b < a for a, b in zip(vals, vals[1:])):
        return "d"
    nonzero = [v for v in vals[1:] if v > 0.0]
    if nonzero and max(nonzero) >= 1.5 * min(nonzero):
        return "z"
    if final or len(vals) > TIME_WINDOW:
        return "z" if len(nonzero) < len(vals) - 1 else "d"  # zeros after the first: frames of the first instant (-t z)
    return None


def _plain_lines(lines: Iterator[str]) -> Iterator[str]:
    """candump's default output as -L lines, line for line (line numbers kept). While the first
    stamps cannot tell -t d from -t z (`_time_kind`), up to TIME_WINDOW lines are held back."""
    state: dict = {"delta": False}
    kind: str | None = None
    held: list[str] = []
    stamps: list[str] = []
    for ln in lines:
        if kind is None:
            m = _CANDUMP_PLAIN.match(ln)
            if m is not None and m.group("ts") is not None:
                stamps.append(m.group("ts"))
                kind = _time_kind(stamps, final=False)
            elif m is not None:
                kind = "a"  # no time column: nothing to tell
            held.append(ln)
            if kind is None:
                continue
            state["delta"] = kind == "d"
            for h in held:
                yield _plain_candump_to_l(h, state) or h
            held.clear()
            continue
        yield _plain_candump_to_l(ln, state) or ln
    if held:
        state["delta"] = _time_kind(stamps, final=True) == "d" if stamps else False
        for h in held:
            yield _plain_candump_to_l(h, state) or h


def _byte_lines(raw, stats: LogReadStats) -> Iterator[str]:
    """Lines of a byte stream as they arrive (a pipe: each as soon as it is complete). A line
    that is not UTF-8 is a garbled line, counted; it reaches the reader as an empty line."""
    lineno = 0
    while True:
        try:
            b = raw.readline()
        except OSError as exc:
            raise HilError(f"cannot read standard input: {exc.strerror or exc}") from None
        if not b:
            return
        lineno += 1
        try:
            yield b.decode("utf-8")
        except UnicodeDecodeError as exc:
            stats.bad_lines += 1
            stats.note(f"line {lineno}", f"not UTF-8 text (byte 0x{b[exc.start]:02X} at column {exc.start + 1})")
            yield "\n"


class _LineSource:
    """An iterator of text lines with close(), for `_Lines`."""

    def __init__(self, it: Iterator[str], close) -> None:
        self._it = it
        self._close = close

    def __iter__(self):
        return self

    def __next__(self) -> str:
        return next(self._it)

    def close(self) -> None:
        self._close()


def _sniff(lines: Iterator[str], where: str) -> tuple[str, list[str], bool]:
    """(suffix, the lines read to tell, candump's default output?) of a log given by its content:
    the first significant lines (not blank, not # comments) decide: candump -L, candump's
    default output (-t, -x), ASC; else a one-line error. Reads no further than it must (a pipe
    streams)."""
    head: list[str] = []
    seen = 0
    for ln in lines:
        head.append(ln)
        if not ln.strip() or ln.lstrip().startswith("#"):
            continue
        if _CANDUMP_L.match(ln):
            return ".log", head, False
        if _ASC_START.match(ln):
            return ".asc", head, False
        if _CANDUMP_PLAIN.match(ln):
            return ".log", head, True
        seen += 1
        if seen >= _SNIFF_LINES:
            break
    if seen == 0:
        return ".log", head, False  # nothing but blank lines: no frames
    raise HilError(f"{where}: cannot tell the log format from the content (expected candump, candump -L, -x, -t "
                   "or ASC text; give the file a suffix: .log .asc .blf .trc .csv .db .mf4)")


def read_log(path: str | Path, stats: LogReadStats | None = None) -> Iterator[can.Message]:
    """Every frame of a log python-can can read, in file order. See the module doc for errors.

    `-` is standard input; standard input, `.txt` and files of an unknown suffix are read by
    their content (candump -L, candump's default output with or without -t, or ASC)."""
    if str(path) == "-" or (Path(path).suffix.lower() not in FORMATS and Path(path).suffix.lower() != ".gz"):
        return _read_by_content(path, stats)
    p = Path(path)
    fmt, gz = log_format(p)
    _check_format(p, fmt, gz)
    if not p.exists():
        raise HilError(f"log file not found: {p}")
    if not p.is_file():
        raise HilError(f"not a file: {p}")
    stats = stats if stats is not None else LogReadStats()
    reader_cls = MESSAGE_READERS[fmt]
    if fmt in TEXT_FORMATS:
        return _read_text(p, reader_cls, fmt, gz, stats)
    return _read_binary(p, reader_cls, stats)


def _read_by_content(path, stats: LogReadStats | None) -> Iterator[can.Message]:
    """Standard input (`-`), or a file of no known suffix, read by its content as a stream: each
    frame is yielded as soon as its line arrived (`candump -L vcan0 | hil decode -`)."""
    import itertools
    import sys

    stats = stats if stats is not None else LogReadStats()
    if str(path) == "-":
        where = "standard input"
        stream = sys.stdin
        if stream is None or getattr(stream, "closed", False):
            raise HilError("standard input is closed: nothing to read (pipe a log in, e.g. `candump -L vcan0 | hil decode -`)")
        raw = getattr(stream, "buffer", None)
        try:
            if raw is None:
                raise ValueError
            stream.fileno()
        except (ValueError, OSError, AttributeError):
            raise HilError("standard input is closed: nothing to read (pipe a log in, "
                           "e.g. `candump -L vcan0 | hil decode -`)") from None

        def close() -> None:
            pass
    else:
        where = str(path)
        p = Path(path)
        if not p.is_file():
            raise HilError(f"log file not found: {p}")
        try:
            raw = p.open("rb")
        except OSError as exc:
            raise HilError(f"cannot read log {p}: {exc.strerror or exc}") from None
        close = raw.close
    lines = _byte_lines(raw, stats)
    try:
        fmt, head, plain = _sniff(lines, where)
    except BaseException:
        close()
        raise
    body: Iterator[str] = itertools.chain(head, lines)
    if plain:
        body = _plain_lines(body)
    return _read_lines(_LineSource(body, close), MESSAGE_READERS[fmt], fmt, stats, where)


def _read_text(p: Path, reader_cls, fmt: str, gz: bool, stats: LogReadStats) -> Iterator[can.Message]:
    try:
        fh = gzip.open(p, "rt", errors="replace") if gz else p.open("r", errors="replace")
    except OSError as exc:
        raise HilError(f"cannot read log {p}: {exc.strerror or exc}") from None
    return _read_lines(fh, reader_cls, fmt, stats, str(p))


def _read_lines(fh, reader_cls, fmt: str, stats: LogReadStats, where: str) -> Iterator[can.Message]:
    reject = _REJECT.get(fmt)
    lines = _Lines(fh, reject() if reject is not None else None, stats)
    ignorable = _IGNORABLE[fmt]

    def gen() -> Iterator[can.Message]:
        # python-can warns per line it cannot parse (TRC); we count and report them instead
        can_logger = logging.getLogger("can.io")
        old_level = can_logger.level
        can_logger.setLevel(logging.ERROR)
        try:
            while True:
                try:
                    for msg in reader_cls(lines):
                        if lines.in_header:
                            lines.in_header = False
                            if lines.header:
                                lines.header.pop()  # the first frame's own line is no header
                        if len(lines.pending) != 1:
                            _account(lines, stats, ignorable, keep_last=True)
                        else:
                            lines.pending.clear()
                        stats.frames += 1
                        yield msg
                    _account(lines, stats, ignorable, keep_last=False)
                    return
                except (ValueError, IndexError, KeyError, TypeError, AttributeError, OverflowError) as exc:
                    if not lines.pending:
                        raise HilError(f"cannot read log {where}: {' '.join(str(exc).split())}") from None
                    bad_no, bad_text = lines.pending[-1]
                    _account(lines, stats, ignorable, keep_last=True)
                    stats.bad_lines += 1
                    stats.note(f"line {bad_no}", f"{type(exc).__name__}: {exc}")
                    if lines.in_header and lines.header and lines.header[-1] is bad_text:
                        lines.header.pop()
                    lines._replay = list(lines.header)
                except (OSError, EOFError, UnicodeError) as exc:  # e.g. a truncated .gz
                    stats.truncated = True
                    stats.note(f"line {lines.lineno}", f"{type(exc).__name__}: {exc}")
                    return
        finally:
            can_logger.setLevel(old_level)
            lines.close()

    return gen()


def _read_binary(p: Path, reader_cls, stats: LogReadStats) -> Iterator[can.Message]:
    try:
        empty = p.stat().st_size == 0
    except OSError:
        empty = False
    if empty:  # python-can's readers say "unpack requires a buffer of 72 bytes"
        raise HilError(f"cannot read log {p}: the file is empty (0 bytes)")
    try:
        reader = reader_cls(str(p))
    except Exception as exc:  # a file that is not of this format at all
        raise HilError(f"cannot read log {p}: {' '.join(str(exc).split()) or type(exc).__name__}") from None

    def gen() -> Iterator[can.Message]:
        it = iter(reader)
        try:
            while True:
                try:
                    msg = next(it)
                except StopIteration:
                    _binary_end(p, reader, stats)
                    return
                except Exception as exc:  # corrupt or truncated binary data: stop here, counted
                    stats.truncated = True
                    at = _offset(reader)
                    stats.note(f"after frame {stats.frames}" + (f", byte {at}" if at is not None else ""),
                               f"corrupt data ({type(exc).__name__}{': ' + str(exc) if str(exc) else ''})")
                    return
                stats.frames += 1
                yield msg
        finally:
            try:
                reader.stop()
            except Exception:
                pass

    return gen()


def _offset(reader) -> int | None:
    try:
        return int(reader.file.tell())
    except Exception:
        return None


def _binary_end(p: Path, reader, stats: LogReadStats) -> None:
    """A BLF that ended cleanly for python-can may still be cut short: python-can stops quietly
    at a partial container. The file header declares the file size; a shorter file, or data
    left over inside the last container, is a truncation (counted, with where it stopped)."""
    declared = getattr(reader, "file_size", None)
    if declared is None:  # not a BLF
        return
    try:
        actual = p.stat().st_size
    except OSError:
        return
    tail = len(getattr(reader, "_tail", b"") or b"")
    if actual < declared or tail:
        stats.truncated = True
        objects = getattr(reader, "object_count", None)
        stats.note(f"after frame {stats.frames}, byte {actual}",
                   f"truncated: the BLF header declares {declared} bytes"
                   + (f" and {objects} objects" if objects else "")
                   + (f"; {tail} bytes of a cut object left over" if tail else ""))


def report_problems(path, stats: LogReadStats, out=None) -> bool:
    """One line on stderr when reading `path` was not clean; True if the result is partial
    (a truncated or corrupt file, or garbled lines): callers then exit non-zero."""
    import sys

    if not stats.problems:
        return False
    parts = []
    if stats.truncated:
        parts.append("truncated or corrupt")
    if stats.bad_lines:
        parts.append(f"{stats.bad_lines} garbled line(s)")
    if stats.skipped_lines:
        parts.append(f"{stats.skipped_lines} unreadable line(s) skipped")
    first = f" ({stats.examples[0]})" if stats.examples else ""
    from hil.validate import escape

    print(escape(f"hil: warning: {path}: {', '.join(parts)}; {stats.frames} frames read{first}; the result is partial",
                 2000), file=out or sys.stderr)
    return True
