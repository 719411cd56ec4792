"""The vendor simulators' wire format against the vendors' documented example frames.

Raw bytes only: the frames below are the golden vectors of the shipped profiles (each with its
source: the vendor's documentation, a real candump, a vendor-protocol crate), sent to and read
from the simulators without any profile or DBC, so the simulators are held against the vendor,
not against our own decoding.
"""

from __future__ import annotations

import uuid

import can
import pytest

from hil.profiles import get_port
from hil.simdevices.cascadia import CascadiaInverters
from hil.simdevices.odrive import OdriveInverters
from hil.simdevices.vesc import VescInverters

TICK = 0.001


class Wire:
    """Simulated inverters on a `local` channel and a raw-frame master on the same channel."""

    def __init__(self, cls, profile: str, wheel_speed: float = 0.0) -> None:
        ch = f"wire-{uuid.uuid4().hex[:8]}"
        self.buses = []
        self.master = self._bus(ch)
        self.sims = cls(get_port(profile), lambda: self._bus(ch), TICK, wheel_speed=wheel_speed)
        self.k = 0
        self.frames: list[can.Message] = []

    def _bus(self, ch):
        b = can.Bus(interface="local", channel=ch)
        self.buses.append(b)
        return b

    def send(self, frame_id: int, hex_bytes: str, extended: bool = False) -> None:
        self.master.send(can.Message(arbitration_id=frame_id, data=bytes.fromhex(hex_bytes), is_extended_id=extended))

    def run(self, seconds: float) -> None:
        for _ in range(round(seconds / TICK)):
            self.sims.step(self.k * TICK)
            self.k += 1
            while (m := self.master.recv(0.0)) is not None:
                self.frames.append(m)

    def last(self, frame_id: int, extended: bool = False) -> bytes:
        return bytes(next(m for m in reversed(self.frames)
                          if m.arbitration_id == frame_id and m.is_extended_id == extended).data)

    def close(self) -> None:
        for b in self.buses:
            b.shutdown()


@pytest.fixture
def wire():
    made = []

    def make(cls, profile, **kw):
        w = Wire(cls, profile, **kw)
        made.append(w)
        return w

    yield make
    for w in made:
        w.close()


def test_odrive_idle_heartbeat_is_the_real_candump(wire):
    # ODrive forum, 'CAN interface available for testing' (post 83): can0 001 [8] 00 00 00 00 01 00 00 00
    w = wire(OdriveInverters, "odrive")
    w.run(0.002)
    assert w.last(0x001) == bytes.fromhex("00 00 00 00 01 00 00 00")


def test_odrive_takes_the_documented_torque_frame_after_closed_loop(wire):
    w = wire(OdriveInverters, "odrive")
    w.send(0x020 | 0x00B, "01 00 00 00 01 00 00 00")  # node 1 Set_Controller_Mode TORQUE_CONTROL, PASSTHROUGH
    w.send(0x020 | 0x007, "08 00 00 00")  # Set_Axis_State CLOSED_LOOP_CONTROL (the docs' 0x047 is node 2)
    w.send(0x02E, "00 00 C0 3F")  # ODrive docs: node 1 Set_Input_Torque 1.5 N*m
    w.run(0.2)
    fr = w.sims.nodes[1]
    assert fr.state == 8 and fr.model.torque == pytest.approx(1.5, abs=1e-9)  # the motor's own frame
    assert w.last(0x021)[4] == 8  # its heartbeat: CLOSED_LOOP_CONTROL
    assert all(n.state == 1 for i, n in enumerate(w.sims.nodes) if i != 1)  # the others: untouched, IDLE
    # Get_Iq of node 1: Iq measured = 1.5 N*m / 2.0 N*m/A = 0.75 A = 0x3F400000
    assert w.last(0x034)[4:] == bytes.fromhex("00 00 40 3F")


def test_vesc_takes_the_documented_set_current_frame(wire):
    # bldc comm_can.md: CAN_PACKET_SET_CURRENT of 51 A to VESC ID 23 is ID 0x0117, bytes 00 00 C7 38
    w = wire(VescInverters, "vesc")
    w.send(0x0117, "00 00 C7 38", extended=True)
    w.run(0.2)
    rl = w.sims.nodes[2]
    assert rl.current == 51.0 and rl.model.torque == pytest.approx(76.5)  # 51 A x 1.5 N*m/A
    assert all(n.current == 0.0 for i, n in enumerate(w.sims.nodes) if i != 2)


def test_vesc_status_encodes_as_the_documented_frame(wire):
    # bldc comm_can.md, CAN_PACKET_STATUS from VESC 24 (0x0918): ERPM -15000, current -12.3 A ->
    # FF FF C5 68 FF 85 (duty, bytes 6-7, is not simulated: 0)
    w = wire(VescInverters, "vesc", wheel_speed=-104.71975511965977)  # -1000 r/min x 15 pole pairs
    w.run(0.01)
    assert w.last(0x0918, extended=True) == bytes.fromhex("FF FF C5 68 00 00 00 00")
    # -1000 r/min is Table 2's peak speed, where the motor makes no drive torque: the current half
    # of the vector at half the speed (-7500 ERPM = FF FF E2 B4)
    w = wire(VescInverters, "vesc", wheel_speed=-104.71975511965977 / 2)
    w.send(0x0118, "FF FF CF F2", extended=True)  # SET_CURRENT -12.302 A (-12302 mA)
    w.run(0.2)
    assert w.last(0x0918, extended=True) == bytes.fromhex("FF FF E2 B4 FF 85 00 00")


def test_cascadia_takes_the_documented_command_after_the_lockout_release(wire):
    w = wire(CascadiaInverters, "cascadia")
    w.send(0x1C0, "64 00 00 00 01 01 00 00")  # FR: 10.0 N*m forward, enabled - but still locked out
    w.run(0.01)
    assert not w.sims.nodes[1].enabled and w.sims.nodes[1].lockout
    w.send(0x1C0, "00 00 00 00 00 00 00 00")  # FSAE-2017-PCM: the disable command that releases the lockout
    w.run(0.01)
    w.send(0x1C0, "64 00 00 00 01 01 00 00")
    w.run(0.2)
    fr = w.sims.nodes[1]
    assert fr.enabled and fr.model.torque == pytest.approx(10.0)
    # its internal states as the documented vector: VSM 6, PWM 12 kHz, inverter state 3, enable 1, lockout 0, forward
    assert w.last(0x1AA) == bytes.fromhex("06 0C 03 00 00 00 01 01")
    assert w.last(0x1AC)[2:4] == bytes.fromhex("64 00")  # torque feedback 10.0 N*m


def test_cascadia_command_timeout_fault_word_is_the_documented_frame(wire):
    w = wire(CascadiaInverters, "cascadia")
    w.send(0x3C0, "00 00 00 00 01 00 00 00")
    w.run(1.2)  # silence past the 1 s CAN timeout
    # Cascadia fault codes 0x0AB at RR's offset: run fault lo bit 11, CAN command message lost
    assert w.last(0x3AB) == bytes.fromhex("00 00 00 00 00 08 00 00")
    assert w.last(0x3AA)[0] == 7 and w.last(0x3AA)[6] == 0x80  # blink fault code; lockout set again
    w.send(0x3C1, "14 00 01 00 00 00 00 00")  # write 0 to parameter 20: clear faults ...
    w.send(0x3C0, "00 00 00 00 01 00 00 00")  # ... and the command stream again (else it faults again)
    w.run(0.01)
    assert w.sims.nodes[3].run_fault == 0 and w.sims.nodes[3].vsm == 5  # the disabled command released the lockout
    assert w.last(0x3C2)[:3] == bytes.fromhex("14 00 01")  # the parameter response: write success


@pytest.mark.parametrize("cls, profile, ids, extended", [
    (OdriveInverters, "odrive", [n << 5 | c for n in range(4) for c in range(32)], False),
    (VescInverters, "vesc", [c << 8 | v for v in range(21, 25) for c in range(64)], True),
    (CascadiaInverters, "cascadia", [b + o for o in (0, 0x100, 0x200, 0x300) for b in range(0x0A0, 0x0D0)], False),
])
def test_short_frames_to_every_command_id_are_ignored_and_counted_never_a_crash(wire, cls, profile, ids, extended):
    """Hostile input: every command ID of every device, 0 to 3 data bytes (shorter than any
    payload the simulators decode). Nothing is enabled, no torque, the frames counted."""
    w = wire(cls, profile)
    for fid in ids:
        for n in range(4):
            w.send(fid, "FF" * n, extended=extended)
        w.run(0.001)
    w.run(0.01)
    assert all(d.model.torque == 0.0 for d in w.sims.nodes)
    assert sum(d.ignored_frames for d in w.sims.nodes) > 0


def test_a_nan_torque_set_point_gives_no_torque(wire):
    w = wire(OdriveInverters, "odrive")
    w.send(0x00B, "01 00 00 00 01 00 00 00")
    w.send(0x007, "08 00 00 00")
    w.send(0x00E, "00 00 C0 3F")  # 1.5 N*m
    w.run(0.05)
    assert w.sims.nodes[0].model.torque == pytest.approx(1.5)
    w.send(0x00E, "00 00 C0 7F")  # NaN
    w.run(0.1)
    assert w.sims.nodes[0].model.torque == 0.0
