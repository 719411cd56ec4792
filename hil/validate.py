"""Input validation at the edge: every number from a flag and every field of a file, checked once.

The command line and the files speak one set of rules (`RANGES`): a speed is 5..150 km/h
whether it comes from `--speed` or from a scenario file's `speed_kmh`. Everything here turns
text or decoded JSON/TOML into typed, checked values, or raises one clear line:

    FILE: field sine.period: must be a number > 0 s, got nan
    argument --max-gap: must be a finite number in (0, 1000] ms, got 'nan'

The inner code (runner, nodes, codec) then trusts what it is given. This module imports neither
python-can nor cantools, so `controller` and `sim_ecu` data can be checked without them.

- `flag(...)`: an argparse `type=` for a number (finite, range, integer).
- `Num`, `Str`, `Bool`, `Seq`, `Table`, `Opt`: a small schema language; `check(value, schema,
  where)` walks decoded data and names the field of the first problem. Unknown keys are errors.
- `load_data(path)`: JSON or TOML with nesting bounded (a 100,000-deep JSON or a 3,000-deep
  TOML is a one-line error, not a RecursionError).
- `escape(text)`: control characters and NULs from input shown as `\\xNN`, so an error message
  never sends raw bytes (escape sequences) to the terminal.
"""

from __future__ import annotations

import argparse
import json
import math
import tomllib
import unicodedata
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from hil.errors import HilError

MAX_DEPTH = 32  # nesting of a scenario or parameter file; ours use 3


class InputError(HilError):
    """A bad value in a file or on the command line (exit 2)."""


# --------------------------------------------------------------------------- terminal safety
def escape(text: object, limit: int = 300) -> str:
    """`text` with control characters (C0, DEL, C1, NUL, bidi overrides) as `\\xNN`/`\\uNNNN`,
    cut to `limit` characters. Tabs become spaces; newlines are escaped too (one line)."""
    s = str(text)
    out = []
    for ch in s:
        o = ord(ch)
        if ch == "\t":
            out.append(" ")
        elif o < 0x20 or o == 0x7F or 0x80 <= o < 0xA0:
            out.append(f"\\x{o:02x}")
        elif o > 0xA0 and unicodedata.category(ch) in ("Cc", "Cf", "Cs", "Co", "Cn"):
            out.append(f"\\u{o:04x}" if o <= 0xFFFF else f"\\U{o:08x}")
        else:
            out.append(ch)
        if len(out) >= limit:
            out.append("...")
            break
    return "".join(out)


def _show(value: object) -> str:
    if isinstance(value, str):
        return repr(escape(value, 60))
    if isinstance(value, float):
        return f"{value:g}"
    if value is None:
        return "null"
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (list, tuple)):
        return f"a list of {len(value)}"
    if isinstance(value, dict):
        return "a table"
    return escape(repr(value), 60)


# --------------------------------------------------------------------------- numbers
@dataclass(frozen=True)
class Num:
    """A finite real number in a range; `lo_open`/`hi_open` exclude the bound."""

    lo: float | None = None
    hi: float | None = None
    unit: str = ""
    lo_open: bool = False
    hi_open: bool = False
    integer: bool = False

    def allowed(self) -> str:
        kind = "an integer" if self.integer else "a finite number"
        u = f" {self.unit}" if self.unit else ""
        fmt = "d" if self.integer else "g"
        lo = None if self.lo is None else format(int(self.lo) if self.integer else self.lo, fmt)
        hi = None if self.hi is None else format(int(self.hi) if self.integer else self.hi, fmt)
        if lo is not None and hi is not None:
            a = "(" if self.lo_open else "["
            b = ")" if self.hi_open else "]"
            return f"{kind} in {a}{lo}, {hi}{b}{u}"
        if lo is not None:
            return f"{kind} {'>' if self.lo_open else '>='} {lo}{u}"
        if hi is not None:
            return f"{kind} {'<' if self.hi_open else '<='} {hi}{u}"
        return kind + u

    def ok(self, x: float) -> bool:
        if not math.isfinite(x):
            return False
        if self.lo is not None and (x <= self.lo if self.lo_open else x < self.lo):
            return False
        if self.hi is not None and (x >= self.hi if self.hi_open else x > self.hi):
            return False
        return True

    def convert(self, value: Any) -> float | int:
        """A checked number from decoded data (bool, str, None refused); ValueError otherwise."""
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ValueError(f"must be {self.allowed()}, got {_show(value)}")
        if self.integer:
            if isinstance(value, float):
                if not (math.isfinite(value) and value == int(value)):
                    raise ValueError(f"must be {self.allowed()}, got {_show(value)}")
                value = int(value)
        else:
            try:
                value = float(value)
            except OverflowError:  # an integer beyond float range
                raise ValueError(f"must be {self.allowed()}, got an integer of {len(str(value))} digits") from None
        if not self.ok(value):
            raise ValueError(f"must be {self.allowed()}, got {_show(value)}")
        return value

    def parse(self, text: str) -> float | int:
        """A checked number from command-line text."""
        t = text.strip()
        try:
            value: float | int = int(t, 10) if self.integer else float(t)
        except ValueError:
            raise ValueError(f"must be {self.allowed()}, got {_show(text)}") from None
        if not self.integer:
            try:
                value = float(value)
            except OverflowError:
                raise ValueError(f"must be {self.allowed()}, got {_show(text)}") from None
        if not self.ok(value):
            raise ValueError(f"must be {self.allowed()}, got {_show(text)}")
        return value


def flag(lo: float | None = None, hi: float | None = None, unit: str = "", *, lo_open: bool = False,
         hi_open: bool = False, integer: bool = False) -> Callable[[str], float | int]:
    """An argparse `type=`: text -> checked number; a bad one is argparse's usage error (exit 2)."""
    spec = Num(lo, hi, unit, lo_open, hi_open, integer)

    def convert(text: str) -> float | int:
        try:
            return spec.parse(text)
        except ValueError as exc:
            raise argparse.ArgumentTypeError(str(exc)) from None

    convert.__name__ = "integer" if integer else "number"  # argparse names the type on errors
    convert.spec = spec  # type: ignore[attr-defined]
    return convert


def positive(unit: str = "", hi: float | None = None):
    """A finite number > 0 (and <= `hi`)."""
    return flag(0.0, hi, unit, lo_open=True)


# The rules shared by flags and files (SI or the unit the flag is given in).
RANGES = {
    "speed_kmh": Num(5.0, 150.0, "km/h"),  # the vehicle model's validated range
    "target_speed_kmh": Num(0.0, 150.0, "km/h"),
    "mu": Num(0.05, 1.5),
    "duration_s": Num(0.0, 3600.0, "s", lo_open=True),  # a simulated run: at most one hour
    "tick_ms": Num(0.2, 20.0, "ms"),
    "controller_period_ms": Num(0.2, 1000.0, "ms"),
    "mpc_dt_ms": Num(0.1, 100.0, "ms"),
    "horizon_ms": Num(1.0, 2000.0, "ms"),
    "ack_timeout_s": Num(0.0, 3600.0, "s", lo_open=True),
    "max_gap_ms": Num(0.0, 1000.0, "ms", lo_open=True),
    "max_missed": Num(0, 10_000, "ticks", integer=True),
    "torque_nm": Num(0.0, 10_000.0, "N*m"),
    "torque_rate_nmps": Num(0.0, 1e6, "N*m/s", lo_open=True),
    "record_s": Num(0.0, 7 * 86400.0, "s", lo_open=True),  # hil log / monitor: at most a week
    "csv_step_s": Num(1e-6, 3600.0, "s"),
    "replay_speed": Num(0.0, 1000.0, "x real time", lo_open=True),
    "replay_pause_s": Num(0.0, 3600.0, "s", lo_open=True),
    "tolerance": Num(0.0, None),
    "count": Num(0, None, integer=True),
    "bitrate": Num(1, 20_000_000, "bit/s", integer=True),
    "step_fraction": Num(0.0, 1.0, "of the peak torque", lo_open=True),  # hil bench commission
    "step_s": Num(0.0, 10.0, "s", lo_open=True),
    "wheel_inertia": Num(0.0, 1000.0, "kg*m^2", lo_open=True),
}


# Plant and controller parameters a sweep may vary ("vehicle.m"): the physical range of a
# passenger car's (Table 1 lies well inside each); a parameter not listed keeps its default's
# sign within a factor of 10 of it either way.
PARAM_RANGES = {
    "vehicle.m": Num(200.0, 10_000.0, "kg"),
    "vehicle.ms": Num(100.0, 10_000.0, "kg"),
    "vehicle.iz": Num(50.0, 50_000.0, "kg*m^2"),
    "vehicle.ix": Num(20.0, 20_000.0, "kg*m^2"),
    "vehicle.a": Num(0.3, 4.0, "m"),
    "vehicle.b": Num(0.3, 4.0, "m"),
    "vehicle.bs": Num(0.8, 3.0, "m"),
    "vehicle.rw": Num(0.1, 1.0, "m"),
    "vehicle.hs": Num(0.0, 2.0, "m", lo_open=True),
    "vehicle.h": Num(0.1, 2.5, "m"),
    "vehicle.k_phi": Num(1e3, 1e7, "N*m/rad"),
    "vehicle.c_phi": Num(0.0, 1e6, "N*m*s/rad"),
    "vehicle.kf": Num(-1e7, -1e3, "N/rad"),
    "vehicle.kr": Num(-1e7, -1e3, "N/rad"),
    "vehicle.steering_ratio": Num(5.0, 40.0),
}


def param_range(name: str, default: float) -> Num:
    """The range a "<group>.<field>" parameter must lie in (`PARAM_RANGES`, else the default's
    sign within a factor of 10; a zero default: within +/-1e6)."""
    if name in PARAM_RANGES:
        return PARAM_RANGES[name]
    d = float(default)
    if d > 0:
        return Num(d / 10.0, d * 10.0)
    if d < 0:
        return Num(d * 10.0, d / 10.0)
    return Num(-1e6, 1e6)


def plant_params(params: Any, where: str) -> None:
    """What no single range says: the roll centre above the ground (CG height h > roll arm hs)
    and the sprung mass within the total mass."""
    v = params.vehicle
    if not v.h > v.hs:
        raise InputError(f"{where}: vehicle.h {v.h:g} m must exceed vehicle.hs {v.hs:g} m (the roll axis "
                         "would lie below the ground)")
    if not v.ms <= v.m:
        raise InputError(f"{where}: vehicle.ms {v.ms:g} kg must not exceed vehicle.m {v.m:g} kg")


def ranged(key: str) -> Callable[[str], float | int]:
    """The argparse `type=` of one of the shared `RANGES`."""
    r = RANGES[key]
    return flag(r.lo, r.hi, r.unit, lo_open=r.lo_open, hi_open=r.hi_open, integer=r.integer)


# --------------------------------------------------------------------------- output files
IMAGE_SUFFIXES = (".png", ".pdf", ".svg", ".svgz", ".eps", ".ps", ".jpg", ".jpeg", ".tif", ".tiff", ".webp",
                  ".pgf", ".raw", ".rgba")  # matplotlib's own backends (jpg/tif/webp through Pillow)


def image_path(text: str) -> str:
    """argparse `type=` for a figure file: a suffix matplotlib writes, not a directory."""
    p = Path(text)
    if not text.strip():
        raise argparse.ArgumentTypeError("an empty file name; give a file name such as run.png")
    if p.is_dir():
        raise argparse.ArgumentTypeError(f"{_show(text)} is a directory; give a file name such as run.png")
    if p.suffix.lower() not in IMAGE_SUFFIXES:
        raise argparse.ArgumentTypeError(
            f"{_show(text)}: the suffix picks the format; use one of {' '.join(IMAGE_SUFFIXES)}")
    return text


# --------------------------------------------------------------------------- schemas
@dataclass(frozen=True)
class Str:
    choices: tuple[str, ...] | None = None
    max_len: int = 10_000
    nonempty: bool = False

    def allowed(self) -> str:
        return f"one of {', '.join(self.choices)}" if self.choices else "a string"


@dataclass(frozen=True)
class Bool:
    def allowed(self) -> str:
        return "true or false"


@dataclass(frozen=True)
class Seq:
    """A list of `item`; `length` exact, or `min_len`..`max_len`."""

    item: Any
    length: int | None = None
    min_len: int = 0
    max_len: int = 1_000_000

    def allowed(self) -> str:
        n = f"{self.length} " if self.length is not None else ""
        return f"a list of {n}values"


@dataclass(frozen=True)
class Table:
    """A table/object with these fields (name -> schema); `required` must be present."""

    fields: Mapping[str, Any]
    required: tuple[str, ...] = ()

    def allowed(self) -> str:
        return "a table"


@dataclass(frozen=True)
class Opt:
    """`inner` or null (JSON null; TOML has none, so there the key is simply left out)."""

    inner: Any

    def allowed(self) -> str:
        return f"{self.inner.allowed()} or null"


def _field(path: str) -> str:
    return f"field {path}" if path else "top level"


def check(value: Any, schema: Any, where: str, path: str = "") -> Any:
    """`value` checked against `schema`: numbers as float/int, lists as tuples, tables as dicts.
    Raises `InputError("WHERE: field PATH: must be ..., got ...")` at the first problem."""

    def fail(msg: str) -> None:
        raise InputError(f"{where}: {_field(path)}: {msg}")

    if isinstance(schema, Opt):
        return None if value is None else check(value, schema.inner, where, path)
    if isinstance(schema, Num):
        try:
            return schema.convert(value)
        except ValueError as exc:
            fail(str(exc))
    if isinstance(schema, Str):
        if not isinstance(value, str):
            fail(f"must be {schema.allowed()}, got {_show(value)}")
        if schema.choices is not None and value not in schema.choices:
            fail(f"must be {schema.allowed()}, got {_show(value)}")
        if len(value) > schema.max_len:
            fail(f"longer than {schema.max_len} characters")
        if schema.nonempty and not value.strip():
            fail("must not be empty")
        if any(ord(c) < 0x20 and c not in "\t\n\r" or ord(c) == 0x7F for c in value):
            fail(f"contains control characters: {_show(value)}")
        return value
    if isinstance(schema, Bool):
        if not isinstance(value, bool):
            fail(f"must be true or false, got {_show(value)}")
        return value
    if isinstance(schema, Seq):
        if not isinstance(value, (list, tuple)):
            fail(f"must be {schema.allowed()}, got {_show(value)}")
        n = len(value)
        if schema.length is not None and n != schema.length:
            fail(f"must have {schema.length} values, got {n}")
        if not schema.min_len <= n <= schema.max_len:
            fail(f"must have {schema.min_len}..{schema.max_len} values, got {n}")
        return tuple(check(v, schema.item, where, f"{path}[{i}]") for i, v in enumerate(value))
    if isinstance(schema, Table):
        if not isinstance(value, dict):
            fail(f"must be a table, got {_show(value)}")
        unknown = [k for k in value if k not in schema.fields]
        if unknown:
            names = ", ".join(_show(k) for k in unknown[:5])
            prefix = f"{path}." if path else ""
            raise InputError(f"{where}: unknown field(s) {prefix}{names}; allowed: {', '.join(schema.fields)}")
        missing = [k for k in schema.required if k not in value]
        if missing:
            prefix = f"{path}." if path else ""
            raise InputError(f"{where}: missing field(s) {', '.join(prefix + k for k in missing)}")
        return {k: check(v, schema.fields[k], where, f"{path}.{k}" if path else k) for k, v in value.items()}
    raise TypeError(f"not a schema: {schema!r}")  # a bug in this module, not bad input


# --------------------------------------------------------------------------- files
def depth(data: Any) -> int:
    """Nesting depth of decoded JSON/TOML (a scalar is 0), without recursion."""
    deepest = 0
    stack = [(data, 1)]
    while stack:
        x, d = stack.pop()
        if isinstance(x, dict):
            deepest = max(deepest, d)
            stack.extend((v, d + 1) for v in x.values())
        elif isinstance(x, (list, tuple)):
            deepest = max(deepest, d)
            stack.extend((v, d + 1) for v in x)
        if deepest > MAX_DEPTH:
            break
    return deepest


# --------------------------------------------------------------------------- files, before parsing
MAX_FILE_BYTES = 4 << 20  # a profile, sweep spec, scenario or parameter file; ours are under 40 kB


def read_text(path: str | Path, what: str = "file", limit: int = MAX_FILE_BYTES) -> str:
    """A regular file's UTF-8 text, at most `limit` bytes; every problem one `InputError` line.
    A FIFO, a device (/dev/zero) or a directory is refused before a byte is read (opened
    non-blocking, so a FIFO without a writer cannot hang the open)."""
    import os
    import stat

    p = Path(path)
    try:
        fd = os.open(p, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0))
    except FileNotFoundError:
        raise InputError(f"{what} not found: {escape(p)}") from None
    except OSError as exc:
        raise InputError(f"cannot read {what} {escape(p)}: {exc.strerror or exc}") from None
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            kind = "a directory" if stat.S_ISDIR(st.st_mode) else "not a regular file (a FIFO, device or socket)"
            raise InputError(f"{what} {escape(p)}: {kind}")
        if st.st_size > limit:
            raise InputError(f"{what} {escape(p)}: {st.st_size} bytes, more than the {limit} allowed")
        chunks, n = [], 0
        while n <= limit:
            b = os.read(fd, min(1 << 20, limit + 1 - n))
            if not b:
                break
            chunks.append(b)
            n += len(b)
    except OSError as exc:
        raise InputError(f"cannot read {what} {escape(p)}: {exc.strerror or exc}") from None
    finally:
        os.close(fd)
    raw = b"".join(chunks)
    if len(raw) > limit:
        raise InputError(f"{what} {escape(p)}: more than the {limit} bytes allowed")
    try:
        return raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise InputError(f"{what} {escape(p)}: not UTF-8 text (byte {exc.start})") from None


def text_nesting(text: str, kind: str = "toml") -> int:
    """How deeply a TOML (or JSON) text nests, by a linear scan of the text before any parser
    sees it: a table header's dotted parts, a key's dots and the brackets and braces open, outside
    strings and comments. An upper bound (side-by-side dotted keys in one inline table count
    twice), enough to refuse a file nested past `MAX_DEPTH` before tomllib or json recurse into it
    or spend minutes on dotted headers (both do, at 1,000 levels).

    Long because it is one scanner: its state (the position, the header's depth, the brackets
    open, inside a string or a comment) is shared by every branch, and split functions would pass
    all of it back and forth on every character."""
    n = len(text)
    i = 0
    base = 0  # the current table header's depth
    dots = 0  # key dots on this logical line
    stack = 0  # brackets and braces open in a value
    deepest = 0
    line_start = True
    prev = ""  # the last character outside strings that is not a blank
    toml = kind == "toml"
    while i < n:
        c = text[i]
        if c == "\n":
            if stack == 0:
                dots = 0
            line_start = True
            i += 1
            continue
        if c in " \t\r":
            i += 1
            continue
        if toml and c == "#":
            j = text.find("\n", i)
            i = n if j < 0 else j
            continue
        if c == '"' or (toml and c == "'"):
            triple = toml and text.startswith(c * 3, i)
            if triple:
                j = text.find(c * 3, i + 3)
                i = n if j < 0 else j + 3
            else:
                j = i + 1
                while j < n and text[j] != c and text[j] != "\n":
                    j += 2 if (c == '"' and text[j] == "\\") else 1
                i = j + 1
            prev, line_start = c, False
            continue
        if toml and line_start and stack == 0 and c == "[":
            # a table header [a.b] or [[a.b]]: its depth is its dotted parts (+1 for an array)
            arr = text.startswith("[[", i)
            j = i + (2 if arr else 1)
            parts = 1
            while j < n and text[j] not in "]\n":
                if text[j] in "\"'":
                    q = text[j]
                    j = text.find(q, j + 1)
                    j = n if j < 0 else j + 1
                    continue
                if text[j] == ".":
                    parts += 1
                j += 1
            base = parts + (1 if arr else 0)
            deepest = max(deepest, base)
            dots = 0
            i = j + (2 if arr else 1)
            line_start = False
            continue
        line_start = False
        if c in "[{":
            stack += 1
        elif c in "]}":
            stack = max(0, stack - 1)
        elif toml and c == "." and not prev.isdigit():
            dots += 1
        prev = c
        deepest = max(deepest, base + dots + stack + (1 if toml else 0))
        i += 1
    return deepest


def read_data_text(path: str | Path, what: str, kind: str = "toml", limit: int = MAX_FILE_BYTES) -> str:
    """`read_text` and `text_nesting` at most `MAX_DEPTH`: the one guard every TOML or JSON input
    (profiles, sweep specs, scenarios, parameter files) passes before it is parsed."""
    text = read_text(path, what, limit)
    if text_nesting(text, kind) > MAX_DEPTH:
        raise InputError(f"{what} {escape(path)}: nested too deeply (at most {MAX_DEPTH} levels)")
    return text


def _no_constant(name: str):
    raise ValueError(f"{name} is not a number JSON allows")


def load_data(path: str | Path, what: str = "file", suffixes: tuple[str, ...] = (".json", ".toml")) -> dict:
    """Decoded JSON or TOML (by suffix) as a dict; every problem a one-line `InputError`.

    JSON's non-standard `NaN`/`Infinity` are refused here already (Python's json takes them).
    """
    p = Path(path)
    suffix = p.suffix.lower()
    if suffix not in suffixes:
        raise InputError(f"{what} {escape(p)} must end in {' or '.join(suffixes)}")
    text = read_data_text(p, what, "toml" if suffix == ".toml" else "json")
    try:
        if suffix == ".toml":
            data = tomllib.loads(text)
        else:
            data = json.loads(text, parse_constant=_no_constant)
    except RecursionError:
        raise InputError(f"{what} {escape(p)}: nested too deeply to read (at most {MAX_DEPTH} levels)") from None
    except json.JSONDecodeError as exc:
        raise InputError(f"{what} {escape(p)}: line {exc.lineno}, column {exc.colno}: {escape(exc.msg)}") from None
    except (tomllib.TOMLDecodeError, ValueError) as exc:
        raise InputError(f"{what} {escape(p)}: {escape(' '.join(str(exc).split()))}") from None
    if depth(data) > MAX_DEPTH:
        raise InputError(f"{what} {escape(p)}: nested too deeply (at most {MAX_DEPTH} levels)")
    if not isinstance(data, dict):
        raise InputError(f"{what} {escape(p)}: expected a table/object at the top level, got {_show(data)}")
    return data


# --------------------------------------------------------------------------- scenario files
_POS = Num(-1e6, 1e6, "m")
_TIME = Num(0.0, 3600.0, "s")
_SWA = Num(-1080.0, 1080.0, "deg")  # three turns of the steering wheel either way

SCENARIO_SCHEMA = Table(
    {
        "name": Str(nonempty=True, max_len=200),
        "speed_kmh": RANGES["speed_kmh"],
        "mu": RANGES["mu"],
        "duration": RANGES["duration_s"],
        "path": Seq(Seq(_POS, length=2)),
        "swa_points": Seq(Seq(Num(None, None), length=2)),  # (t, deg): checked per column below
        "sine": Opt(Table({"start": _TIME, "period": Num(0.0, 100.0, "s", lo_open=True),
                           "amplitude_deg": _SWA, "cycles": Num(0.0, 1000.0)})),
        "speed_control": Str(("hold", "coast", "none")),
        "target_speed_kmh": Opt(RANGES["target_speed_kmh"]),
        "steer_start": _TIME,
        "start_x": _POS,
        "start_y": _POS,
        "start_psi": Num(-2 * math.pi, 2 * math.pi, "rad"),
        "lanes": Seq(Table({"x_start": _POS, "x_end": _POS, "y_center": _POS,
                            "width": Num(0.0, 100.0, "m", lo_open=True)},
                           required=("x_start", "x_end", "y_center", "width"))),
        "driver": Table({"preview_time": Num(0.0, 10.0, "s", lo_open=True), "preview_min": Num(0.0, 1000.0, "m"),
                         "swa_rate_limit_deg": Num(0.0, 1e5, "deg/s", lo_open=True),
                         "swa_limit_deg": Num(0.0, 1080.0, "deg", lo_open=True),
                         "speed_kp": Num(0.0, 100.0, "1/s"), "speed_ki": Num(0.0, 100.0, "1/s^2")}),
        "description": Str(max_len=10_000),
        "mu_steps": Seq(Seq(Num(None, None), length=2)),  # (t, mu): checked per column below
    },
    required=("name", "speed_kmh", "mu", "duration"),
)


def scenario_data(data: dict, where: str) -> dict:
    """A scenario file's decoded data, every field checked (types, finiteness, ranges)."""
    d = check(data, SCENARIO_SCHEMA, where)
    for i, (t, a) in enumerate(d.get("swa_points", ())):
        for col, v, spec in ((0, t, _TIME), (1, a, _SWA)):
            if not spec.ok(v):
                raise InputError(f"{where}: field swa_points[{i}][{col}]: must be {spec.allowed()}, got {_show(v)}")
    ts = [p[0] for p in d.get("swa_points", ())]
    for i, (a, b) in enumerate(zip(ts, ts[1:])):
        if b < a:
            raise InputError(f"{where}: field swa_points[{i + 1}][0]: times must not decrease ({b:g} s after {a:g} s)")
    for i, (t, m) in enumerate(d.get("mu_steps", ())):
        for col, v, spec in ((0, t, _TIME), (1, m, RANGES["mu"])):
            if not spec.ok(v):
                raise InputError(f"{where}: field mu_steps[{i}][{col}]: must be {spec.allowed()}, got {_show(v)}")
    for i, lane in enumerate(d.get("lanes", ())):
        if lane["x_end"] < lane["x_start"]:
            raise InputError(f"{where}: field lanes[{i}].x_end: must be >= x_start")
    if d.get("path") and len(d["path"]) < 2:
        raise InputError(f"{where}: field path: a path needs at least two points")
    for i, (a, b) in enumerate(zip(d.get("path", ()), d.get("path", ())[1:])):
        if list(a) == list(b):  # a segment of no length has no direction for the driver to follow
            raise InputError(f"{where}: field path[{i + 1}]: the same point as path[{i}] (each segment needs a length)")
    return d


def load_scenario(path: str | Path):
    """A `sim_ecu.scenarios.Scenario` from a .json/.toml file, checked field by field."""
    from sim_ecu.scenarios import Scenario

    where = f"scenario file {escape(path)}"
    d = scenario_data(load_data(path, "scenario file"), where)
    d = {k: ([list(x) for x in v] if k in ("path", "swa_points", "mu_steps") else v) for k, v in d.items()}
    d["lanes"] = [dict(x) for x in d.get("lanes", ())]
    try:
        return Scenario.from_dict(d)
    except ValueError as exc:  # the dataclass's own consistency rules (path vs open loop, ...)
        raise InputError(f"{where}: {escape(exc)}") from None


# --------------------------------------------------------------------------- stability parameters
_FIT = Seq(Num(-1e3, 1e3), length=3)
STABILITY_SCHEMA = Table(
    {
        "k1_fit": _FIT,
        "c1_fit": _FIT,
        "phi_cr": Num(0.0, math.pi / 2, "rad", lo_open=True),
        "phi_dot_cr": Num(0.0, 10.0, "rad/s", lo_open=True),
        "safety_factor": Num(0.0, 1.0, lo_open=True),
        "source": Str(max_len=1000),
    },
    required=("k1_fit", "c1_fit", "phi_cr", "phi_dot_cr"),
)
FIT_MU = (0.1, 1.0)  # the friction range `hil phase-plane` fits k1(mu), c1(mu) on


def load_stability_params(path: str | Path):
    """`controller.params.StabilityParams` from a `hil phase-plane --write-params` JSON, checked:
    every field known, finite and in range, and k1(mu), c1(mu) > 0 over the fitted range (a
    non-positive threshold would switch the yaw criterion off)."""
    from controller.params import StabilityParams

    where = f"stability-parameter file {escape(path)}"
    d = check(load_data(path, "stability-parameter file", (".json",)), STABILITY_SCHEMA, where)
    params = StabilityParams(**d)
    for name, fn in (("k1_fit", params.k1), ("c1_fit", params.c1)):
        lo, hi = FIT_MU
        for i in range(19):
            mu = lo + (hi - lo) * i / 18
            if not fn(mu) > 0.0:
                raise InputError(f"{where}: field {name}: gives {name[:2]}(mu) = {fn(mu):.3g} <= 0 at mu = {mu:.2f}; "
                                 f"the fit must stay positive on mu {lo:g}..{hi:g}")
    return params


# --------------------------------------------------------------------------- library configs
def _config_number(value: Any, key: str, flag_name: str, scale: float = 1.0) -> None:
    """A config number (SI) against the flag's rule (in the flag's unit: `value * scale`)."""
    spec = RANGES[key]
    try:
        spec.convert(value * scale if isinstance(value, (int, float)) and not isinstance(value, bool) else value)
    except ValueError as exc:
        raise InputError(f"{flag_name} {exc}") from None


def run_config(cfg: Any) -> None:
    """The numbers of a `hil.loop.runner.RunConfig` by the flags' rules (for library callers, who
    skip argparse): the run trusts them afterwards."""
    _config_number(cfg.speed_kmh, "speed_kmh", "--speed")
    _config_number(cfg.mu, "mu", "--mu")
    if cfg.duration is not None:
        _config_number(cfg.duration, "duration_s", "--duration")
    _config_number(cfg.tick, "tick_ms", "--tick", 1e3)
    if cfg.controller_period is not None:
        _config_number(cfg.controller_period, "controller_period_ms", "--controller-period", 1e3)
    _config_number(cfg.mpc_dt, "mpc_dt_ms", "--mpc-dt", 1e3)
    if getattr(cfg, "horizon", None) is not None:
        _config_number(cfg.horizon, "horizon_ms", "--horizon", 1e3)
    _config_number(cfg.ack_timeout, "ack_timeout_s", "--ack-timeout")
    if cfg.bitrate is not None:
        _config_number(cfg.bitrate, "bitrate", "--bitrate")
    if getattr(cfg, "data_bitrate", None) is not None:
        _config_number(cfg.data_bitrate, "bitrate", "--data-bitrate")


def bench_config(cfg: Any) -> None:
    """The safety numbers of a `BenchConfig` (max gap, missed ticks, duration, limits)."""
    _config_number(cfg.speed_kmh, "speed_kmh", "--speed")
    _config_number(cfg.mu, "mu", "--mu")
    if cfg.duration is not None:
        _config_number(cfg.duration, "duration_s", "--duration")
    _config_number(cfg.max_gap, "max_gap_ms", "--max-gap", 1e3)
    _config_number(cfg.max_missed, "max_missed", "--max-missed")
    _config_number(cfg.tick, "tick_ms", "tick", 1e3)
    if cfg.max_torque is not None:
        _config_number(cfg.max_torque, "torque_nm", "--max-torque")
    if cfg.max_torque_rate is not None:
        _config_number(cfg.max_torque_rate, "torque_rate_nmps", "--max-torque-rate")


def commission_config(cfg: Any) -> None:
    """The numbers of a `hil.bench.commission.CommissionConfig` beyond the bench's."""
    _config_number(cfg.step_fraction, "step_fraction", "--step-fraction")
    _config_number(cfg.step_s, "step_s", "--step-s")
    _config_number(cfg.wheel_inertia, "wheel_inertia", "--wheel-inertia")


def simulated_time(lockstep: bool, processes: bool, k: int, n_steps: int, tick: float, error: str | None,
                   wall: float) -> float:
    """How far a run got, s of simulated time: the steps completed, not the planned duration.

    Lockstep: step k was the last started; it completed unless the run stopped on an error.
    Real time in-process: k counts completed ticks. Real time across processes: the wall time,
    at most the plan."""
    if lockstep:
        return min(n_steps, k + (1 if error is None else 0)) * tick if n_steps else 0.0
    if processes:
        return min(n_steps * tick, wall)
    return min(n_steps, k) * tick


# --------------------------------------------------------------------------- DBC files
def _dbc_attr(db: Any, obj: Any, name: str) -> Any:
    d = getattr(obj, "dbc", None)
    if d is None or name not in d.attributes:
        return None
    value = d.attributes[name].value
    if name in ("E2E_Role", "E2E_Profile") and isinstance(value, int):  # ENUMs: the choice name
        try:
            return db.dbc.attribute_definitions[name].choices[value]
        except (KeyError, IndexError, AttributeError, TypeError):
            return str(value)
    return value


def dbc_text(path: Path, raw: bytes) -> None:
    """Raw DBC bytes: no control characters (an ESC or NUL in a name or comment would reach
    the terminal in every message that quotes it)."""
    for lineno, line in enumerate(raw.split(b"\n"), 1):
        for col, b in enumerate(line, 1):
            if (b < 0x20 and b not in (9, 13)) or b == 0x7F:
                raise InputError(f"{escape(path)}:{lineno}: control character \\x{b:02x} at column {col} "
                                 "(a DBC holds printable text only)")


def dbc_database(db: Any, path: Path) -> None:
    """What cantools accepts but a run must not: each problem one line naming the message.

    - two messages with one frame ID (cantools keeps the last for decoding, bus load counts both);
    - two messages with one name (one of them unreachable by name);
    - a negative cycle time (negative bus load; repeat and stale checks off);
    - E2E: two counters or two CRCs in one message, a counter whose DBC maximum does not fit its
      bits or gives fewer than 2 values, a CRC that is not 8 bits (the DBC's CRC-8), a data ID
      beyond 16 bits.
    """
    where = escape(path)
    seen_id: dict = {}
    seen_name: dict = {}
    for m in db.messages:
        name = escape(m.name)
        key = (m.frame_id, bool(m.is_extended_frame))
        if key in seen_id:
            raise InputError(f"{where}: message {name} has frame ID {m.frame_id:#x}, as {escape(seen_id[key])} "
                             "(frame IDs must be unique)")
        seen_id[key] = m.name
        if m.name in seen_name:
            raise InputError(f"{where}: message name {name} is used twice (frame IDs {seen_name[m.name]:#x} and "
                             f"{m.frame_id:#x})")
        seen_name[m.name] = m.frame_id
        ct = m.cycle_time
        if ct is not None and not (isinstance(ct, (int, float)) and math.isfinite(ct) and 0 <= ct <= 3_600_000):
            raise InputError(f"{where}: message {name}: cycle time {_show(ct)} ms (allowed: 0 = event message, "
                             "or 1..3600000 ms)")
        did = _dbc_attr(db, m, "E2E_DataID")
        if did is None or (isinstance(did, (int, float)) and did < 0):
            continue
        if not (isinstance(did, (int, float)) and did == int(did) and 0 <= did <= 0xFFFF):
            raise InputError(f"{where}: message {name}: E2E_DataID {_show(did)} (allowed: 0..65535, or -1 = none)")
        roles: dict[str, list] = {"Counter": [], "CRC": []}
        for s in m.signals:
            r = _dbc_attr(db, s, "E2E_Role")
            if r in roles:
                roles[str(r)].append(s)
        for role, sigs in roles.items():
            if len(sigs) > 1:
                raise InputError(f"{where}: message {name}: two {role} signals ({', '.join(escape(s.name) for s in sigs)}); "
                                 "E2E allows one")
        for s in roles["Counter"]:
            top = (1 << s.length) - 1
            mx = s.maximum
            raw_max = top if mx is None else (mx - s.offset) / s.scale
            if not (s.scale == 1 and s.offset == 0 and not s.is_signed and not s.is_float):
                raise InputError(f"{where}: message {name}: counter {escape(s.name)} must be an unsigned raw "
                                 "integer (scale 1, offset 0)")
            if raw_max != int(raw_max) or not 1 <= raw_max <= top:
                raise InputError(f"{where}: message {name}: counter {escape(s.name)} maximum {_show(mx)} does not fit "
                                 f"its {s.length} bits (allowed: 1..{top})")
        p05 = str(_dbc_attr(db, m, "E2E_Profile") or "").strip('"') == "P05"  # AUTOSAR E2E profile 5: CRC-16
        width = 16 if p05 else 8
        for s in roles["CRC"]:
            if s.length != width:
                raise InputError(f"{where}: message {name}: CRC {escape(s.name)} has {s.length} bits; the DBC's "
                                 + ("E2E_Profile P05 CRC is CRC-16 (16 bits)" if p05 else
                                    "E2E_Role CRC is CRC-8 (8 bits)"))


def dbc_file(path: Path) -> None:
    """A DBC file readable and free of control characters (see `dbc_text`)."""
    try:
        raw = Path(path).read_bytes()
    except OSError as exc:
        raise InputError(f"cannot read DBC {escape(path)}: {exc.strerror or exc}") from None
    dbc_text(Path(path), raw)


class quiet_logger:  # noqa: N801 (a context manager, used like a function)
    """Silence a library's logger below `level` (default ERROR) while it parses input we check
    ourselves, or while it warns of what our one-line error says anyway."""

    def __init__(self, name: str, level: int = 40) -> None:
        import logging

        self.logger = logging.getLogger(name)
        self.level = level

    def __enter__(self):
        self.old = self.logger.level
        self.logger.setLevel(self.level)
        return self

    def __exit__(self, *exc) -> None:
        self.logger.setLevel(self.old)


# --------------------------------------------------------------------------- bus options
_KW_USE = r"""kwargs(?:\.get|\.pop|\.setdefault)\(\s*["'](\w+)["']|kwargs\[\s*["'](\w+)["']\s*\]|["'](\w+)["']\s+(?:not\s+)?in\s+kwargs"""
_GENERIC_BUS_KEYS = {"interface", "channel", "bitrate", "fd", "data_bitrate", "timing", "can_filters",
                     "receive_own_messages", "auto_reset", "config_context", "context"}


_BOOL_BUS_KEYS = {"fd", "receive_own_messages", "auto_reset", "local_loopback", "preserve_timestamps",
                  "ignore_rx_error_frames", "listen_only", "single_handle", "is_fd"}


def bus_option_names(interface: str) -> set[str] | None:
    """The keyword arguments an interface takes: its `__init__`'s parameters, the `kwargs`
    keys its module reads, python-can's deprecated aliases and the generic bus keys. None when
    the interface cannot be inspected (a vendor library missing): then nothing is refused."""
    import importlib
    import inspect
    import re

    try:
        from can.interfaces import BACKENDS

        module_name, class_name = BACKENDS[interface]
        module = importlib.import_module(module_name)
        cls = getattr(module, class_name)
        names = set(_GENERIC_BUS_KEYS)
        for klass in cls.__mro__:
            init = klass.__dict__.get("__init__")
            if init is None:
                continue
            for p in inspect.signature(init).parameters.values():
                if p.kind not in (p.VAR_KEYWORD, p.VAR_POSITIONAL) and p.name != "self":
                    names.add(p.name)
        source = inspect.getsource(module)
        for m in re.finditer(_KW_USE, source):
            names.update(g for g in m.groups() if g)
        for m in re.finditer(r"deprecated_args_alias\(([^)]*)\)", source):
            names.update(re.findall(r"(\w+)\s*=", m.group(1)))
        return names
    except Exception:  # unknown interface, missing vendor library, no source: open_bus reports it
        return None


def bus_options(interface: str | None, opts: Mapping[str, Any]) -> None:
    """`--bus-opt KEY=VALUE`: every KEY one the interface takes (python-can passes unknown ones
    on silently, so a misspelt option would be ignored on the bench)."""
    for k, v in opts.items():
        if k == "interface":
            raise InputError(f"--bus-kwargs interface={escape(str(v))}: the interface is given by --bus "
                             "INTERFACE[:CHANNEL] (or -i), not as a keyword")
        if k in _BOOL_BUS_KEYS and not isinstance(v, bool):
            raise InputError(f"--bus-kwargs {k}={escape(str(v))}: must be true or false")
        if k in ("bitrate", "data_bitrate") and (isinstance(v, bool) or not isinstance(v, int) or v <= 0):
            raise InputError(f"--bus-kwargs {k}={escape(str(v))}: must be a positive whole number of bit/s")
    if not opts or interface is None:
        return
    known = bus_option_names(interface)
    if known is None:
        return
    unknown = sorted(k for k in opts if k not in known)
    if unknown:
        raise InputError(f"--bus-opt {escape(unknown[0])}: not an option of the {escape(interface)} interface "
                         f"(it takes: {', '.join(sorted(known))})")
