"""`hil bench commission` and the arming refusals of `hil bench --arm`.

The dry runs commission against simulated inverters on a `sim_ecu.stand.WheelStand` (wheels
lifted; its `wheel_speed()` is the installation's truth). A profile mistake is constructed
honestly: the simulated inverters speak the shipped `yric` profile (the device as it really is,
`sim_profile`), the commissioning runs an edited copy (the user's profile under test). The
generic simulator speaks whatever profile it is given, so a copy's mistake is invisible when it
speaks the copy itself: `test_a_simulator_speaking_the_wrong_profile_cannot_catch_its_sign`
pins that limit (the reason for vendor-faithful simulators and for an independent witness).

Every run here is the bench's real-time loop on a simulated clock (`tests/simclock.py`): time
passes only while the loop sleeps to its next deadline, so every tick is on time and the stand,
the simulated inverters and the expected speed changes see the same command periods on any
machine at any load. Nothing is asserted on wall-clock figures (those are
benchmarks/rt_loop.py's).
"""

from __future__ import annotations

import hashlib
import io
import json
import re
import sys
import uuid
from pathlib import Path

import pytest

from hil.cli import main
from hil.bench.commission import (
    SPEED_BAND,
    Commission,
    CommissionConfig,
    Sample,
    Segment,
    StepSchedule,
    bus_key,
    digests,
    evaluate,
    format_table,
    record_path,
    record_result,
)
from hil.errors import HilError
from simclock import use_sim_clock

REPO = Path(__file__).resolve().parents[1]
PROFILES = REPO / "dbc" / "profiles"


@pytest.fixture(autouse=True)
def sim_clock(monkeypatch):
    """Every bench and commissioning run of this file on a simulated clock."""
    return use_sim_clock(monkeypatch)


@pytest.fixture(autouse=True)
def state(tmp_path, monkeypatch):
    """Every test keeps its commissioning record in its own directory ($HIL_STATE_DIR)."""
    d = tmp_path / "state"
    monkeypatch.setenv("HIL_STATE_DIR", str(d))
    return d


def yric_copy(directory: Path, name: str, wheels: str = "", device: str | None = None) -> str:
    """The shipped yric profile with a [wheels] table (the mistake) and/or another [device]."""
    text = (PROFILES / "yric.toml").read_text()
    text = text.replace('dbc = "../yric_hil.dbc"', f'dbc = "{(REPO / "dbc" / "yric_hil.dbc").as_posix()}"')
    text = text.replace('name = "yric"', f'name = "yric-{name}"')
    if device is not None:
        start = text.index("[device]")
        end = text.index("[command]")
        text = text[:start] + device + "\n" + text[end:]
    if wheels:
        text = text.replace("[command]", wheels + "\n[command]", 1)
        # the mistake's copy without the golden vectors: they now refuse it at load (every wheel's
        # mapping is covered); here the stand is the check
        text = text[:text.index("# -- golden vectors")]
    p = directory / f"{name}.toml"
    p.write_text(text)
    return str(p)


SWAPPED = ('[wheels]\nFL = { command = { message = "INV_FR_CMD" }, feedback = { message = "INV_FR_STATUS" } }\n'
           'FR = { command = { message = "INV_FL_CMD" }, feedback = { message = "INV_FL_STATUS" } }\n')
HALF_SCALE = '[wheels]\nRL = { command = { torque = { signal = "TorqueReq", scale = 0.5 } } }\n'
RR_SIGN = "[wheels]\nRR = { sign = -1 }\n"


def commission(profile: str, tmp_path, **kw):
    cfg = dict(profile=profile, bus=f"virtual:com-{uuid.uuid4().hex[:8]}", arm=True, dry_run=True, log="",
               max_missed=10_000, max_gap=0.5, print_every=100.0, realtime=None, out=io.StringIO())
    cfg.update(kw)
    com = Commission(CommissionConfig(**cfg))
    res = com.run()
    return com, res


def rows_by_wheel(res) -> dict:
    return {r.wheel: r for r in res.rows}


# -- the dry runs ------------------------------------------------------------------------------
def test_shipped_yric_passes_all_four_wheels_and_is_recorded_as_a_dry_run(tmp_path, state):
    com, res = commission("yric", tmp_path, log=str(tmp_path / "commission.log"))
    out = com.out.getvalue()
    print("\n" + "\n".join(ln for ln in out.splitlines() if "would send" not in ln))
    assert res.passed and res.exit_code == 0, out
    assert [r.wheel for r in res.rows] == ["FL", "FR", "RL", "RR"]
    peak = com.port.peak_torque
    for r in res.rows:
        assert r.passed and r.direction == "forward, back (stand)" and r.mapping == "ok"
        plus, minus = r.steps
        assert plus.commanded == pytest.approx(0.05 * peak) and minus.commanded == pytest.approx(-0.05 * peak)
        # the step's speed change against J dω/dt: the stand (J 1.2 kg*m^2) and the feedback agree with it
        for s in (plus, minus):
            assert SPEED_BAND[0] <= s.speed_change / s.expected <= SPEED_BAND[1]
            assert SPEED_BAND[0] <= s.stand_change / s.expected <= SPEED_BAND[1]
            assert abs(s.reported / s.commanded - 1.0) < 0.2
    # one wheel at a time: while FL was stepped, no other wheel got torque
    assert res.bench.max_abs_torque_sent == pytest.approx(0.05 * peak)
    rec = json.loads(record_path().read_text())["records"]
    assert len(rec) == 1 and rec[0]["dry_run"] is True and rec[0]["profile"] == "yric"
    assert rec[0]["profile_sha256"] == hashlib.sha256((PROFILES / "yric.toml").read_bytes()).hexdigest()
    assert rec[0]["dbc_sha256"] == hashlib.sha256((REPO / "dbc" / "yric_hil.dbc").read_bytes()).hexdigest()
    assert rec[0]["bus"] == bus_key(com.cfg.bus) and rec[0]["bus"].startswith("virtual:com-")
    assert [r["wheel"] for r in rec[0]["table"]] == ["FL", "FR", "RL", "RR"]
    assert (tmp_path / "commission.log").stat().st_size > 0 and res.bench.frames_logged > 0


def test_swapped_wheel_mapping_fails_the_two_wheels_concerned(tmp_path):
    # FL's command and feedback go to FR's messages and back: consistent through the profile,
    # so its own feedback looks right; the stand sees FR turn when FL is commanded.
    _, res = commission(yric_copy(tmp_path, "swapped", SWAPPED), tmp_path, sim_profile="yric", step_s=0.3)
    rows = rows_by_wheel(res)
    assert not res.passed and res.exit_code == 1
    assert not rows["FL"].passed and not rows["FR"].passed, format_table(res.rows)
    assert rows["RL"].passed and rows["RR"].passed, format_table(res.rows)
    assert any("FR turned instead" in why for why in rows["FL"].reasons)
    assert any("FL turned instead" in why for why in rows["FR"].reasons)


def test_wrong_torque_scale_fails_the_wheel_concerned(tmp_path):
    # RL's torque signal scaled 0.5: the device gets half the torque commanded
    _, res = commission(yric_copy(tmp_path, "half", HALF_SCALE), tmp_path, sim_profile="yric", step_s=0.3)
    rows = rows_by_wheel(res)
    assert [w for w, r in rows.items() if not r.passed] == ["RL"], format_table(res.rows)
    plus, minus = rows["RL"].steps
    assert plus.reported / plus.commanded == pytest.approx(0.5, abs=0.1)
    assert any("a torque or current scale" in why for why in rows["RL"].reasons)
    assert not (SPEED_BAND[0] <= plus.stand_change / plus.expected <= SPEED_BAND[1])


def test_wrong_sign_is_caught_through_the_stand(tmp_path):
    # RR declared mirrored (sign -1) on an installation where it is not: the command and the
    # feedback flip together, so the profile's own figures look right; the stand's wheel turns back
    _, res = commission(yric_copy(tmp_path, "rrsign", RR_SIGN), tmp_path, sim_profile="yric", step_s=0.3)
    rows = rows_by_wheel(res)
    assert [w for w, r in rows.items() if not r.passed] == ["RR"], format_table(res.rows)
    rr = rows["RR"]
    assert [s.speed_change > 0 for s in rr.steps] == [True, False]  # the profile's feedback: "fine"
    assert [s.stand_change > 0 for s in rr.steps] == [False, True]  # the wheel: backwards
    assert rr.direction.startswith("backward") and any("wrong sign" in why for why in rr.reasons)


def test_a_simulator_speaking_the_wrong_profile_cannot_catch_its_sign(tmp_path):
    # The limit of the generic simulator (no [device] model): it speaks the copy, flips with it,
    # and the stand follows. Vendor-faithful simulators (and the real wheel) do not.
    prof = yric_copy(tmp_path, "rrsign-generic", RR_SIGN, device="[device]\nwatchdog = { timeout_ms = 10, "
                                                                    "enabled_by_default = true }\n")
    com, res = commission(prof, tmp_path, step_s=0.3)
    assert not com.sims.faithful and "cannot catch a mistake" in com.sims.note
    assert "cannot catch a mistake" in com.out.getvalue()
    assert res.passed, format_table(res.rows)


def test_a_wrong_inertia_fails_the_speed_check(tmp_path):
    # --wheel-inertia 3 on a 1.2 kg*m^2 stand: the speed changes 2.5 x what is expected
    _, res = commission("yric", tmp_path, step_s=0.3, wheel_inertia=3.0, record=False)
    assert not res.passed
    assert all(any("expected from J = 3" in why for why in r.reasons) for r in res.rows)


# -- the checks on made-up samples (no run) ----------------------------------------------------
def _made_up_run(stand_sign=(1, 1, 1, 1), moved=None, period=0.002, T=10.0, J=1.0):
    """Samples of an ideal run: each wheel's speed follows its own torque (∫T dt / J), the
    stand with `stand_sign` per wheel; `moved` = (stepped wheel, other wheel) also turns."""
    sched = StepSchedule(T, 0.1, ["FL", "FR", "RL", "RR"], settle=0.02, coast=0.02)
    speed = [0.0] * 4
    samples = []
    t = 0.0
    while not sched.done:
        tq = sched.torques(t)
        eff = list(tq)
        if moved is not None:
            eff[moved[1]] += tq[moved[0]]
        samples.append(Sample(t, tq, tq, tuple(speed), (True,) * 4, tuple(s * w for s, w in zip(stand_sign, speed))))
        speed = [w + e * period / J for w, e in zip(speed, eff)]
        t = round(t + period, 9)
    return sched, samples


def _evaluate(sched, samples, witness="stand", answers=None, J=1.0):
    return evaluate(samples, sched.segments, ["FL", "FR", "RL", "RR"], period=0.002, wheel_inertia=J,
                    torque_measured=(True,) * 4, torque_sources=["torque"] * 4, witness=witness, answers=answers)


def test_schedule_steps_one_wheel_at_a_time_forward_then_back():
    sched, samples = _made_up_run()
    for s in samples:
        assert sum(1 for x in s.sent if x) <= 1
    names = [(g.wheel, g.name) for g in sched.segments]
    assert names == [(w, n) for w in range(4) for n in ("settle", "+", "coast+", "-", "coast-")]
    assert {g.torque for g in sched.segments} == {0.0, 10.0, -10.0}
    rows = _evaluate(sched, samples)
    assert all(r.passed for r in rows), format_table(rows)


def test_checks_fail_on_a_mirrored_wheel_or_a_moving_neighbour():
    rows = _evaluate(*_made_up_run(stand_sign=(1, 1, -1, 1)))
    assert [r.passed for r in rows] == [True, True, False, True]
    rows = _evaluate(*_made_up_run(moved=(0, 3)))
    assert not rows[0].passed and "RR" in rows[0].mapping
    assert rows[1].passed and rows[2].passed


def test_operator_witness_and_no_witness():
    sched, samples = _made_up_run()
    rows = _evaluate(sched, samples, witness="operator", answers={0: True, 1: False, 2: True, 3: None})
    assert [r.passed for r in rows] == [True, False, True, False]
    rows = _evaluate(sched, samples, witness="none")
    assert all(r.passed and r.direction == "direction not observed" for r in rows)


def test_a_run_stopped_early_fails_the_rows_not_run():
    sched, samples = _made_up_run()
    cut = sched.segments[7].t0  # inside FR's steps
    segs = [s for s in sched.segments if s.t0 < cut]
    segs[-1].t1 = None
    rows = evaluate([s for s in samples if s.t < cut], segs, ["FL", "FR", "RL", "RR"], period=0.002,
                    wheel_inertia=1.0, torque_measured=(True,) * 4, torque_sources=["torque"] * 4, witness="stand")
    assert [r.passed for r in rows] == [True, False, False, False]
    assert "not run to the end" in rows[2].reasons[0]


def test_the_operator_is_asked_after_each_wheel_with_zero_torque_meanwhile():
    import threading

    gate = threading.Event()
    asked = []

    def ask(w):
        asked.append(w)
        gate.wait(5.0)
        return True

    sched = StepSchedule(5.0, 0.01, ["FL", "FR", "RL", "RR"], ask=ask, settle=0.0, coast=0.0)
    t = 0.0
    while not asked:
        sched.torques(t)
        t += 0.002
    for _ in range(20):  # waiting: zero torque, no next wheel
        assert sched.torques(t) == (0.0, 0.0, 0.0, 0.0)
        t += 0.002
    assert asked == [0] and sched.answers == {}
    gate.set()
    while not sched.done:
        sched.torques(t)
        t += 0.002
    assert asked == [0, 1, 2, 3] and sched.answers == {0: True, 1: True, 2: True, 3: True}


# -- the record ----------------------------------------------------------------------------------
def _real_pass(profile: str, bus: str, bitrate=None) -> None:
    from hil.profiles import get_port

    port = get_port(profile)
    p, d = digests(port)
    record_result({"profile": port.name, "profile_sha256": p, "dbc_sha256": d, "bus": bus_key(bus),
                   "bitrate": bitrate, "data_bitrate": None, "dry_run": False, "table": []}, True, record_path())


def test_a_failed_run_withdraws_an_earlier_pass(tmp_path):
    bus = f"virtual:com-{uuid.uuid4().hex[:8]}"
    _real_pass("yric", bus)
    rec = {**json.loads(record_path().read_text())["records"][0]}
    assert record_result(rec, False, record_path()) is True
    assert json.loads(record_path().read_text())["records"] == []


def test_a_corrupt_record_is_one_line(tmp_path, capsys):
    record_path().parent.mkdir(parents=True)
    record_path().write_text("{not json")
    code = main(["bench", "--profile", "yric", "--bus", "virtual:x", "--arm", "--no-rt", "--duration", "0.2",
                 "--controller", "off"])
    err = capsys.readouterr().err.strip()
    assert code == 2 and len(err.splitlines()) == 1 and "not a commissioning record" in err


def test_an_unwritable_record_place_is_refused_before_any_torque(tmp_path, capsys):
    # --state-dir naming a file: one line, exit 2, and no step was run (nothing printed of one)
    blocker = tmp_path / "a-file"
    blocker.write_text("")
    code = main(["bench", "commission", "--profile", "yric", "--bus", f"virtual:c-{uuid.uuid4().hex[:8]}",
                 "--arm", "--dry-run", "--no-log", "--state-dir", str(blocker / "sub")])
    out, err = capsys.readouterr()
    assert code == 2 and len(err.strip().splitlines()) == 1 and "not a writable directory" in err, err
    assert "N*m for" not in out and "PASS" not in out
    # a place that passes the access test but where no directory can be made (as root, /proc):
    # refused before the steps too, where it failed after them and the record was lost
    if Path("/proc/self").is_dir():
        code = main(["bench", "commission", "--profile", "yric", "--bus", f"virtual:c-{uuid.uuid4().hex[:8]}",
                     "--arm", "--dry-run", "--no-log", "--state-dir", "/proc/no-such-dir"])
        out, err = capsys.readouterr()
        assert code == 2 and len(err.strip().splitlines()) == 1 and "cannot make /proc/no-such-dir" in err, err
        assert "N*m for" not in out and "PASS" not in out


# -- the refusals (exit 2, one line) and their overrides -------------------------------------------
# These armed runs go onto a virtual bus with no device on it: they end at the end of the scenario,
# and exit 1 because no device answered (a run shorter than the feedback watch's grace once exited 0).
SILENT = "the device(s) did not answer"


def _cli(capsys, *args) -> tuple[int, str, str]:
    code = main(list(args))
    cap = capsys.readouterr()
    return code, cap.out, cap.err.strip()


def _bench_args(profile: str, bus: str, *extra: str) -> list[str]:
    return ["bench", "--profile", profile, "--bus", bus, "--arm", "--controller", "off", "--duration", "0.2",
            "--no-rt", "--no-log", "--max-gap", "500", "--max-missed", "5000", *extra]


def test_bench_arm_refuses_an_uncommissioned_profile(capsys, monkeypatch):
    monkeypatch.setattr(sys, "stdin", io.StringIO(""))
    bus = f"virtual:com-{uuid.uuid4().hex[:8]}"
    code, _, err = _cli(capsys, *_bench_args("yric", bus))
    assert code == 2 and len(err.splitlines()) == 1
    assert "has not passed commissioning on " + bus_key(bus) in err and "--skip-commission" in err
    code, out, err = _cli(capsys, *_bench_args("yric", bus, "--skip-commission"))
    assert code == 1 and "end of the scenario" in out and SILENT in out, err  # no device on this bus


def test_a_dry_run_pass_does_not_count_and_a_real_pass_does(capsys, tmp_path):
    bus = f"virtual:com-{uuid.uuid4().hex[:8]}"
    from hil.profiles import get_port

    port = get_port("yric")
    p, d = digests(port)
    record_result({"profile": "yric", "profile_sha256": p, "dbc_sha256": d, "bus": bus_key(bus), "bitrate": None,
                   "data_bitrate": None, "dry_run": True, "table": []}, True, record_path())
    code, _, err = _cli(capsys, *_bench_args("yric", bus))
    assert code == 2 and "only a dry run" in err
    _real_pass("yric", bus)
    code, out, err = _cli(capsys, *_bench_args("yric", bus))
    assert code == 1 and "end of the scenario" in out and SILENT in out, err  # no device on this bus
    assert "commissioned on " + bus_key(bus) in out and "direction NOT observed" in out  # the record has no witness
    # another bus, another bit rate or an edited profile: not commissioned
    code, _, err = _cli(capsys, *_bench_args("yric", bus + "-other"))
    assert code == 2 and "has not passed commissioning" in err
    code, _, err = _cli(capsys, *_bench_args("yric", bus, "--bitrate", "250000"))
    assert code == 2 and "has not passed commissioning" in err
    edited = yric_copy(tmp_path, "edited")
    code, _, err = _cli(capsys, *_bench_args(edited, bus))
    assert code == 2 and "has not passed commissioning" in err


def test_bench_arm_refuses_a_device_without_an_active_watchdog(capsys, tmp_path):
    bus = f"virtual:com-{uuid.uuid4().hex[:8]}"
    # the shipped ODrive profile: watchdog off by default, not enabled -> refused, with what to set
    code, _, err = _cli(capsys, *_bench_args("odrive", bus, "--skip-commission"))
    assert code == 2 and len(err.splitlines()) == 1
    assert "enable_watchdog" in err and "watchdog_timeout" in err and "enabled = true" in err
    assert "--accept-no-device-watchdog" in err
    # a yric device with its watchdog switched off, and one declaring none: refused; the override passes
    off = yric_copy(tmp_path, "wd-off", device='[device]\nmodel = "yric"\nwatchdog = { timeout_ms = 10, '
                                                 'enabled_by_default = true, enabled = false }\n')
    none = yric_copy(tmp_path, "wd-none", device='[device]\nmodel = "yric"\n')
    for prof, says in ((off, "watchdog off"), (none, "declares no device watchdog")):
        code, _, err = _cli(capsys, *_bench_args(prof, bus, "--skip-commission"))
        assert code == 2 and len(err.splitlines()) == 1 and says in err, err
        code, out, err = _cli(capsys, *_bench_args(prof, bus, "--skip-commission", "--accept-no-device-watchdog"))
        assert code == 1 and "end of the scenario" in out and SILENT in out, err  # no device on this bus


def test_bench_arm_refuses_raised_limits_without_a_terminal(capsys, monkeypatch):
    monkeypatch.setattr(sys, "stdin", io.StringIO(""))
    bus = f"virtual:com-{uuid.uuid4().hex[:8]}"
    code, _, err = _cli(capsys, *_bench_args("yric", bus, "--skip-commission", "--max-torque", "300"))
    assert code == 2 and len(err.splitlines()) == 1 and "give --yes" in err
    code, out, err = _cli(capsys, *_bench_args("yric", bus, "--skip-commission", "--max-torque", "300", "--yes"))
    assert code == 1 and "torque limit 300 N*m" in out and SILENT in out, err


def test_a_dry_run_says_what_a_real_arm_would_refuse_and_goes_on(capsys, tmp_path):
    off = yric_copy(tmp_path, "wd-off", device='[device]\nmodel = "yric"\nwatchdog = { timeout_ms = 10, '
                                                 'enabled_by_default = true, enabled = false }\n')
    code, out, err = _cli(capsys, *_bench_args(off, f"virtual:com-{uuid.uuid4().hex[:8]}", "--dry-run",
                                               "--print-every", "100"))
    assert code == 0, err
    lines = [ln for ln in out.splitlines() if "a real --arm would refuse" in ln]
    assert len(lines) == 2 and "watchdog off" in lines[0] and "has not passed commissioning" in lines[1]


def test_commission_refusals(capsys, monkeypatch, tmp_path):
    monkeypatch.setattr(sys, "stdin", io.StringIO(""))
    bus = f"virtual:com-{uuid.uuid4().hex[:8]}"
    base = ["bench", "commission", "--bus", bus, "--no-rt", "--no-log"]
    # no --arm on a real bus (a --dry-run needs none: test_commission_dry_run_needs_no_arm)
    code, _, err = _cli(capsys, *base, "--profile", "yric")
    assert code == 2 and len(err.splitlines()) == 1 and "give --arm" in err
    # a real bus: the device watchdog (ODrive), before anything is opened
    code, _, err = _cli(capsys, *base, "--profile", "odrive", "--arm", "--no-direction-check")
    assert code == 2 and len(err.splitlines()) == 1 and "enable_watchdog" in err
    # a real bus, no terminal to ask the operator on
    code, _, err = _cli(capsys, *base, "--profile", "yric", "--arm")
    assert code == 2 and len(err.splitlines()) == 1 and "--no-direction-check" in err
    # raised limits without a terminal
    code, _, err = _cli(capsys, *base, "--profile", "yric", "--arm", "--dry-run", "--max-torque", "300")
    assert code == 2 and len(err.splitlines()) == 1 and "give --yes" in err
    # a step above the torque limit
    code, _, err = _cli(capsys, *base, "--profile", "yric", "--arm", "--dry-run", "--step-fraction", "0.2")
    assert code == 2 and len(err.splitlines()) == 1 and "--max-torque" in err
    # a bad number: argparse's one line
    code, _, err = _cli(capsys, *base, "--profile", "yric", "--arm", "--dry-run", "--step-s", "nan")
    assert code == 2 and len(err.splitlines()) == 1


def test_commission_on_a_real_bus_without_direction_check_marks_the_rows(capsys, tmp_path):
    # A real bus (virtual) with nobody answering: the start-up of yric has no waits, the feedback
    # never comes, the bench stops on it (exit 1) with zero torque; nothing is recorded as a pass.
    bus = f"virtual:com-{uuid.uuid4().hex[:8]}"
    code, out, err = _cli(capsys, "bench", "commission", "--profile", "yric", "--bus", bus, "--arm",
                          "--no-direction-check", "--no-rt", "--no-log", "--max-gap", "500", "--max-missed", "5000")
    assert code == 1, out + err
    assert "no feedback from FL, FR, RL, RR" in out and "FAIL: 0 of 4 wheels pass" in out
    assert not record_path().exists() or json.loads(record_path().read_text())["records"] == []


def test_bench_arm_with_a_commissioning_pass_from_a_dry_run_rehearsal(capsys, tmp_path):
    # The rehearsal's pass is kept, and a later real --arm on that bus still refuses
    bus = f"virtual:com-{uuid.uuid4().hex[:8]}"
    code, out, err = _cli(capsys, "bench", "commission", "--profile", "yric", "--bus", bus, "--arm", "--dry-run",
                          "--no-rt", "--no-log", "--step-s", "0.2", "--print-every", "100", "--max-gap", "500",
                          "--max-missed", "5000")
    assert code == 0, out + err
    assert "recorded as a dry run" in out
    code, _, err = _cli(capsys, *_bench_args("yric", bus))
    assert code == 2 and "only a dry run" in err


def test_library_refusals_with_overrides():
    from hil.bench.runtime import Bench, BenchConfig

    b = Bench(BenchConfig(profile="odrive", bus="virtual:x", arm=True, controller="off"))
    assert len(b.arming_refusals()) == 2
    assert b.arming_refusals(accept_no_device_watchdog=True, skip_commission=True) == []
    with pytest.raises(HilError):
        b.check_arming()
    b = Bench(BenchConfig(profile="odrive", bus="virtual:x", arm=False, controller="off"))
    assert b.arming_refusals() == []


# -- against the vendor-faithful simulators (picked by the copy's own [device] model) ----------
def vendor_copy(directory: Path, shipped: str, edits: list[tuple[str, str]]) -> str:
    """A shipped vendor profile with text edits (the user's mistake), its DBC path made absolute,
    its golden vectors left out (they would refuse the copy at load: they are the other check)."""
    text = (PROFILES / f"{shipped}.toml").read_text()
    dbc = re.search(r'^dbc = "([^"]+)"', text, re.M).group(1)
    text = text.replace(f'dbc = "{dbc}"', f'dbc = "{(PROFILES / dbc).resolve().as_posix()}"', 1)
    if "# -- golden vectors" in text:
        text = text[:text.index("# -- golden vectors")]
    text = re.sub(r"\n\[\[vectors\]\][\s\S]*$", "\n", text)
    for old, new in edits:
        assert old in text, old
        text = text.replace(old, new, 1)
    p = directory / f"{shipped}-edited.toml"
    p.write_text(text)
    return str(p)


def test_odrive_copy_without_the_mirrored_sign_fails_fr_on_the_vendor_simulator(tmp_path):
    # The shipped installation has FR and RR mounted mirrored (the ODrive simulator models it,
    # whatever the profile says); a copy that forgets FR's sign = -1 drives FR backwards.
    prof = vendor_copy(tmp_path, "odrive", [("FR = { node_id = 1, sign = -1 }", "FR = { node_id = 1 }")])
    com, res = commission(prof, tmp_path, step_s=0.3)
    assert com.sims.faithful and com.sims.device == "odrive"
    rows = rows_by_wheel(res)
    assert [w for w, r in rows.items() if not r.passed] == ["FR"], format_table(res.rows)
    assert rows["FR"].direction.startswith("backward") and any("wrong sign" in w for w in rows["FR"].reasons)


def test_odrive_copy_with_a_wrong_torque_constant_fails_every_wheel(tmp_path):
    # kt 1.0 N*m/A in the profile, 2.0 in the device: the Iq the axes report reads as half the torque
    prof = vendor_copy(tmp_path, "odrive", [("torque_constant = 2.0 }", "torque_constant = 1.0 }")])
    _, res = commission(prof, tmp_path, step_s=0.3)
    assert not res.passed and all(not r.passed for r in res.rows), format_table(res.rows)
    for r in res.rows:
        assert r.steps[0].reported / r.steps[0].commanded == pytest.approx(0.5, abs=0.1)


def test_hx400_copy_with_another_data_id_fails_the_start_up_on_the_reference_simulator(tmp_path):
    # The front torque group protected with a different data-ID list: the device (the shipped
    # protocol) rejects every such frame, the front wheels never enable, nothing is stepped.
    old = "data_id = [0x11, 0x22, 0x33, 0x44, 0x55, 0x66, 0x77, 0x88, 0x99, 0xAA, 0xBB, 0xCC, 0xDD, 0xEE, 0xF1, 0x0F]"
    new = "data_id = [0x12, 0x23, 0x34, 0x45, 0x56, 0x67, 0x78, 0x89, 0x9A, 0xAB, 0xBC, 0xCD, 0xDE, 0xEF, 0xF2, 0x1F]"
    prof = vendor_copy(tmp_path, "hx400", [(old, new)])
    com, res = commission(prof, tmp_path, step_s=0.3)
    assert com.sims.faithful
    assert not res.passed and res.exit_code == 1
    assert not res.bench.started or res.bench.fault, res.bench.reason
    assert res.bench.max_abs_torque_sent == 0.0  # no torque step was ever sent


def test_commission_dry_run_needs_no_arm(capsys, tmp_path):
    """`hil bench commission --dry-run` rehearses without --arm, as `hil bench --dry-run` does:
    nothing is sent, the simulated inverters get the steps (behaviour changed: it refused)."""
    code, out, err = _cli(capsys, "bench", "commission", "--profile", "yric", "--bus", f"virtual:com-{uuid.uuid4().hex[:8]}",
                          "--dry-run", "--no-rt", "--no-log", "--print-every", "100")
    assert code == 0, err
    assert "PASS" in out and "FL" in out
