"""The fast decoder of `Codec(fast=True)` returns exactly what cantools' decode returns."""

import random

from hil.codec import Codec, Receiver


def test_fast_unpack_equals_cantools_on_random_payloads():
    codec = Codec(fast=True)
    rnd = random.Random(7)
    checked = 0
    for name in codec.names:
        info = codec._info(name)
        assert info.check_fast is not None, f"{name}: no fast decoder"
        for _ in range(500):
            data = bytes(rnd.randrange(256) for _ in range(info.length))
            expect = info.message.decode(data, decode_choices=False)
            got = info.check_fast(data)[0]
            assert got == expect
            assert all(type(got[k]) is type(expect[k]) for k in expect)
            checked += 1
    assert checked == 500 * len(codec.names)


def test_fast_and_cantools_receivers_agree_on_a_frame_stream():
    slow, fast = Codec(), Codec(fast=True)
    rx_slow, rx_fast = Receiver(Codec()), Receiver(Codec(fast=True))
    rnd = random.Random(3)
    for i in range(300):
        name = rnd.choice(list(slow.cyclic()))
        scheme = slow.scheme(name)
        skip = {scheme.counter_signal, scheme.crc_signal} if scheme else set()
        sig = {}
        for s in slow.message(name).signals:
            if s.name in skip:
                continue
            lo, hi = s.minimum or 0, s.maximum or 0
            sig[s.name] = round(rnd.uniform(lo, hi) / s.scale) * s.scale if s.scale else lo
            sig[s.name] = min(max(sig[s.name], lo), hi)
        a, b = slow.encode(name, sig, clamp=True), fast.encode(name, sig, clamp=True)
        assert bytes(a.data) == bytes(b.data)
        if i % 17 == 0:  # a corrupted copy: both must reject it
            a.data[-1] ^= 0x10
            b.data[-1] ^= 0x10
        da, db = rx_slow.feed(a, i * 1e-3), rx_fast.feed(b, i * 1e-3)
        assert (da is None) == (db is None)
        if da is not None:
            assert da.signals == db.signals
    assert rx_slow.stats.total.rejected == rx_fast.stats.total.rejected > 0
