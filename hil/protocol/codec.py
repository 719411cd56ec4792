"""The protocol layer: DBC encode/decode with cantools, every alive counter and CRC.

Three objects, each with one job:

- `Protocol.of(db, schemes)`: immutable and cached, one per (DBC, E2E schemes): the messages,
  their IDs, cycle times, scaling and E2E scheme, the generated fast encode/check functions of
  `hil.protocol.fastcodec`, and the public lookups (`spec(name)`, `spec_by_id(id, ext)`, `frame_id`,
  `cycle_time`, `decode`, ...);
- `Encoder(protocol)`: one sender's alive counters; `encode(name, physical_values)` gives the
  frame with counter and CRC filled;
- `Receiver(protocol)`: one listener's checks, counts, latest values and validity.

Node code never sees a counter, a CRC or a rejected frame, only `Receiver.is_valid` /
`is_stale`. `Codec` (a protocol and an encoder in one object) is the former API.

Time is always passed in (`now`, seconds): lockstep runs on simulated time, so nothing here reads
a clock.

The default E2E schemes come from the DBC itself (custom attributes `E2E_DataID` / `E2E_Role`,
read by `hil.protocol.e2e.schemes_from_dbc`: the protection is declared next to the layout and visible
in any DBC tool). A DBC without them (a bench inverter's own DBC) gets its schemes from a table:
`Protocol.of(db, schemes={"MsgName": E2EScheme(...), "Other": None})`, which overrides the DBC.

CAN FD messages (cantools' `is_fd`, from `VFrameFormat`) are encoded as FD frames, with bit-rate
switching unless the DBC's `CANFD_BRS` attribute of the message is 0 (`hil.protocol.canfd.brs_of`).
"""

from __future__ import annotations

import math
import re
import sys
from collections import Counter
from dataclasses import dataclass, field, fields
from enum import Enum
from pathlib import Path
from typing import Any

import can
import cantools
import numpy as np

from hil import validate
from hil.protocol import fastcodec
from hil.protocol.e2e import J1850, CrcLayout, E2EScheme, crc8, schemes_from_dbc  # noqa: F401 (J1850: re-exported)
from hil.protocol.canfd import brs_of
from hil.errors import HilError

# `can.Message` is built with positional arguments on the encode path: keyword matching costs
# python-can's constructor about a third of its time (2,200 of 7,100 instructions per frame,
# benchmarks/codec_instructions.py). The order is python-can's own; checked here once, so a
# python-can that changed it fails at import, not with frames carrying wrong fields.
_MESSAGE_ORDER = ("timestamp", "arbitration_id", "is_extended_id", "is_remote_frame", "is_error_frame", "channel",
                  "dlc", "data", "is_fd", "is_rx", "bitrate_switch")


def _check_message_order() -> None:
    import inspect

    got = tuple(inspect.signature(can.Message.__init__).parameters)[1:len(_MESSAGE_ORDER) + 1]
    if got != _MESSAGE_ORDER:
        raise ImportError(f"python-can's Message({', '.join(got)}) is not the order hil.protocol.codec builds frames in "
                          f"({', '.join(_MESSAGE_ORDER)}); this python-can version is not supported")


_check_message_order()

__all__ = [
    "Codec",
    "CodecError",
    "Decoded",
    "E2EScheme",
    "Encoder",
    "FrameStatus",
    "MessageSpec",
    "MessageStats",
    "Protocol",
    "Receiver",
    "ReceiverStats",
    "crc8",
    "load_dbc",
    "schemes_from_dbc",
]


class CodecError(HilError, ValueError):
    """Encoding failed: unknown message, missing or out-of-range signal, counter/CRC given."""


_DBC_CACHE: dict[tuple, Any] = {}


def load_dbc(path: str | Path | None = None, strict: bool = True) -> cantools.database.can.Database:
    """Load a DBC (None: the shipped `dbc/yric_hil.dbc`); any failure is a one-line HilError.

    A file already loaded (same path, size and modification time) gives the same Database
    object again: a run builds a codec per node, and parsing costs about 0.1 s a time. Callers
    treat it as read-only.
    """
    if path is None:
        import dbc

        path = dbc.dbc_path()
    p = Path(path)
    if not p.is_file():
        raise HilError(f"DBC {p} is a directory; give a .dbc file" if p.is_dir() else f"DBC file not found: {p}")
    try:
        st = p.stat()
        key = (str(p.resolve()), st.st_size, st.st_mtime_ns, strict)
    except OSError as exc:
        raise HilError(f"cannot read DBC {p}: {exc.strerror or exc}") from None
    db = _DBC_CACHE.get(key)
    if db is None:
        db = _load_dbc(p, strict)
        if len(_DBC_CACHE) > 32:
            _DBC_CACHE.clear()
        _DBC_CACHE[key] = db
    return db


def _load_dbc(p: Path, strict: bool) -> cantools.database.can.Database:
    validate.dbc_file(p)  # readable, no control characters in it
    try:
        with validate.quiet_logger("cantools"):  # its warnings (duplicate IDs) become our one-line errors
            db = cantools.database.load_file(str(p), database_format="dbc" if p.suffix.lower() == ".dbc" else None, strict=strict)
    except Exception as exc:  # cantools raises many types for a malformed file
        first = " ".join(str(exc).split())[:200] or type(exc).__name__
        raise HilError(f"cannot load DBC {p}: {first}") from None
    if not isinstance(db, cantools.database.can.Database):
        raise HilError(f"{p} is not a CAN database")
    if not db.messages:
        raise HilError(f"cannot load DBC {p}: no messages (BO_) in it")
    if p.suffix.lower() == ".dbc":
        # cantools passes over some malformed lines silently; count what it should have found
        try:
            text = p.read_text(errors="replace")
        except OSError as exc:
            raise HilError(f"cannot read DBC {p}: {exc.strerror or exc}") from None
        n_bo = len(re.findall(r"^\s*BO_\s", text, flags=re.M))
        n_sg = len(re.findall(r"^\s*SG_\s", text, flags=re.M))
        got_sg = sum(len(m.signals) for m in db.messages)
        if n_bo != len(db.messages) or n_sg != got_sg:
            raise HilError(
                f"cannot load DBC {p}: malformed, {n_bo} BO_ / {n_sg} SG_ lines but only "
                f"{len(db.messages)} messages / {got_sg} signals parsed"
            )
    validate.dbc_database(db, p)  # unique IDs and names, cycle times, E2E roles
    return db


def raw_range(sig: Any) -> tuple[int, int]:
    """The integers an integer signal's bits can hold."""
    return (-(1 << (sig.length - 1)), (1 << (sig.length - 1)) - 1) if sig.is_signed else (0, (1 << sig.length) - 1)


def raw_physical_range(sig: Any) -> tuple[float, float]:
    """An integer signal's raw range in physical units (raw * scale + offset at both ends),
    lowest first: what its bits can carry, before the DBC minimum and maximum."""
    raw_lo, raw_hi = raw_range(sig)
    a, b = raw_lo * sig.scale + sig.offset, raw_hi * sig.scale + sig.offset
    return min(a, b), max(a, b)


def received_range(sig: Any) -> tuple[float, float] | None:
    """The values a receiver accepts for a signal, or None where any value its bits can carry is
    one: the DBC minimum..maximum when it is narrower than the raw range, widened by half a
    quantum (the decoded raw * scale + offset of a value encoded at a bound may round past it);
    for a float signal, the DBC range or all finite numbers (NaN and infinities never pass)."""
    lo, hi = signal_range(sig)
    if sig.is_float:  # finite bounds, so that +-inf fail as NaN does
        return max(lo, -sys.float_info.max), min(hi, sys.float_info.max)
    a, b = raw_physical_range(sig)
    if lo <= a and hi >= b:
        return None
    slack = 0.5 * abs(sig.scale)
    return lo - slack, hi + slack


def out_of_range(checked: tuple, signals: dict) -> str | None:
    """The first signal of `checked` ((name, lo, hi), `MessageSpec.range_checked`) whose value
    is outside its accepted range (NaN too), or None. A signal the payload does not carry (a
    multiplexed one of another page) is not checked."""
    for name, lo, hi in checked:
        v = signals.get(name, lo)
        if not lo <= v <= hi:
            return name
    return None


def signal_range(sig: Any, float_bound: float = math.inf) -> tuple[float, float]:
    """Physical range a signal can carry: its raw range scaled (+-float_bound for a float
    signal), narrowed by the DBC min/max."""
    if sig.is_float:
        lo, hi = -float_bound, float_bound
    else:
        lo, hi = raw_physical_range(sig)
    if sig.minimum is not None:
        lo = max(lo, sig.minimum)
    if sig.maximum is not None:
        hi = min(hi, sig.maximum)
    return lo, hi


class BitField:
    """Raw bit access to one signal of a frame (Intel or Motorola), for counters and CRCs."""

    __slots__ = ("shift", "mask", "order", "nbytes")

    def __init__(self, signal: Any, nbytes: int) -> None:
        self.mask = (1 << signal.length) - 1
        self.nbytes = nbytes
        if signal.byte_order == "little_endian":
            self.order = "little"
            self.shift = signal.start
        else:  # DBC Motorola start bit = MSB in the "sawtooth" numbering
            msb_pos = (signal.start // 8) * 8 + (7 - signal.start % 8)
            self.order = "big"
            self.shift = 8 * nbytes - msb_pos - signal.length

    def get(self, data: bytes) -> int:
        return (int.from_bytes(data, self.order) >> self.shift) & self.mask

    def put(self, data: bytes, value: int) -> bytes:
        v = int.from_bytes(data, self.order)
        v = (v & ~(self.mask << self.shift)) | ((value & self.mask) << self.shift)
        return v.to_bytes(self.nbytes, self.order)

    def byte_masks(self) -> bytes:
        return (self.mask << self.shift).to_bytes(self.nbytes, self.order)


_UNBUILT = object()


class MessageSpec:
    """Everything the protocol knows of one message, precomputed once (read-only).

    `message` (the cantools Message), `name`, `frame_id`, `extended`, `length`, `cycle` (s, None
    for event messages), `scheme` (the `E2EScheme` or None), `signal_names`, `counter` / `crc`
    (`BitField` of the scheme's signals), `crc_layout` (`hil.protocol.e2e.CrcLayout`), `limits` (signal
    -> physical range), `range_checked` ((signal, lo, hi) of the signals a receiver range-checks,
    `received_range`), `choices` (signal -> value table), and the generated `encode_fast` /
    `check_fast` functions of `hil.protocol.fastcodec` (None where the layout is not plain).
    """

    raw_range = staticmethod(raw_range)

    __slots__ = (
        "message", "name", "frame_id", "extended", "length", "cycle", "scheme", "signal_names",
        "counter", "crc", "crc_layout", "limits", "choices", "_encode_fast", "_fast", "check_fast", "fd", "brs",
        "check_memo", "sent_memo", "encode_checked", "counter_modulo", "max_delta_counter", "range_checked",
    )

    def __init__(self, message: Any, scheme: E2EScheme | None, fast: bool = False) -> None:
        self.message = message
        self.name = message.name
        self.frame_id = message.frame_id
        self.extended = bool(message.is_extended_frame)
        self.length = message.length
        self.fd = bool(message.is_fd)
        self.brs = self.fd  # Codec sets it from CANFD_BRS (hil.protocol.canfd.brs_of)
        ct = message.cycle_time
        self.cycle = ct / 1000.0 if ct else None
        self.scheme = scheme
        self.signal_names = frozenset(s.name for s in message.signals)
        self.counter = self.crc = None
        self.crc_layout: CrcLayout | None = None
        if scheme is not None:
            for role in ("counter_signal", "crc_signal"):
                sname = getattr(scheme, role)
                if sname is not None and sname not in self.signal_names:
                    raise HilError(f"E2E scheme of {self.name}: no signal {sname!r} in the DBC")
            if scheme.counter_signal:
                self.counter = BitField(message.get_signal_by_name(scheme.counter_signal), self.length)
            if scheme.crc_signal:
                self.crc = BitField(message.get_signal_by_name(scheme.crc_signal), self.length)
                self.crc_layout = CrcLayout(scheme, self.crc.byte_masks(), self.length)
        self.limits: dict[str, tuple[float, float]] = {}
        self.choices: dict[str, dict[int, str]] = {}
        checked: list[tuple[str, float, float]] = []
        for s in message.signals:
            if not s.scale:
                raise HilError(f"DBC: signal {s.name} of {self.name} has scale 0 (no value could be encoded)")
            self.limits[s.name] = signal_range(s)
            accepted = received_range(s)
            if accepted is not None:
                checked.append((s.name, *accepted))
            if s.choices:
                self.choices[s.name] = {int(k): str(v) for k, v in s.choices.items()}
        self.range_checked = tuple(checked)
        # `fast`: straight-line functions generated from the layout (hil.protocol.fastcodec), None if not plain
        self._fast = fast
        self._encode_fast: Any = _UNBUILT  # built when first asked for (`encode_checked` is what encodes)
        self.check_fast = fastcodec.checker(self) if fast else None
        # the encoder the Encoder uses: the payload and, with it, what check_fast gives for it
        self.encode_checked = fastcodec.encoder(self, checked=True) if fast and self.check_fast else None
        # The last payload checked by `check_fast` and what it gave: (payload bytes, (signals,
        # counter, crc_ok)). A frame reaches the run's recorder and each node listening (2.5
        # checks per frame in a lockstep run), so the second and later receivers of a payload
        # take the first one's result. `check_fast` is a pure function of the bytes: an equal
        # payload gives equal values, so sharing changes nothing but the cost (compared by value,
        # so a frame changed in place after a check is checked afresh). Receivers copy the
        # values (each its own dict). Replaced as one tuple (threads).
        self.check_memo: tuple = (None, None)
        # The last payload an Encoder of this protocol made, with what check_fast gives for it
        # (worked out by `encode_checked` from the raw values it put in: tests/test_fastcodec.py
        # holds it to check_fast). Its receivers in this process look here first: a frame of
        # this process is not read back byte by byte. Two memos, because the sender's next
        # frame may be encoded before every receiver of the one before has checked it.
        self.sent_memo: tuple = (None, None)
        # the alive counter's arithmetic, looked up once (the receivers' per-frame check)
        self.counter_modulo = scheme.counter_modulo if self.counter is not None else None
        self.max_delta_counter = scheme.max_delta_counter if self.counter is not None else None

    @property
    def encode_fast(self) -> Any:
        """The generated encoder, `(values, counter) -> payload or None` (None: not plain).
        Built on first use: the Encoder encodes with `encode_checked` (the same payload)."""
        f = self._encode_fast
        if f is _UNBUILT:
            f = self._encode_fast = fastcodec.encoder(self) if self._fast else None
        return f

    def crc_of(self, data: bytes, counter: int) -> int:
        """The CRC a frame with this payload and counter must carry (the CRC field ignored)."""
        return self.crc_layout.crc(data, counter)

    def filter(self) -> dict:
        """The python-can receive filter that passes exactly this message."""
        return {"can_id": self.frame_id, "can_mask": 0x1FFFFFFF if self.extended else 0x7FF,
                "extended": self.extended}


_Msg = MessageSpec  # the former private name


@dataclass(slots=True)
class Decoded:
    """One accepted frame: message name, physical signal values (numbers, not choice names), time."""

    name: str
    signals: dict[str, float]
    timestamp: float
    counter: int | None = None


_PROTOCOLS: dict[tuple, "Protocol"] = {}


class Protocol:
    """One CAN protocol, immutable: the messages of a DBC with their IDs, cycle times, scaling,
    E2E scheme, and the compiled fast encode/check functions. Built once per (DBC, schemes) by
    `Protocol.of(...)` (cached) and shared by every `Encoder` and `Receiver` of a run.

    `db`: a cantools Database, a DBC path, or None for the shipped protocol. `schemes`: per
    message name an `E2EScheme` or None (unprotected), overriding what the DBC declares;
    `dbc_schemes=False` ignores the DBC's E2E attributes altogether.

    `fast=True`: messages made only of little-endian integer signals (all of ours) are encoded
    and checked by functions generated from their layout (`hil.protocol.fastcodec`), the same bytes and
    values as cantools (tested); anything unusual (out of range, NaN, a choice name, a missing
    signal) takes the general cantools path.
    """

    def __init__(self, db: Any = None, schemes: dict[str, E2EScheme | None] | None = None, *,
                 dbc_schemes: bool = True, fast: bool = True) -> None:
        if db is None or isinstance(db, (str, Path)):
            db = load_dbc(db)
        self.db = db
        self.fast = fast
        merged: dict[str, E2EScheme | None] = dict(schemes_from_dbc(db)) if dbc_schemes else {}
        names = {m.name for m in db.messages}
        for k, v in (schemes or {}).items():
            if k not in names:
                raise HilError(f"E2E scheme given for unknown message {k!r}")
            merged[k] = v
        self._by_name: dict[str, MessageSpec] = {}
        self._by_id: dict[tuple[int, bool], MessageSpec] = {}
        for m in db.messages:
            spec = MessageSpec(m, merged.get(m.name), fast)
            spec.brs = spec.fd and brs_of(db, m)  # CAN FD frames: bit-rate switching as declared
            self._by_name[m.name] = spec
            self._by_id[(spec.frame_id, spec.extended)] = spec

    @classmethod
    def of(cls, db: Any = None, schemes: dict[str, E2EScheme | None] | None = None, *,
           dbc_schemes: bool = True, fast: bool = True) -> Protocol:
        """The protocol of (DBC, schemes), built once: the same object for the same arguments."""
        if db is None or isinstance(db, (str, Path)):
            db = load_dbc(db)  # itself cached per file
        try:
            key = (id(db), frozenset((schemes or {}).items()), dbc_schemes, fast)
            hash(key)
        except TypeError:  # a scheme holding an unhashable value: not cached
            return cls(db, schemes, dbc_schemes=dbc_schemes, fast=fast)
        proto = _PROTOCOLS.get(key)
        if proto is None or proto.db is not db:
            proto = cls(db, schemes, dbc_schemes=dbc_schemes, fast=fast)
            if len(_PROTOCOLS) > 64:
                _PROTOCOLS.clear()
            _PROTOCOLS[key] = proto
        return proto

    # -- lookups ---------------------------------------------------------------------------------
    @property
    def names(self) -> list[str]:
        return list(self._by_name)

    def spec(self, name: str) -> MessageSpec:
        """The `MessageSpec` of a message; `CodecError` (one line) for an unknown name."""
        try:
            return self._by_name[name]
        except KeyError:
            raise CodecError(f"unknown message {name!r}") from None

    def spec_by_id(self, frame_id: int, extended: bool = False) -> MessageSpec | None:
        """The `MessageSpec` of a frame ID, None if the DBC has no such message."""
        return self._by_id.get((frame_id, bool(extended)))

    def __contains__(self, name: object) -> bool:
        return name in self._by_name

    def message(self, name: str) -> Any:
        """The cantools Message."""
        return self.spec(name).message

    def scheme(self, name: str) -> E2EScheme | None:
        return self.spec(name).scheme

    def cycle_time(self, name: str) -> float | None:
        """DBC GenMsgCycleTime in seconds, None for event messages."""
        return self.spec(name).cycle

    def frame_id(self, name: str) -> int:
        return self.spec(name).frame_id

    def is_extended(self, name: str) -> bool:
        return self.spec(name).extended

    def frame_key(self, name: str) -> tuple[int, bool]:
        """(frame ID, extended) of a message: how frames are told apart on a bus."""
        spec = self.spec(name)
        return spec.frame_id, spec.extended

    def frame_keys(self) -> dict[tuple[int, bool], str]:
        """(frame ID, extended) -> message name, for every message."""
        return {k: s.name for k, s in self._by_id.items()}

    def name_of(self, frame_id: int, extended: bool = False) -> str | None:
        spec = self._by_id.get((frame_id, bool(extended)))
        return spec.name if spec else None

    def cyclic(self, sender: str | None = None) -> dict[str, float]:
        """Cyclic messages (name -> period, s), optionally only those sent by node `sender`."""
        return {
            n: i.cycle
            for n, i in self._by_name.items()
            if i.cycle and (sender is None or sender in i.message.senders)
        }

    # -- decoding without state ------------------------------------------------------------------
    def decode(self, frame: can.Message, decode_choices: bool = False) -> tuple[str, dict[str, Any]] | None:
        """(name, signals) of a frame, no E2E check; None for an ID not in the DBC.

        Raises `CodecError` for a wrong length or undecodable payload.
        """
        info = self._by_id.get((frame.arbitration_id, bool(frame.is_extended_id)))
        if info is None:
            return None
        if len(frame.data) != info.length:
            raise CodecError(f"{info.name}: {len(frame.data)} bytes, DBC says {info.length}")
        try:
            return info.name, info.message.decode(bytes(frame.data), decode_choices=decode_choices)
        except Exception as exc:
            raise CodecError(f"{info.name}: {' '.join(str(exc).split())}") from None

    def choice_name(self, name: str, signal: str, value: Any) -> str | None:
        """The VAL_ text of an enum value, None if the signal has no table or value not in it."""
        table = self.spec(name).choices.get(signal)
        if not table:
            return None
        try:
            return table.get(int(value))
        except (TypeError, ValueError):
            return None


class Encoder:
    """One sender's side of a protocol: the alive counters, and the frames with counter and CRC.

    Built from a `Protocol`; every node has its own (its counters are its own), all share the
    protocol.
    """

    def __init__(self, protocol: Protocol) -> None:
        self.protocol = protocol
        self._specs = protocol._by_name
        self._tx_counter: dict[str, int] = {n: 0 for n in self._specs}
        self.clamped: Counter[tuple[str, str]] = Counter()

    def tx_counter(self, name: str) -> int:
        """The alive counter the next `encode(name, ...)` will send."""
        return self._tx_counter[self.protocol.spec(name).name]

    def set_counter(self, name: str, value: int) -> None:
        """Make the next `encode(name, ...)` send alive counter `value` (0 .. modulo-1), e.g. to
        reproduce a vendor's example frame; `CodecError` for a message without a counter."""
        spec = self.protocol.spec(name)
        if spec.scheme is None or spec.counter is None:
            raise CodecError(f"{name} has no alive counter")
        if not (isinstance(value, int) and 0 <= value < spec.scheme.counter_modulo):
            raise CodecError(f"{name}: counter {value!r} outside 0..{spec.scheme.counter_modulo - 1}")
        self._tx_counter[spec.name] = value

    def reset_counters(self) -> None:
        for n in self._tx_counter:
            self._tx_counter[n] = 0

    def clamp(self, name: str, signals: dict[str, Any]) -> dict[str, Any]:
        """Signals limited to their DBC range; NaN becomes 0 (limited to the range). Counted."""
        info = self.protocol.spec(name)
        out = dict(signals)
        for k, v in signals.items():
            lim = info.limits.get(k)
            if lim is None or isinstance(v, str):
                continue
            lo, hi = lim
            x = float(v)
            if x != x:
                x = min(max(0.0, lo), hi)
            elif x < lo:
                x = lo
            elif x > hi:
                x = hi
            else:
                continue
            out[k] = x
            self.clamped[(info.name, k)] += 1
        return out

    def encode(self, name: str, signals: dict[str, Any], *, clamp: bool = False, timestamp: float = 0.0) -> can.Message:
        """A frame for message `name` with the given physical values; counter and CRC filled.

        Every signal except the scheme's counter and CRC must be given (choice names accepted
        for enums). Out-of-range values raise `CodecError` (cantools strict encoding), unless
        `clamp=True`: then they are limited to the DBC range and counted in `self.clamped`
        (for nodes that must never stop). The counter advances only when a frame is produced.
        """
        info = self._specs.get(name)
        if info is None:
            info = self.protocol.spec(name)  # raises the one-line error
        checked = info.encode_checked
        fast = info.encode_fast if checked is None else checked
        if fast is not None:
            modulo = info.counter_modulo  # None: no alive counter
            counter = self._tx_counter[name] if modulo is not None else 0
            out = fast(signals, counter)
            if out is not None:  # a plain frame: exactly what the general path below gives
                if checked is not None:
                    data = out[0]
                    info.sent_memo = out  # its receive check, for the receivers in this process
                else:
                    data = out
                if modulo is not None:
                    self._tx_counter[name] = (counter + 1) % modulo
                # can.Message(timestamp, arbitration_id, is_extended_id, is_remote_frame,
                #             is_error_frame, channel, dlc, data, is_fd, is_rx, bitrate_switch)
                return can.Message(timestamp, info.frame_id, info.extended, False, False, None, info.length, data,
                                   info.fd, True, info.brs)
        return self._encode_general(name, info, signals, clamp, timestamp)

    def _encode_general(self, name: str, info: MessageSpec, signals: dict[str, Any], clamp: bool,
                        timestamp: float) -> can.Message:
        """`encode` through cantools (strict): choice names, clamping, the one-line errors."""
        scheme = info.scheme
        # numpy scalars as Python numbers: cantools refuses numpy integers for enum signals
        values = {k: (v.item() if isinstance(v, np.generic) else v) for k, v in signals.items()}
        counter = 0
        if scheme is not None:
            for s in (scheme.counter_signal, scheme.crc_signal):
                if s is not None and s in values:
                    raise CodecError(f"{name}: {s} is filled by the codec, do not pass it")
            if scheme.counter_signal is not None:
                counter = self._tx_counter[name]
                values[scheme.counter_signal] = counter
            if scheme.crc_signal is not None:
                values[scheme.crc_signal] = 0
        missing = info.signal_names.difference(values)
        if missing:
            raise CodecError(f"{name}: missing signal(s) {', '.join(sorted(missing))}")
        extra = set(values).difference(info.signal_names)
        if extra:
            raise CodecError(f"{name}: no signal(s) {', '.join(sorted(extra))} in this message")
        if clamp:
            values = self.clamp(name, values)
        try:
            data = info.message.encode(values, strict=True, padding=False)
        except (cantools.database.EncodeError, ValueError, TypeError, KeyError, OverflowError, AttributeError,
                ZeroDivisionError) as exc:
            raise CodecError(f"{name}: {' '.join(str(exc).split())}") from None
        if info.crc is not None:
            data = info.crc.put(data, info.crc_layout.crc(data, counter))
        if scheme is not None and scheme.counter_signal is not None:
            self._tx_counter[name] = (counter + 1) % scheme.counter_modulo
        # positional, as on the fast path above (_MESSAGE_ORDER)
        return can.Message(timestamp, info.frame_id, info.extended, False, False, None, info.length, data,
                           info.fd, True, info.brs)


class Codec(Encoder):
    """A `Protocol` and one `Encoder` of it in one object (the former API, kept for scripts and
    tests): `Codec(db, schemes, dbc_schemes=..., fast=...)` takes the cached protocol and gives
    its lookups (`names`, `frame_id`, `cycle_time`, `decode`, ...) beside `encode`.

    Default `fast=False`: cantools for every frame (the reference the fast path is tested against).
    """

    def __init__(self, db: Any = None, schemes: dict[str, E2EScheme | None] | None = None, *,
                 dbc_schemes: bool = True, fast: bool = False) -> None:
        proto = db if isinstance(db, Protocol) else Protocol.of(db, schemes, dbc_schemes=dbc_schemes, fast=fast)
        super().__init__(proto)

    @property
    def db(self) -> Any:
        return self.protocol.db

    @property
    def names(self) -> list[str]:
        return self.protocol.names

    def message(self, name: str) -> Any:
        return self.protocol.message(name)

    def scheme(self, name: str) -> E2EScheme | None:
        return self.protocol.scheme(name)

    def cycle_time(self, name: str) -> float | None:
        return self.protocol.cycle_time(name)

    def frame_id(self, name: str) -> int:
        return self.protocol.frame_id(name)

    def name_of(self, frame_id: int, extended: bool = False) -> str | None:
        return self.protocol.name_of(frame_id, extended)

    def cyclic(self, sender: str | None = None) -> dict[str, float]:
        return self.protocol.cyclic(sender)

    def decode(self, frame: can.Message, decode_choices: bool = False) -> tuple[str, dict[str, Any]] | None:
        return self.protocol.decode(frame, decode_choices)

    def choice_name(self, name: str, signal: str, value: Any) -> str | None:
        return self.protocol.choice_name(name, signal, value)


class FrameStatus(str, Enum):
    """What a receiver made of one frame."""

    OK = "ok"
    UNKNOWN = "unknown"  # ID not in the DBC (counted, not an error)
    IGNORED = "ignored"  # in the DBC but not one this receiver listens to, or error/remote frame
    LENGTH = "length"  # wrong DLC
    CRC = "crc"  # CRC mismatch
    REPEAT = "repeat"  # alive counter did not advance
    SEQUENCE = "sequence"  # alive counter jumped further than allowed (or went back)
    DECODE = "decode"  # cantools could not decode the payload
    SYNC = "sync"  # counter good, but still resynchronising after a sequence error (AUTOSAR E2E SYNC)
    TIME = "time"  # the receive time stamp is not a finite number
    RANGE = "range"  # CRC good, but a signal's value is outside its DBC minimum..maximum (or NaN)


_OK, _IGNORED = FrameStatus.OK, FrameStatus.IGNORED


@dataclass(slots=True)
class MessageStats:
    """Counters for one message (or the total over all)."""

    received: int = 0
    accepted: int = 0
    length_errors: int = 0
    crc_errors: int = 0
    counter_repeats: int = 0
    sequence_errors: int = 0
    decode_errors: int = 0
    sync_frames: int = 0  # good frames held back while resynchronising after a sequence error
    time_errors: int = 0  # frames with a NaN/infinite receive time stamp
    range_errors: int = 0  # frames with a signal outside its DBC range (CRC good: the sender sent it)
    lost: int = 0  # frames missing inside accepted counter jumps
    invalidations: int = 0  # times the message became invalid (consecutive errors)
    consecutive_errors: int = 0

    @property
    def rejected(self) -> int:
        return (self.length_errors + self.crc_errors + self.counter_repeats + self.sequence_errors + self.decode_errors
                + self.sync_frames + self.time_errors + self.range_errors)


_COUNTED = [f.name for f in fields(MessageStats) if f.name != "consecutive_errors"]


@dataclass
class ReceiverStats:
    messages: dict[str, MessageStats]
    unknown: int = 0
    unknown_ids: Counter = field(default_factory=Counter)
    ignored: int = 0

    @property
    def total(self) -> MessageStats:
        t = MessageStats()
        for st in self.messages.values():
            for k in _COUNTED:
                setattr(t, k, getattr(t, k) + getattr(st, k))
        return t


class _RxState:
    __slots__ = ("last_time", "last_counter", "signals", "invalid", "good_streak", "corrupt", "stats", "sync", "timeout")

    def __init__(self) -> None:
        self.sync = 0  # good frames still to see before delivering again (after a sequence error)
        self.corrupt = 0  # frames dropped for length/CRC/decode since the last good one
        self.last_time: float | None = None
        self.last_counter: int | None = None
        self.signals: dict[str, float] | None = None
        self.invalid = False
        self.good_streak = 0  # good frames in a row while invalid
        self.stats = MessageStats()
        self.timeout: float | None = None  # the stale time (Receiver._timeout), here for the per-frame check


class Receiver:
    """Checks, counts and decodes received frames; keeps per message the latest values and validity.

    - A frame with a wrong length, a bad CRC, a counter that did not advance, a counter jump
      beyond the scheme's `max_delta_counter` (plus the number of corrupt frames dropped since
      the last good one), an undecodable payload, or a good CRC around a value outside its DBC
      minimum..maximum (or NaN; `received_range`) is dropped and counted.
    - After `max_consecutive_errors` rejected frames in a row the message is invalid until
      `recover_frames` good frames in a row arrive.
    - A message is stale when no good frame came for `stale_multiple` x its DBC cycle time
      (`timeouts` gives seconds per message instead, e.g. for event messages); a message never
      received is stale. Event messages without a timeout are never stale once received.
    - `names`: the messages this receiver listens to (default all); other DBC frames are only
      counted as ignored, never decoded.
    - After a sequence error the counter resynchronises to the new value, but (as AUTOSAR E2E's
      SyncCounter) the next `sync_frames` frames with a correctly advancing counter are only
      checked, not delivered (`FrameStatus.SYNC`); a repeat or jump meanwhile starts it again.
      So a stale frame arriving after a step back is never acted on.
    - A frame whose receive time `now` is NaN or infinite is rejected (`FrameStatus.TIME`):
      repeat and stale detection need a real time.
    """

    def __init__(
        self,
        codec: Protocol | Codec,
        max_consecutive_errors: int = 5,
        stale_multiple: float = 5.0,
        *,
        recover_frames: int = 1,
        sync_frames: int = 1,
        names: list[str] | None = None,
        timeouts: dict[str, float] | None = None,
    ) -> None:
        if max_consecutive_errors < 1:
            raise ValueError("max_consecutive_errors must be >= 1")
        protocol = codec if isinstance(codec, Protocol) else codec.protocol
        self.protocol = protocol
        self.codec = codec  # what it was built from (a Protocol, or a Codec of the former API)
        self._by_id = protocol._by_id
        self.max_consecutive_errors = max_consecutive_errors
        self.stale_multiple = stale_multiple
        self.recover_frames = max(1, recover_frames)
        if not (isinstance(sync_frames, int) and sync_frames >= 0):
            raise ValueError("sync_frames must be an integer >= 0")
        self.sync_frames = sync_frames
        wanted = protocol.names if names is None else list(names)
        for n in wanted:
            protocol.spec(n)
        self._state: dict[str, _RxState] = {n: _RxState() for n in wanted}
        self._timeout: dict[str, float | None] = {}
        for n in wanted:
            c = protocol.cycle_time(n)
            self._timeout[n] = stale_multiple * c if c else None
        for n, t in (timeouts or {}).items():
            protocol.spec(n)
            self._timeout[n] = t
        self.stats = ReceiverStats(messages={n: s.stats for n, s in self._state.items()})
        self._index()

    def _index(self) -> None:
        """(frame ID, extended) -> (message info, state) of the messages listened to."""
        infos = {n: self.protocol.spec(n) for n in self._state}
        for n, rx in self._state.items():
            rx.timeout = self._timeout[n]
        self._listened = {(i.frame_id, i.extended): (i, self._state[n]) for n, i in infos.items()}

    # -- per frame ------------------------------------------------------------------------
    def feed(self, frame: can.Message, now: float) -> Decoded | None:
        """Check and decode one frame received at `now`; None if it was rejected or not ours."""
        status, info, signals, counter = self._check(frame, now)
        return Decoded(info.name, signals, now, counter) if status is _OK else None

    def accept(self, frame: can.Message, now: float) -> dict[str, float] | None:
        """`feed` for callers that know the message already (by frame ID): its signals, or None."""
        r = self._check(frame, now)
        return r[2] if r[0] is _OK else None

    def take(self, frame: can.Message, now: float) -> tuple[str, dict[str, float]] | None:
        """`feed` without building a `Decoded`: (name, signals) of an accepted frame, else None."""
        r = self._check(frame, now)
        return (r[1].name, r[2]) if r[0] is _OK else None

    def check(self, frame: can.Message, now: float) -> tuple[FrameStatus, Decoded | None]:
        """Like `feed`, but says why; a rejected but decodable frame also gets its values."""
        status, info, signals, counter = self._check(frame, now)
        return status, (Decoded(info.name, signals, now, counter) if signals is not None else None)

    def _check(self, frame: can.Message, now: float) -> tuple:
        """(status, message info, signals or None, counter), as `_check_reference` gives it, the
        usual case taken short: a frame of a message listened to, a finite time, the right length,
        a generated checker, a matching CRC, a counter that moved on by 1 .. max_delta_counter (or
        a first or stale reference) and no resynchronisation under way. The payload's check is
        shared with the other receivers of the same payload (`MessageSpec.check_memo`);
        each receiver gets its own dict of the values. Anything else goes to the reference,
        before any state or count is touched here. Every frame of a run passes here (tested
        against the reference on random frame sequences: tests/test_receiver_fast_path.py)."""
        entry = self._listened.get((frame.arbitration_id, frame.is_extended_id))
        if entry is not None and now - now == 0.0 and not (frame.is_error_frame or frame.is_remote_frame):
            info, rx = entry
            data = frame.data
            fast = info.check_fast
            if fast is not None and not rx.sync and len(data) == info.length:
                memo = info.sent_memo
                if memo[0] == data:  # encoded in this process: its check came with it
                    result = memo[1]
                    info.check_memo = memo  # for the receivers after the sender's next frame
                else:
                    memo = info.check_memo
                    if memo[0] == data:
                        result = memo[1]
                    else:
                        result = fast(data)
                        if info.range_checked and result[2] and out_of_range(info.range_checked, result[0]):
                            return self._check_reference(frame, now)  # rejected there, and counted
                        info.check_memo = (bytes(data), result)
                signals, counter, crc_ok = result
                if crc_ok:
                    st = rx.stats
                    lost = 0
                    if counter is not None:
                        last = rx.last_counter
                        timeout = rx.timeout
                        if last is not None and (timeout is None or now - rx.last_time <= timeout):
                            delta = (counter - last) % info.counter_modulo
                            if not 0 < delta <= info.max_delta_counter:
                                return self._check_reference(frame, now)  # a repeat or a jump
                            lost = delta - 1 - rx.corrupt
                        rx.last_counter = counter
                    st.received += 1
                    if lost > 0:
                        st.lost += lost
                    signals = dict(signals)
                    # accepted (`_accept`)
                    rx.corrupt = 0
                    st.accepted += 1
                    st.consecutive_errors = 0
                    if rx.invalid:
                        rx.good_streak += 1
                        if rx.good_streak >= self.recover_frames:
                            rx.invalid = False
                    rx.last_time = now
                    rx.signals = signals
                    return _OK, info, signals, counter
        return self._check_reference(frame, now)

    def _check_reference(self, frame: can.Message, now: float) -> tuple:
        """(status, message info, signals or None, counter): the one implementation of the checks,
        in their order: which message it is, the time stamp, the payload (length, decode, CRC), the
        alive counter, then accepted. `_check` takes the usual case short and gives the rest here."""
        key = (frame.arbitration_id, frame.is_extended_id)  # (id, 1) and (id, True) are the same key
        entry = self._listened.get(key)
        if entry is None or frame.is_error_frame or frame.is_remote_frame:
            return self._not_taken(frame, key, entry)
        info, rx = entry
        st = rx.stats
        st.received += 1
        if now - now != 0.0:  # NaN or +-inf: no repeat or stale check could work on it
            st.time_errors += 1
            self._error(rx)
            return FrameStatus.TIME, info, None, None
        status, signals, counter = self._payload(frame.data, info, rx)
        if status is None and counter is not None:
            status = self._alive_counter(rx, info, counter, now)
        if status is not None:
            return status, info, signals, counter
        self._accept(rx, signals, now)
        return _OK, info, signals, counter

    def _not_taken(self, frame: can.Message, key: tuple, entry) -> tuple:
        """A frame this receiver does not check: an error or remote frame, or a message of the
        protocol it does not listen to (ignored), or an ID the protocol does not have (unknown)."""
        if entry is not None or self._by_id.get(key) is not None or frame.is_error_frame or frame.is_remote_frame:
            self.stats.ignored += 1
            return _IGNORED, None, None, None
        self.stats.unknown += 1
        self.stats.unknown_ids[(frame.arbitration_id, bool(frame.is_extended_id))] += 1
        return FrameStatus.UNKNOWN, None, None, None

    def _payload(self, data, info, rx: _RxState) -> tuple:
        """(failed status or None, signals or None, counter): the length, the decode and the CRC."""
        st = rx.stats
        if len(data) != info.length:
            st.length_errors += 1
            rx.corrupt += 1
            self._error(rx)
            return FrameStatus.LENGTH, None, None
        fast = info.check_fast
        if fast is not None:  # integer arithmetic only: cannot fail on a payload of the right length
            signals, counter, crc_ok = fast(data)
        else:
            data = bytes(data)
            try:
                signals = info.message.decode(data, decode_choices=False)
            except Exception:
                st.decode_errors += 1
                rx.corrupt += 1
                self._error(rx)
                return FrameStatus.DECODE, None, None
            counter = info.counter.get(data) if info.counter is not None else None
            crc_ok = info.crc is None or info.crc.get(data) == info.crc_layout.crc(data, counter or 0)
        if not crc_ok:
            st.crc_errors += 1
            rx.corrupt += 1
            self._error(rx)
            return FrameStatus.CRC, signals, counter
        if info.range_checked and out_of_range(info.range_checked, signals) is not None:
            st.range_errors += 1  # dropped as a corrupt frame: its counter value allowed for
            rx.corrupt += 1
            self._error(rx)
            return FrameStatus.RANGE, signals, counter
        return None, signals, counter

    def _alive_counter(self, rx: _RxState, info, counter: int, now: float):
        """REPEAT, SEQUENCE or SYNC (resynchronising), or None: the counter moved on as it should
        (frames lost before it counted)."""
        st = rx.stats
        last = rx.last_counter
        timeout = rx.timeout
        # not stale (while resynchronising, the reference counter holds whatever the time)
        if last is not None and (rx.sync or timeout is None or now - rx.last_time <= timeout):
            scheme = info.scheme
            delta = (counter - last) % scheme.counter_modulo
            if delta == 0:
                st.counter_repeats += 1
                if rx.sync:
                    rx.sync = self.sync_frames
                self._error(rx)
                return FrameStatus.REPEAT
            # frames dropped as corrupt consumed counter values too: allow for them
            if delta > scheme.max_delta_counter + rx.corrupt:
                st.sequence_errors += 1
                rx.last_counter = counter  # resynchronise (a restarted sender costs 1 + sync_frames frames)
                rx.sync = self.sync_frames
                self._error(rx)
                return FrameStatus.SEQUENCE
            gap = delta - 1 - rx.corrupt
            if gap > 0:
                st.lost += gap
        rx.last_counter = counter
        if rx.sync:
            rx.sync -= 1
            rx.corrupt = 0
            st.sync_frames += 1
            return FrameStatus.SYNC
        return None

    def _accept(self, rx: _RxState, signals, now: float) -> None:
        """A good frame: the message's error streak ends, its latest values and time are these."""
        st = rx.stats
        rx.corrupt = 0
        st.accepted += 1
        st.consecutive_errors = 0
        if rx.invalid:
            rx.good_streak += 1
            if rx.good_streak >= self.recover_frames:
                rx.invalid = False
        rx.last_time = now
        rx.signals = signals

    def _error(self, rx: _RxState) -> None:
        st = rx.stats
        st.consecutive_errors += 1
        rx.good_streak = 0
        if not rx.invalid and st.consecutive_errors >= self.max_consecutive_errors:
            rx.invalid = True
            st.invalidations += 1

    # -- what node code asks ----------------------------------------------------------------
    def _rx(self, name: str) -> _RxState:
        try:
            return self._state[name]
        except KeyError:
            raise CodecError(f"receiver does not listen to {name!r}") from None

    def _is_stale(self, name: str, rx: _RxState, now: float) -> bool:
        if rx.last_time is None:
            return True
        t = self._timeout[name]
        return t is not None and now - rx.last_time > t

    def timeout(self, name: str) -> float | None:
        """The stale time of a message, s (`stale_multiple` x its cycle time, or as given in
        `timeouts`); None: never stale once received."""
        self._rx(name)
        return self._timeout[name]

    def is_stale(self, name: str, now: float) -> bool:
        """No good frame for the stale time (or never)."""
        rx = self._state.get(name)
        return self._is_stale(name, rx if rx is not None else self._rx(name), now)

    def is_valid(self, name: str, now: float) -> bool:
        """Received, not stale, and not invalidated by consecutive errors."""
        rx = self._state.get(name)
        if rx is None:
            rx = self._rx(name)  # the one-line error
        if rx.signals is None or rx.invalid:
            return False
        # `_is_stale` inline (asked for every input of every step): a message with values has a
        # last time; rx.timeout is this message's stale time (`_index`)
        t = rx.timeout
        return t is None or not now - rx.last_time > t

    def latest(self, name: str) -> dict[str, float] | None:
        """The values of the last accepted frame (even if stale now), None if none yet."""
        return self._rx(name).signals

    def last_time(self, name: str) -> float | None:
        return self._rx(name).last_time

    def reset(self) -> None:
        """Forget every value, reference counter and counter (a new run)."""
        for n in self._state:
            self._state[n] = _RxState()
        self.stats = ReceiverStats(messages={n: s.stats for n, s in self._state.items()})
        self._index()
