"""A simulated ODrive axis per wheel, speaking CANSimple (firmware 0.5.x) on the wire.

Written from the vendor's firmware and protocol documentation (odriverobotics/ODrive:
`Firmware/communication/can/can_simple.cpp`, `Firmware/MotorControl/axis.{hpp,cpp}`,
`Firmware/odrive-interface.yaml`, `docs/can-protocol.rst`), not from our DBC or profile:

- frame ID = node_id << 5 | cmd_id, 11-bit; payloads little-endian (float32, int32/uint32);
- every frame addressed to the axis feeds its watchdog (`do_command` calls `watchdog_feed()`
  first); the watchdog is `config.enable_watchdog` (default False) with `config.watchdog_timeout`
  (s, default 0.0): when enabled and it expires, `AXIS_ERROR_WATCHDOG_TIMER_EXPIRED` (0x800) is
  set and the axis drops to IDLE;
- the axis boots into IDLE (1); `Set_Axis_State` (0x007, uint32) CLOSED_LOOP_CONTROL (8) enters
  closed loop (feeding the watchdog), IDLE (1) leaves it; an axis with an error stays in IDLE;
- `Set_Input_Torque` (0x00E, float32 N*m) sets `input_torque`, which becomes the torque set-point
  only in `TORQUE_CONTROL` (control mode 1) with input mode `PASSTHROUGH` (1); the power-up
  control mode is `POSITION_CONTROL` (3), so without `Set_Controller_Mode` (0x00B, int32 control
  mode, int32 input mode) the torque command is not followed;
- `Clear_Errors` (0x018) clears the axis error; `Estop` (0x002) sets ESTOP_REQUESTED (0x4000);
- cyclic: Heartbeat (0x001: uint32 axis error, uint8 axis state, then the motor / encoder /
  controller error flags, trajectory-done in bit 7 of byte 7) every `heartbeat_rate_ms`;
  Get_Encoder_Estimates (0x009: float32 position in turns, float32 velocity in turns/s) every
  `encoder_rate_ms`; Get_Iq (0x014: float32 Iq set-point, float32 Iq measured, A) every
  `iq_rate_ms`.

Not modelled: calibration states, position and velocity control (outside torque control the
simulated axis produces no torque), `enable_torque_mode_vel_limit` (the installation is assumed
to have raised `vel_limit` above the car's wheel speeds), current limits below Table 2's peak
torque, the bus voltage, the other error words.
"""

from __future__ import annotations

import math
import struct

import can

from hil.simdevices.device import Every, VendorDevice, VendorInverters
from hil.profiles.schema import Watchdog
from sim_ecu.inverter import InverterFault

# -- the simulated installation: the shipped profile dbc/profiles/odrive.toml's header ---------
NODE_IDS = (0, 1, 2, 3)  # FL FR RL RR (axis.config.can.node_id)
MOUNTING = (1, -1, 1, -1)  # "the right-hand hub motors are mounted mirrored"
TORQUE_CONSTANT = 2.0  # N*m/A, axis.motor.config.torque_constant
HEARTBEAT_RATE = 0.100  # s, axis.config.can.heartbeat_rate_ms = 100 (the firmware default)
ENCODER_RATE = 0.004  # s, axis.config.can.encoder_rate_ms = 4 (firmware default 10)
IQ_RATE = 0.004  # s, axis.config.can.iq_rate_ms = 4 (firmware default 0: on request only)

# -- CANSimple command IDs (can_simple.hpp) ----------------------------------------------------
HEARTBEAT, ESTOP, SET_AXIS_STATE, GET_ENCODER_ESTIMATES, SET_CONTROLLER_MODE = 0x001, 0x002, 0x007, 0x009, 0x00B
SET_INPUT_TORQUE, GET_IQ, CLEAR_ERRORS = 0x00E, 0x014, 0x018

# -- odrive-interface.yaml enums ---------------------------------------------------------------
AXIS_STATE_IDLE, AXIS_STATE_CLOSED_LOOP_CONTROL = 1, 8
CONTROL_MODE_TORQUE, CONTROL_MODE_POSITION = 1, 3
INPUT_MODE_PASSTHROUGH = 1
ERROR_MOTOR_FAILED = 0x40
ERROR_CONTROLLER_FAILED = 0x200
ERROR_WATCHDOG_TIMER_EXPIRED = 0x800
ERROR_ESTOP_REQUESTED = 0x4000
STATE_NAMES = {0: "UNDEFINED", 1: "IDLE", 8: "CLOSED_LOOP_CONTROL"}
CONTROL_MODE_NAMES = {0: "VOLTAGE", 1: "TORQUE", 2: "VELOCITY", 3: "POSITION"}


class OdriveAxis(VendorDevice):
    vendor = "odrive"

    def __init__(self, wheel, bus, tick, motor, watchdog) -> None:
        super().__init__(wheel, bus, tick, motor, watchdog)
        self.node_id = NODE_IDS[wheel]
        self.state = AXIS_STATE_IDLE
        self.error = 0
        self.control_mode = CONTROL_MODE_POSITION
        self.input_mode = INPUT_MODE_PASSTHROUGH
        self.input_torque = 0.0
        self.last_feed = 0.0
        self.position = 0.0  # turns
        self.heartbeat = Every(HEARTBEAT_RATE)
        self.encoder = Every(ENCODER_RATE)
        self.iq = Every(IQ_RATE)

    def mine(self, msg: can.Message) -> bool:
        return not msg.is_extended_id and msg.arbitration_id >> 5 == self.node_id

    def receive(self, msg: can.Message, now: float) -> None:
        cmd = msg.arbitration_id & 0x1F
        data = bytes(msg.data)
        self.last_feed = now  # watchdog_feed(): any frame to the axis
        if cmd == SET_AXIS_STATE and len(data) >= 4:
            requested = struct.unpack_from("<I", data)[0]
            if requested == AXIS_STATE_CLOSED_LOOP_CONTROL:
                if self.error == 0:
                    self.state = AXIS_STATE_CLOSED_LOOP_CONTROL
            elif requested == AXIS_STATE_IDLE:
                self.state = AXIS_STATE_IDLE
            else:
                self.ignored_frames += 1  # calibration and the other states are not simulated
        elif cmd == SET_INPUT_TORQUE and len(data) >= 4:
            self.input_torque = struct.unpack_from("<f", data)[0]
        elif cmd == SET_CONTROLLER_MODE and len(data) >= 8:
            self.control_mode, self.input_mode = struct.unpack_from("<ii", data)
        elif cmd == CLEAR_ERRORS:
            self.error = 0
        elif cmd == ESTOP:
            self._fail(ERROR_ESTOP_REQUESTED)
        elif cmd in (HEARTBEAT, GET_ENCODER_ESTIMATES, GET_IQ) and msg.is_remote_frame:
            self._reply(cmd, now)
        else:
            self.ignored_frames += 1

    def _fail(self, error: int) -> None:
        self.error |= error
        self.state = AXIS_STATE_IDLE

    def supervise(self, now: float) -> None:
        wd = self.watchdog
        if wd.active and self.state == AXIS_STATE_CLOSED_LOOP_CONTROL and now - self.last_feed > wd.timeout_s:
            self._fail(ERROR_WATCHDOG_TIMER_EXPIRED)

    def power_stage(self) -> tuple[bool, float]:
        if self.state != AXIS_STATE_CLOSED_LOOP_CONTROL:
            return False, 0.0
        follows = self.control_mode == CONTROL_MODE_TORQUE and self.input_mode == INPUT_MODE_PASSTHROUGH
        return True, (self.input_torque if follows else 0.0)

    def on_model_fault(self, faults: InverterFault) -> None:
        # overspeed: the controller's error (CONTROLLER_FAILED); injected over-current: the motor's
        self._fail(ERROR_MOTOR_FAILED if faults & InverterFault.OVERCURRENT else ERROR_CONTROLLER_FAILED)

    def _frame(self, cmd: int, data: bytes, now: float) -> can.Message:
        return can.Message(arbitration_id=self.node_id << 5 | cmd, is_extended_id=False, data=data, timestamp=now)

    def _reply(self, cmd: int, now: float) -> None:
        self._send(self._payload(cmd, now))

    def _payload(self, cmd: int, now: float) -> can.Message:
        if cmd == HEARTBEAT:
            controller_flag = 1 if self.error & ERROR_CONTROLLER_FAILED else 0
            motor_flag = 1 if self.error & ERROR_MOTOR_FAILED else 0
            data = struct.pack("<IBBBB", self.error, self.state, motor_flag, 0, controller_flag)
        elif cmd == GET_ENCODER_ESTIMATES:
            data = struct.pack("<ff", self.position, self.speed / (2.0 * math.pi))
        else:
            _, ref = self.power_stage()
            data = struct.pack("<ff", ref / TORQUE_CONSTANT, self.torque / TORQUE_CONSTANT)
        return self._frame(cmd, data, now)

    def transmit(self, now: float) -> list[can.Message]:
        self.position += self.speed / (2.0 * math.pi) * self.tick
        out = []
        for cmd, every in ((HEARTBEAT, self.heartbeat), (GET_ENCODER_ESTIMATES, self.encoder), (GET_IQ, self.iq)):
            if every.due(now):
                out.append(self._payload(cmd, now))
        return out

    def describe(self) -> str:
        return (f"axis {STATE_NAMES.get(self.state, self.state)} ({self.state}), axis error 0x{self.error:X}, "
                f"control mode {CONTROL_MODE_NAMES.get(self.control_mode, self.control_mode)}")


class OdriveInverters(VendorInverters):
    device_cls = OdriveAxis
    mounting = MOUNTING
    source = "ODrive firmware 0.5 CANSimple"
    # axis.hpp: watchdog_timeout 0.0, enable_watchdog false
    default_watchdog = Watchdog(timeout_s=0.0, enabled_by_default=False, enabled=None)
