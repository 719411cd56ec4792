"""A simulated Cascadia Motion CM/PM inverter per wheel, speaking the RMS CAN protocol on the wire.

Written from the vendor's CAN protocol description (Cascadia Motion "CAN Protocol", rev. 6.2:
command message 0x0C0, the broadcast messages at the CAN ID offset, the enable lockout, the
fault words) and the byte layouts other public Cascadia bench programs decode (internal states:
byte 6 bit 0 enable state, bit 7 enable lockout; byte 7 bit 0 direction; run fault lo bit 11
"CAN Command Message Lost Fault"), not from our DBC or profile:

- command 0x0C0 + offset, 8 bytes little-endian: int16 torque command x 10 (N*m), int16 speed
  command (r/min), byte 4 direction (1 forward), byte 5 bit 0 inverter enable, bit 1 discharge,
  bit 2 speed mode, int16 torque limit x 10 (0: the EEPROM limit);
- the enable lockout: after power-up (and after a fault) the inverter ignores enable = 1 until
  it has received a command with enable = 0; the internal-states broadcast shows it (lockout
  bit); VSM state 4 (wait) until then, 5 (ready) once released, 6 (motor running) enabled,
  7 (blink fault code) on a fault;
- the CAN command timeout: once commands have arrived, a silence longer than the timeout faults
  the inverter ("CAN command message lost", run fault lo 0x0800), disables it and sets the
  lockout again;
- faults are cleared by a parameter write (0x0C1 + offset: uint16 address, byte 2 bit 0 write,
  int16 data at bytes 4-5) of 0 to address 20, answered by 0x0C2 + offset (address, write
  success, data); then the lockout again (enable = 0 first);
- broadcasts: 0x0A5 motor position (int16 speed in r/min at bytes 2-3), 0x0AC torque & timer
  (int16 commanded torque x 10, int16 torque feedback x 10, uint32 power-on timer in 3 ms counts),
  0x0AA internal states, 0x0AB fault codes (POST lo/hi, run lo/hi, uint16 each).

Direction: with direction 0 (reverse) the torque command acts in the reverse sense (our reading
of the manual's sign convention); the shipped profile always sends 1.

Not modelled: speed mode (no torque while it is requested), pre-charge and the relays (the DC
bus is taken as charged), discharge, the electrical angle and frequency (reported 0), POST faults,
the torque limit's EEPROM default (Table 2's peak torque stands for it).
"""

from __future__ import annotations

import math
import struct

import can

from hil.simdevices.device import Every, VendorDevice, VendorInverters
from hil.profiles.schema import Watchdog
from sim_ecu.inverter import InverterFault

# -- the simulated installation: the shipped profile dbc/profiles/cascadia.toml's header -------
ID_OFFSETS = (0x000, 0x100, 0x200, 0x300)  # FL FR RL RR (base 0x0A0, 0x1A0, 0x2A0, 0x3A0)
MOUNTING = (1, 1, 1, 1)  # the shipped profile flips no wheel
FAST_RATE = 0.004  # s: 0x0A5 and 0x0AC every 4 ms
SLOW_RATE = 0.100  # s: 0x0AA and 0x0AB every 100 ms

COMMAND, PARAM_COMMAND, PARAM_RESPONSE = 0x0C0, 0x0C1, 0x0C2
MOTOR_POSITION, INTERNAL_STATES, FAULT_CODES, TORQUE_TIMER = 0x0A5, 0x0AA, 0x0AB, 0x0AC
CLEAR_FAULTS_ADDRESS = 20

VSM_WAIT, VSM_READY, VSM_RUNNING, VSM_FAULT = 4, 5, 6, 7
INVERTER_STOP, INVERTER_CLOSED_LOOP = 1, 3
RUN_OVERSPEED, RUN_OVERCURRENT, RUN_INVERTER_OVERTEMP = 0x0001, 0x0002, 0x0008
RUN_CAN_COMMAND_LOST, RUN_MOTOR_OVERTEMP = 0x0800, 0x1000
VSM_NAMES = {4: "VSM wait", 5: "VSM ready", 6: "motor running", 7: "blink fault code"}


class CascadiaInverter(VendorDevice):
    vendor = "cascadia"

    def __init__(self, wheel, bus, tick, motor, watchdog) -> None:
        super().__init__(wheel, bus, tick, motor, watchdog)
        self.offset = ID_OFFSETS[wheel]
        self.vsm = VSM_WAIT
        self.lockout = True
        self.enabled = False
        self.run_fault = 0
        self.torque_command = 0.0  # N*m, as commanded (before the direction)
        self.direction = 1
        self.speed_mode = False
        self.torque_limit = 0.0
        self.last_command: float | None = None
        self.fast = Every(FAST_RATE)
        self.slow = Every(SLOW_RATE)

    def mine(self, msg: can.Message) -> bool:
        return not msg.is_extended_id and msg.arbitration_id - self.offset in (COMMAND, PARAM_COMMAND)

    def receive(self, msg: can.Message, now: float) -> None:
        which = msg.arbitration_id - self.offset
        data = bytes(msg.data)
        if len(data) < 8:
            self.ignored_frames += 1
            return
        if which == COMMAND:
            torque, _speed, direction, flags, limit = struct.unpack_from("<hhBBh", data)
            self.last_command = now
            self.torque_command = torque / 10.0
            self.direction = direction & 1
            self.speed_mode = bool(flags & 0x04)
            self.torque_limit = limit / 10.0
            enable = bool(flags & 0x01)
            if self.vsm == VSM_FAULT:
                return
            if not enable:
                self.lockout = False
                self.enabled = False
                self.vsm = VSM_READY
            elif not self.lockout:
                self.enabled = True
                self.vsm = VSM_RUNNING
        else:
            address, rw = struct.unpack_from("<HB", data)
            value = struct.unpack_from("<h", data, 4)[0]
            ok = 0
            if rw & 1 and address == CLEAR_FAULTS_ADDRESS and value == 0:
                self.run_fault = 0
                if self.vsm == VSM_FAULT:
                    self.vsm = VSM_WAIT  # lockout still set: enable = 0 first
                ok = 1
            else:
                self.ignored_frames += 1  # the EEPROM parameters are not simulated
            self._send(self._frame(PARAM_RESPONSE, struct.pack("<HBBhh", address, ok, 0, value, 0), now))

    def _fault(self, bit: int) -> None:
        self.run_fault |= bit
        self.vsm = VSM_FAULT
        self.enabled = False
        self.lockout = True

    def supervise(self, now: float) -> None:
        wd = self.watchdog
        if (wd.active and self.last_command is not None and self.vsm != VSM_FAULT
                and now - self.last_command > wd.timeout_s):
            self._fault(RUN_CAN_COMMAND_LOST)

    def power_stage(self) -> tuple[bool, float]:
        if not self.enabled or self.speed_mode:
            return False, 0.0
        t = self.torque_command if self.direction == 1 else -self.torque_command
        if self.torque_limit > 0.0:
            t = max(-self.torque_limit, min(self.torque_limit, t))
        return True, t

    def on_model_fault(self, faults: InverterFault) -> None:
        bit = 0
        if faults & InverterFault.OVERSPEED:
            bit |= RUN_OVERSPEED
        if faults & InverterFault.OVERCURRENT:
            bit |= RUN_OVERCURRENT
        if faults & InverterFault.OVERTEMP:
            bit |= RUN_INVERTER_OVERTEMP
        self._fault(bit or RUN_OVERCURRENT)

    def _frame(self, base: int, data: bytes, now: float) -> can.Message:
        return can.Message(arbitration_id=base + self.offset, is_extended_id=False, data=data, timestamp=now)

    def transmit(self, now: float) -> list[can.Message]:
        out = []
        if self.fast.due(now):
            rpm = self.speed * 60.0 / (2.0 * math.pi)
            out.append(self._frame(MOTOR_POSITION, struct.pack("<Hhhh", 0, _i16(rpm), 0, 0), now))
            _, ref = self.power_stage()
            timer = int(now / 0.003) & 0xFFFFFFFF
            out.append(self._frame(TORQUE_TIMER, struct.pack("<hhI", _i16(ref * 10.0), _i16(self.torque * 10.0), timer),
                                   now))
        if self.slow.due(now):
            inv_state = INVERTER_CLOSED_LOOP if self.enabled else INVERTER_STOP
            byte6 = (1 if self.enabled else 0) | (0x80 if self.lockout else 0)
            out.append(self._frame(INTERNAL_STATES, bytes((self.vsm, 12, inv_state, 0, 0, 0, byte6, self.direction)), now))
            out.append(self._frame(FAULT_CODES, struct.pack("<HHHH", 0, 0, self.run_fault, 0), now))
        return out

    def describe(self) -> str:
        return (f"{VSM_NAMES.get(self.vsm, self.vsm)} (VSM {self.vsm}), enable {int(self.enabled)}, "
                f"lockout {int(self.lockout)}, run faults 0x{self.run_fault:04X}")


def _i16(v: float) -> int:
    return max(-32768, min(32767, round(v)))


class CascadiaInverters(VendorInverters):
    device_cls = CascadiaInverter
    mounting = MOUNTING
    source = "Cascadia Motion CAN protocol"
    # as dbc/profiles/cascadia.toml
    default_watchdog = Watchdog(timeout_s=1.0, enabled_by_default=True, enabled=None)
