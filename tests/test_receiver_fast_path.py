"""`Receiver._check` (the usual case taken short, the payload's check shared between the receivers
of one payload) against `Receiver._check_reference` (the checks one by one): on random frame
streams with repeats, jumps, step backs, corrupt bytes, wrong lengths, error frames, stale gaps and
non-finite times, every frame gets the same status, values and counter, and every count and state
ends the same."""

from __future__ import annotations

import math

import can
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from hil.protocol.codec import FrameStatus, Protocol, Receiver
from hil.ports import yric

PROTO = Protocol.of()  # the shipped protocol with the generated checkers (as every run)
STATUS = "INV_FL_STATUS"


def _status(k: int) -> dict:
    return {"InvState": "ENABLED", "TorqueLimited": k % 2, "TorqueAct": float(k % 200) - 100.0,
            "MotorSpeed": 3.0 * (k % 50), "FaultWatchdog": 0, "FaultOverSpeed": 0, "FaultOverCurrent": 0,
            "FaultOverTemp": 0}


def _frames(n: int) -> list[can.Message]:
    from hil.protocol.codec import Encoder

    enc = Encoder(PROTO)
    return [enc.encode(STATUS, _status(k)) for k in range(n)]


FRAMES = _frames(64)


def _sync_frames(n: int) -> list[can.Message]:
    from hil.protocol.codec import Encoder

    enc = Encoder(PROTO)
    return [enc.encode(yric.SYNC, yric.sync_signals(k, 0.002 * k)) for k in range(n)]


SYNC_FRAMES = _sync_frames(8)  # no E2E: the path without a counter

OPS = st.lists(st.tuples(st.sampled_from(["next", "next", "next", "repeat", "skip", "back", "corrupt", "short",
                                          "error", "unknown", "nan", "stale", "sync"]),
                         st.integers(0, 7)), min_size=1, max_size=80)


def _stream(ops):
    """(frame, time) pairs; the frame objects are shared by both receivers, as on a `local` bus
    (and the corrupt copies often have a payload checked before: the memo's hits and misses)."""
    out = []
    k, t = 0, 0.0
    for op, arg in ops:
        t += 0.002
        if op == "next":
            k += 1
        elif op == "skip":
            k += 1 + arg
        elif op == "back":
            k = max(0, k - 1 - arg)
        elif op == "stale":
            t += 0.05 * (1 + arg)  # beyond 5 x the 10 ms cycle for arg >= 0
            k += 1
        k %= len(FRAMES)
        f = FRAMES[k]
        now = t
        if op == "corrupt":
            data = bytearray(f.data)
            data[arg % len(data)] ^= 1 << (arg % 8)
            f = can.Message(timestamp=f.timestamp, arbitration_id=f.arbitration_id, is_extended_id=False,
                            data=data)
        elif op == "short":
            f = can.Message(arbitration_id=f.arbitration_id, is_extended_id=False, data=bytes(f.data[:arg % 8]))
        elif op == "error":
            f = can.Message(arbitration_id=f.arbitration_id, is_extended_id=False, is_error_frame=True,
                            data=bytes(f.data))
        elif op == "unknown":
            f = can.Message(arbitration_id=0x7F0, is_extended_id=False, data=bytes(8))
        elif op == "nan":
            now = math.nan if arg % 2 else math.inf
        elif op == "sync":
            f = SYNC_FRAMES[arg]
        out.append((f, now))
    return out


def _state(rx: Receiver) -> dict:
    return {n: (s.last_time, s.last_counter, s.signals, s.invalid, s.good_streak, s.corrupt, s.sync,
                {k: getattr(s.stats, k) for k in s.stats.__dataclass_fields__})
            for n, s in rx._state.items()}


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(OPS, st.integers(0, 2), st.integers(1, 3))
def test_fast_check_equals_the_reference(ops, sync_frames, recover):
    kw = dict(names=[STATUS, yric.SYNC], sync_frames=sync_frames, recover_frames=recover, max_consecutive_errors=2)
    fast = Receiver(PROTO, **kw)
    ref = Receiver(PROTO, **kw)
    ref._check = ref._check_reference
    for frame, now in _stream(ops):
        a = fast._check(frame, now)
        b = ref._check(frame, now)
        assert (a[0], a[1] and a[1].name, a[2], a[3]) == (b[0], b[1] and b[1].name, b[2], b[3])
    assert _state(fast) == _state(ref)
    assert (fast.stats.unknown, fast.stats.ignored, dict(fast.stats.unknown_ids)) == (
        ref.stats.unknown, ref.stats.ignored, dict(ref.stats.unknown_ids))


def test_receivers_of_one_frame_get_their_own_values():
    """The second receiver of a payload takes the first one's check, but a dict of its own:
    what one node does to its values cannot reach another's."""
    a, b = Receiver(PROTO, names=[STATUS]), Receiver(PROTO, names=[STATUS])
    f = FRAMES[3]
    sa = a.accept(f, 0.0)
    sb = b.accept(f, 0.0)
    assert sa == sb and sa is not sb
    assert PROTO.spec(STATUS).check_memo[0] == f.data
    sa["TorqueAct"] = 1e9
    assert b.latest(STATUS)["TorqueAct"] == sb["TorqueAct"] != 1e9
    # the memo is by value: a frame changed in place after a check is checked on its new bytes
    g = can.Message(arbitration_id=f.arbitration_id, is_extended_id=False, data=bytes(f.data))
    c = Receiver(PROTO, names=[STATUS])
    assert c.accept(g, 0.0) == sb
    g.data[3] ^= 0x01
    assert Receiver(PROTO, names=[STATUS]).check(g, 0.0)[0] is FrameStatus.CRC


def test_a_corrupt_copy_is_not_taken_for_the_frame_it_was_copied_from():
    """A fault injector's copy (a new frame object) is checked on its own bytes: CRC error."""
    rx = Receiver(PROTO, names=[STATUS])
    assert rx.accept(FRAMES[0], 0.0) is not None
    data = bytearray(FRAMES[1].data)
    data[2] ^= 0x10
    bad = can.Message(arbitration_id=FRAMES[1].arbitration_id, is_extended_id=False, data=data)
    assert rx.check(bad, 0.002)[0] is FrameStatus.CRC
    assert rx.accept(FRAMES[1], 0.004) is not None


# -- the cases where the inlined accept could part from `_accept`, one by one ------------------
# The property test above draws them at random; these are each set up so that the fast path is
# really tried (a counter reference, no resynchronisation), and held against two references: the
# checks one by one on the generated checker, and on cantools' decode (a protocol without the
# generated functions). Cases it does not draw: a DLC longer than the message, a payload with a
# valid CRC but a signal outside its DBC range, a counter jump with a valid CRC (exactly
# max_delta_counter, one more, one more after a corrupt frame), a stale reference, the message's
# ID as an extended ID, a remote request.
SLOW = Protocol(fast=False)


def _payload(k: int, counter: int, **raw) -> bytes:
    """INV_FL_STATUS number k with `counter`, raw signal values forced (`raw`), and a valid CRC."""
    info = PROTO.spec(STATUS)
    data = bytes(FRAMES[k % len(FRAMES)].data)
    for name, value in raw.items():
        from hil.protocol.codec import BitField

        data = BitField(info.message.get_signal_by_name(name), info.length).put(data, value)
    data = info.counter.put(data, counter)
    return info.crc.put(data, info.crc_of(data, counter))


def _msg(data, **kw) -> can.Message:
    return can.Message(arbitration_id=kw.pop("arbitration_id", PROTO.spec(STATUS).frame_id),
                       is_extended_id=kw.pop("is_extended_id", False), data=bytes(data), **kw)


GOOD = [(_msg(_payload(k, k)), 0.002 * k) for k in range(3)]  # counters 0, 1, 2 up to t = 4 ms


def _flip(data: bytes, byte: int, bit: int = 0) -> bytes:
    b = bytearray(data)
    b[byte] ^= 1 << bit
    return bytes(b)


CASES = {  # name: the frames after GOOD (then the next good frame, counter 3 after them)
    "dlc 7 (one byte long)": [(_msg(_payload(3, 3) + b"\x00"), 0.006)],
    "dlc 5 (one byte short)": [(_msg(_payload(3, 3)[:5]), 0.006)],
    "dlc 0": [(_msg(b""), 0.006)],
    "bad CRC (payload bit)": [(_msg(_flip(_payload(3, 3), 3, 2)), 0.006)],
    "bad CRC (CRC byte)": [(_msg(_flip(_payload(3, 3), 0, 7)), 0.006)],
    "counter repeat": [(_msg(_payload(3, 2)), 0.006)],
    "counter step back": [(_msg(_payload(3, 1)), 0.006)],
    "counter + max_delta_counter (2 lost)": [(_msg(_payload(3, 5)), 0.006)],
    "counter + max_delta_counter + 1": [(_msg(_payload(3, 6)), 0.006)],
    "jump allowed by a corrupt frame": [(_msg(_flip(_payload(3, 3), 3)), 0.006), (_msg(_payload(4, 6)), 0.008)],
    "counter wraps 15 -> 0": [(_msg(_payload(3, 15)), 0.006), (_msg(_payload(4, 0)), 0.008)],
    "InvState raw 7 (DBC range 0..3)": [(_msg(_payload(3, 3, InvState=7)), 0.006)],
    "InvState raw 4, then a repeat": [(_msg(_payload(3, 3, InvState=4)), 0.006), (_msg(_payload(3, 3, InvState=4)), 0.007)],
    "stale reference, counter jump": [(_msg(_payload(3, 9)), 0.2)],
    "unknown ID": [(_msg(bytes(6), arbitration_id=0x7F0), 0.006)],
    "its ID as an extended ID": [(_msg(_payload(3, 3), is_extended_id=True), 0.006)],
    "remote request": [(_msg(b"", is_remote_frame=True, dlc=6), 0.006)],
    "error frame": [(_msg(_payload(3, 3), is_error_frame=True), 0.006)],
    "NaN time": [(_msg(_payload(3, 3)), math.nan)],
}


@pytest.mark.parametrize("case", list(CASES))
@pytest.mark.parametrize("sync_frames", [0, 1])
def test_the_inlined_accept_agrees_with_the_reference_case_by_case(case, sync_frames):
    kw = dict(names=[STATUS], sync_frames=sync_frames, recover_frames=2, max_consecutive_errors=2)
    fast, ref, slow = Receiver(PROTO, **kw), Receiver(PROTO, **kw), Receiver(SLOW, **kw)
    ref._check = ref._check_reference
    after = (_msg(_payload(5, 4 if case == "counter wraps 15 -> 0" else 7)), 0.3)
    frames = GOOD + CASES[case] + [after]
    for frame, now in frames:
        a, b, c = fast._check(frame, now), ref._check(frame, now), slow._check(frame, now)
        assert (a[0], a[1] and a[1].name, a[2], a[3]) == (b[0], b[1] and b[1].name, b[2], b[3]), (case, frame)
        assert (c[0], c[3]) == (a[0], a[3]), (case, frame)  # cantools' decode: the same verdict
        if a[2] is not None:
            assert c[2] == pytest.approx(a[2], abs=1e-9), case
    assert _state(fast) == _state(ref), case
    sf, ss = _state(fast)[STATUS], _state(slow)[STATUS]
    assert sf[7] == ss[7] and sf[:2] + sf[3:7] == ss[:2] + ss[3:7], case  # every count, every state
    assert (fast.stats.unknown, fast.stats.ignored) == (ref.stats.unknown, ref.stats.ignored) == (
        slow.stats.unknown, slow.stats.ignored), case


def test_the_cases_reach_the_fast_path_and_are_told_apart():
    """The table is not vacuous: its cases end in the statuses they are named for (so a fast
    path that wrongly accepted one would differ from the reference above)."""
    want = {"dlc 7 (one byte long)": FrameStatus.LENGTH, "bad CRC (payload bit)": FrameStatus.CRC,
            "counter repeat": FrameStatus.REPEAT, "counter + max_delta_counter + 1": FrameStatus.SEQUENCE,
            "unknown ID": FrameStatus.UNKNOWN, "NaN time": FrameStatus.TIME}
    for case, status in want.items():
        rx = Receiver(PROTO, names=[STATUS], sync_frames=0)
        for frame, now in GOOD:
            assert rx._check(frame, now)[0] is FrameStatus.OK
        assert rx._check(*CASES[case][-1])[0] is status, case
    rx = Receiver(PROTO, names=[STATUS], sync_frames=0)
    for frame, now in GOOD + CASES["InvState raw 7 (DBC range 0..3)"]:
        r = rx._check(frame, now)
    # a good CRC around a value outside the DBC's range: rejected and counted, by all three paths
    assert r[0] is FrameStatus.RANGE and r[2]["InvState"] == 7
    assert rx.stats.messages[STATUS].range_errors == 1 and rx.stats.total.rejected == 1


def test_the_range_check_takes_floats_infinities_and_absent_signals():
    """`received_range` / `out_of_range` at their edges: a float signal's infinities fail like NaN;
    an integer signal at its DBC bound passes (the slack covers the decode's rounding); a signal
    the payload does not carry (a multiplexed page) is not checked, never a KeyError."""
    import math
    from types import SimpleNamespace

    from hil.protocol.codec import out_of_range, received_range

    flt = SimpleNamespace(is_float=True, minimum=None, maximum=None, scale=1.0, offset=0.0, length=32,
                          is_signed=True)
    lo, hi = received_range(flt)
    checked = (("x", lo, hi),)
    assert out_of_range(checked, {"x": 1e300}) is None
    for bad in (math.inf, -math.inf, math.nan):
        assert out_of_range(checked, {"x": bad}) == "x", bad
    narrow = SimpleNamespace(is_float=False, minimum=0.0, maximum=3.0, scale=0.1, offset=0.0, length=8,
                             is_signed=False)
    lo, hi = received_range(narrow)
    checked = (("y", lo, hi),)
    assert out_of_range(checked, {"y": 30 * 0.1}) is None  # 3.0000000000000004: the bound, decoded
    assert out_of_range(checked, {"y": 31 * 0.1}) == "y"
    assert out_of_range(checked, {}) is None
    wide = SimpleNamespace(is_float=False, minimum=None, maximum=None, scale=1.0, offset=0.0, length=8,
                           is_signed=False)
    assert received_range(wide) is None  # every raw value is in range: nothing to check
