"""The closed loop: controller, four inverters and the vehicle as CAN nodes on one bus.

Every value between them passes as DBC frames through the codec. The run is rebuilt from the
frames seen by the run's own bus object (the recorder), so the metrics of an in-process run, a
multi-process run and `hil plot LOG` of a recorded run come from the same place.
"""

from __future__ import annotations

import statistics
import sys
import time
import uuid
from dataclasses import dataclass, field, replace

import can

from controller import ControllerConfig
from hil.buses.bus import discard_pending, enlarge_receive_buffer, merge_bus_options, open_bus, parse_bus_spec
from hil import validate
from hil.protocol.codec import Codec, Protocol
from hil.errors import HilError
from hil.loop.config import (  # noqa: F401 (re-exported: the run's configuration lives in hil.loop.config)
    CONTROLLERS, SCENARIOS, RunConfig, controller_of, fd_bus_options, is_scenario_file, make_fault_plan, make_world,
    plan_periods)
from hil.loop.session import Session, resolve
from hil.loop.drivers import LockstepDriver, RealtimeDriver, TickStats, percentile
from hil.loop.lockstep import BusObserver, LockstepError, LockstepMaster
from hil.report.metrics import compute_metrics
from hil.nodes.controller_node import ControllerNode
from hil.nodes.inverter_node import InverterNode
from hil.nodes.vehicle_node import VehicleNode
from hil.ports import yric
from hil.logs.record import Recorder, RunRecord


@dataclass
class RunResult:
    config: RunConfig
    record: RunRecord
    metrics: dict
    timing: dict
    can_stats: dict
    nodes: list[dict]
    error: str | None = None
    faults: dict = field(default_factory=dict)  # what the fault plan injected (kind -> frames)
    plan: object = None  # the hil.buses.faults.FaultPlan of the run, if any
    periods: object = None  # the controller.timing.PeriodPlan of the run (its session's)
    profile_name: str = "yric"
    saturated: dict = field(default_factory=dict)  # "MESSAGE.Signal" -> frames limited to the DBC range
    estimation: dict = field(default_factory=dict)  # hil.report.estimation.estimation_errors ({} truth-fed)

    def _controller_steps(self) -> dict | None:
        """The controller node's counts: steps on invalid inputs (zero torque), solver fallbacks,
        command frames sent as zero because the held command was too old, the input gaps the
        estimator re-acquired after (None truth-fed). None without a controller node."""
        ctrl = next((n for n in self.nodes if n.get("node") == "CTRL"), None)
        if ctrl is None:
            return None
        return {k: ctrl.get(k) for k in ("invalid_input_steps", "fallback_steps", "stale_command_frames",
                                         "estimator_reacquired")}

    def _inverters(self) -> dict:
        """Which wheels the controller marked unavailable (after having had them), and when."""
        ctrl = next((n for n in self.nodes if n.get("node") == "CTRL"), {})
        return {"unavailable_since_s": ctrl.get("unavailable_since"), "lost_wheel_steps": ctrl.get("lost_wheel_steps"),
                "controller_trip": ctrl.get("trip_reason"),
                "states": {n["node"]: n.get("state") for n in self.nodes if n.get("node") in yric.INVERTER_NODES}}

    def node_frames(self) -> dict:
        """Per node: the frames it read and the frames its counters saw missing (a frame its
        socket dropped shows here). How many a node reads depends on the transport (a local bus
        delivers only what a node listens to), so this is not in `can`."""
        return {n["node"]: {"read": n.get("rx_frames", 0), "lost": n.get("lost_frames", 0)}
                for n in self.nodes if "node" in n}

    def to_json(self) -> dict:
        c = self.config
        return {
            "scenario": {"name": c.scenario, "speed_kmh": c.speed_kmh, "mu": c.mu, "mirror": c.mirror},
            "controller": c.controller,
            "state": c.state,
            "sensors": c.sensor_kind,
            "controller_options": list(c.controller_options),
            "profile": self.profile_name,
            "mode": c.mode,
            "periods": self.periods.as_dict() if self.periods is not None else None,
            "faults": self.faults,
            "inverters": self._inverters(),
            "controller_steps": self._controller_steps(),
            "metrics": self.metrics,
            "estimation": self.estimation or None,
            "timing": self.timing,
            "can": self.can_stats,
            "node_frames": self.node_frames(),
            "saturated": dict(self.saturated),
            "error": self.error,
        }


_percentile = percentile  # the former name


def step_time_summary(step_times_s: list[float]) -> dict:
    ms = [x * 1e3 for x in step_times_s]
    return {
        "median": statistics.median(ms) if ms else float("nan"),
        "p99": _percentile(ms, 99.0),
        "max": max(ms) if ms else float("nan"),
    }


def _bus_spec_for_run(spec: str) -> str:
    """A plain `virtual` gets a channel of its own, so concurrent runs in one process never mix."""
    interface, channel, _ = parse_bus_spec(spec)
    if interface in ("virtual", "local") and channel is None:
        return f"{interface}:hil-run-{uuid.uuid4().hex[:8]}"
    return spec


class Progress:
    """The run's progress in simulated seconds (hil.progress: rich, on a terminal only)."""

    def __init__(self, total_s: float, enabled: bool) -> None:
        from hil.progress import Progress as Bar

        self._bar = Bar(total_s, "simulating", unit="s", enabled=enabled)

    def update(self, t: float) -> None:
        self._bar.update(t)

    def done(self) -> None:
        self._bar.close()


def run_plan(cfg: RunConfig):
    """The run's periods, MPC sample, horizon, moves and loop delay (`controller.timing`, through
    `hil.loop.session.plan_periods`, the one resolution a `Session` holds too)."""
    return plan_periods(cfg)


def controller_config(cfg: RunConfig, codec: Codec | None = None) -> ControllerConfig:
    """The controller settings of a run, from `run_plan`."""
    return controller_of(run_plan(cfg), cfg.controller, cfg.controller_options)


ROLES = ("controller", "inverters", "vehicle", "sim-ecu", "all")


def lockstep_ids(protocol: Protocol) -> frozenset:
    """SYNC and every STEP_DONE: the simulation's clock, never touched by fault injection."""
    return frozenset(protocol.frame_id(n) for n in (yric.SYNC,) + tuple(yric.ACK.values()))


def check_shared_bus(port, protocol: Protocol) -> None:
    """A profile other than ours shares the simulated bus with our frames: IDs must not collide."""
    if port.protocol is protocol:
        return
    ours = protocol.frame_keys()
    for key, name in port.protocol.frame_keys().items():
        if key in ours:
            raise HilError(f"profile {port.name}: {name} has frame ID {key[0]:#x}, also {ours[key]} of our "
                           "protocol; a simulated run puts both on one bus (use `hil bench` with separate buses)")


def build_nodes(session, bus_factory, lockstep: bool, role: str = "all", world=None, plan=None):
    """The nodes of one role of a resolved `hil.loop.session.Session` (a RunConfig is resolved first),
    each on its own bus object from `bus_factory()`.

    controller: CTRL; inverters: INV_FL..INV_RR; vehicle: VEH_ECU; sim-ecu: inverters + vehicle.
    The inverters are spoken to through the run's profile (default our own protocol); with a
    fault plan (`--inject`) each node's bus is wrapped by `hil.buses.faults`.
    """
    if role not in ROLES:
        raise HilError(f"unknown node role {role!r} (choose from {', '.join(ROLES)})")
    from sim_ecu.inverter import InverterConfig

    if not isinstance(session, Session):
        session = resolve(session)
    cfg = session.config
    port = session.port
    period = session.periods.command_period_s  # what the wheel commands arrive at (the watchdog's base)
    plan = plan if plan is not None else session.plan
    exempt = lockstep_ids(session.protocol) if plan is not None else frozenset()

    def bus_of(node: str):
        b = bus_factory()
        return plan.wrap(b, node, exempt) if plan is not None else b

    nodes = []
    if role in ("controller", "all"):
        nodes.append(ControllerNode(bus_of("CTRL"), cfg.tick, cfg.params, session.controller,
                                    lockstep=lockstep, port=port, estimator=cfg.estimator_config()))
    if role in ("inverters", "sim-ecu", "all"):
        inv_cfg = InverterConfig(command_period=period)
        board: dict = {}  # the inverters' latest status, for feedback frames carrying several wheels
        nodes += [InverterNode(i, bus_of(yric.INVERTER_NODES[i]), cfg.tick, cfg.params.motor,
                               inv_cfg, lockstep=lockstep, port=port, board=board,
                               faults_at=plan.inverter_faults_of(i) if plan is not None else ())
                  for i in range(4)]
    if role in ("vehicle", "sim-ecu", "all"):
        _, plant, driver = world if world is not None else session.world()
        nodes.append(VehicleNode(bus_of(VehicleNode.name), cfg.tick, plant, driver, lockstep=lockstep, port=port,
                                 **vehicle_sensors(cfg, plant, driver)))
    return nodes


def vehicle_sensors(cfg: RunConfig, plant, driver) -> dict:
    """The vehicle node's sensor models (None: ideal) and the scenario's friction steps."""
    sc = cfg.sensor_config()
    sensors = None
    if sc is not None:
        from sim_ecu.sensors import SensorSuite

        sensors = SensorSuite(plant.params, sc)
    return {"sensors": sensors, "mu_steps": tuple(getattr(driver.scenario, "mu_steps", ()))}


@dataclass
class _Rig:
    """One built run: its buses, log writer, recorder, observer, lockstep master, nodes (or node
    processes) and flood sources, and what drives it (`driver`, once chosen)."""

    session: Session
    cfg: RunConfig  # a scenario file's own speed and friction filled in
    duration: float
    n_steps: int
    opened: list
    master_bus: can.BusABC
    writer: object
    recorder: Recorder
    observer: BusObserver
    master: LockstepMaster
    floods: list
    nodes: list
    procs: list
    progress: Progress
    driver: object = None  # LockstepDriver | RealtimeDriver; None: node processes in real time
    wall0: float = 0.0

    @property
    def lockstep(self) -> bool:
        return self.cfg.mode == "lockstep"


def run(cfg: RunConfig | Session) -> RunResult:
    """Run one closed loop: every node with its own bus object, in this process or, with
    `cfg.processes`, as `hil node` processes (controller; sim-ecu = inverters + vehicle).

    Its steps: resolve the configuration (a `Session`, unless given one), build the rig, drive
    it (one driver per mode, chosen once), finish (stop the nodes, close the log, the result)."""
    from hil.loop.procs import one_cpu

    session = cfg if isinstance(cfg, Session) else resolve(cfg)
    c = session.config
    # node processes in lockstep on a kernel CAN interface: all on one CPU (`one_cpu` says why)
    with one_cpu(c.processes and c.mode == "lockstep" and parse_bus_spec(c.bus)[0] == "socketcan"):
        rig = build_run(session)
        drive = _drive_lockstep if rig.lockstep else _drive_processes if rig.procs else _drive_realtime
        error = None
        rig.wall0 = time.perf_counter()
        try:
            drive(rig)
        except LockstepError as exc:
            error = str(exc)
        finally:
            summaries, error = _stop(rig, error)
    return _result(rig, summaries, error)


def build_run(session: Session) -> _Rig:
    """The run's buses (one per node, the master's first), log, recorder and nodes, built in the
    order a lockstep log depends on."""
    from hil.logs.logio import open_log_writer

    cfg = session.config
    spec = cfg.bus if cfg.processes else _bus_spec_for_run(cfg.bus)
    if cfg.processes and parse_bus_spec(spec)[0] in ("local", "virtual"):
        raise HilError(f"--processes needs a bus shared between processes (e.g. socketcan:vcan0), not {spec!r}")
    scenario, plant, driver = session.world()
    cfg = _reported_world(cfg, scenario)
    duration = cfg.duration if cfg.duration is not None else scenario.duration
    opened: list[can.BusABC] = []
    port = session.port

    def bus_factory():
        b = open_bus(spec, cfg.bitrate, **{"receive_own_messages": False,
                                           **merge_bus_options(cfg.bus_opts, session.bus_options, "the profile")})
        opened.append(b)
        return b

    codec = Codec(session.protocol)
    check_shared_bus(port, session.protocol)
    plan = session.plan
    framing = yric.framing_of(session.protocol)  # classic frames or the CAN FD packing
    recorder = Recorder(framing.record_frame, trigger=framing.trigger)
    interface, channel, _ = parse_bus_spec(cfg.bus)
    master_bus = bus_factory()
    enlarge_receive_buffer(master_bus)  # it logs every frame and must not miss a STEP_DONE
    writer = open_log_writer(cfg.log) if cfg.log else None
    observer = BusObserver(codec, writer, on_decoded=recorder.feed, channel=channel or interface)
    if session.inverter_protocol is not session.protocol:
        observer.listen(session.inverter_protocol, lambda n, sig: port.record_frame(recorder.sampler, n, sig))
    floods = _flood_sources(session, plan, bus_factory)
    procs, nodes, node_names = _node_side(session, bus_factory, duration, (scenario, plant, driver), plan)
    master = LockstepMaster(master_bus, codec, cfg.tick, node_names, observer, cfg.ack_timeout)
    # What the bus carried while the nodes were built (on a busy bus: full socket buffers that
    # would drop the first SYNC and STEP_DONE frames): the nodes drop it, the master logs it.
    discard_pending(b for n in nodes for b in n.buses)
    master.drain(0.0)
    return _Rig(session, cfg, duration, int(round(duration / cfg.tick)), opened, master_bus, writer, recorder,
                observer, master, floods, nodes, procs, Progress(duration, cfg.progress))


def _reported_world(cfg: RunConfig, scenario) -> RunConfig:
    """The configuration as the run reports it: a scenario file's own speed and friction, or a
    built-in friction step's own starting friction."""
    if is_scenario_file(cfg.scenario):
        return replace(cfg, speed_kmh=scenario.speed_kmh, mu=scenario.mu)
    if scenario.mu_steps:
        return replace(cfg, mu=scenario.mu)
    return cfg


def _flood_sources(session: Session, plan, bus_factory) -> list:
    """The fault plan's bus floods (foreign ECUs), each on its own bus, on IDs neither protocol uses."""
    if plan is None or not plan.floods:
        return []
    from hil.buses.faults import FloodSource

    known = {key[0] for proto in (session.protocol, session.inverter_protocol) for key in proto.frame_keys()}
    return [FloodSource(bus_factory(), f, known, plan.seed) for f in plan.floods]


def _node_side(session: Session, bus_factory, duration: float, world, plan):
    """The nodes: `hil node` processes (with `processes`) or nodes in this process, each on its
    own bus; (processes, nodes, the node names the master waits for)."""
    cfg = session.config
    if cfg.processes:
        from hil.loop.procs import start_node_processes

        # (the scenario's duration fills in; nothing else changes, so nothing is resolved again)
        procs = start_node_processes(replace(session, config=replace(session.config, duration=duration)))
        return procs, [], yric.NODES
    nodes = build_nodes(session, bus_factory, cfg.mode == "lockstep", "all", world=world, plan=plan)
    return [], nodes, tuple(n.name for n in nodes)


def _drive_lockstep(rig: _Rig) -> None:
    """Step every node in lockstep (SYNC, STEP_DONE), the floods before each step."""
    tick, floods, master, progress = rig.cfg.tick, rig.floods, rig.master, rig.progress

    def floods_tick(k: int) -> None:
        for fl in floods:
            fl.tick(master.time_of(k + 1), stamp=master.time_of(k))

    def show(k: int) -> None:
        if k % 100 == 0:
            progress.update(k * tick)

    rig.driver = LockstepDriver(master, rig.nodes, before=floods_tick if floods else None, progress=show)
    rig.driver.run(rig.n_steps)


def _drive_processes(rig: _Rig) -> None:
    """Real time across processes: the nodes keep their own clocks; we watch and log."""
    t_end = time.perf_counter() + rig.duration
    observer, wall0 = rig.observer, rig.wall0
    while time.perf_counter() < t_end:
        msg = rig.master_bus.recv(0.05)
        for fl in rig.floods:
            fl.tick(time.perf_counter() - wall0)
        if msg is not None:
            observer.now = time.perf_counter() - wall0
            observer.observe(msg, observer.now)
        rig.progress.update(time.perf_counter() - wall0)


def _drive_realtime(rig: _Rig) -> None:
    """Every node in this process on the real-time tick driver (its deadlines on an absolute clock)."""
    tick, cfg = rig.cfg.tick, rig.cfg
    rig.driver = RealtimeDriver(tick, rig.nodes, steps=rig.n_steps, policy=cfg.realtime)

    def before(k: int, t: float) -> None:
        rig.observer.now = t
        for fl in rig.floods:
            fl.tick(t + tick, stamp=t)

    def after(k: int, t: float) -> None:
        rig.master.drain(t)
        if k % 100 == 0:
            rig.progress.update(t)

    def note(text: str) -> None:
        if cfg.progress:
            print(text, file=sys.stderr)

    rig.driver.run(before, after, note)


def _stop(rig: _Rig, error: str | None) -> tuple[list[dict], str | None]:
    """End the run (END to lockstep nodes, shutdown sequences, the node processes' exit), log what
    the bus still carries, close the log and every bus; the nodes' summaries and the first error."""
    master, driver, lockstep = rig.master, rig.driver, rig.lockstep
    rig.progress.done()
    end_t = master.time_of(driver.k + 1 if driver is not None else 1) if lockstep else time.perf_counter() - rig.wall0
    if lockstep:
        master.send_end()
    for node in rig.nodes:
        try:
            node.shutdown()
        except Exception as exc:  # a shutdown failure must not hide the others
            error = error or f"{node.name} shutdown: {exc}"
    summaries = [n.summary() for n in rig.nodes]
    try:
        if rig.procs:
            summaries += _finish_processes(rig.procs, master, end_t if lockstep else None)
            error = error or next((d["error"] for d in summaries if d.get("error")), None)
        master.drain(end_t if lockstep else None)
    finally:
        if rig.writer is not None:
            rig.writer.stop()
        for b in rig.opened:
            b.shutdown()
    return summaries, error


def _result(rig: _Rig, summaries: list[dict], error: str | None) -> RunResult:
    """The run's record, metrics, timing and CAN statistics."""
    cfg, driver, session, plan = rig.cfg, rig.driver, rig.session, rig.session.plan
    wall = time.perf_counter() - rig.wall0
    record = rig.recorder.record()
    ticks = driver.stats if isinstance(driver, RealtimeDriver) else TickStats()
    res = finish(cfg, record, [d for d in summaries if "node" in d], rig.observer, rig.master.tx_frames, wall,
                 validate.simulated_time(rig.lockstep, bool(rig.procs), driver.k if driver is not None else 0,
                                         rig.n_steps, cfg.tick, error, wall),
                 ticks.late, ticks.missed, ticks.lateness, error)
    res.timing["planned_s"] = rig.n_steps * cfg.tick
    if rig.floods:
        res.can_stats["flood_frames"] = sum(f.sent for f in rig.floods)
    if plan is not None:
        res.faults = plan.stats.as_dict()
        res.plan = plan
    res.periods = session.periods
    res.profile_name = session.port.name
    return res


def _finish_processes(procs, master: LockstepMaster, stamp: float | None) -> list[dict]:
    """Keep logging the nodes' shutdown frames while their processes exit; their summaries."""
    import threading

    from hil.loop.procs import stop_node_processes

    box: list = []
    th = threading.Thread(target=lambda: box.append(stop_node_processes(procs)), daemon=True)
    th.start()
    while th.is_alive():
        msg = master.bus.recv(0.02)
        if msg is not None:
            master.observer.observe(msg, stamp)
    out = []
    for d in box[0] if box else []:
        for s in d.get("summaries", []):
            out.append(s)
        if d.get("error"):
            out.append({"error": f"{d['role']}: {d['error']}"})
        elif d.get("returncode"):
            out.append({"error": f"{d['role']} exited with status {d['returncode']}"})
    return out


def finish(cfg, record, summaries, observer, master_tx, wall, sim_s, late, missed, lateness, error):
    metrics = compute_metrics(record, cfg.params) if len(record) > 2 else {}
    ctrl = next((s for s in summaries if s["node"] == "CTRL"), {})
    step_times = ctrl.pop("step_times_s", []) if ctrl else []
    est_times = ctrl.pop("estimator_step_times_s", []) if ctrl else []
    timing = {
        "sim_s": sim_s,
        "wall_s": wall,
        "realtime_factor": (sim_s / wall) if wall > 0 else float("inf"),
        "controller_step_ms": step_time_summary(step_times),
    }
    if est_times:  # included in the controller's step time (the same budget)
        timing["estimator_step_ms"] = step_time_summary(est_times)
    if cfg.mode == "realtime":
        timing["tick_lateness_ms"] = TickStats(lateness=list(lateness)).lateness_ms()
        timing["late_ticks"] = late
        timing["missed_ticks"] = missed
    tx_total = master_tx + sum(s["tx_frames"] for s in summaries)
    rejected = sum(s["e2e_rejected"] for s in summaries) + observer.rejected
    can_stats = {
        "frames": observer.frames,
        "frames_sent_by_nodes": tx_total,
        "e2e_rejected": rejected,
        "deadline_misses": missed + late + sum(s.get("missed_ticks", 0) for s in summaries),
        "unknown_frames": observer.unknown,
    }
    saturated: dict[str, int] = {}
    for s in summaries:
        for key, n in (s.get("saturated") or {}).items():
            saturated[key] = saturated.get(key, 0) + int(n)
    res = RunResult(cfg, record, metrics, timing, can_stats, summaries, error,
                    saturated=dict(sorted(saturated.items())))
    if len(record) > 2:
        from hil.report.estimation import estimation_errors

        res.estimation = estimation_errors(record, cfg.params)
    return res


def with_overrides(cfg: RunConfig, **kw) -> RunConfig:
    return replace(cfg, **kw)
