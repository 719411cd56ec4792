"""What the vendor-faithful simulators share: one device per wheel on its own bus, the eq. 12
motor inside, raw frames in and out.

A vendor simulator is written from the vendor's documented behaviour and wire format, not from
the profile under test: it decodes and encodes the raw bytes itself (`struct`) and keeps its own
state machine (ODrive's axis states, Cascadia's VSM and enable lockout, VESC's command timeout).
Its *device configuration* (node IDs, torque constant, pole pairs, broadcast rates: what an
installer set up) comes from module constants citing the shipped profile's header, never from
the user's profile; only the device's watchdog is taken from the profile's `[device.watchdog]`,
the one place where a profile states how the device is configured.

The physics is `sim_ecu.inverter.InverterModel` (eq. 12 torque response, Table 2 envelope,
overspeed): the device feeds its power stage each tick with (enabled, torque reference) in the
motor's own frame. The model's own command watchdog is disabled here (the vendor's supervision
replaces it).
"""

from __future__ import annotations

import math

import can

from controller.params import WHEELS
from sim_ecu.inverter import InverterConfig, InverterFault, InverterMode, InverterModel, InverterState


def model_config(tick: float) -> InverterConfig:
    """The eq. 12 model's settings inside a vendor device: the device's own supervision replaces
    the model's command watchdog, so that one never trips (a timeout of 10^9 ticks)."""
    return InverterConfig(command_period=tick, watchdog_periods=1e9)


class Every:
    """A cyclic transmission every `period` s on the device's clock (`due(now)`)."""

    def __init__(self, period: float) -> None:
        self.period = period
        self.next = 0.0

    def due(self, now: float) -> bool:
        if self.period <= 0.0 or now < self.next - 1e-9:
            return False
        self.next = max(self.next + self.period, now + self.period * 0.5)
        return True


class VendorDevice:
    """One wheel's motor controller. Subclasses implement `receive(msg, now)` (a raw frame of the
    bus, already known to be addressed to this device by `mine(msg)`), `supervise(now)`,
    `power_stage() -> (enabled, torque_ref N*m motor frame)`, `on_model_fault(faults)`,
    `transmit(now) -> [can.Message]` and `describe()` (one phrase: the device's own state)."""

    vendor = "device"

    def __init__(self, wheel: int, bus: can.BusABC, tick: float, motor, watchdog) -> None:
        self.wheel = wheel
        self.name = f"INV_{WHEELS[wheel]}"
        self.bus = bus
        self.tick = tick
        self.watchdog = watchdog  # hil.profiles.schema.Watchdog of the profile's [device]
        self.model = InverterModel(motor, model_config(tick))
        self.speed = 0.0  # rad/s, the motor's own frame
        self.rx_frames = 0
        self.ignored_frames = 0  # addressed to this device, but not understood (bad length, unknown command)
        self.tx_frames = 0
        self.tx_errors = 0
        self.stopped = False

    # -- to implement ----------------------------------------------------------------------
    def mine(self, msg: can.Message) -> bool:  # pragma: no cover
        raise NotImplementedError

    def receive(self, msg: can.Message, now: float) -> None:  # pragma: no cover
        raise NotImplementedError

    def supervise(self, now: float) -> None:
        pass

    def power_stage(self) -> tuple[bool, float]:  # pragma: no cover
        raise NotImplementedError

    def on_model_fault(self, faults: InverterFault) -> None:  # pragma: no cover
        raise NotImplementedError

    def transmit(self, now: float) -> list[can.Message]:  # pragma: no cover
        raise NotImplementedError

    def describe(self) -> str:  # pragma: no cover
        raise NotImplementedError

    # -- one tick ----------------------------------------------------------------------------
    def step(self, now: float, dt: float, motor_speed: float) -> None:
        """Frames that arrived, the device's supervision, the power stage over [now, now + dt]
        at `motor_speed` (rad/s, motor frame), then the frames due now."""
        while True:
            msg = self.bus.recv(0.0)
            if msg is None:
                break
            if self.mine(msg):
                self.rx_frames += 1
                self.receive(msg, now)
        self.speed = motor_speed
        self.supervise(now)
        enabled, ref = self.power_stage()
        if not math.isfinite(ref):
            enabled, ref = False, 0.0
        mode = InverterMode.ENABLE if enabled else InverterMode.OFF
        model = self.model
        if enabled and model.state is InverterState.OFF:  # the power stage: disabled first (OFF -> READY)
            model.on_command(now, 0.0, InverterMode.OFF, valid=True)
        model.on_command(now, ref if enabled else 0.0, mode, valid=True)
        was_fault = model.state is InverterState.FAULT
        model.step(dt, now, motor_speed)
        if model.state is InverterState.FAULT:
            # The device latches the trip in its own terms (its error word, its fault state); the
            # model's power stage is reset at once (at this speed) and stays tripped only while
            # the cause lasts, so clearing the device's error is all a master has to do.
            faults = model.faults
            model.on_command(now, 0.0, InverterMode.RESET, valid=True)
            if not was_fault or model.state is InverterState.FAULT:
                self.on_model_fault(faults)
        for msg in self.transmit(now):
            self._send(msg)

    def _send(self, msg: can.Message) -> None:
        try:
            self.bus.send(msg)
            self.tx_frames += 1
        except can.CanError:
            self.tx_errors += 1

    @property
    def torque(self) -> float:
        """The motor's actual torque, N*m, in its own frame."""
        return self.model.torque

    def shutdown(self) -> None:
        self.stopped = True

    def summary(self) -> dict:
        st = self.model.status()
        return {"node": self.name, "device": self.vendor, "tx_frames": self.tx_frames, "rx_frames": self.rx_frames,
                "ignored_frames": self.ignored_frames, "state": self.describe(), "torque": st.torque}


class VendorInverters:
    """Four vendor devices, one per wheel, each on its own bus from `bus_factory()`; the common
    face of `hil.simdevices` (`nodes`, `step(t)`, `device`, `faithful`, `note`, `stand`).

    `mounting` is the simulated installation (+1, or -1 for a motor mounted mirrored): the motors
    work in their own frame; without a stand each motor turns at mounting x `wheel_speed` (the
    vehicle-frame speed of a dyno or of the scenario), with one the stand's wheels are driven by
    the motor-frame torques under that mounting."""

    faithful = True
    device_cls: type[VendorDevice] = VendorDevice
    mounting: tuple[int, int, int, int] = (1, 1, 1, 1)
    source = ""  # what the simulator is written from (for the note)
    default_watchdog = None  # the vendor's factory setting, for a profile that declares none


    def __init__(self, port, bus_factory, tick: float, wheel_speed: float = 0.0, stand=None) -> None:
        from controller.params import DEFAULT

        self.port = port
        self.tick = tick
        self.device = port.profile.device.model
        self.stand = stand
        self.wheel_speed = 0.0 if stand is not None else wheel_speed  # rad/s, vehicle frame
        if stand is not None:
            stand.mounting = self.mounting
        wd = port.profile.device.watchdog or self.default_watchdog
        self.nodes = [self.device_cls(i, bus_factory(), tick, DEFAULT.motor, wd) for i in range(4)]
        self.k = 0
        wd_text = (f"its watchdog on, {wd.timeout_s * 1e3:g} ms" if wd.active else "its watchdog off")
        self.note = (f"simulated inverters: {self.device} (vendor-faithful, from {self.source}; the "
                     f"shipped installation, {wd_text} as the profile's [device] says): a profile mistake "
                     "shows as a failed start-up, rejected frames or a wrong torque")

    def motor_speed(self, i: int) -> float:
        if self.stand is not None:
            return self.stand.motor_speed(i)
        return self.mounting[i] * self.wheel_speed

    def step(self, t: float) -> None:
        for i, dev in enumerate(self.nodes):
            dev.step(t, self.tick, self.motor_speed(i))
            if self.stand is not None:
                self.stand.step(i, dev.torque, self.tick)
        self.k += 1

    def report(self) -> str:
        """One line: what each simulated device itself last reported (its own state, not the
        profile's reading of it)."""
        return f"simulated {self.device} inverters report: " + "; ".join(
            f"{WHEELS[d.wheel]} {d.describe()}" for d in self.nodes)
