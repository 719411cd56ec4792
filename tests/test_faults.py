"""Fault injection (issue 8): the wrapper itself, and the faults the closed loop survives.

Each closed-loop test measures one figure of the README and prints it (`pytest -s`).
"""

from __future__ import annotations

from pathlib import Path

import uuid

import can
import numpy as np
import pytest

from hil.cli import main
from hil.protocol.codec import Receiver
from hil.errors import HilError
from hil.buses.faults import FaultPlan, FloodSource, Flood
from hil.logs.logio import read_log
from hil.loop.runner import RunConfig, run


# -- the wrapper on its own ------------------------------------------------------------------------
_OPEN: list = []


@pytest.fixture(autouse=True)
def _close_buses():
    yield
    while _OPEN:
        _OPEN.pop().shutdown()


def _bus(ch: str):
    b = can.Bus(interface="local", channel=ch)
    _OPEN.append(b)
    return b


def _pair(plan: FaultPlan, node: str = "N"):
    ch = f"faults-{uuid.uuid4().hex[:6]}"
    tx, rx = _bus(ch), _bus(ch)
    return plan.wrap(tx, node, exempt={0x7FF}), rx


def _frames(rx) -> list[can.Message]:
    out = []
    while (m := rx.recv(0.0)) is not None:
        out.append(m)
    return out


def _send(bus, n: int, aid: int = 0x100, t0: float = 0.0, dt: float = 0.002) -> None:
    for i in range(n):
        bus.send(can.Message(arbitration_id=aid, is_extended_id=False, data=bytes([i % 256]) * 4, timestamp=t0 + i * dt))


def _plan(*specs: str) -> FaultPlan:
    plan = FaultPlan.parse(specs)
    plan.resolve({"A": (0x100, False), "B": (0x200, False), "ACK": (0x7FF, False)})
    return plan


def test_wrapper_is_seeded_and_deterministic():
    def dropped(seed: int) -> list[int]:
        tx, rx = _pair(_plan(f"drop:A:0.3,seed:{seed}"))
        _send(tx, 200)
        return [m.data[0] for m in _frames(rx)]

    assert dropped(1) == dropped(1)
    assert dropped(1) != dropped(2)
    kept = len(dropped(1))
    assert 100 < kept < 180  # 30 % of 200 dropped, give or take


def test_drop_duplicate_corrupt_delay_reorder_by_message():
    tx, rx = _pair(_plan("duplicate:A:1"))
    _send(tx, 3)
    _send(tx, 2, aid=0x200)
    got = [(m.arbitration_id, m.data[0]) for m in _frames(rx)]
    assert got == [(0x100, 0), (0x100, 0), (0x100, 1), (0x100, 1), (0x100, 2), (0x100, 2), (0x200, 0), (0x200, 1)]

    plan = _plan("corrupt:A:1:3")
    tx, rx = _pair(plan)
    _send(tx, 50)
    got = _frames(rx)
    assert len(got) == 50 and plan.stats.counts["corrupted"] == 50
    for i, m in enumerate(got):
        flips = sum(bin(a ^ b).count("1") for a, b in zip(m.data, bytes([i]) * 4))
        assert flips == 3

    tx, rx = _pair(_plan("delay:A:1:5"))  # 5 ms: out 2-3 frames later
    _send(tx, 6)
    # frames at 0, 2, .. 10 ms are due at 5, 7, .. 15 ms: released before the first frame sent
    # at or after that time
    assert [m.data[0] for m in _frames(rx)] == [0, 1, 2]
    _send(tx, 3, t0=0.012)
    assert [m.data[0] for m in _frames(rx)] == [3, 4, 5]

    tx, rx = _pair(_plan("reorder:A:1@0.004-0.005"))  # the frame at 4 ms goes out after the next
    _send(tx, 5)
    assert [m.data[0] for m in _frames(rx)] == [0, 1, 3, 2, 4]


def test_silence_spares_lockstep_frames_and_flood_is_foreign():
    plan = _plan("silence:INV_RL@0.004")
    tx, rx = _pair(plan, "INV_RL")
    _send(tx, 5)
    _send(tx, 2, aid=0x7FF, t0=0.01)
    assert [(m.arbitration_id, m.data[0]) for m in _frames(rx)] == [(0x100, 0), (0x100, 1), (0x7FF, 0), (0x7FF, 1)]
    assert plan.stats.counts["silenced"] == 3
    ch = f"flood-{uuid.uuid4().hex[:6]}"
    tx, rx = _bus(ch), _bus(ch)
    fl = FloodSource(tx, Flood(10000.0), known_ids={0x100, 0x200})
    for k in range(100):
        fl.tick((k + 1) * 0.002, stamp=k * 0.002)
    got = _frames(rx)
    assert len(got) == fl.sent == 2000
    assert not {m.arbitration_id for m in got} & {0x100, 0x200}


@pytest.mark.parametrize("spec", ["drop:A", "drop:A:2", "drop:A:0.1@5-1", "silence:XYZ", "flood:-3", "fault:CTRL@1",
                                  "fault:INV_FL@x", "fault:INV_FL@1:melted", "nonsense:1", "corrupt:A:0.1:0"])
def test_bad_specs_are_one_line_errors(spec):
    with pytest.raises(HilError) as exc:
        _plan(spec)
    assert "\n" not in str(exc.value)


def test_unknown_message_glob_is_an_error(capsys):
    assert main(["run", "--duration", "0.1", "--inject", "drop:NO_SUCH_*:0.5"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "NO_SUCH_*" in err[0]


# -- the closed loop under faults ----------------------------------------------------------------------
def _ctrl(res) -> dict:
    return next(n for n in res.nodes if n["node"] == "CTRL")


def _residual():
    """benchmarks/e2e_residual.py, loaded by path (the exhaustive residual-rate computation)."""
    from tests.benchmark_module import load_benchmark

    return load_benchmark("e2e_residual")


@pytest.mark.parametrize("profile", [None, "hx400"])
def test_one_and_two_bit_corruption_is_never_acted_on(profile):
    """Figure: 1- and 2-bit corruption at 5 % on every protected message of both protocols
    (commands, inverter feedback, sensors, truth), counted where the nodes receive
    and where the run is recorded (both through `Receiver._check`): no corrupted copy is
    delivered. That is no seed's luck: the exhaustive count (benchmarks/e2e_residual.py) finds
    no undetected 1- or 2-bit pattern at 4, 6 or 8 bytes, checked here first."""
    from tests.e2e_count import run_counting

    mod = _residual()
    for length in (4, 6, 8):
        syn = mod.syndromes(length, (0,), 8, frozenset())
        assert mod.count_undetected(syn, 1, frozenset())[1] == 0
        assert mod.count_undetected(syn, 2, frozenset())[1] == 0
    inv = "INV_*" if profile is None else "HX_*"
    specs = (f"corrupt:{inv}:0.05:1,corrupt:{inv}:0.05:2,corrupt:VEH_*:0.05:2,corrupt:SIM_TRUTH_*:0.05:1,"
             "corrupt:CTRL_*:0.05:2,seed:11")
    c = run_counting(specs, duration=2.0, profile=profile)
    print(f"\n1-2 bit corruption ({profile or 'yric'}): {sum(c.injected.values())} corrupted frames sent, "
          f"{len(c.copies)} copies received through Receiver._check, {len(c.delivered)} delivered")
    assert c.result.error is None
    assert sum(c.injected.values()) > 300 and len(c.copies) >= sum(c.injected.values())
    # every receiver that got a corrupted copy went through the counted path, and none let one through
    assert c.delivered == [] and c.acted_on == []


def test_three_bit_corruption_gets_through_exactly_where_the_crc_is_blind():
    """Figure: 3-bit corruption at 20 % on the torque commands and the inverter feedback. CRC-8
    SAE J1850 misses 0.36-0.50 % of 3-bit patterns at our lengths (exhaustive count), so some
    corrupted frames do get through a long enough run. Asserted: a copy is delivered exactly
    when its error pattern is one the CRC cannot see, the counter still fits (the syndromes,
    computed independently of the codec, predict each) and its values stay inside the DBC's
    ranges (by cantools' decode), and the count passing CRC and counter agrees with the table's rate."""
    from tests.e2e_count import run_counting

    mod = _residual()
    _, msgs = mod.our_messages()
    layout = {name: (length, crc, ctr) for name, length, crc, ctr in msgs}
    syn = {name: mod.syndromes(length, crc, 8, ctr) for name, (length, crc, ctr) in layout.items()}
    c = run_counting("corrupt:INV_*:0.2:3,seed:5", duration=3.0)
    assert c.result.error is None
    import cantools

    db = cantools.database.load_file(str(Path(__file__).parent.parent / "dbc" / "yric_hil.dbc"))

    def outside_dbc_range(name: str, payload: bytes) -> bool:
        """A value outside its signal's DBC minimum..maximum, by cantools' own decode (not ours)."""
        msg = db.get_message_by_name(name)
        values = msg.decode(payload, decode_choices=False)
        return any((s.minimum is not None and values[s.name] < s.minimum - abs(s.scale) / 2)
                   or (s.maximum is not None and values[s.name] > s.maximum + abs(s.scale) / 2) for s in msg.signals)

    expected = 0.0
    blind = range_caught = 0
    for cp in c.copies:
        length, _, ctr = layout[cp.name]
        diff = int.from_bytes(cp.sent, "little") ^ int.from_bytes(cp.got, "little")
        bits = [i for i in range(8 * length) if diff >> i & 1]
        assert len(bits) == 3
        x = 0
        for i in bits:
            x ^= syn[cp.name][i]
        crc_blind = x == 0
        if crc_blind and not set(bits) & ctr:
            blind += 1
            # the CRC cannot see it: delivered, unless the range check catches a value outside the DBC's
            if outside_dbc_range(cp.name, bytes(cp.got)):
                range_caught += 1
                assert cp.delivered is None, (cp.name, bits)
            else:
                assert cp.delivered is not None, (cp.name, bits)
        if cp.delivered is not None:
            assert crc_blind, (cp.name, bits)  # never a corruption the CRC can see
    # the table's "acted on" rate: CRC-blind 3-bit patterns that leave the counter alone
    rate = {name: mod.count_undetected(syn[name], 3, layout[name][2]) for name in {cp.name for cp in c.copies}}
    crc_only = 0.0
    for cp in c.copies:
        tot, und, und_ctr = rate[cp.name]
        expected += und_ctr / tot
        crc_only += und / tot
    n = len(c.delivered)
    print(f"\n3-bit corruption: {len(c.copies)} corrupted copies received, {n} delivered "
          f"({len(c.acted_on)} with values other than sent); expected from the exhaustive rates: {crc_only:.2f} passing "
          f"the CRC, {expected:.2f} of them with the counter untouched; "
          f"{blind} copies the CRC and counter could not see, {range_caught} of them caught by the range check")
    assert len(c.copies) > 1500
    # Poisson bounds around the expectation (about 20) of what passes the CRC and the counter:
    # far outside them the rate or the count is wrong
    passed = n + range_caught
    assert expected - 4.0 * expected ** 0.5 - 1 <= passed <= expected + 4.0 * expected ** 0.5 + 2


def _zero_time(res, t_fault: float) -> float:
    t = res.record.t
    act = res.record["torque_act"]
    i = np.nonzero((t >= t_fault) & np.all(act == 0.0, axis=1))[0]
    assert len(i), "torque never reached zero on every wheel"
    return float(t[i[0]] - t_fault)


# s: in the first lane change at 80 km/h, YRIC, every wheel at 47..52 N*m (the speed hold's
# equal split, the controller in its no-control mode from 3.78 s on). Was 3.4 s with 190..360 N*m
# before the front-biased roll stiffness and the two controller symmetry fixes: YRIC now
# commands less differential torque, and in 2-6 s no instant has more than 55 N*m on all four.
T_STOP = 3.82


@pytest.mark.parametrize("spec,what", [(f"silence:CTRL@{T_STOP}", "silent controller"),
                                       (f"corrupt:INV_*_CMD:1.0:1@{T_STOP}", "corrupt command stream")])
def test_inverters_go_to_zero_torque_when_commands_stop(tmp_path, spec, what):
    """Figure: time from controller silence (or a command stream the codec rejects) to zero
    torque on every wheel; the watchdog (5 command periods = 10 ms) trips first."""
    log = tmp_path / "w.log"
    res = run(RunConfig(duration=T_STOP + 0.15, inject=(spec,), log=str(log)))
    assert res.error is None
    before = res.record["torque_act"][np.searchsorted(res.record.t, T_STOP) - 1]
    assert np.abs(before).min() > 40.0  # there was torque to remove on every wheel
    dt_zero = _zero_time(res, T_STOP)
    # watchdog trip: the first status frame of each wheel reporting FAULT
    from hil.protocol.codec import Codec
    from hil.loop.lockstep import LOCKSTEP_LOG_EPOCH

    rx = Receiver(Codec())
    trip = {}
    for msg in read_log(log):
        dec = rx.feed(msg, float(msg.timestamp))
        if dec and dec.name.startswith("INV_") and dec.name.endswith("_STATUS") and dec.signals["InvState"] == 3 and dec.name not in trip:
            trip[dec.name] = float(msg.timestamp) - LOCKSTEP_LOG_EPOCH - T_STOP
    inverters = [n for n in res.nodes if n["node"].startswith("INV_")]
    print(f"\n{what} from t = {T_STOP} s (torques {', '.join(f'{x:.0f}' for x in before)} N*m): watchdog "
          f"tripped after {max(trip.values()) * 1e3:.0f} ms, zero torque on every wheel after {dt_zero * 1e3:.0f} ms")
    assert len(trip) == 4 and max(trip.values()) <= 0.010 + 2 * 0.002  # watchdog time + one hop each way
    assert all(n["state"] == "FAULT" for n in inverters)
    assert dt_zero < 0.1
    if "corrupt" in spec:
        assert all(n["invalid_commands"] > 0 for n in inverters)


def test_dlc_60_with_one_inverter_failed_mid_manoeuvre():
    """Figure: double lane change at 60 km/h, YRIC, RL inverter latching a fault at t = 4.0 s
    (in the first lane change): the wheel is marked unavailable within a few periods, the
    allocator carries the demand on the other three, and the stable regions are checked (the
    same run without the fault, for the README: `hil run --speed 60`)."""
    res = run(RunConfig(speed_kmh=60, inject=("fault:INV_RL@4.0:overtemp",)))
    assert res.error is None
    ctrl = _ctrl(res)
    since = ctrl["unavailable_since"]
    assert since[0] is None and since[1] is None and since[3] is None
    assert 4.0 < since[2] <= 4.0 + 3 * 0.002
    t = res.record.t
    after = t > since[2] + 0.004
    assert np.all(res.record["torque_cmd"][after, 2] == 0.0)
    assert np.all(res.record["torque_act"][after & (t > 4.1), 2] == 0.0)
    assert np.abs(res.record["torque_cmd"][after][:, [0, 1, 3]]).max() > 10.0  # the others carry it
    m = res.metrics
    print(f"\n60 km/h dlc, RL failed at 4.0 s, marked unavailable at {since[2]:.3f} s: " + ", ".join(
        f"{k} {m[k]:.3f}" for k in ("rms_beta_deg", "max_abs_beta_deg", "max_abs_yaw_rate_degps", "max_ltr",
                                    "max_wheel_torque_nm", "time_outside_yaw_region_s", "time_outside_roll_region_s")))
    assert m["time_outside_yaw_region_s"] == 0.0  # inside the yaw region
    assert not m["wheel_lift"]


def test_twenty_percent_loss_on_the_status_frames():
    """Figure: the default run with 20 % of the inverter status frames dropped."""
    res = run(RunConfig(inject=("drop:INV_*_STATUS:0.2,seed:5",)))
    assert res.error is None
    ctrl = _ctrl(res)
    status_sent = sum(n["tx_frames"] for n in res.nodes if n["node"].startswith("INV_")) - 4 * len(res.record)
    dropped = res.faults["dropped"]
    frac = dropped / status_sent
    steps = ctrl["steps"]
    lost = ctrl["lost_wheel_steps"]
    m = res.metrics
    print(f"\n20 % status loss: {dropped} of {status_sent} status frames dropped ({frac:.1%}); wheel-steps marked "
          f"unavailable {lost} of {steps}; {res.can_stats['e2e_rejected']} E2E rejections; max |beta| "
          f"{m['max_abs_beta_deg']:.3f} deg, max |r| {m['max_abs_yaw_rate_degps']:.3f} deg/s, "
          f"max LTR {m['max_ltr']:.3f}, outside yaw region {m['time_outside_yaw_region_s']:.3f} s, "
          f"outside roll region {m['time_outside_roll_region_s']:.3f} s")
    assert 0.18 < frac < 0.22
    assert m["time_outside_yaw_region_s"] == 0.0 and not m["wheel_lift"]
    assert all(x < 0.05 * steps for x in lost)  # each wheel available > 95 % of the time


def test_flood_of_foreign_frames_nothing_lost_in_the_log(tmp_path):
    """Figure: 10,000 foreign frames per second for 10 s of simulated time (lockstep, local bus):
    no crash, every frame in the log, the nodes undisturbed."""
    log = tmp_path / "flood.log"
    # (the nodes filter their IDs, so the controller never sees the flood: "off" keeps it quick)
    res = run(RunConfig(duration=10.0, controller="off", inject=("flood:10000",), log=str(log)))
    assert res.error is None
    c = res.can_stats
    n = sum(1 for _ in read_log(log))
    print(f"\nflood: {c['flood_frames']} foreign frames in 10 s; {n} frames in the log = {c['frames']} observed "
          f"= {c['frames_sent_by_nodes']} sent by nodes + {c['flood_frames']} flood; {c['e2e_rejected']} E2E rejections")
    assert c["flood_frames"] == 100_000
    assert n == c["frames"] == c["frames_sent_by_nodes"] + c["flood_frames"]
    assert c["unknown_frames"] == 100_000 and c["e2e_rejected"] == 0
    assert _ctrl(res)["invalid_input_steps"] <= 2  # start-up only


def test_faulty_lockstep_runs_are_byte_identical(tmp_path):
    """Seeded faults on a lockstep run: the same command gives the same log, byte for byte."""
    specs = ("drop:HX_FEEDBACK_*:0.1,corrupt:HX_TORQUE_GROUP_*:0.05:2,delay:HX_HEARTBEAT_*:0.2:3,"
             "duplicate:VEH_IMU:0.05,reorder:SIM_TRUTH_*:0.1,flood:2000,seed:7",)
    logs = []
    for name in ("a", "b"):
        log = tmp_path / f"{name}.log"
        res = run(RunConfig(duration=1.0, profile="hx400", inject=specs, log=str(log)))
        assert res.error is None
        assert set(res.faults) >= {"dropped", "corrupted", "delayed", "duplicated", "reordered"}
        logs.append(log.read_bytes())
    assert logs[0] == logs[1]
