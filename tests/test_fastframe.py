"""The compiled checked encoder (hil/protocol/_fastframe.c) against the generated Python one it
stands for (`hil.protocol.fastcodec.encoder(info, checked=True, compiled=False)`): for every
message of the shipped DBCs, under the DBCs' E2E schemes and under variant schemes (CRC-8 with
the data ID before and after, over part of the payload, last byte first, with the CRC sharing
a byte; CRC-16), on random, tied, bound, out-of-range and ill-typed values and counters, the
same result: the same payload bytes, the same values of the same types in the same order
(-0.0 told from 0.0), the same counter, or the same None or exception."""

from __future__ import annotations

import math
import os
import random
import subprocess
import sys

import numpy as np
import pytest

import dbc
from hil.protocol import fastcodec
from hil.protocol.codec import Protocol
from hil.protocol.e2e import E2EScheme, crc16_ccitt

pytestmark = pytest.mark.skipif(not fastcodec._use_compiled(), reason="hil/protocol/_fastframe.c not built")

DBCS = [None, str(dbc.dbc_path(dbc.FD_DBC))] + sorted(
    str(p) for p in (dbc.dbc_path().parent / "profiles").glob("*.dbc"))


def _variant_schemes(db) -> list[dict]:
    """Per variant, a scheme for every message with a spare unsigned counter-sized and CRC-sized
    signal pair: the last two integer identity signals of 4+ and 8+ bits."""
    variants = [
        dict(crc_poly=0x1D, crc_init=0xFF, crc_xor_out=0xFF, data_id=0x1234, data_id_mode="both",
             data_id_position="before"),
        dict(crc_poly=0x2F, crc_init=0x00, crc_xor_out=0x00, data_id=0x3A, data_id_mode="low",
             data_id_position="after"),
        dict(crc_poly=0x07, crc_init=0x00, crc_xor_out=0x55, data_id_mode="none", crc_range=(1, 6)),
        dict(crc_poly=0x1D, crc_init=0xFF, crc_xor_out=0x00, data_id=0x77, crc_byte_order="reverse"),
        dict(checksum=crc16_ccitt, data_id=0x0101, data_id_mode="both", data_id_position="after"),
        dict(checksum=crc16_ccitt, data_id=0x0202, data_id_mode="both", data_id_position="before"),
    ]
    out = []
    for v in variants:
        schemes = {}
        for m in db.messages:
            plain = [s for s in m.signals if not s.is_signed and s.scale == 1 and s.offset == 0
                     and s.byte_order == "little_endian" and not s.is_float]
            crc = next((s for s in reversed(plain) if s.length >= (16 if v.get("checksum") else 8)), None)
            cnt = next((s for s in plain if s is not crc and 4 <= s.length <= 8), None)
            if crc is not None and cnt is not None:
                schemes[m.name] = E2EScheme(counter_signal=cnt.name, crc_signal=crc.name,
                                            counter_modulo=1 << min(cnt.length, 4), **v)
        out.append(schemes)
    return out


def _protocols():
    for path in DBCS:
        base = Protocol(path)
        yield path, base
        for i, schemes in enumerate(_variant_schemes(base.db)):
            if schemes:
                yield f"{path} variant {i}", Protocol(base.db, schemes)


def _value_cases(rnd: random.Random, info, s) -> list:
    lo, hi = info.limits[s.name]
    scale = s.scale
    off = s.offset
    k = rnd.randint(0, max(0, int((hi - lo) / abs(scale))))
    on_grid = lo + k * abs(scale)
    tie = off + (round((on_grid - off) / scale) + 0.5) * scale  # half a quantum: round() ties to even
    cases = [rnd.uniform(lo, hi), on_grid, tie, lo, hi, -0.0, 0.0, int(min(max(0, lo), hi)),
             np.float64(rnd.uniform(lo, hi))]
    return cases


BAD = [math.nan, math.inf, -math.inf, True, "x", None, 2**80, -(2**60), 1e300, np.int64(3), 1 + 0j]


def _same(a, b) -> bool:
    """Equal results: the same frame and values (types, order, -0.0) or the same None or exception."""
    if not (isinstance(a, tuple) and isinstance(b, tuple) and type(a[0]) is bytes and type(b[0]) is bytes):
        return a == b
    (da, (va, ca, ta)), (db_, (vb, cb, tb)) = a, b
    if type(da) is not bytes or da != db_ or ta is not True or tb is not True:
        return False
    if type(ca) is not type(cb) or ca != cb or list(va) != list(vb):
        return False
    return all(type(va[k]) is type(vb[k]) and repr(va[k]) == repr(vb[k]) for k in vb)


def _call(f, values, counter):
    try:
        return f(values, counter)
    except Exception as exc:  # noqa: BLE001  (the same exception on both sides)
        return ("raised", type(exc))


def test_compiled_checked_encoder_equals_the_generated_one():
    rnd = random.Random(2026)
    messages = compared = 0
    for label, proto in _protocols():
        for name in proto.names:
            info = proto.spec(name)
            gen = fastcodec.encoder(info, checked=True, compiled=False)
            if gen is None:
                continue
            comp = fastcodec.compiled_encoder(info, gen)
            if comp is gen:
                assert fastcodec._frame_spec(info) is None, (label, name)
                continue
            messages += 1
            scheme = info.scheme
            skip = {scheme.counter_signal, scheme.crc_signal} if scheme else set()
            given = [s for s in info.message.signals if s.name not in skip]
            modulo = scheme.counter_modulo if info.counter is not None else 1
            for trial in range(120):
                values = {s.name: rnd.choice(_value_cases(rnd, info, s)) for s in given}
                if given and trial % 4 == 3:  # one value ill-typed, out of range or not finite
                    s = rnd.choice(given)
                    lo, hi = info.limits[s.name]
                    values[s.name] = rnd.choice(BAD + [hi + abs(s.scale), lo - abs(s.scale)])
                counter = rnd.choice([rnd.randrange(modulo), -1, modulo + 3, 2**70]) if trial % 7 == 0 \
                    else rnd.randrange(modulo)
                a, b = _call(comp, values, counter), _call(gen, values, counter)
                assert _same(a, b), (label, name, values, counter, a, b)
                compared += 1
            # the dict itself, not its signals: missing, extra, not a dict
            if given:
                full = {s.name: _value_cases(rnd, info, s)[1] for s in given}
                part = dict(list(full.items())[:-1])
                for values in (part, {**full, "Extra": 1.0}, list(full.items()), None):
                    assert _call(comp, values, 0) == _call(gen, values, 0), (label, name, values)
    assert messages > 100  # every shipped message and the variants
    assert compared > messages * 100


def test_shipped_protocols_encode_compiled():
    """Every message of our two DBCs under their own schemes gets the compiled encoder (a
    message it did not take would keep the Python cost silently)."""
    for path in (None, str(dbc.dbc_path(dbc.FD_DBC))):
        proto = Protocol(path)
        for name in proto.names:
            info = proto.spec(name)
            assert type(info.encode_checked).__name__ == "builtin_function_or_method", name


def test_pure_python_switch_keeps_the_generated_encoder():
    code = ("from hil.protocol.codec import Protocol; f = Protocol().spec('INV_FL_CMD').encode_checked; "
            "print(type(f).__name__)")
    env = dict(os.environ, YRIC_PURE_PYTHON="1")
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "function"
