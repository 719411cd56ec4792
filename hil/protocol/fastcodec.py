"""Per-message encode and check functions, generated once from the DBC, for `Codec(fast=True)`.

A lockstep run sends and checks about 45 frames per 2 ms step, so the per-frame cost of the
codec decides how far beyond real time a run gets (measured in `hil perf`). cantools' generic
encoder and even a loop over a signal table spend most of their time on Python overhead per
signal. Here each message gets a straight-line function (written out from its layout when the
codec is built, then compiled), with the message's constants bound by name:

- `encoder(info)` gives `encode(values, counter) -> bytes | None`: the payload with the counter
  and the CRC filled, or None whenever anything is unusual (a signal missing or extra, a value
  outside its DBC range or not a plain number, a choice name, NaN); the codec then takes its
  general path, which clamps, raises the proper `CodecError` or encodes choice names. So the
  generated code only ever produces frames the general path would produce byte for byte (tested
  for every message).
- `checker(info)` gives `check(data) -> (signals, counter, crc_ok)`: physical values exactly as
  cantools' `decode(..., decode_choices=False)` returns them (the same scale and offset objects,
  so the same floats and ints), the alive counter, and whether the CRC matches.

Only for messages of little-endian integer signals (all of ours), where the layout is a plain
integer: other messages keep the general path. The CRC is the table CRC-8 of `hil.protocol.e2e` unrolled
over the covered bytes of the message's `CrcLayout`, a fixed data ID folded into the initial
value; a `crc16_ccitt` checksum (the CAN FD protocol's) is its table step unrolled the same way;
other schemes call the layout's own CRC. Both functions take a `hil.protocol.codec.MessageSpec`.
"""

from __future__ import annotations

import os
from functools import lru_cache
from typing import Any, Callable

from cantools.database.conversion import IdentityConversion, LinearConversion, LinearIntegerConversion

from hil.protocol.e2e import _table16, crc16_ccitt, crc8_register, crc8_table


def _inner(conv: Any) -> Any:
    """The numeric conversion under a value table (cantools wraps it)."""
    return getattr(conv, "_conversion", conv)


def _usable(message: Any) -> bool:
    if message.is_container or message.is_multiplexed() or message.length > 64:
        return False
    for s in message.signals:
        if s.byte_order != "little_endian" or s.is_float or s.length > 64:
            return False
        if type(_inner(s.conversion)) not in (IdentityConversion, LinearConversion, LinearIntegerConversion):
            return False
    return True


def _zero(x: Any) -> bool:
    """An offset that is exactly zero (int 0 or 0.0, not -0.0: x + -0.0 keeps a -0.0 that x + 0.0 would not)."""
    return type(x) in (int, float) and x == 0 and str(x)[0] != "-"


def _crc_lines(info: Any, ns: dict) -> list[str]:
    """Statements computing `crc` from payload `d` (CRC bits zero or ignored) and `counter`.

    Derived from `hil.protocol.e2e`: the table is `crc8_table(poly)`, the covered bytes and masks are the
    message's `CrcLayout`, a fixed data ID before the payload is folded in by `crc8_register`;
    the unrolled statements are the table step of `crc8_register`, byte by byte. Any other
    scheme (reflected CRC, vendor checksum) calls the layout's own `crc`.
    """
    scheme = info.scheme
    layout = info.crc_layout
    if scheme.checksum is crc16_ccitt:
        return _crc16_lines(layout, scheme, ns)
    if not scheme.table_driven:
        ns["CRC_OF"] = layout.crc
        return ["crc = CRC_OF(bytes(d), counter)"]  # a vendor checksum gets bytes, as on the general path
    ns["T"] = crc8_table(scheme.crc_poly & 0xFF)
    before = scheme.data_id_position == "before"
    did = layout.static_did
    lines = []
    if did is not None:
        c0 = crc8_register(did if before else b"", scheme.crc_poly, scheme.crc_init)
        lines.append(f"c = {c0}")
    else:
        ns["DID"] = scheme.data_id_bytes
        lines.append(f"c = {scheme.crc_init & 0xFF}")
        if before:
            lines.append("for b in DID(counter): c = T[c ^ b]")
    for i in layout.covered:
        m = layout.zero_masks.get(i)
        lines.append(f"c = T[c ^ d[{i}]]" if m is None else f"c = T[c ^ (d[{i}] & {m})]")
    if did is not None and not before:
        for b in did:
            lines.append(f"c = T[c ^ {b}]")
    elif did is None and not before:
        lines.append("for b in DID(counter): c = T[c ^ b]")
    lines.append(f"crc = c ^ {scheme.crc_xor_out & 0xFF}")
    return lines


def _crc16_lines(layout: Any, scheme: Any, ns: dict) -> list[str]:
    """Statements computing `crc` for a scheme whose checksum is `hil.protocol.e2e.crc16_ccitt`
    (the CAN FD protocol's, AUTOSAR E2E Profile 5 style): the table step of `crc16_ccitt`
    (init 0xFFFF, no final XOR) over exactly the bytes `CrcLayout.covered_bytes` gives, in its
    order (covered bytes masked where the CRC shares them, the data ID before or after), unrolled;
    a fixed leading data ID folded into the initial value."""
    ns["T16"] = _table16(0x1021)
    step = "c = ((c << 8) & 0xFFFF) ^ T16[((c >> 8) ^ {}) & 0xFF]"
    before = scheme.data_id_position == "before"
    did = layout.static_did
    lines = []
    if did is not None and before:
        c0 = 0xFFFF
        for b in did:
            c0 = ((c0 << 8) & 0xFFFF) ^ _table16(0x1021)[((c0 >> 8) ^ b) & 0xFF]
        lines.append(f"c = {c0}")
    else:
        lines.append("c = 65535")
        if did is None and before:
            ns["DID"] = scheme.data_id_bytes
            lines.append("for b in DID(counter): " + step.format("b"))
    for i in layout.covered:
        m = layout.zero_masks.get(i)
        lines.append(step.format(f"d[{i}]" if m is None else f"(d[{i}] & {m})"))
    if not before:
        if did is not None:
            lines += [step.format(b) for b in did]
        else:
            ns["DID"] = scheme.data_id_bytes
            lines.append("for b in DID(counter): " + step.format("b"))
    lines.append("crc = c")
    return lines


@lru_cache(maxsize=1024)
def _code(src: str, name: str) -> Any:
    return compile(src, f"<hil.protocol.fastcodec {name}>", "exec")  # every node's codec has the same layouts


def _compile(src: str, ns: dict, name: str) -> Callable:
    exec(_code(src, name), ns)
    return ns[name]


def encoder(info: Any, checked: bool = False, compiled: bool = True) -> Callable[[dict, int], Any] | None:
    """The generated encoder of one message (`hil.protocol.codec.MessageSpec`), None if the layout is not plain.

    `checked=True`: the function returns (payload, what `checker(info)` gives for that payload)
    instead of the payload: the receive check of a frame this process encoded, worked out from
    the raw values it put in (the same raw integers the check would read back, the same scale
    and offset arithmetic, the CRC it computed), without reading the bytes back. None if the
    counter or CRC signal is not a plain unsigned integer. With `checked=True` and `compiled`
    (the default), the compiled form of that function where there is one (`compiled_encoder`).
    """
    msg = info.message
    if not _usable(msg):
        return None
    scheme = info.scheme
    special = {scheme.counter_signal, scheme.crc_signal} if scheme is not None else set()
    if checked:
        for s in msg.signals:
            if s.name in special and (s.is_signed or type(_inner(s.conversion)) is not IdentityConversion):
                return None
    given = [s for s in msg.signals if s.name not in special]
    ns: dict[str, Any] = {"KEYS": frozenset(s.name for s in given)}
    rname: dict[str, str] = {}  # signal name -> the variable holding its raw value (checked: one per signal)
    body = ["if values.keys() != KEYS: return None", "try:"] + _pack_lines(info, given, checked, ns, rname)
    if not given:
        body.append("    v = 0")
    body.append("except (TypeError, ValueError, OverflowError, ZeroDivisionError):")
    body.append("    return None")
    if info.counter is not None:
        body.append(f"v |= (counter & {info.counter.mask}) << {info.counter.shift}")
    crc = _crc_lines(info, ns) if info.crc is not None else None
    body.append(f"d = v.to_bytes({info.length}, 'little')")
    if crc is not None:
        body += crc
        body.append(f"d = (v | ((crc & {info.crc.mask}) << {info.crc.shift})).to_bytes({info.length}, 'little')")
    if not checked:
        body.append("return d")
        src = "def encode(values, counter):\n" + "".join(f"    {line}\n" for line in body)
        return _compile(src, ns, "encode")
    # what the generated check reads back: every signal in the message's order, the counter, CRC good
    if info.counter is not None:
        rname[scheme.counter_signal] = f"(counter & {info.counter.mask})"
    if info.crc is not None:
        rname[scheme.crc_signal] = f"(crc & {info.crc.mask})"
    items = [f"{s.name!r}: {_physical(s, rname[s.name], j, ns, 'D')}" for j, s in enumerate(msg.signals)]
    counter = f"(counter & {info.counter.mask})" if info.counter is not None else "None"
    body.append("return d, ({" + ", ".join(items) + f"}}, {counter}, True)")
    src = "def encode(values, counter):\n" + "".join(f"    {line}\n" for line in body)
    generated = _compile(src, ns, "encode")
    return compiled_encoder(info, generated) if compiled else generated


# -- the checked encoder compiled (hil/protocol/_fastframe.c) -----------------------------------
try:
    from hil.protocol import _fastframe
except ImportError:  # not built (no C compiler at install): the generated functions alone
    _fastframe = None
if _fastframe is not None:
    import hashlib
    import warnings
    from pathlib import Path

    _src = Path(__file__).with_name("_fastframe.c")
    if _src.is_file() and hashlib.sha256(_src.read_bytes()).hexdigest() != getattr(_fastframe, "source_sha256", ""):
        warnings.warn("hil/protocol/_fastframe.c changed since its extension was built: frames are encoded by the "
                      "generated Python functions (rebuild: pip install -e .)", RuntimeWarning, stacklevel=1)
        _fastframe = None


def _use_compiled() -> bool:
    return _fastframe is not None and os.environ.get("YRIC_PURE_PYTHON") != "1"


def _frame_spec(info: Any) -> tuple | None:
    """What `_fastframe.encoder` needs of a message, worked out as `encoder(info, checked=True)`
    and `_crc_lines` work it out (the same limits, raw ranges, constants and CRC steps), or None
    where the compiled encoder does not take the message (then the generated one is used
    alone): a data ID that depends on the counter, a vendor checksum, a signal wider than 52
    bits, a constant that is not a plain int or float or an int beyond 2^53, an empty payload or
    more than 64 signals."""
    msg, scheme = info.message, info.scheme
    if not 1 <= info.length <= 64 or len(msg.signals) > 64:
        return None
    roles = {}
    if scheme is not None:
        if scheme.counter_signal is not None:
            roles[scheme.counter_signal] = 1
        if scheme.crc_signal is not None:
            roles[scheme.crc_signal] = 2
    sigs = []
    for s in msg.signals:
        conv = _inner(s.conversion)
        kind = {IdentityConversion: 0, LinearConversion: 1, LinearIntegerConversion: 2}[type(conv)]
        role = roles.get(s.name, 0)
        sc, of = (1, 0) if kind == 0 else (conv.scale, conv.offset)
        if role:
            lo = hi = 0
            raw_lo, raw_hi = 0, 0
        else:
            lo, hi = info.limits[s.name]
            raw_lo, raw_hi = info.raw_range(s)
        for c in (lo, hi, sc, of):
            if type(c) not in (int, float) or (type(c) is int and abs(c) > 2**53):
                return None
        if s.length > 52:
            return None
        enc_of = int(kind == 1 and not _zero(of))  # `_pack_lines` leaves a zero offset out
        phys_of = int(not (_zero(of) and sc > 0))  # `_physical` likewise
        sigs.append((s.name, role, s.start, s.length, int(s.is_signed), kind, lo, hi, raw_lo, raw_hi, sc, of,
                     enc_of, phys_of))
    counter = (info.counter.mask, info.counter.shift) if info.counter is not None else None
    crc = None
    if info.crc is not None:
        layout = info.crc_layout
        before = scheme.data_id_position == "before"
        did = layout.static_did
        if did is None:
            return None  # the data ID of each counter value: the generated function's DID(counter)
        covered = tuple((i, layout.zero_masks.get(i, 0xFF)) for i in layout.covered)
        after = () if before else tuple(did)
        if scheme.checksum is crc16_ccitt:
            table = _table16(0x1021)
            c0 = 0xFFFF
            for b in (did if before else b""):
                c0 = ((c0 << 8) & 0xFFFF) ^ table[((c0 >> 8) ^ b) & 0xFF]
            crc = (16, c0, 0, info.crc.mask, info.crc.shift, covered, after, table)
        elif scheme.table_driven:
            c0 = crc8_register(did if before else b"", scheme.crc_poly, scheme.crc_init)
            crc = (8, c0, scheme.crc_xor_out & 0xFF, info.crc.mask, info.crc.shift, covered, after,
                   crc8_table(scheme.crc_poly & 0xFF))
        else:
            return None
    return (info.length, tuple(sigs), counter, crc)


def compiled_encoder(info: Any, generated: Callable) -> Callable:
    """The compiled form of the generated checked encoder `generated` of `info` (which it calls
    for every case it does not take itself), or `generated` where there is none: the extension
    not built, `YRIC_PURE_PYTHON=1`, or a message it does not take (`_frame_spec`)."""
    if not _use_compiled():
        return generated
    spec = _frame_spec(info)
    if spec is None:
        return generated
    return _fastframe.encoder(spec, generated)


def _pack_lines(info: Any, given: list, checked: bool, ns: dict, rname: dict) -> list[str]:
    """The encoder's statements packing each given signal's raw value into `v` (inside its `try:`),
    with the range checks that send anything unusual to the general path."""
    body: list[str] = []
    for j, s in enumerate(given):
        conv = _inner(s.conversion)
        # representable and inside the DBC range: the general path would neither clamp nor refuse
        lo, hi = info.limits[s.name]
        raw_lo, raw_hi = info.raw_range(s)
        ns[f"LO{j}"], ns[f"HI{j}"] = lo, hi
        r = rname[s.name] = f"r{j}" if checked else "r"
        body.append(f"    x = values[{s.name!r}]")
        body.append(f"    if not LO{j} <= x <= HI{j}: return None")  # NaN and non-numbers fail here
        if type(conv) is IdentityConversion:
            body.append(f"    {r} = round(x)")
        elif type(conv) is LinearConversion:
            ns[f"OF{j}"], ns[f"SC{j}"] = conv.offset, conv.scale
            # x - 0 is x, bit for bit (-0.0 too), so a zero offset is left out
            body.append(f"    {r} = round(x / SC{j})" if _zero(conv.offset) else f"    {r} = round((x - OF{j}) / SC{j})")
        else:  # LinearIntegerConversion: cantools' own exact integer arithmetic
            ns[f"RAW{j}"] = conv.numeric_scaled_to_raw
            body.append(f"    {r} = RAW{j}(x)")
        body.append(f"    if not {raw_lo} <= {r} <= {raw_hi}: return None")
        # an unsigned raw value checked to 0 .. 2^length - 1 needs no mask
        bits = f"{r} << {s.start}" if s.start else r
        if s.is_signed:
            bits = f"({r} & {(1 << s.length) - 1}) << {s.start}" if s.start else f"({r} & {(1 << s.length) - 1})"
        body.append(f"    v |= {bits}" if j else f"    v = {bits}")
    return body


def _physical(s: Any, raw: str, j: int, ns: dict, prefix: str = "") -> str:
    """The expression of signal `s`'s physical value from its raw integer `raw`, as cantools'
    decode computes it (the constants bound in `ns` as {prefix}SC{j} / {prefix}OF{j})."""
    conv = _inner(s.conversion)
    if type(conv) is IdentityConversion:
        return raw
    sc, of = f"{prefix}SC{j}", f"{prefix}OF{j}"
    ns[sc], ns[of] = conv.scale, conv.offset
    # raw * SC + 0 is raw * SC bit for bit when raw * SC cannot be -0.0 (a positive scale)
    if _zero(conv.offset) and conv.scale > 0:
        return f"{raw} * {sc}"
    return f"{raw} * {sc} + {of}"


def _value_lines(message: Any, ns: dict) -> list[str]:
    items = []
    lines = []
    for j, s in enumerate(message.signals):
        mask = (1 << s.length) - 1
        raw = f"((v >> {s.start}) & {mask})" if s.start else f"(v & {mask})"
        if s.is_signed:
            lines.append(f"r{j} = {raw}")
            lines.append(f"if r{j} & {1 << (s.length - 1)}: r{j} -= {1 << s.length}")
            raw = f"r{j}"
        expr = _physical(s, raw, j, ns)
        items.append(f"{s.name!r}: {expr}")
    lines.append("out = {" + ", ".join(items) + "}")
    return lines


def checker(info: Any) -> Callable[[bytes], tuple] | None:
    """The generated receive check: (signals, counter or None, CRC matches or no CRC)."""
    msg = info.message
    if not _usable(msg):
        return None
    ns: dict[str, Any] = {}
    body = ["v = int.from_bytes(d, 'little')"] + _value_lines(msg, ns)
    counter = "None"
    if info.counter is not None:
        body.append(f"counter = (v >> {info.counter.shift}) & {info.counter.mask}")
        counter = "counter"
    if info.crc is not None:
        if info.counter is None:
            body.append("counter = 0")
        body += _crc_lines(info, ns)
        body.append(f"return out, {counter}, ((v >> {info.crc.shift}) & {info.crc.mask}) == crc")
    else:
        body.append(f"return out, {counter}, True")
    src = "def check(d):\n" + "".join(f"    {line}\n" for line in body)
    return _compile(src, ns, "check")
