"""The controller node: sensor, driver and truth frames in; four torque commands and status out.

The inverters are reached through an inverter port (`hil.profiles.InverterPort`, default: our
own protocol's profile `dbc/profiles/yric.toml`): the node never names an inverter message or
signal. Two periods: the controller runs every controller period; the wheel commands go out at
the profile's command cycle (the DBC's cycle time of the command message), as a controller ECU's
cyclic frames do. The controller period is a whole multiple of the cycle (`controller.timing`),
so between two controller steps the last command is held and re-sent every cycle (alive counter
and CRC advancing per frame, from the channel's encoder); a held command older than one
controller period (a real-time step missed) goes out as zero torque, counted. In this order:

1. every controller period: the controller on the latest inputs (any input invalid or stale:
   zero torque, counted); its torques become the held command;
2. every command cycle: the phase: start-up (the profile's `[[startup]]` sequence: modes, state
   requests, waits on the inverters' reported state), running, or shutdown (the `[[shutdown]]`
   sequence);
3. every command cycle: the torque gate (`CommandGate`): zero unless running (start-up
   complete) and armed, then the bench limits if any; only then are the held torques encoded,
   with the sequence's mode.

`trip(reason)` (a bench stopping on a signal, missed deadlines, lost feedback, a crash) sends
zero torque at once and starts the shutdown sequence; `trip_reason` says why.
"""

from __future__ import annotations

import time

from controller import ControllerConfig, make_controller
from controller.estimator import SensorInputs, StateEstimator, estimated_state
from controller.params import Params
from controller.types import ControlOutput, VehicleState
from hil.nodes.base import Node
from hil.ports import yric
from hil.profiles.port import InverterPort, WheelFeedback, get_port
from hil.profiles.sequence import CommandGate, SequenceRunner

ZERO = (0.0, 0.0, 0.0, 0.0)


class ControllerNode(Node):
    name = "CTRL"
    rx = yric.CONTROLLER_NEEDS + (yric.WHEEL_SPEEDS,)

    def __init__(self, bus, tick: float, params: Params, config: ControllerConfig,
                 *, lockstep: bool = True, stamp_step_time: bool | None = None,
                 port: InverterPort | None = None, inverter_bus=None, gate: CommandGate | None = None,
                 stop_on_feedback_loss: bool = False, startup_steps=None, feedback_grace: float = 0.5,
                 estimator=None, command_period: float | None = None, **kw) -> None:
        """The controller node on `bus` (our protocol), speaking the inverters' protocol on
        `inverter_bus` (the same bus if None). Its steps: the state's source, the node itself, the
        controller, its health counters, the command cycle, the start-up and trip, the feedback
        watch, the sensor's stamp (real time) and the frames it sends."""
        self.port = port if port is not None else get_port()
        # our protocol's framing: the classic frames or the CAN FD packing (hil.ports.yric.Framing)
        self.framing = yric.framing_of(self.port.own_protocol)
        self._state_source(params, estimator)
        super().__init__(bus, tick, lockstep=lockstep, protocol=self.port.own_protocol, **kw)
        # the inverters' protocol: commands out, feedback in (on the inverters' bus, if separate)
        self.inverters = self.speak(self.port.protocol, self.port.feedback_messages, self.on_feedback,
                                    bus=inverter_bus)
        self.params = params
        self.config = config
        self.controller = make_controller(params, config)
        self.inputs = yric.VehicleInputs()
        self.feedback = [WheelFeedback() for _ in range(4)]
        # Wall-clock step times make a log differ run to run; in lockstep the status frame
        # carries 0 unless asked (the run summary always has the measured statistics).
        self.stamp_step_time = (not lockstep) if stamp_step_time is None else stamp_step_time
        self._health_counters()
        self._command_timing(tick, config, command_period, gate)
        self._startup_and_trip(startup_steps)
        self._feedback_watch(stop_on_feedback_loss, feedback_grace)
        self._sensor_stamp(lockstep)
        self._transmits()

    def _state_source(self, params: Params, estimator) -> None:
        """The state's source: the truth frames, or (an `EstimatorConfig` given) the estimator on
        the sensor frames only; the truth frames are then not even listened to."""
        self.estimator = StateEstimator(params, estimator) if estimator is not None else None
        if self.estimator is None:
            self.rx = self.framing.controller_rx
            self._needs = self.framing.controller_needs
        else:
            self.rx = tuple(n for n in self.framing.controller_rx if n not in yric.TRUTH)
            self._needs = tuple(n for n in self.framing.controller_needs if n not in yric.TRUTH)
        self.estimator_step_times: list[float] = []
        self.last_estimate = None

    def _health_counters(self) -> None:
        """The run summary's counts: step times, invalid inputs, fallback steps, wheels unavailable."""
        self.step_times: list[float] = []
        self.invalid_input_steps = 0
        self.fallback_steps = 0
        self.unavailable_wheel_steps = [0, 0, 0, 0]  # every step a wheel was not available (start-up too)
        # A wheel that was available and is not any more ("marked unavailable"): first time, steps
        self.unavailable_since: list[float | None] = [None, None, None, None]
        self.lost_wheel_steps = [0, 0, 0, 0]
        self._was_available = [False, False, False, False]
        self.last_output: ControlOutput | None = None
        self.enabled = True

    def _command_timing(self, tick: float, config: ControllerConfig, command_period: float | None,
                        gate: CommandGate | None) -> None:
        """The wheel commands' cycle (the profile's: its DBC's cycle time), the controller's step
        in ticks, the held command and the gate every command frame goes through."""
        # the controller's period is a whole multiple of the command cycle
        # (controller.timing.resolve_periods refuses anything else)
        self.command_period = (self.port.command_period or config.period) if command_period is None \
            else command_period
        self._step_every = max(1, round(config.period / tick))  # ticks per controller step
        self._held = ZERO  # the last controller step's torques, re-sent every command cycle
        self._held_at: float | None = None
        self.stale_command_frames = 0  # command frames sent as zero: the held command too old
        self.gate = gate if gate is not None else CommandGate(period=self.command_period)
        self.sent_torques = ZERO
        self._cmd0 = self.port.command_messages[0]

    def _startup_and_trip(self, startup_steps) -> None:
        """The start-up sequence (the profile's, unless given) and the phase it starts: "startup"
        -> "running" -> "shutdown" (after a trip) -> "off"."""
        prof = self.port.profile
        steps = prof.startup if startup_steps is None else tuple(startup_steps)
        self.sequence = SequenceRunner(steps, self.port, self.command_period, name="start-up")
        self.phase = "startup"
        self.trip_reason: str | None = None
        self.startup_failed: str | None = None
        self.started_at: float | None = None
        self.zero_sent_at: float | None = None  # when the trip's zero-torque frames went out

    def _feedback_watch(self, stop_on_feedback_loss: bool, feedback_grace: float) -> None:
        """What the inverters' feedback is watched for: wheels heard from, their messages, whether
        a lost wheel trips the run."""
        self.stop_on_feedback_loss = stop_on_feedback_loss
        self.feedback_grace = feedback_grace  # s after start-up for a wheel never heard from
        self._fb_seen = [False, False, False, False]
        self._fb_msgs = self.port.wheel_feedback_messages
        self._speed_msgs = tuple(w.fb_speed.message for w in self.port.wheels)

    def _sensor_stamp(self, lockstep: bool) -> None:
        """Real time: the age of the sensor frame the state comes from, for the delay compensation
        (the sender's stamp, when it is on this node's clock: in-process buses)."""
        self._imu_id = self.own.protocol.frame_id(self.framing.trigger)  # VEH_IMU, on CAN FD VEH_SENSORS
        self._imu_stamp: float | None = None
        if not lockstep:  # the sensor's age is a real-time matter (sensor_age): lockstep keeps the plain path
            self._handle = self._handle_stamped

    def _transmits(self) -> None:
        """The frames this node sends: the wheel commands every command cycle on the inverters'
        bus, our status (and the estimate, with the estimator) every step."""
        for name in self.port.command_messages:
            self.every(name, self.command_period, self.inverters)
        self._ctrl_tx = yric.CONTROLLER_TX + (yric.ESTIMATE_TX if self.estimator is not None else ())
        for name in self._ctrl_tx:
            self.every(name)

    # -- inputs -------------------------------------------------------------------------------
    def _handle_stamped(self, msg, tables=None):
        """`Node._handle`, keeping the sensor frame's own time stamp (real time only: see __init__)."""
        if msg.arbitration_id == self._imu_id and not msg.is_extended_id and (
                tables is None or tables is self._tables[id(self.bus)]):  # our bus's sensor frame
            self._imu_stamp = msg.timestamp
        return super()._handle(msg, tables)

    def sensor_age(self) -> float | None:
        """Real time: now minus the sensor frame's own stamp (None in lockstep, where the plan's
        one tick is exact, or when the stamp is not on this clock)."""
        if self.lockstep or self._imu_stamp is None:
            return None
        age = self.now - self._imu_stamp
        return age if 0.0 <= age < 1.0 else None

    def on_frame(self, name: str, signals: dict, now: float) -> None:
        self.framing.update_vehicle_inputs(self.inputs, name, signals)

    def on_feedback(self, name: str, signals: dict, now: float) -> None:
        self.port.fold_feedback(name, signals, self.feedback)

    def feedback_valid(self) -> list[bool]:
        """Per wheel: every feedback message of the wheel received, fresh and not invalidated."""
        is_valid = self.inverters.receiver.is_valid
        now = self.now
        out = []
        for msgs in self._fb_msgs:  # all(...) per wheel, as loops: asked every step
            ok = True
            for m in msgs:
                if not is_valid(m, now):
                    ok = False
                    break
            out.append(ok)
        return out

    def _wheel_available(self) -> tuple[bool, bool, bool, bool]:
        valid = self.feedback_valid()
        fb = self.feedback
        return tuple(valid[i] and fb[i].state == "ENABLED" and fb[i].faults == 0 for i in range(4))

    def _state(self) -> VehicleState | None:
        now = self.now
        is_valid = self.receiver.is_valid
        for n in self._needs:
            if not is_valid(n, now):
                return None
        inp = self.inputs
        ws = []
        is_valid = self.inverters.receiver.is_valid
        feedback = self.feedback
        for i, name in enumerate(self._speed_msgs):
            ws.append(feedback[i].speed if is_valid(name, now) else inp.wheel_speed[i])
        if self.estimator is not None:
            return self._estimated_state(inp, tuple(ws))
        return VehicleState(
            t=self.now, vx=inp.vx, beta=inp.beta, yaw_rate=inp.yaw_rate, phi=inp.phi,
            phi_dot=inp.roll_rate, ay=inp.ay, delta_f=inp.delta_sw / self.params.vehicle.steering_ratio,
            mu=inp.mu, fz=tuple(inp.fz), wheel_speed=tuple(ws), fx_demand=inp.fx_demand,
            wheel_available=self._wheel_available(), ax=inp.ax,
        )

    def _estimated_state(self, inp, ws) -> VehicleState:
        """The estimator's step on the sensor frames and the inverters' torque feedback (the
        commanded torque for a wheel whose device does not report one)."""
        measured = self.port.torque_measured
        torque = tuple(self.feedback[i].torque if measured[i] else self.sent_torques[i] for i in range(4))
        delta_f = inp.delta_sw / self.params.vehicle.steering_ratio
        t0 = time.perf_counter()
        est = self.estimator.step(SensorInputs(t=self.now, vx=inp.vx, yaw_rate=inp.yaw_rate, roll_rate=inp.roll_rate,
                                               ax=inp.ax, ay=inp.ay, delta_f=delta_f, wheel_torque=torque))
        self.estimator_step_times.append(time.perf_counter() - t0)
        self.last_estimate = est
        return estimated_state(est, inp.vx, delta_f, ws, inp.fx_demand, self._wheel_available())

    # -- the step ---------------------------------------------------------------------------------
    def step(self, now: float, dt: float) -> None:
        if self.step_index % self._step_every == 0:
            state = self._state()
            if state is None:
                # Any doubt about the inputs: zero torque (counted), the inverters stay enabled.
                self.invalid_input_steps += 1
                torques = ZERO
            else:
                t0 = time.perf_counter()
                age = self.sensor_age()
                out = self.controller.step(state) if age is None else self.controller.step(state, age)
                # the step's time includes the estimator's (the same budget)
                est_s = self.estimator_step_times[-1] if self.estimator is not None else 0.0
                self.step_times.append(time.perf_counter() - t0 + est_s)
                torques = out.torque
                if out.fallback:
                    self.fallback_steps += 1
                for i, ok in enumerate(state.wheel_available):
                    if ok:
                        self._was_available[i] = True
                    else:
                        self.unavailable_wheel_steps[i] += 1
                        if self._was_available[i]:
                            self.lost_wheel_steps[i] += 1
                            if self.unavailable_since[i] is None:
                                self.unavailable_since[i] = now
                self.last_output = out
            self._held, self._held_at = torques, now
        if self.due(self._cmd0):
            self._command_cycle(now, self._held_command(now))
        out = self.last_output
        due = [name for name in self._ctrl_tx if self.due(name)]
        if out is not None and due:
            st = self.step_times[-1] if (self.stamp_step_time and self.step_times) else 0.0
            sig = yric.controller_signals(out, st)
            if self.last_estimate is not None:
                sig.update(yric.estimate_signals(self.last_estimate))
            for name in due:
                if name in sig:
                    self.send(name, sig[name])

    def _held_command(self, now: float):
        """The torques this command frame carries: the last controller step's, held until the next
        step; zero if there is none yet or it is a controller period old or more (a step that did
        not run: real time, a missed tick), counted."""
        if self._held_at is None:
            return ZERO
        if now - self._held_at > self.config.period - 0.5 * self.tick:
            self.stale_command_frames += 1
            return ZERO
        return self._held

    def _command_cycle(self, now: float, torques) -> None:
        phase = self.phase
        if phase in ("startup", "shutdown"):
            for name, s in self.sequence.cycle(now, self.feedback, self.feedback_valid()):
                self.send(name, s, self.inverters)
            if phase == "startup":
                if self.sequence.failed is not None:
                    self.startup_failed = self.sequence.failed
                    self.trip(self.sequence.failed)  # zero torque sent; the shutdown sequence follows
                    return
                if self.sequence.done:
                    self.phase = "running"
                    self.started_at = now
            elif self.sequence.done or self.sequence.failed is not None:
                self.phase = "off"
                return  # the shutdown sequence is over: nothing more to command
        elif phase == "running" and self.stop_on_feedback_loss:
            # Lost: a wheel whose feedback was valid is not any more. Never heard from: none yet,
            # `feedback_grace` after the start-up (which has its own waits when it has any).
            valid = self.feedback_valid()
            lost = [i for i in range(4) if self._fb_seen[i] and not valid[i]]
            for i in range(4):
                self._fb_seen[i] = self._fb_seen[i] or valid[i]
            silent = [i for i in range(4) if not self._fb_seen[i]]
            names = lambda idx: ", ".join(self.port.wheels[i].wheel for i in idx)  # noqa: E731
            if lost:
                self.trip(f"lost feedback from {names(lost)} (no valid frame within the stale time)")
                return
            if silent and now - self.started_at > self.feedback_grace:
                self.trip(f"no feedback from {names(silent)} within {self.feedback_grace:g} s")
                return
        elif phase == "off":
            return
        sent = self.gate.apply(torques, self.enabled and self.phase == "running")
        self.sent_torques = tuple(sent)
        for name, s in self.port.command_signals(sent, self.sequence.mode):
            self.send(name, s, self.inverters)

    # -- stopping -----------------------------------------------------------------------------------
    def step_stopping(self, k: int, now: float, command: bool = True) -> None:
        """A step while stopping (a bench after `trip`): no controller, only the shutdown sequence
        on the feedback with zero torque, at the command cycle (`command=False`: not this step)."""
        self.step_index = k
        self.now = now
        if command and self.due(self._cmd0):
            self._command_cycle(now, ZERO)

    def trip(self, reason: str) -> None:
        """Zero torque now (this cycle's frames, the current mode), then the shutdown sequence
        from the next command cycle on. The first reason is kept."""
        if self.trip_reason is None:
            self.trip_reason = reason
        if self.phase in ("shutdown", "off"):
            return
        mode = self.sequence.mode
        for name, s in self.port.command_signals(ZERO, mode):
            self.send(name, s, self.inverters)
        self.zero_sent_at = self.now
        self.sent_torques = ZERO
        self._held = ZERO
        self.gate.apply(ZERO, False)
        self.sequence = SequenceRunner(self.port.profile.shutdown, self.port, self.command_period,
                                       name="shutdown", initial_mode=mode)
        self.phase = "shutdown"

    @property
    def shutdown_complete(self) -> bool:
        return self.phase == "off"

    def shutdown(self) -> None:
        """End of a run: zero torque and the shutdown sequence's immediate steps (for our protocol:
        OFF), in one go (a lockstep run cannot wait for feedback any more)."""
        if not self.stopped and self.phase != "off":
            seq = SequenceRunner(self.port.profile.shutdown, self.port, self.command_period, name="shutdown",
                                 initial_mode=self.sequence.mode)
            for name, s in seq.immediate():
                self.send(name, s, self.inverters)
            for name, s in self.port.command_signals(ZERO, seq.mode):
                self.send(name, s, self.inverters)
            self.sent_torques = ZERO
        super().shutdown()

    def summary(self) -> dict:
        d = super().summary()
        d.update(invalid_input_steps=self.invalid_input_steps, fallback_steps=self.fallback_steps,
                 stale_command_frames=self.stale_command_frames,
                 unavailable_wheel_steps=list(self.unavailable_wheel_steps),
                 unavailable_since=list(self.unavailable_since), lost_wheel_steps=list(self.lost_wheel_steps),
                 phase=self.phase,
                 started_at=self.started_at, trip_reason=self.trip_reason,
                 step_times_s=list(self.step_times), estimator_step_times_s=list(self.estimator_step_times))
        if self.estimator is not None:
            d["estimator_reacquired"] = self.estimator.gaps  # input gaps the estimator re-acquired after
        return d
