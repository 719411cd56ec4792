"""An inverter node: one wheel's commands in, its feedback out, the eq. 12 model inside.

It speaks whatever inverter profile it is given (`hil.profiles.InverterPort`; default our own
protocol): the cyclic command (torque, mode; one frame may carry several wheels), the optional
state requests (an inverter that follows its set-point only after e.g. "CLOSED_LOOP"), and its
feedback frames, each on its own cycle time.
"""

from __future__ import annotations

from controller.params import WHEELS, MotorParams
from hil.nodes.base import Node
from hil.ports import yric
from hil.profiles.port import InverterPort, get_port
from sim_ecu.inverter import InverterConfig, InverterFault, InverterMode, InverterModel, InverterState


def _fault_bits(faults: int) -> int:
    bits = 0
    if faults & (InverterFault.WATCHDOG | InverterFault.COMMAND_INVALID):
        bits |= 1
    if faults & InverterFault.OVERSPEED:
        bits |= 2
    if faults & InverterFault.OVERCURRENT:
        bits |= 4
    if faults & InverterFault.OVERTEMP:
        bits |= 8
    return bits


_ALL_FAULTS = int(sum(InverterFault))
_FAULT_BITS = tuple(_fault_bits(f) for f in range(_ALL_FAULTS + 1))  # flag operations are slow: a table


def dbc_fault_bits(faults: InverterFault) -> int:
    """Model fault flags -> the abstract fault bits of `hil.profiles` (watchdog, over-speed,
    over-current, over-temperature: bits 0..3, as in our status frame)."""
    return _FAULT_BITS[int(faults) & _ALL_FAULTS]


class InverterNode(Node):
    rx = (yric.WHEEL_SPEEDS,)

    def __init__(self, wheel: int, bus, tick: float, motor: MotorParams,
                 config: InverterConfig | None = None, *, lockstep: bool = True,
                 port: InverterPort | None = None, inverter_bus=None, faults_at=(), wheel_speed: float = 0.0,
                 board: dict | None = None, **kw) -> None:
        self.name = f"INV_{WHEELS[wheel]}"
        self.wheel = wheel
        self.port = port if port is not None else get_port()
        super().__init__(bus, tick, lockstep=lockstep, protocol=self.port.own_protocol, **kw)
        w = self.port.wheels[wheel]
        self.cmd_name = w.command_message
        self.request_name = w.request.message if w.request else None
        self.status_names = self.port.wheel_feedback_messages[wheel]
        # A feedback frame carrying several wheels (a two-motor board) is sent by its first wheel's
        # node with the others' latest status from `board` (a dict shared by the run's inverter
        # nodes: wheel -> status; the others' values are those of their last step).
        self.board = board
        if self.port.shared_feedback and board is None:
            from hil.errors import HilError

            raise HilError(f"profile {self.port.name}: feedback frame(s) {', '.join(self.port.shared_feedback)} carry "
                           "several wheels; these simulated inverters were built without a shared board")
        self.status_name = self.status_names[0]
        # the inverters' protocol: this wheel's command (a rejected one too: the watchdog hears of
        # it) and state requests in, feedback out
        self.inverters = self.speak(self.port.protocol, self.port.wheel_rx(wheel), self.on_command_frame,
                                    bus=inverter_bus, rejected_too=(self.cmd_name,))
        self.model = InverterModel(motor, config or InverterConfig())
        self.wheel_speed = wheel_speed  # until VEH_WHEEL_SPEEDS arrives (a bench: a dyno's speed)
        self.last_request: str | None = None
        self.faults_at = sorted(faults_at, key=lambda x: x[0])  # [(t, InverterFault)] to inject
        for name in self.status_names:
            self.every(name, None, self.inverters)

    def on_command_frame(self, name: str, signals: dict | None, now: float) -> None:
        if name == self.cmd_name:
            # A command frame the receiver rejects (bad CRC, frozen counter, wrong length) still
            # tells the inverter's watchdog that something invalid arrived.
            if signals is None:
                self.model.on_command(now, 0.0, 0, valid=False)
                return
            torque, mode = self.port.wheel_command(self.wheel, signals)
            if mode is None:
                self.model.on_command(now, 0.0, 0, valid=False)
            else:
                mode = self.port.effective_mode(self.wheel, mode, self.last_request,
                                                self.model.state != InverterState.OFF)
                self.model.on_command(now, torque, mode, valid=True)
        elif name == self.request_name:
            req = self.port.wheel_request(self.wheel, signals)
            if req is not None:
                self.last_request = req
        elif name in self.port.reset_messages:  # e.g. ODrive Clear_Errors: clears latched faults
            self.model.on_command(now, 0.0, InverterMode.RESET, valid=True)

    def on_frame(self, name: str, signals: dict, now: float) -> None:
        if name == yric.WHEEL_SPEEDS:
            self.wheel_speed = yric.wheel_speed_of(signals, self.wheel)

    def step(self, now: float, dt: float) -> None:
        while self.faults_at and now >= self.faults_at[0][0] - 1e-12:
            self.model.inject_fault(self.faults_at.pop(0)[1])
        self.model.step(dt, now, self.wheel_speed)
        own = self._status()  # once per step: every frame of this step and the shared board
        for name in self.status_names:
            if self.due(name) and self.port.feedback_owner[name] == self.wheel:
                self._send_status(name, own)
        if self.board is not None:
            self.board[self.wheel] = own

    def _status(self) -> tuple:
        torque, speed, state, faults, limited = self.model.feedback()
        return torque, speed, int(state), dbc_fault_bits(faults), limited

    def _send_status(self, name: str, own: tuple | None = None) -> None:
        if own is None:
            own = self._status()
        if name in self.port.shared_feedback:
            idle = (0.0, 0.0, 0, 0, False)  # a wheel not stepped yet: off, at rest
            sts = {j: self.board.get(j, idle) for j in self.port.frame_wheels[name]}
            sts[self.wheel] = own
            self.send(name, self.port.feedback_frame(name, sts), self.inverters)
            return
        self.send(name, self.port.feedback_signals(self.wheel, name, *own), self.inverters)

    def shutdown(self, max_ramp_s: float = 0.5) -> None:
        """Zero torque: the model is commanded OFF and stepped until its torque is zero (the
        inverter's own ramp), each step's feedback sent, so the log shows the way down."""
        if not self.stopped:
            self.model.on_command(self.now, 0.0, 0, valid=True)
            t = self.now
            for _ in range(int(max_ramp_s / self.tick)):
                if self.model.status().torque == 0.0:
                    break
                t += self.tick
                self.model.on_command(t, 0.0, 0, valid=True)
                self.model.step(self.tick, t, self.wheel_speed)
                self.now = t
                for name in self.status_names:
                    if self.port.feedback_owner[name] == self.wheel:
                        self._send_status(name)
            for name in self.status_names:
                if self.port.feedback_owner[name] == self.wheel:
                    self._send_status(name)
        super().shutdown()

    def summary(self) -> dict:
        d = super().summary()
        st = self.model.status()
        d.update(state=st.state.name, faults=int(st.faults), torque=st.torque,
                 valid_commands=st.valid_commands, invalid_commands=st.invalid_commands)
        return d
