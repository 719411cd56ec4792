"""A run's configuration (`RunConfig`) and what is resolved from it alone: the periods
(`plan_periods`), the controller configuration, the fault plan, the buses' python-can options and
the simulated world (scenario, plant, driver). `hil.loop.session.resolve` calls these once and
keeps the results in a `Session`; nothing here knows the runner.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from pathlib import Path

from controller import ControllerConfig
from controller.params import DEFAULT, Params
from controller.timing import PAPER_HORIZON_S, PeriodPlan
from hil import validate
from hil.errors import HilError
from hil.profiles.port import get_port


SCENARIOS = ("dlc", "sine", "sine-implied", "fishhook", "dlc-mu-step")



from controller.controller import PRESETS as _PRESETS  # noqa: E402

CONTROLLERS = tuple(_PRESETS)  # yric, dyc, off and the named presets (dyc-gated, ...)
STATES = ("truth", "estimated")
SENSORS = ("production", "ideal")



@dataclass
class RunConfig:
    scenario: str = "dlc"
    speed_kmh: float = 80.0
    mu: float = 0.6
    controller: str = "yric"
    bus: str = "local"  # in-process; `virtual` is python-can's own (slower, see hil perf)
    bitrate: int | None = None
    data_bitrate: int | None = None  # CAN FD data-phase bit/s for the adapter (FD profiles only)
    mode: str = "lockstep"  # or "realtime"
    duration: float | None = None  # s; None = the scenario's own
    tick: float = 0.002  # s, the base step of every node (default: the protocol's command period)
    controller_period: float | None = None  # s; None = the DBC's command cycle time
    mpc_dt: float = 0.001  # s, the paper's T
    horizon: float | None = None  # s, the MPC's look-ahead Np T; None: the paper's 50 ms
    # ControllerConfig settings as KEY=VALUE (`--controller-option`, controller.controller.parse_controller_options)
    controller_options: tuple[str, ...] = ()
    delay_compensation: bool = True  # predict over the loop delay before solving (controller.delay)
    log: str | None = None
    ack_timeout: float = 5.0  # s of wall time a lockstep node may take to acknowledge a step
    progress: bool = False
    processes: bool = False  # nodes as `hil node` processes (needs a shared bus such as socketcan)
    stability_params_file: str | None = None
    profile: str | None = None  # inverter profile (path or shipped name); None: our own protocol
    inject: tuple[str, ...] = ()  # fault-injection specs (hil.buses.faults), e.g. "drop:INV_*_STATUS:0.2"
    realtime: object = None  # hil.loop.realtime.RealtimePolicy of a real-time loop; None: none (CLI default: on)
    bus_opts: dict = field(default_factory=dict)  # further can.Bus keywords (--bus-kwargs KEY=VALUE)
    # With a scenario file: the fields the command line sets over the file's ("speed_kmh", "mu").
    scenario_overrides: tuple[str, ...] = ()
    mirror: bool = False  # the scenario reflected left-right (sim_ecu.scenarios.mirror_scenario)
    # What feeds the controller's state: "estimated" (the estimator on the sensor frames only, as
    # on a vehicle: the default) or "truth" (the SIM_TRUTH frames, as the paper assumes the states
    # known); the sensor frames: "production" (sim_ecu.sensors models) or "ideal" (exact); None:
    # ideal with truth, production with estimated.
    state: str = "estimated"
    sensors: str | None = None
    sensor_seed: int = 0
    imu_bias: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)  # extra IMU offsets (sim_ecu.sensors.SensorConfig)
    params: Params = field(default_factory=lambda: DEFAULT)

    @property
    def sensor_kind(self) -> str:
        """The sensor set in effect: the given one, or the state's default."""
        if self.sensors is not None:
            return self.sensors
        return "production" if self.state == "estimated" else "ideal"

    def sensor_config(self):
        """The vehicle ECU's sensor models (`sim_ecu.sensors.SensorConfig`), None for ideal sensors."""
        if self.sensor_kind == "ideal":
            return None
        from sim_ecu.sensors import SensorConfig

        return SensorConfig(seed=int(self.sensor_seed), imu_bias=tuple(float(b) for b in self.imu_bias))

    def estimator_config(self):
        """The estimator's settings (`controller.estimator.EstimatorConfig`), None with truth states."""
        if self.state != "estimated":
            return None
        from controller.estimator import EstimatorConfig

        return EstimatorConfig(accelerometer_gravity=self.sensor_kind != "ideal")

    def validate(self) -> None:
        """Every field on its own (one line for the first bad one); what needs the inverter port
        (`validate_against`) follows once `hil.loop.session.resolve` has it."""
        if is_scenario_file(self.scenario):
            if not Path(self.scenario).is_file():
                raise HilError(f"scenario {self.scenario} is a directory; give a .json or .toml file"
                               if Path(self.scenario).is_dir() else f"scenario file not found: {self.scenario}")
            validate.load_scenario(self.scenario)  # every field checked before anything runs
        elif self.scenario not in SCENARIOS:
            raise HilError(f"unknown scenario {self.scenario!r} (choose from {', '.join(SCENARIOS)}, "
                           "or give a .json/.toml scenario file)")
        if self.controller not in CONTROLLERS:
            raise HilError(f"unknown controller {self.controller!r} (choose from {', '.join(CONTROLLERS)})")
        if self.mode not in ("lockstep", "realtime"):
            raise HilError(f"unknown mode {self.mode!r} (lockstep or realtime)")
        if self.state not in STATES:
            raise HilError(f"unknown --state {self.state!r} (choose from {', '.join(STATES)})")
        if self.sensors is not None and self.sensors not in SENSORS:
            raise HilError(f"unknown --sensors {self.sensors!r} (choose from {', '.join(SENSORS)})")
        if len(tuple(self.imu_bias)) != 4 or not all(math.isfinite(float(b)) for b in self.imu_bias):
            raise HilError("--imu-bias needs four finite numbers: YAW_DPS,ROLL_DPS,AX_MPS2,AY_MPS2")
        if any(float(b) != 0.0 for b in self.imu_bias) and self.sensor_kind == "ideal":
            raise HilError("--imu-bias needs the modelled sensors (not --sensors ideal)")
        if self.log:
            from hil.logs.logio import check_log_format

            check_log_format(self.log)  # before any bus is opened
        validate.run_config(self)  # every number by the flags' rules (finite, in range)
        if not (math.isfinite(self.speed_kmh) and 5.0 <= self.speed_kmh <= 150.0):
            raise HilError(f"--speed {self.speed_kmh:g} km/h is outside 5..150 km/h")
        if not (math.isfinite(self.mu) and 0.05 <= self.mu <= 1.5):
            raise HilError(f"--mu {self.mu:g} is outside 0.05..1.5")
        if self.duration is not None and not (math.isfinite(self.duration) and self.duration > 0):
            raise HilError("--duration must be a positive number of seconds")
        if not (0.0002 <= self.tick <= 0.02):
            raise HilError("--tick must be between 0.2 and 20 ms")

    def validate_against(self, port) -> None:
        """The settings that depend on the run's inverter port (its command period)."""
        if self.controller_period is None and port.command_period and self.tick > port.command_period + 1e-12:
            raise HilError(f"--tick {self.tick * 1e3:g} ms is longer than profile {port.name}'s command period "
                           f"{port.command_period * 1e3:g} ms (give --tick {port.command_period * 1e3:g})")



def is_scenario_file(name: str) -> bool:
    """A user's scenario (`sim_ecu.scenarios.Scenario` as .json or .toml) instead of a built-in."""
    return name.lower().endswith((".json", ".toml"))



def make_world(cfg: RunConfig):
    """The scenario, the plant and the driver (sim_ecu models)."""
    from sim_ecu.driver import Driver
    from sim_ecu.scenarios import make_scenario
    from sim_ecu.vehicle import VehiclePlant

    if is_scenario_file(cfg.scenario):
        scenario = validate.load_scenario(cfg.scenario)  # its own speed and mu, every field checked
        over = {k: getattr(cfg, k) for k in cfg.scenario_overrides if k in ("speed_kmh", "mu")}
        if over:  # --speed / --mu given on the command line win over the file's values
            scenario = replace(scenario, **over)
    else:
        scenario = make_scenario(cfg.scenario, cfg.speed_kmh, cfg.mu, cfg.params)
    if cfg.mirror:
        from sim_ecu.scenarios import mirror_scenario

        scenario = mirror_scenario(scenario)
    plant = VehiclePlant(cfg.params, mu=scenario.mu, vx0=scenario.vx0, x0=scenario.start_x,
                         y0=scenario.start_y, psi0=scenario.start_psi)
    driver = Driver(scenario, cfg.params)
    return scenario, plant, driver



def fd_bus_options(cfg: RunConfig, port=None) -> dict:
    """python-can options for the run's buses: `fd=True` (and `data_bitrate` if given) when the
    profile speaks CAN FD, so that SocketCAN and the vendor adapters carry FD frames."""
    from hil.buses.bus import merge_bus_options

    port = port if port is not None else get_port(cfg.profile)
    if not port.fd:
        if cfg.data_bitrate is not None:
            raise HilError(f"--data-bitrate: profile {port.name} is classic CAN (use --fd or a CAN FD profile)")
        if cfg.bus_opts.get("fd") is True:
            raise HilError(f"--bus-kwargs fd=true: profile {port.name} is classic CAN (use --fd or a CAN FD profile)")
        return {}
    out: dict = {"fd": True}
    if cfg.data_bitrate is not None:
        out["data_bitrate"] = int(cfg.data_bitrate)
    merge_bus_options(cfg.bus_opts, out, f"profile {port.name} (CAN FD)")  # fd=false contradicts it
    return out



def make_fault_plan(cfg: RunConfig, port=None):
    """The run's `hil.buses.faults.FaultPlan` (None without --inject), message globs resolved."""
    if not cfg.inject:
        return None
    from hil.buses.faults import FaultPlan

    plan = FaultPlan.parse(cfg.inject)
    if plan.empty:
        return None
    port = port if port is not None else get_port(cfg.profile)
    names: dict = {}
    own = port.own_protocol  # ours: classic or CAN FD
    for proto in dict.fromkeys((own, port.protocol)):
        for key, n in proto.frame_keys().items():
            names[n] = key
    plan.resolve(names)
    return plan


def plan_periods(cfg, port=None, *, simulated_inverters: bool = True):
    """The periods of a run (`controller.timing.resolve_periods`, the one resolution): the
    controller period defaults to the inverter profile's command period (for our protocol the
    DBC's INV_xx_CMD cycle time, 2 ms); the 50 ms horizon is kept as a time at every period and
    an inconsistent request is refused (one line), never stretched. Every cyclic frame the run
    sends must fit the tick grid too (`wire_cycles`); `simulated_inverters=False` (a bench with
    real inverters): their feedback frames are theirs, not ours to schedule."""
    from controller.timing import PeriodError, resolve_periods
    port = port if port is not None else get_port(cfg.profile)
    try:
        horizon = cfg.horizon if getattr(cfg, "horizon", None) is not None else PAPER_HORIZON_S
        plan = resolve_periods(port.command_period, cfg.controller_period, cfg.mpc_dt, horizon, tick_s=cfg.tick,
                               mode=cfg.mode, delay_compensation=cfg.delay_compensation,
                               command_source=f"profile {port.name}")
    except PeriodError as exc:
        raise HilError(str(exc)) from None
    check_wire_cycles(port, plan, simulated_inverters=simulated_inverters)
    return plan


def wire_cycles(port, plan: PeriodPlan, *, simulated_inverters: bool = True) -> list[tuple[str, float, str]]:
    """(message, period s, what sets it) of every cyclic frame the run's nodes send: the vehicle's
    and the controller's own frames and (simulated inverters) each wheel's feedback at their DBC
    cycle time; the wheel commands at the profile's command cycle (the DBC's cycle time, or
    `[profile] command_period_ms` where the vendor's DBC gives none), whatever the controller
    period (the held command is re-sent between controller steps). A message without a cycle
    time goes out every tick (no period to keep)."""
    from hil.ports import yric

    own = port.own_protocol
    out = []
    for name in yric.framing_of(own).vehicle_tx + yric.CONTROLLER_TX:
        if name in own.names and own.cycle_time(name):
            out.append((name, own.cycle_time(name), "DBC cycle time"))
    for name in port.command_messages:
        out.append((name, plan.command_period_s, "command cycle"))
    if simulated_inverters:
        proto = port.protocol
        for name in port.feedback_messages:
            if proto.cycle_time(name):
                out.append((name, proto.cycle_time(name), "DBC cycle time"))
    return out


def check_wire_cycles(port, plan: PeriodPlan, *, simulated_inverters: bool = True) -> None:
    """Refuse (one line) a tick on which a cyclic frame cannot keep its period: a frame goes out
    only on a tick, so a 2 ms frame on a 0.8 ms tick would go out every 1.6 ms (or 2.4 ms).
    Refused, never stretched: the wire carries what the protocol says."""
    tick = plan.tick_s
    cycles = wire_cycles(port, plan, simulated_inverters=simulated_inverters)
    for name, period, source in cycles:
        n = round(period / tick)
        if n < 1 or abs(period / tick - n) > 1e-6 * max(1.0, period / tick):
            us = [round(p * 1e6) for _, p, _ in cycles] + [round(plan.controller_period_s * 1e6)]
            fit = math.gcd(*us)  # the longest tick on which every frame keeps its period, us
            hint = f"--tick {fit / 1e3:g}" if fit >= 200 else "a tick dividing every cycle time"
            raise HilError(f"{name} goes out every {period * 1e3:g} ms ({source}, profile {port.name}), "
                           f"not a whole number of {tick * 1e3:g} ms ticks: refused, never stretched "
                           f"(give {hint})")



def controller_of(periods: PeriodPlan, kind: str, options=()) -> ControllerConfig:
    """The controller configuration of a resolved plan, with `--controller-option` KEY=VALUE
    settings over it (one line for a setting it refuses)."""
    from controller.controller import parse_controller_options

    try:
        return periods.controller_config(kind, **parse_controller_options(options))
    except ValueError as exc:
        raise HilError(f"{exc} (controller period {periods.controller_period_s * 1e3:g} ms)") from None
