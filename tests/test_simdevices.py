"""Vendor-faithful simulated inverters (`hil.simdevices`): start-ups, profile mistakes, watchdogs.

Every test here runs in simulated time (`tests/simrig.py`: the simulators and a minimal torque
master speaking a profile through the project's own sequence runner and codec), except the one
dry run of `hil bench`, which asserts no timing. The point of the vendor simulators is the
contrast: a profile mistake (scale, sign, enable encoding, state request, CRC data ID) that the
generic simulator cannot see - it speaks the profile as written - fails against the vendor one.
The wire-format checks against the vendors' documented frames are in test_simdevices_wire.py.
"""

from __future__ import annotations

import re
import struct
from pathlib import Path

import pytest

from hil.profiles.schema import shipped_profiles_dir
from hil.simdevices import GenericInverters, ReferenceInverters, simulated_inverters
from hil.simdevices.cascadia import CascadiaInverters
from hil.simdevices.odrive import OdriveInverters
from hil.simdevices.vesc import VescInverters
from sim_ecu.stand import WheelStand
from simrig import Rig

TORQUES = (10.0, 20.0, -30.0, 40.0)  # N*m per wheel FL FR RL RR, vehicle frame (as the controller asks)


def profile_copy(tmp_path: Path, name: str, edits=(), *, dbc_edits=(), new_name: str | None = None,
                 vectors: bool = True) -> str:
    """A copy of shipped profile `name` with text replacements (each must match), its DBC either
    referenced in place or copied with `dbc_edits`; `vectors=False` leaves out its golden vectors
    (a user's profile without any: the shipped ones catch a scale, sign or CRC mistake at load)."""
    src_dir = shipped_profiles_dir()
    text = (src_dir / f"{name}.toml").read_text()
    if not vectors:
        text = text.split("# -- golden vectors")[0]
    dbc_rel = re.search(r'^dbc = "([^"]+)"', text, re.M).group(1)
    dbc = (src_dir / dbc_rel).resolve()
    if dbc_edits:
        dtext = dbc.read_text()
        for a, b in dbc_edits:
            assert a in dtext, a
            dtext = dtext.replace(a, b)
        dbc = tmp_path / f"{new_name or name}.dbc"
        dbc.write_text(dtext)
    text = text.replace(f'dbc = "{dbc_rel}"', f'dbc = "{dbc}"', 1)
    text = text.replace(f'name = "{name}"', f'name = "{new_name or name + "-copy"}"', 1)
    for a, b in edits:
        assert a in text, a
        text = text.replace(a, b)
    p = tmp_path / f"{new_name or name + '-copy'}.toml"
    p.write_text(text)
    return str(p)


def run(profile, *, sims=simulated_inverters, torques=TORQUES, follow: float = 0.3, **kw) -> Rig:
    """Start-up, then `follow` s of the torque command; the rig is returned closed."""
    rig = Rig(profile, sims=sims, **kw)
    try:
        if rig.start():
            rig.torques = torques
            rig.run(follow)
    finally:
        rig.close()
    return rig


def motor_torques(rig: Rig) -> list[float]:
    return [n.model.torque for n in rig.sims.nodes]


# -- the factory ----------------------------------------------------------------------------
@pytest.mark.parametrize("profile, cls", [("odrive", OdriveInverters), ("vesc", VescInverters),
                                          ("cascadia", CascadiaInverters), ("yric", ReferenceInverters),
                                          ("yric-fd", ReferenceInverters), ("hx400", ReferenceInverters)])
def test_the_factory_picks_the_device_model(profile, cls):
    rig = Rig(profile)
    rig.close()
    assert type(rig.sims) is cls and rig.sims.faithful
    assert rig.sims.device == rig.port.profile.device.model
    assert "\n" not in rig.sims.note and rig.sims.device in rig.sims.note


def test_a_profile_without_a_device_model_gets_the_generic_simulator_and_says_it(tmp_path):
    p = profile_copy(tmp_path, "vesc", [('[device]\nmodel = "vesc"\n', '[device]\n')], new_name="vesc-nomodel")
    rig = Rig(p)
    rig.close()
    assert type(rig.sims) is GenericInverters and not rig.sims.faithful
    assert "cannot catch a mistake" in rig.sims.note


def test_the_reference_of_an_fd_profile_is_the_fd_protocol():
    rig = Rig("yric-fd")
    rig.close()
    assert rig.sims.port.name == "yric-fd"


# -- shipped profiles against their vendor simulator -----------------------------------------
@pytest.mark.parametrize("profile", ["odrive", "vesc", "cascadia", "yric", "yric-fd", "hx400"])
def test_the_shipped_profile_starts_its_device_and_its_torque_reaches_the_motor(profile):
    rig = run(profile, wheel_speed=10.0)
    assert rig.sequence.done, rig.sequence.failed
    mounting = getattr(rig.sims, "mounting", (1, 1, 1, 1))
    for i, (f, tq) in enumerate(zip(rig.feedback, TORQUES)):
        assert f.state == "ENABLED"
        # the motor's own torque (its frame: a mirrored motor turns the car's + into its -) ...
        # (VESC: the command's 1 mA resolution x 1.5 N*m/A = 1.5 mN*m)
        assert rig.sims.nodes[i].model.torque == pytest.approx(mounting[i] * tq, abs=2e-3)
        # ... and what the profile reads back from the device's frames, at the wire's resolution
        # (VESC: 0.1 A x 1.5 N*m/A; Cascadia: 0.1 N*m; speed in whole r/min)
        assert f.torque == pytest.approx(tq, abs=0.16)
        assert f.speed == pytest.approx(10.0, abs=0.11)


def test_a_dry_run_of_the_bench_with_the_shipped_odrive_profile_prints_the_simulator(capsys, monkeypatch):
    from hil.cli import main
    from simclock import use_sim_clock

    use_sim_clock(monkeypatch)  # the bench on a simulated clock: its start-up waits hold at any load

    rc = main(["bench", "--profile", "odrive", "--bus", "virtual:simdev-dry", "--dry-run", "--arm",
               "--controller", "off", "--duration", "0.2", "--no-log", "--max-missed", "500", "--max-gap", "200",
               "--print-every", "10"])
    out = capsys.readouterr().out
    assert rc == 0, out
    notes = [ln for ln in out.splitlines() if ln.startswith("bench: simulated inverters:")]
    assert len(notes) == 1 and "odrive (vendor-faithful" in notes[0]
    assert "start-up complete" in out and "STOP: end of the scenario" in out


def test_a_failed_start_up_in_a_dry_run_says_what_the_device_reported(tmp_path, capsys, monkeypatch):
    """The enable bit encoded the wrong way round (OFF = 1): the Cascadia sees enable = 1 where
    the start-up means "disabled", so its lockout is never released. The stop line names the
    wheels and the awaited state; the next line what the inverters themselves last reported."""
    from hil.cli import main
    from simclock import use_sim_clock

    use_sim_clock(monkeypatch)  # the start-up fails for the profile's sake, never the machine's

    p = profile_copy(tmp_path, "cascadia", [("values = { OFF = 0, ENABLE = 1 }", "values = { OFF = 1, ENABLE = 0 }")], vectors=False)  # the vectors catch it at load now; here: the simulated device
    rc = main(["bench", "--profile", p, "--bus", "virtual:simdev-fail", "--dry-run", "--arm", "--controller", "off",
               "--duration", "0.2", "--no-log", "--max-missed", "500", "--max-gap", "200", "--print-every", "10"])
    out = capsys.readouterr().out
    assert rc != 0, out
    lines = out.splitlines()
    stop = next(i for i, ln in enumerate(lines) if "STOP: start-up:" in ln)
    assert "did not report READY" in lines[stop] and "FL (OFF)" in lines[stop]
    assert lines[stop + 1].startswith("bench: simulated cascadia inverters report: FL VSM wait (VSM 4), enable 0, "
                                      "lockout 1")


# -- profile mistakes: caught by the vendor simulator, not by the generic one ---------------
def test_cascadia_torque_factor_1_instead_of_0_1_gives_a_tenth_of_the_torque(tmp_path):
    p = profile_copy(tmp_path, "cascadia", dbc_edits=[(' SG_ Torque_Command : 0|16@1- (0.1,0) [-3276.8|3276.7]',
                                                       ' SG_ Torque_Command : 0|16@1- (1,0) [-32768|32767]')],
                     new_name="cascadia-factor1", vectors=False)
    vendor = run(p)
    generic = run(p, sims=GenericInverters)
    assert vendor.sequence.done and generic.sequence.done
    assert motor_torques(vendor) == pytest.approx([t / 10.0 for t in TORQUES], abs=1e-6)  # 10 N*m -> raw 10 -> 1 N*m
    assert motor_torques(generic) == pytest.approx(TORQUES, abs=1e-6)  # the mistake passes unseen


def test_odrive_torque_constant_wrong_reads_back_a_wrong_torque(tmp_path):
    p = profile_copy(tmp_path, "odrive", [("torque_constant = 2.0 }", "torque_constant = 1.0 }")], vectors=False)  # the vectors catch it at load now; here: the simulated device
    vendor = run(p)
    generic = run(p, sims=GenericInverters)
    # the axis makes the commanded torque; its Iq (torque / 2.0 N*m/A) read with kt = 1.0: half
    assert [f.torque for f in vendor.feedback] == pytest.approx([t / 2.0 for t in TORQUES], abs=1e-4)
    assert [f.torque for f in generic.feedback] == pytest.approx(TORQUES, abs=1e-4)


def test_cascadia_enable_encoded_the_wrong_way_round_never_enables(tmp_path):
    p = profile_copy(tmp_path, "cascadia", [("values = { OFF = 0, ENABLE = 1 }", "values = { OFF = 1, ENABLE = 0 }")], vectors=False)  # the vectors catch it at load now; here: the simulated device
    vendor = run(p)
    generic = run(p, sims=GenericInverters)
    assert vendor.sequence.failed is not None and "did not report READY" in vendor.sequence.failed
    assert all(not n.enabled and n.lockout for n in vendor.sims.nodes)  # enable = 1 first: never released
    assert motor_torques(vendor) == [0.0] * 4
    assert generic.sequence.done and motor_torques(generic) == pytest.approx(TORQUES, abs=1e-6)


def test_cascadia_enable_without_the_disabled_command_first_stays_locked_out(tmp_path):
    """No lockout declared and no OFF step: the inverter never sees enable = 0. (The profile checker
    refuses this while `lockout = true` is declared; a profile that forgets the declaration passes
    it.) The generic simulator's model also wants a disabled command first, so it fails too: here
    the vendor simulator adds the reason, the lockout bit its internal states show."""
    p = profile_copy(tmp_path, "cascadia", [(", lockout = true", ""),
                                            ('[[startup]]\nmode = "OFF"\nfor_ms = 20\n\n[[startup]]\nwait_state = "READY"\n'
                                             'timeout_ms = 250\n\n', "")])
    rig = run(p)
    assert rig.sequence.failed is not None
    assert all(n.lockout and n.vsm == 4 for n in rig.sims.nodes)
    assert "lockout 1" in rig.sims.report()


def test_odrive_wrong_closed_loop_value_stays_idle(tmp_path):
    p = profile_copy(tmp_path, "odrive", [("values = { IDLE = 1, CLOSED_LOOP_CONTROL = 8 }",
                                           "values = { IDLE = 1, CLOSED_LOOP_CONTROL = 7 }")],
                     vectors=False)  # the vectors catch it at load now; here: the simulated device
    vendor = run(p)
    generic = run(p, sims=GenericInverters)
    assert vendor.sequence.failed is not None and "did not report ENABLED" in vendor.sequence.failed
    assert all(n.state == 1 for n in vendor.sims.nodes)  # IDLE
    assert generic.sequence.done


def test_odrive_without_torque_control_mode_does_not_follow_the_torque(tmp_path):
    """Set_Controller_Mode left out: the axis enters closed loop in its power-up POSITION_CONTROL,
    where Set_Input_Torque is no set-point: the start-up completes but no torque is made."""
    p = profile_copy(tmp_path, "odrive", [('[[startup]]\nsend = { message = "Set_Controller_Mode", signals = '
                                           '{ Control_Mode = 1, Input_Mode = 1 } }\n\n', "")])
    vendor = run(p)
    generic = run(p, sims=GenericInverters)
    assert vendor.sequence.done and generic.sequence.done
    assert motor_torques(vendor) == [0.0] * 4
    assert [abs(t) for t in motor_torques(generic)] == pytest.approx([abs(t) for t in TORQUES], abs=1e-6)


def test_odrive_profile_without_the_mirrored_sign_turns_the_right_wheels_backwards(tmp_path):
    """The shipped installation has FR and RR mounted mirrored. A profile that forgets `sign = -1`
    makes the car's forward torque the mirrored motors' forward torque: the stand's wheel (its own
    speed sensor, the installation's truth) turns backwards. The generic simulator has no frame of
    its own: every wheel turns forwards."""
    p = profile_copy(tmp_path, "odrive", [("FR = { node_id = 1, sign = -1 }", "FR = { node_id = 1 }"),
                                          ("RR = { node_id = 3, sign = -1 }", "RR = { node_id = 3 }")], vectors=False)
    drive = (20.0, 20.0, 20.0, 20.0)
    vendor = run(p, torques=drive, stand=WheelStand(), follow=0.5)
    generic = run(p, sims=GenericInverters, torques=drive, stand=WheelStand(), follow=0.5)
    fl, fr, rl, rr = vendor.sims.stand.wheel_speed()
    assert fl > 1.0 and rl > 1.0 and fr < -1.0 and rr < -1.0
    assert all(w > 1.0 for w in generic.sims.stand.wheel_speed())
    # and the shipped profile (with its signs) turns all four forwards on the vendor simulator
    shipped = run("odrive", torques=drive, stand=WheelStand(), follow=0.5)
    assert all(w > 1.0 for w in shipped.sims.stand.wheel_speed())
    assert shipped.sims.stand.mounting == (1, -1, 1, -1)


def test_hx400_with_another_crc_data_id_is_rejected_by_the_reference_device(tmp_path):
    old = "data_id = [0x11, 0x22, 0x33, 0x44, 0x55, 0x66, 0x77, 0x88, 0x99, 0xAA, 0xBB, 0xCC, 0xDD, 0xEE, 0xF1, 0x0F]"
    new = "data_id = [0x12, 0x23, 0x34, 0x45, 0x56, 0x67, 0x78, 0x89, 0x9A, 0xAB, 0xBC, 0xCD, 0xDE, 0xEF, 0xF2, 0x1F]"
    p = profile_copy(tmp_path, "hx400", [(old, new, )], vectors=False)  # the front axle's list = the rear's
    vendor = run(p)
    generic = run(p, sims=GenericInverters)
    assert vendor.sequence.failed is not None
    front = vendor.sims.nodes[:2]  # HX_TORQUE_GROUP_F: every frame carries a CRC over the wrong data ID
    assert all(n.model.invalid_commands > 0 and n.model.valid_commands == 0 for n in front)
    assert "FL" in vendor.sequence.failed and "FR" in vendor.sequence.failed
    assert generic.sequence.done and all(n.model.invalid_commands == 0 for n in generic.sims.nodes)


def test_hx400_with_another_crc_init_on_the_state_requests_never_reaches_closed_loop(tmp_path):
    """HX_SET_STATE with CRC init 0xFF instead of 0x00: the reference device rejects every state
    request, so CLOSED_LOOP is never entered; the generic simulator checks the CRC the profile's
    way and lets it pass."""
    old = ('constants = { RequestKey = 0xA5 }\ne2e = { preset = "crc8", counter = "Counter", counter_modulo = 15, '
           'crc = "Crc", poly = 0x31, init = 0x00')
    p = profile_copy(tmp_path, "hx400", [(old, old.replace("init = 0x00", "init = 0xFF"))], vectors=False)
    vendor = run(p)
    generic = run(p, sims=GenericInverters)
    assert vendor.sequence.failed is not None and "did not report ENABLED" in vendor.sequence.failed
    assert motor_torques(vendor) == [0.0] * 4
    assert generic.sequence.done and motor_torques(generic) == pytest.approx(TORQUES, abs=1e-6)


# -- the vendor watchdogs --------------------------------------------------------------------
def _heartbeats(rig: Rig, node: int) -> list[tuple[float, int, int]]:
    return [(m.timestamp, *struct.unpack_from("<IB", m.data)) for m in rig.frames
            if not m.is_extended_id and m.arbitration_id == node << 5 | 0x001]


def test_odrive_with_its_watchdog_enabled_drops_to_idle_with_the_watchdog_error(tmp_path):
    p = profile_copy(tmp_path, "odrive", [("watchdog = { timeout_ms = 100, enabled_by_default = false }",
                                           "watchdog = { timeout_ms = 100, enabled_by_default = false, enabled = true }")])
    rig = Rig(p)
    try:
        assert rig.start()
        rig.torques = TORQUES
        rig.run(0.2)
        assert all(n.model.torque != 0.0 for n in rig.sims.nodes)
        rig.silent = True
        t_silent = rig.t
        rig.run(0.09)  # within the 100 ms timeout: still in closed loop
        assert all(n.state == 8 for n in rig.sims.nodes)
        rig.run(0.3)
    finally:
        rig.close()
    for i, n in enumerate(rig.sims.nodes):
        assert n.state == 1 and n.error == 0x800 and n.model.torque == 0.0
        t, error, state = _heartbeats(rig, i)[-1]
        assert t > t_silent + 0.1 and error == 0x800 and state == 1  # on the wire: IDLE, WATCHDOG_TIMER_EXPIRED
    assert all(f.state == "FAULT" for f in rig.feedback)  # the profile reads it as a fault


def test_odrive_watchdog_off_by_default_keeps_the_axis_in_closed_loop():
    rig = Rig("odrive")
    try:
        assert rig.start()
        rig.silent = True
        rig.run(0.5)
    finally:
        rig.close()
    assert all(n.state == 8 and n.error == 0 for n in rig.sims.nodes)


def test_cascadia_faults_on_a_silent_command_stream(tmp_path):
    rig = Rig("cascadia")
    try:
        assert rig.start()
        rig.torques = TORQUES
        rig.run(0.1)
        rig.silent = True
        rig.run(0.95)  # the 1 s CAN timeout has not passed
        assert all(n.enabled for n in rig.sims.nodes)
        rig.run(0.3)
    finally:
        rig.close()
    for i, n in enumerate(rig.sims.nodes):
        assert n.vsm == 7 and not n.enabled and n.lockout and n.model.torque == 0.0
        faults = [m for m in rig.frames if m.arbitration_id == 0x0AB + 0x100 * i]
        assert struct.unpack_from("<H", faults[-1].data, 4)[0] == 0x0800  # run fault lo: CAN command message lost
    assert all(f.state == "FAULT" for f in rig.feedback)


def test_vesc_releases_the_current_after_its_timeout():
    rig = Rig("vesc")
    try:
        assert rig.start()
        rig.torques = TORQUES
        rig.run(0.1)
        rig.silent = True
        rig.run(0.95)  # timeout_msec 1000: the current is still applied
        assert motor_torques(rig) == pytest.approx(TORQUES, abs=2e-3)  # 1 mA x 1.5 N*m/A resolution
        rig.run(0.3)
    finally:
        rig.close()
    assert all(n.timed_out for n in rig.sims.nodes)
    assert motor_torques(rig) == [0.0] * 4
    status = [m for m in rig.frames if m.is_extended_id and m.arbitration_id == 9 << 8 | 21]
    assert struct.unpack_from(">h", status[-1].data, 4)[0] == 0  # STATUS: motor current 0 A


def test_odrive_over_speed_drops_the_axis_to_idle_with_controller_failed():
    """The motor past 1.2 x Table 2's peak speed (1200 r/min = 125.7 rad/s): the model trips, the
    axis drops to IDLE with CONTROLLER_FAILED (0x200) in its heartbeat, and refuses closed loop
    while the error stands; Clear_Errors clears it once the speed is back."""
    rig = Rig("odrive", wheel_speed=130.0)
    try:
        assert not rig.start()
        assert all(n.state == 1 and n.error & 0x200 for n in rig.sims.nodes)
        assert all(_heartbeats(rig, i)[-1][1:] == (0x200, 1) for i in range(4))
        assert all(f.state == "FAULT" for f in rig.feedback)
        rig.sims.wheel_speed = 10.0
        for i in range(4):
            rig.send(f"Clear_Errors_N{i}", {})
        rig.run(0.01)
        assert all(n.error == 0 and n.state == 1 for n in rig.sims.nodes)
    finally:
        rig.close()
