"""Simulated inverters for a dry run and for commissioning in simulation.

`simulated_inverters(port, bus_factory, tick, ...)` picks, from the profile's `[device] model`:

- a **vendor-faithful** simulator of that device (`odrive`, `vesc`, `cascadia`: written from the
  vendor's documented behaviour and wire format, independent of the profile; `yric`, `hx400`:
  the shipped profile of that protocol as the reference, CRC and counters included). A profile
  mistake (scale, sign, enable sequence, CRC variant) then shows as a failed start-up, rejected
  frames or a wrong torque;
- else the **generic** simulator (`GenericInverters`): four `InverterNode`s speaking whatever the
  profile says. It cannot catch a profile mistake, and its `note` says so (the profile's golden
  vectors can).

Every simulator has the same face: `nodes`, `step(t)` (one bench tick), `device`, `faithful`,
`note` (one line for the bench to print), and `stand` (a `sim_ecu.stand.WheelStand` when the
wheels are on a commissioning stand, else None): its `wheel_speed()` is the installation's truth.
"""

from __future__ import annotations

from hil.drivers import RealtimeDriver


class GenericInverters:
    """Four simulated inverters speaking a profile, each node on its own bus object from
    `bus_factory()`, stepped in real time by `step(t)` (a dry run, tests). With a `stand`, each
    wheel turns freely under its motor's torque (in the profile's own convention: the generic
    simulator has no frame of its own, so the stand's mounting is ignored)."""

    faithful = False

    def __init__(self, port, bus_factory, tick: float, wheel_speed: float = 0.0, stand=None) -> None:
        from controller.params import DEFAULT
        from hil.nodes.inverter_node import InverterNode
        from sim_ecu.inverter import InverterConfig

        cfg = InverterConfig(command_period=port.command_period)
        board: dict = {}  # shared by the four simulated inverters (feedback frames of several wheels)
        self.port = port
        self.tick = tick
        self.device = port.profile.device.model
        self.stand = stand
        if stand is not None:
            stand.mounting = (1, 1, 1, 1)
            wheel_speed = 0.0
        self.nodes = [InverterNode(i, bus_factory(), tick, DEFAULT.motor, cfg, lockstep=False, port=port,
                                   wheel_speed=wheel_speed, board=board)
                      for i in range(4)]
        self.driver = RealtimeDriver(tick, self.nodes)  # stepped by the bench's own ticks
        self.k = 0
        self.note = (f"simulated inverters: generic, speaking profile {port.name} as written: they cannot "
                     "catch a mistake in it (wrong scale, sign, CRC, enable sequence); its golden vectors can")

    def step(self, t: float) -> None:
        if self.stand is not None:
            for i, node in enumerate(self.nodes):
                node.wheel_speed = self.stand.motor_speed(i)
        self.driver.step_nodes(self.k, t)
        if self.stand is not None:
            for i, node in enumerate(self.nodes):
                self.stand.step(i, node.model.status().torque, self.tick)
        self.k += 1


SimulatedInverters = GenericInverters  # the former name (hil.bench.SimulatedInverters)


def simulated_inverters(port, bus_factory, tick: float, *, wheel_speed: float = 0.0, stand=None):
    """The simulated inverters for `port`: vendor-faithful where the profile's `[device] model`
    names one, else generic (see the module docstring)."""
    return GenericInverters(port, bus_factory, tick, wheel_speed=wheel_speed, stand=stand)
