"""A simulated VESC motor controller per wheel, speaking the VESC CAN protocol on the wire.

Written from the vendor's firmware (vedderb/bldc: `comm/comm_can.c`, `timeout.c`,
`applications/appconf_default.h`, `documentation/comm_can.md`), not from our DBC or profile:

- extended 29-bit frame ID = command << 8 | controller ID; payloads big-endian scaled integers;
- CAN_PACKET_SET_CURRENT (1): int32 current x 1000 (A); CAN_PACKET_SET_CURRENT_BRAKE (2): int32
  x 1000, a braking current (against the rotation); each resets the command timeout
  (`timeout_reset()`);
- no enable and no state: the controller follows the current set-point. When no command arrived
  for `timeout_msec` (App Settings > General, default 1000 ms; 0 disables it) it applies the
  timeout brake current (default 0 A): the motor current falls to zero (`timeout.c`);
- cyclic CAN_PACKET_STATUS (9): int32 electrical r/min, int16 motor current x 10 (A), int16 duty
  cycle x 1000, at the configured CAN status rate.

Not modelled: duty, speed and position commands (SET_DUTY, SET_RPM, SET_POS: counted as ignored),
the other STATUS_2..6 messages, the controller's own current limits below Table 2's peak torque,
the duty cycle (reported 0), faults (the VESC reports none on CAN: a fault shows as zero current).
"""

from __future__ import annotations

import math
import struct

import can

from hil.simdevices.device import Every, VendorDevice, VendorInverters
from hil.profiles.schema import Watchdog
from sim_ecu.inverter import InverterFault

# -- the simulated installation: the shipped profile dbc/profiles/vesc.toml's header -----------
CONTROLLER_IDS = (21, 22, 23, 24)  # FL FR RL RR
MOUNTING = (1, 1, 1, 1)  # the shipped profile flips no wheel
TORQUE_CONSTANT = 1.5  # N*m/A: torque = kt x motor current
POLE_PAIRS = 15  # the status reports electrical r/min
STATUS_RATE = 0.004  # s: "CAN status message rate 250 Hz"

# -- comm_can.c / datatypes.h command IDs -------------------------------------------------------
SET_DUTY, SET_CURRENT, SET_CURRENT_BRAKE, SET_RPM, SET_POS, STATUS = 0, 1, 2, 3, 4, 9


class VescController(VendorDevice):
    vendor = "vesc"

    def __init__(self, wheel, bus, tick, motor, watchdog) -> None:
        super().__init__(wheel, bus, tick, motor, watchdog)
        self.controller_id = CONTROLLER_IDS[wheel]
        self.current = 0.0  # A, the set-point
        self.brake = False  # the set-point is a braking current
        self.last_command: float | None = None
        self.timed_out = False
        self.status = Every(STATUS_RATE)

    def mine(self, msg: can.Message) -> bool:
        return msg.is_extended_id and msg.arbitration_id & 0xFF == self.controller_id

    def receive(self, msg: can.Message, now: float) -> None:
        cmd = msg.arbitration_id >> 8
        data = bytes(msg.data)
        if cmd in (SET_CURRENT, SET_CURRENT_BRAKE) and len(data) >= 4:
            self.current = struct.unpack_from(">i", data)[0] / 1000.0
            self.brake = cmd == SET_CURRENT_BRAKE
            self.last_command = now
            self.timed_out = False
        else:
            self.ignored_frames += 1

    def supervise(self, now: float) -> None:
        wd = self.watchdog
        if (wd.active and wd.timeout_s > 0.0 and self.last_command is not None
                and now - self.last_command > wd.timeout_s):
            self.timed_out = True
            self.current, self.brake = 0.0, True  # the timeout brake current, 0 A by default

    def power_stage(self) -> tuple[bool, float]:
        if self.timed_out or self.current == 0.0:
            return False, 0.0
        if self.brake:  # against the rotation; nothing at standstill
            if abs(self.speed) < 1e-6:
                return False, 0.0
            return True, -math.copysign(abs(self.current) * TORQUE_CONSTANT, self.speed)
        return True, self.current * TORQUE_CONSTANT

    def on_model_fault(self, faults: InverterFault) -> None:
        self.current = 0.0  # the controller releases the motor; nothing is reported on CAN

    def transmit(self, now: float) -> list[can.Message]:
        if not self.status.due(now):
            return []
        erpm = self.speed * 60.0 / (2.0 * math.pi) * POLE_PAIRS
        amps = self.torque / TORQUE_CONSTANT
        data = struct.pack(">ihh", _clip(round(erpm), 31), _clip(round(amps * 10.0), 15), 0)
        return [can.Message(arbitration_id=STATUS << 8 | self.controller_id, is_extended_id=True, data=data,
                            timestamp=now)]

    def describe(self) -> str:
        what = "timed out (current released)" if self.timed_out else (
            f"{'brake ' if self.brake else ''}current set-point {self.current:g} A")
        return f"{what}, motor current {self.torque / TORQUE_CONSTANT:.1f} A"


def _clip(v: int, bits: int) -> int:
    hi = (1 << bits) - 1
    return max(-hi - 1, min(hi, v))


class VescInverters(VendorInverters):
    device_cls = VescController
    mounting = MOUNTING
    source = "VESC bldc firmware comm_can.c / timeout.c"
    # appconf_default.h: APPCONF_TIMEOUT_MSEC 1000
    default_watchdog = Watchdog(timeout_s=1.0, enabled_by_default=True, enabled=None)
