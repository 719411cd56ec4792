"""The bench runtime: the controller and the simulated vehicle in real time against real
inverters (the `hil bench` command is `hil.cli.bench`; `Bench(BenchConfig(...)).run()`).

    hil bench --profile PROFILE.toml --bus SPEC [--scenario ...] [--arm] [--max-torque NM]
              [--max-torque-rate NMPS] [--yes] [--dry-run] [--log FILE] [--duration S]
              [--no-rt] [--rt-priority N] [--cpu N]

Two buses, cleanly apart:

- the vehicle bus, in this process only (`local`): our protocol (`dbc/yric_hil.dbc`) between the
  simulated vehicle/sensor ECU and the controller (sensor, driver and truth frames, controller
  status);
- the bench bus (`--bus SPEC`, the real inverters' bus): only the profile's frames. It is opened
  once (bench adapters often allow one handle per channel) and bridged to an in-process inverter
  channel where the controller and the vehicle each have their own bus object: each tick the
  bridge forwards what arrived (feedback), the nodes step, then the bridge sends what they
  queued (commands), all within the tick. The vehicle is driven by the inverters' reported
  torque; the inverters get the controller's commands.

Safety by construction:

- Every torque passes the controller node's `CommandGate`: zero unless `--arm` was given and
  the profile's start-up sequence completed (every wait satisfied); then at most `--max-torque`
  (default 10 % of the profile's peak torque) and `--max-torque-rate` (default the peak torque
  per second) until raised explicitly; above 25 % of peak or the peak per second only with the
  limit typed back on a terminal, or `--yes` (`confirm_raised_limits`). Sequence frames cannot
  carry torque (`hil profile check` refuses a profile that tries).
- `--dry-run` sends nothing: the bench bus is opened to listen (put in listen-only mode where
  the interface supports it) and what would be sent is printed; the inverters answering are
  simulated ones speaking the profile, on the in-process channel, so the whole path (start-up
  handshake, limits, shutdown) is rehearsed, with or without `--arm` (without it the gate stays
  closed: zero torque in every frame).
- The loop gets real-time treatment (`hil/loop/realtime.py`, applied by `hil.loop.drivers.RealtimeDriver`:
  SCHED_FIFO where permitted, memory locked, the garbage collector out of the tick; one printed
  line says what was had) unless `--no-rt`.
- SIGINT, SIGTERM, an exception inside the loop, too many missed deadlines (`--max-missed`
  ticks within one second) or lost feedback (a wheel's feedback stale or invalid after the
  start-up): zero torque is sent in that same tick, then the shutdown sequence runs; the reason
  is printed. The exit status is 0 for a normal end or a signal, 1 for a fault stop.
- Every frame of both buses is logged (`--log`, default `bench-YYYYmmdd-HHMMSS.log`).
- `--arm` on a real bus (`Bench.check_arming`, called by the command before the run) is refused,
  one line, for a device whose own watchdog the profile does not declare active
  (`device_watchdog_refusal`; `--accept-no-device-watchdog`) and for a profile that has not
  passed `hil bench commission` on this bus (`hil.bench.commission.commissioning_refusal`;
  `--skip-commission`). A dry run prints what a real `--arm` would refuse and goes on.

`hil.bench.commission.Commission` is a `Bench` with the controller replaced by torque steps: it
overrides `_nodes` (the nodes of the run), `_finished` (the normal end), `_report` and `_banner`.
"""

from __future__ import annotations

import math
import os
import signal
import sys
import time
import uuid
from collections import Counter
from dataclasses import dataclass, field

import can

from hil import validate
from hil.loop.drivers import RealtimeDriver
from hil.errors import HilError
from hil.loop.realtime import OFF
from hil.simdevices import SimulatedInverters, simulated_inverters  # noqa: F401  (SimulatedInverters: its former place)


@dataclass
class BenchConfig:
    profile: str
    bus: str | None = None
    bitrate: int | None = None
    data_bitrate: int | None = None  # CAN FD data-phase bit/s (a CAN FD profile only)
    bus_opts: dict = field(default_factory=dict)
    scenario: str = "dlc"
    speed_kmh: float = 80.0
    mu: float = 0.6
    controller: str = "yric"
    duration: float | None = None  # s after the start-up completed; None: the scenario's
    arm: bool = False
    max_torque: float | None = None  # N*m; None: 10 % of the profile's peak torque
    max_torque_rate: float | None = None  # N*m/s; None: the peak torque per second
    dry_run: bool = False
    log: str | None = None  # None: bench-YYYYmmdd-HHMMSS.log; "" : no log (tests)
    max_missed: int = 25  # more missed ticks than this within one second stop the bench
    max_gap: float = 0.025  # s: one tick this late stops the bench (the inverters' watchdogs)
    tick: float | None = None  # s; None: 2 ms, or the profile's command period if shorter (1 ms on CAN FD)
    print_every: float = 0.5  # s between printed copies of one cyclic frame (dry run)
    out: object = None  # where the report goes (default stdout)
    realtime: object = None  # hil.loop.realtime.RealtimePolicy for the loop; None: none (the CLI's default is on)
    state: str = "estimated"  # what feeds the controller's state (hil.loop.config.RunConfig.state)
    sensors: str | None = None  # the simulated vehicle's sensors (RunConfig.sensors)


@dataclass
class BenchResult:
    reason: str
    fault: bool  # stopped by a fault (crash, deadlines, feedback, start-up), not a normal end/signal
    started: bool
    stop_t: float | None  # bench clock (s) when the stop was decided
    zero_t: float | None  # when the zero-torque frames were sent
    off_t: float | None  # when the shutdown sequence ended
    shutdown_failed: str | None
    sent: Counter
    received: Counter
    max_abs_torque_sent: float
    gate_limited_steps: int
    missed_ticks: int
    log: str | None
    listen_only: str
    frames_logged: int
    signal_t: float | None = None  # when SIGINT/SIGTERM arrived (bench clock)
    realtime: object = None  # the hil.loop.realtime.RealtimeReport of the loop
    gc: str | None = None  # hil.loop.realtime.TickGC.summary()
    lateness: list = field(default_factory=list)  # s, each wake-up's lateness (benchmarks/rt_loop.py)
    work: list = field(default_factory=list)  # s, each served tick's work, wake-up to done
    saturated: dict = field(default_factory=dict)  # "MESSAGE.Signal" -> frames limited to the DBC range
    # the devices' feedback messages not received once in the run: a run too short for the
    # feedback watch (its grace) to trip still does not end as a success with a silent device
    silent: tuple = ()

    @property
    def shutdown_incomplete(self) -> bool:
        """The shutdown sequence failed, or zero torque was sent and the sequence never ended
        (its time budget ran out): the devices may not be in their safe state."""
        return self.shutdown_failed is not None or (self.zero_t is not None and self.off_t is None)

    @property
    def exit_code(self) -> int:
        """1 after a fault, a shutdown that did not complete, or a run in which a device never
        answered, even at a normal end; else 0."""
        return 1 if self.fault or self.shutdown_incomplete or self.silent else 0


def _silent(names, receiver) -> tuple:
    """The feedback messages of which the controller's receiver got no frame at all (good or bad)."""
    seen = receiver.stats.messages
    return tuple(n for n in names if n not in seen or seen[n].received == 0)


def _saturated(nodes) -> dict[str, int]:
    """"MESSAGE.Signal" -> frames the nodes' encoders limited to the DBC range, summed (a
    vendor-faithful simulated device, like a real one, packs its own frames: not counted)."""
    out: dict[str, int] = {}
    for node in nodes:
        for key, n in (node.saturated() if hasattr(node, "saturated") else {}).items():
            out[key] = out.get(key, 0) + n
    return dict(sorted(out.items()))


def _run_config(cfg: BenchConfig):
    """The `hil.loop.runner.RunConfig` the bench's session is resolved from: the scenario, the
    controller, the profile, the bench tick, real time."""
    from hil.loop.runner import RunConfig

    return RunConfig(scenario=cfg.scenario, speed_kmh=cfg.speed_kmh, mu=cfg.mu, controller=cfg.controller,
                     profile=cfg.profile, tick=default_tick(cfg.profile) if cfg.tick is None else cfg.tick,
                     data_bitrate=cfg.data_bitrate, mode="realtime", state=cfg.state, sensors=cfg.sensors)


def default_tick(profile) -> float:
    """The bench tick by default: 2 ms, or the profile's command period where that is shorter
    (1 ms for yric-fd), s."""
    from hil.profiles import get_port

    period = get_port(profile).command_period
    return min(0.002, period) if period else 0.002


def bench_plan(cfg: BenchConfig, port=None):
    """The bench's periods (`controller.timing.resolve_periods` through `hil.loop.session.plan_periods`,
    as for `hil run`): the profile's command period, the bench tick, real time."""
    from hil.loop.config import plan_periods

    return plan_periods(_run_config(cfg), port, simulated_inverters=False)  # the inverters time their own frames


class _Stop:
    def __init__(self, clock=time.perf_counter) -> None:
        self.reason: str | None = None
        self.at: float | None = None
        self.clock = clock

    def __call__(self, signum, frame) -> None:
        if self.reason is None:
            self.reason = signal.Signals(signum).name
            self.at = self.clock()


@dataclass
class _LoopState:
    """What one bench loop has decided so far: the tick (k, t), why it stops (None: running),
    whether that is a fault, when (bench time, and the tick `trip_k`), when the zero torque left
    and the device was off, the sequence log lines printed, the largest torque sent, the missed
    ticks of the last second."""

    shutdown_budget: float  # s the shutdown sequence may take
    k: int = 0
    t: float = 0.0
    reason: str | None = None
    fault: bool = False
    stop_t: float | None = None
    zero_t: float | None = None
    off_t: float | None = None
    trip_k: int = -1
    seq_logged: int = 0
    max_abs: float = 0.0
    recent: list = field(default_factory=list)


class Bridge:
    """The bench bus <-> the in-process inverter channel, with the log and the dry-run printout.

    `pump_in()`: frames from the bench bus to the nodes (not in a dry run: simulated inverters
    answer there). `pump_out()`: frames the nodes sent to the bench bus (a dry run: printed and
    counted, never sent). Every frame is logged, stamped with the wall clock.
    """

    def __init__(self, real: can.BusABC | None, local: can.BusABC, codec, writer, channel: str, *,
                 dry_run: bool, out, print_every: float, t0: float) -> None:
        self.real = real
        self.local = local
        self.codec = codec
        self.writer = writer
        self.channel = channel
        self.dry_run = dry_run
        self.out = out
        self.print_every = print_every
        self.t0 = t0
        self.sent: Counter = Counter()
        self.received: Counter = Counter()
        self.seen_on_bus = 0
        self.logged = 0
        self._last_print: dict[str, float] = {}
        self.errors = 0
        self.outgoing: frozenset = frozenset()  # message names the controller side sends
        self.quiet: frozenset = frozenset()  # (message, signal) that change every frame: counter, CRC, torque
        # messages sent every command period though their DBC gives no cycle time (the torque
        # commands of a profile whose DBC declares none, e.g. ODrive's Set_Input_Torque)
        self.cyclic: frozenset = frozenset()

    def _log(self, msg: can.Message, channel: str | None = None, is_rx: bool = True) -> None:
        """Log one frame: received (Rx) from the bench bus or the simulated inverters, or sent
        (Tx) by the bench, a dry run's too (what it would have sent)."""
        if self.writer is not None:
            self.writer.on_message_received(can.Message(
                timestamp=time.time(), arbitration_id=msg.arbitration_id, is_extended_id=msg.is_extended_id,
                dlc=msg.dlc, data=msg.data, channel=channel or self.channel, is_rx=is_rx, is_fd=msg.is_fd,
                bitrate_switch=msg.bitrate_switch, error_state_indicator=msg.error_state_indicator))
            self.logged += 1

    def pump_in(self) -> None:
        if self.real is None:
            return
        while True:
            msg = self.real.recv(0.0)
            if msg is None:
                return
            self.seen_on_bus += 1
            self._log(msg)
            name = self.codec.name_of(msg.arbitration_id, bool(msg.is_extended_id))
            self.received[name or f"{msg.arbitration_id:#x}"] += 1
            if not self.dry_run:
                self.local.send(msg)

    def pump_out(self, t: float, force_print: bool = False) -> None:
        while True:
            msg = self.local.recv(0.0)
            if msg is None:
                return
            name = self.codec.name_of(msg.arbitration_id, bool(msg.is_extended_id)) or f"{msg.arbitration_id:#x}"
            if name not in self.outgoing:
                # a dry run's simulated inverters answering on the in-process channel: logged only
                self._log(msg, "sim-inverters")
                continue
            if self.dry_run:
                self.sent[name] += 1
                self._log(msg, is_rx=False)
                self._print(t, name, msg, force_print)
                continue
            try:
                self.real.send(msg)
                self.sent[name] += 1
                self._log(msg, is_rx=False)
            except can.CanError as exc:
                self.errors += 1
                if self.errors <= 3:
                    print(f"bench: send {name} failed: {exc}", file=self.out)

    def _print(self, t: float, name: str, msg: can.Message, force: bool = False) -> None:
        """Every event frame; a cyclic frame when its mode/enable signals change (not counter,
        CRC, torque), when `force`d (the zero-torque frames of a stop), or every `print_every` s."""
        try:
            sig = self.codec.decode(msg)[1]
            text = " ".join(f"{k}={v:g}" if isinstance(v, (int, float)) else f"{k}={v}" for k, v in sig.items())
        except Exception:
            sig, text = {}, "(undecodable)"
        cyclic = (self.codec.cycle_time(name) if name in self.codec.names else None) or name in self.cyclic
        key = tuple((k, v) for k, v in sig.items() if (name, k) not in self.quiet)
        last = self._last_print.get(name)
        if cyclic and not force and last is not None and last[1] == key and t - last[0] < self.print_every:
            return
        self._last_print[name] = (t, key)
        # candump's notation: ID#DATA, a CAN FD frame ID##F DATA (F: BRS 1, ESI 2)
        sep = f"##{int(bool(msg.bitrate_switch)) | 2 * int(bool(msg.error_state_indicator)):X}" if msg.is_fd else "#"
        print(f"would send t={t:8.3f} s {name:<20} {msg.arbitration_id:03X}{sep}{bytes(msg.data).hex().upper():<16} {text}",
              file=self.out)


def _has_frames(path: str) -> bool:
    """Whether a log file holds at least one frame (a header alone is no log)."""
    from hil.logs.logio import read_log

    try:
        return next(iter(read_log(path)), None) is not None
    except Exception:
        return True  # unreadable: keep it, it may be evidence


def _listen_only(bus: can.BusABC) -> str:
    """Put the bench bus in listen-only (passive) mode where python-can supports it."""
    try:
        bus.state = can.BusState.PASSIVE
        return "listen-only (passive)"
    except (NotImplementedError, AttributeError, can.CanError, ValueError, TypeError):
        return f"listen-only mode not supported by {type(bus).__name__} (nothing is sent anyway)"


class Bench:
    tag = "bench"  # the prefix of every printed line
    # The bench clock and its sleep: the wall clock (the real-time driver's deadlines, the stop
    # times). Tests of the bench's logic put a simulated clock here (tests/simclock.py), on which
    # every tick is on time whatever the machine's load; the frames' log stamps stay wall time.
    clock = staticmethod(time.perf_counter)
    sleep = staticmethod(time.sleep)

    def __init__(self, cfg: BenchConfig) -> None:
        from controller.params import DEFAULT
        from hil.loop.session import resolve

        if cfg.tick is None:
            cfg.tick = default_tick(cfg.profile)
        validate.bench_config(cfg)  # the safety numbers: finite, in range
        validate.bus_options(cfg.bus.partition(":")[0].strip().lower() if cfg.bus else None, cfg.bus_opts)
        self.cfg = cfg
        self.out = cfg.out or sys.stdout
        if cfg.scenario not in ("dlc", "sine", "fishhook"):
            raise HilError(f"unknown scenario {cfg.scenario!r}")
        # One resolution, as for `hil run` (an inconsistent request fails here, before any bus):
        # the controller runs at the inverters' command period; periods, horizon (50 ms as a
        # time) and moves from `controller.timing`, printed in the banner.
        self.session = resolve(_run_config(cfg))
        self.periods = self.plan = self.session.periods
        self.port = self.session.port
        peak = self.port.peak_torque
        self.max_torque = 0.1 * peak if cfg.max_torque is None else float(cfg.max_torque)
        self.max_rate = peak if cfg.max_torque_rate is None else float(cfg.max_torque_rate)
        if not (math.isfinite(self.max_torque) and 0.0 < self.max_torque <= peak):
            raise HilError(f"--max-torque must be in (0, {peak:g}] N*m (the profile's peak torque)")
        if not (math.isfinite(self.max_rate) and self.max_rate > 0.0):
            raise HilError("--max-torque-rate must be > 0 N*m/s")
        self.params = DEFAULT
        self.ctrl = None  # the controller node, once built (tests watch its phase)
        self.sims = None  # the simulated inverters of a dry run, once built
        self.t0: float | None = None

    def _say(self, text: str) -> None:
        print(text, file=self.out, flush=True)

    require_commissioning = True  # a closed-loop --arm needs a commissioning pass on this bus

    def arming_refusals(self, *, accept_no_device_watchdog: bool = False, skip_commission: bool = False,
                        state_dir=None) -> list[str]:
        """What an `--arm` on a real bus refuses (one line each), the overrides given left out:
        no active device watchdog (`device_watchdog_refusal`), no commissioning pass of this
        profile on this bus (`hil.bench.commission.commissioning_refusal`; not for commissioning
        itself). Empty when not armed."""
        if not self.cfg.arm:
            return []
        out = []
        if not accept_no_device_watchdog:
            why = device_watchdog_refusal(self.port)
            if why:
                out.append(why)
        if self.require_commissioning and not skip_commission:
            from hil.bench.records import commissioning_refusal

            why = commissioning_refusal(self.cfg, self.port, state_dir)
            if why:
                out.append(why)
        return out

    def check_arming(self, **kw) -> None:
        """`arming_refusals`: the first one raised (a HilError: one line, exit 2) on a real bus; in a
        dry run nothing is armed, so each is printed as "a real --arm would refuse: ..." and the
        run goes on."""
        refusals = self.arming_refusals(**kw)
        if not refusals:
            if self.cfg.arm and not self.cfg.dry_run and self.require_commissioning and not kw.get("skip_commission"):
                from hil.bench.records import bus_key, find_pass, record_path

                rec, _ = find_pass(self.port, bus_key(self.cfg.bus, self.cfg.bus_opts), self.cfg.bitrate,
                                   self.cfg.data_bitrate, record_path(kw.get("state_dir")))
                if rec is not None:
                    seen = {"operator": "the operator", "stand": "a stand"}.get(rec.get("direction_witness"))
                    self._say(f"{self.tag}: profile {self.port.name} commissioned on {rec.get('bus')} on "
                              f"{rec.get('date')}; direction " + (f"witnessed by {seen}" if seen else
                                                                   "NOT observed (--no-direction-check)"))
            return
        if self.cfg.dry_run:
            for why in refusals:
                self._say(f"{self.tag}: a real --arm would refuse: {why}")
            return
        raise HilError(refusals[0])

    def run(self) -> BenchResult:
        """Run on the bench: the bench bus (in FD mode for a CAN FD profile), the log, the
        in-process buses, the bridge, the gate and the nodes, the banner, the loop. Whatever
        happens the log is closed (removed if no frame reached it) and every bus shut down."""
        from hil.buses.bus import merge_bus_options, open_bus, parse_bus_spec
        from hil.logs.logio import open_log_writer
        from hil.profiles.sequence import CommandGate

        cfg = self.cfg
        opened: list[can.BusABC] = []
        tag = uuid.uuid4().hex[:8]

        def local(chan: str) -> can.BusABC:
            b = open_bus(f"local:{chan}-{tag}", receive_own_messages=False)
            opened.append(b)
            return b

        log_path = cfg.log if cfg.log is not None else time.strftime("bench-%Y%m%d-%H%M%S.log")
        writer = None
        new_log = bool(log_path) and not os.path.exists(log_path)
        real = None
        listen = "n/a"
        finished = False
        try:
            # a CAN FD profile: the adapter in FD mode (fd=True); a --bus-kwargs saying otherwise is refused
            opts = merge_bus_options(cfg.bus_opts, self.session.bus_options, "the profile")
            real = open_bus(cfg.bus, cfg.bitrate, **opts)
            opened.append(real)
            # the log once the bus is open: a start refused before it leaves no empty log behind
            writer = open_log_writer(log_path) if log_path else None
            bench_channel = parse_bus_spec(cfg.bus)[1] if cfg.bus else str(getattr(real, "channel_info", "bench"))
            if cfg.dry_run:
                listen = _listen_only(real)
            veh_sniff = local("vehicle")
            veh_c, veh_v = local("vehicle"), local("vehicle")
            inv_c, inv_v, bridge_local = local("inverters"), local("inverters"), local("inverters")
            t0 = self.clock()
            bridge = self._bridge(real, bridge_local, writer, bench_channel or "bench", t0)
            gate = CommandGate(armed=cfg.arm, max_torque=self.max_torque, max_rate=self.max_rate,
                               period=self.session.periods.command_period_s)  # applied to every command frame
            ctrl, others, sims, duration = self._nodes(local, veh_c, veh_v, inv_c, inv_v, gate)
            self.ctrl = ctrl
            self.sims = sims
            self._banner(real, listen, log_path, duration)
            res = self._loop(ctrl, others, sims, bridge, veh_sniff, writer, log_path, listen, duration, bench_channel)
            finished = True
            return res
        finally:
            if writer is not None:
                writer.stop()
            if new_log and not finished and os.path.exists(log_path) and not _has_frames(log_path):
                os.unlink(log_path)  # refused before any frame: no empty log left behind
            for b in opened:
                try:
                    b.shutdown()
                except Exception:
                    pass

    def _bridge(self, real, bridge_local, writer, channel: str, t0: float) -> Bridge:
        """The bridge between the bench bus and the in-process inverters' bus: what the controller
        side sends, the signals that change every frame (torque, E2E counter and CRC: not a reason
        to print a cyclic frame again in a dry run), the cyclic torque messages."""
        cfg, port = self.cfg, self.port
        bridge = Bridge(real, bridge_local, port.protocol, writer, channel, dry_run=cfg.dry_run,
                        out=self.out, print_every=cfg.print_every, t0=t0)
        bridge.outgoing = port.controller_messages
        quiet = {(w.torque.message, w.torque.signal) for w in port.wheels}
        for name in port.controller_messages:
            sch = port.profile.schemes.get(name)
            if sch is not None:
                quiet |= {(name, sch.counter_signal), (name, sch.crc_signal)}
        bridge.quiet = frozenset(quiet)
        bridge.cyclic = frozenset(w.torque.message for w in port.wheels)
        return bridge

    def _nodes(self, local, veh_c, veh_v, inv_c, inv_v, gate):
        """The nodes of the run: (the controller node, the other nodes stepped before it, the
        simulated inverters of a dry run or None, the duration after the start-up, s).
        `hil.bench.commission.Commission` puts its torque-step node here instead."""
        from hil.nodes.controller_node import ControllerNode
        from hil.nodes.vehicle_node import VehicleNode

        cfg, port = self.cfg, self.port
        scenario, plant, driver = self.session.world()
        # Not armed: the inverters are never enabled (no start-up sequence: mode OFF, zero torque),
        # except in a dry run, which rehearses the whole handshake against the simulated
        # inverters (the gate stays closed: zero torque; nothing is sent).
        from hil.loop.runner import vehicle_sensors

        run_cfg = self.session.config
        ctrl = ControllerNode(veh_c, cfg.tick, self.params, self.session.controller, lockstep=False, port=port,
                              inverter_bus=inv_c, gate=gate, stop_on_feedback_loss=True,
                              startup_steps=None if (cfg.arm or cfg.dry_run) else (),
                              estimator=run_cfg.estimator_config())
        veh = VehicleNode(veh_v, cfg.tick, plant, driver, lockstep=False, port=port, inverter_bus=inv_v,
                          **vehicle_sensors(run_cfg, plant, driver))
        sims = None
        if cfg.dry_run:
            sims = simulated_inverters(port, lambda: local("inverters"), cfg.tick,
                                       wheel_speed=scenario.vx0 / self.params.vehicle.rw)
        duration = cfg.duration if cfg.duration is not None else scenario.duration
        return ctrl, (veh,), sims, duration

    def _finished(self, ctrl, t: float, duration: float) -> str | None:
        """The reason of a normal end at bench time t, or None to go on."""
        if ctrl.started_at is not None and t - ctrl.started_at >= duration - 1e-9:
            return "end of the scenario"
        return None

    def _report(self, t: float) -> None:
        """Called every tick after the frames went out (`Commission` prints its steps here)."""

    def _banner(self, real, listen: str, log_path, duration: float) -> None:
        cfg, port = self.cfg, self.port
        mode = ("ARMED" if cfg.arm else "not armed: inverters kept disabled, zero torque")
        if cfg.dry_run:
            mode = "DRY RUN, nothing is sent; " + ("ARMED" if cfg.arm else
                                                   "not armed: the start-up handshake is rehearsed, zero torque")
        self._say(f"{self.tag}: profile {port.name} on {cfg.bus or 'python-can configuration'} "
                  f"({getattr(real, 'channel_info', '')}); {mode}")
        if cfg.dry_run:
            self._say(f"{self.tag}: {listen}; simulated {port.name} inverters answer in-process")
            if self.sims is not None:
                self._say(f"{self.tag}: {self.sims.note}")
        for line in self.periods.summary_lines():
            self._say(f"{self.tag}: {line}")
        self._say(f"{self.tag}: torque limit {self.max_torque:g} N*m, rate limit {self.max_rate:g} N*m/s "
                  f"(peak {port.peak_torque:g} N*m); scenario {cfg.scenario} at {cfg.speed_kmh:g} km/h for "
                  f"{duration:g} s after the start-up; log {log_path or '(none)'}")

    def _loop(self, ctrl, others, sims, bridge, veh_sniff, writer, log_path, listen, duration, bench_channel) -> BenchResult:
        """The bench's real-time loop: every tick the frames in, the nodes stepped (or, once a stop
        is decided, only the controller's shutdown sequence at zero torque), the frames out and
        the stop checks (`_bench_tick`); a crash inside it still sends zero torque and runs the
        shutdown (`_after_crash`); SIGINT/SIGTERM, missed deadlines and the end of the run stop it
        through `_decide`, the one place a stop is decided."""
        cfg = self.cfg
        tick = cfg.tick
        stop = _Stop(self.clock)
        handlers = {}
        try:
            for s in (signal.SIGINT, signal.SIGTERM):
                handlers[s] = signal.signal(s, stop)
        except ValueError:  # not the main thread (tests): no signal handling there
            handlers = {}
        st = _LoopState(shutdown_budget=sum(s.timeout_s + s.for_s for s in self.port.profile.shutdown) + 0.2)

        def on_missed(k_next: int, skip: int, lag: float, now: float) -> None:
            st.recent += [now] * skip
            st.recent = [x for x in st.recent if now - x <= 1.0]
            if (len(st.recent) > cfg.max_missed or lag > cfg.max_gap) and st.reason is None:
                st.k, st.t = k_next, k_next * tick
                self._decide(st, ctrl, bridge, f"too many missed deadlines: {len(st.recent)} ticks missed within 1 s "
                                               f"(the last {lag * 1e3:.1f} ms late; limits {cfg.max_missed} per s, "
                                               f"{cfg.max_gap * 1e3:g} ms)", True)

        policy = cfg.realtime or OFF
        driver = RealtimeDriver(tick, on_missed=on_missed, policy=policy, clock=self.clock, sleep=self.sleep)
        self.driver = driver
        rt = driver.apply_realtime()  # before t0: locking the memory takes tens of ms
        if policy.enabled:
            self._say(f"{self.tag}: {rt.note()}")
        t0 = self.clock()
        bridge.t0 = t0
        self.t0 = t0  # perf_counter() of the bench clock's zero
        try:
            for st.k, st.t in driver.ticks(t0):
                if self._bench_tick(st, stop, driver, ctrl, others, sims, bridge, veh_sniff, writer, duration):
                    break
        except Exception as exc:  # a crash inside the loop: zero torque, then the shutdown sequence
            self._after_crash(st, exc, ctrl, sims, bridge, tick)
        finally:
            driver.restore_realtime(measure=policy.enabled)  # one full collection after the loop: its garbage counted
            for s, h in handlers.items():
                signal.signal(s, h)
        self._report_sequence(st, ctrl)
        failed = ctrl.sequence.failed if ctrl.sequence.name == "shutdown" else None
        res = BenchResult(reason=st.reason or "stopped", fault=st.fault, started=ctrl.started_at is not None,
                          stop_t=st.stop_t, zero_t=st.zero_t, off_t=st.off_t, shutdown_failed=failed,
                          sent=bridge.sent, received=bridge.received, max_abs_torque_sent=st.max_abs,
                          gate_limited_steps=ctrl.gate.limited_steps, missed_ticks=driver.stats.missed, log=log_path or None,
                          listen_only=listen, frames_logged=bridge.logged,
                          signal_t=(stop.at - t0) if stop.at is not None else None,
                          realtime=rt, gc=driver.gc.summary() if policy.enabled else None,
                          lateness=list(driver.stats.lateness), work=list(driver.work),
                          saturated=_saturated([ctrl, *others, *(sims.nodes if sims is not None else ())]),
                          silent=_silent(self.port.feedback_messages, ctrl.inverters.receiver))
        self._summary(res, stop)
        return res

    def _bench_tick(self, st: _LoopState, stop: _Stop, driver, ctrl, others, sims, bridge, veh_sniff, writer,
                    duration: float) -> bool:
        """One tick of the loop at (st.k, st.t); True: the loop ends (the shutdown finished, or
        ran out of time)."""
        k, t = st.k, st.t
        if stop.reason is not None and st.reason is None:
            self._decide(st, ctrl, bridge, f"{stop.reason} received", False)
        bridge.pump_in()
        if sims is not None:
            sims.step(t)
        if st.reason is None:
            driver.step_nodes(k, t, others + (ctrl,))
        else:
            # stopping: the vehicle no longer matters; the controller only runs its
            # shutdown sequence on the feedback, zero torque
            for node in others:
                node.now = t
                node.drain()
            ctrl.now = t
            ctrl.drain()
            # the shutdown sequence: from the next command period on
            ctrl.step_stopping(k, t, command=k != st.trip_k)
        bridge.pump_out(t)
        self._log_vehicle(veh_sniff, writer, bridge)
        st.max_abs = max(st.max_abs, max(abs(x) for x in ctrl.sent_torques))
        self._report_sequence(st, ctrl)
        self._report(t)
        if st.reason is None:
            if ctrl.trip_reason is not None:  # start-up failed or feedback lost
                st.reason, st.fault, st.stop_t, st.zero_t = ctrl.trip_reason, True, t, self.clock() - self.t0
                st.seq_logged = 0
                self._say(f"{self.tag}: t={t:8.3f} s  STOP: {st.reason}; zero torque sent")
                if sims is not None and ctrl.startup_failed is not None and hasattr(sims, "report"):
                    # what the simulated devices themselves last reported, beside the
                    # profile's reading of it (the wait that failed)
                    self._say(f"{self.tag}: {sims.report()}")
            else:
                end = self._finished(ctrl, t, duration)
                if end is not None:
                    self._decide(st, ctrl, bridge, end, False)
            return False
        if ctrl.shutdown_complete:
            st.off_t = t
            return True
        if t - st.stop_t > st.shutdown_budget:
            self._say(f"{self.tag}: the shutdown sequence did not finish in time")
            return True
        return False

    def _decide(self, st: _LoopState, ctrl, bridge, reason: str, is_fault: bool) -> None:
        """Stop (the first reason wins): the controller trips, the zero-torque frames leave in
        this tick, the shutdown sequence follows."""
        if st.reason is not None:
            return
        st.reason, st.fault, st.stop_t, st.trip_k = reason, is_fault, st.t, st.k
        ctrl.now = st.t
        ctrl.trip(reason)
        bridge.pump_out(st.t, force_print=True)  # the zero-torque frames leave in this tick
        st.zero_t = self.clock() - self.t0
        st.seq_logged = 0
        self._say(f"{self.tag}: t={st.t:8.3f} s  STOP: {reason}; zero torque sent")

    def _after_crash(self, st: _LoopState, exc: Exception, ctrl, sims, bridge, tick: float) -> None:
        """A crash inside the loop: zero torque (a stop decided), then the shutdown sequence."""
        crash = f"crash: {type(exc).__name__}: {exc}"
        self._say(f"{self.tag}: {crash}")
        try:
            if st.reason is None:
                self._decide(st, ctrl, bridge, crash, True)
            self._drain_shutdown(ctrl, sims, bridge, self.t0, tick, st.shutdown_budget)
            st.off_t = self.clock() - self.t0
        except Exception as exc2:
            self._say(f"{self.tag}: could not complete the shutdown after the crash: {type(exc2).__name__}: {exc2}")
        st.reason, st.fault = st.reason or crash, True

    def _report_sequence(self, st: _LoopState, ctrl) -> None:
        """Print the sequence's new log lines (start-up, shutdown)."""
        log = ctrl.sequence.log
        while st.seq_logged < len(log):
            at, what = log[st.seq_logged]
            self._say(f"{self.tag}: t={at:8.3f} s  {ctrl.sequence.name}: {what}")
            st.seq_logged += 1

    @staticmethod
    def _log_vehicle(veh_sniff, writer, bridge) -> None:
        """The vehicle-side frames into the log (channel "vehicle")."""
        while True:
            m = veh_sniff.recv(0.0)
            if m is None:
                return
            if writer is not None:
                writer.on_message_received(can.Message(
                    timestamp=time.time(), arbitration_id=m.arbitration_id, is_extended_id=m.is_extended_id,
                    dlc=m.dlc, data=m.data, channel="vehicle", is_rx=True, is_fd=m.is_fd,
                    bitrate_switch=m.bitrate_switch, error_state_indicator=m.error_state_indicator))
                bridge.logged += 1

    def _drain_shutdown(self, ctrl, sims, bridge, t0, tick, budget) -> None:
        """After a crash: run only the controller's shutdown sequence (zero torque) until it ends."""
        start = self.clock()
        k = ctrl.step_index + 1
        while not ctrl.shutdown_complete and self.clock() - start < budget:
            t = self.clock() - t0
            bridge.pump_in()
            if sims is not None:
                sims.step(t)
            ctrl.now = t
            ctrl.drain()
            ctrl.step_stopping(k, t)
            bridge.pump_out(t)
            k += 1
            self.sleep(tick)

    def _summary(self, res: BenchResult, stop: _Stop) -> None:
        sent = ", ".join(f"{n} x{c}" for n, c in sorted(res.sent.items()))
        self._say(f"{self.tag}: stopped: {res.reason}")
        if res.signal_t is not None and res.zero_t is not None:
            self._say(f"{self.tag}: signal at t={res.signal_t:.4f} s, zero torque {1e3 * (res.zero_t - res.signal_t):.2f} ms later "
                      f"(command period {self.port.command_period * 1e3:g} ms)")
        if res.zero_t is not None and res.stop_t is not None:
            self._say(f"{self.tag}: zero torque at t={res.zero_t:.4f} s (stop decided at t={res.stop_t:.3f} s); "
                      f"shutdown sequence {'failed: ' + res.shutdown_failed if res.shutdown_failed else 'complete'}"
                      + (f" at t={res.off_t:.3f} s" if res.off_t is not None else ""))
        self._say(f"{self.tag}: {'would have sent' if self.cfg.dry_run else 'sent'}: {sent or 'nothing'}")
        self._say(f"{self.tag}: max |torque| commanded {res.max_abs_torque_sent:.2f} N*m (limit {self.max_torque:g}); "
                  f"gate limited {res.gate_limited_steps} command periods; {res.missed_ticks} missed ticks; "
                  f"{res.frames_logged} frames logged" + (f" to {res.log}" if res.log else ""))
        self._say(f"{self.tag}: saturated (limited to the DBC range, frames): "
                  + (", ".join(f"{k} {v}" for k, v in res.saturated.items()) or "none"))
        if res.gc:
            self._say(f"{self.tag}: {res.gc}")
        if res.silent:
            self._say(f"{self.tag}: no frame of {', '.join(res.silent)} in the whole run: the device(s) did not "
                      "answer (check the wiring, the bitrate and the node IDs); exit 1")


RAISE_TORQUE_FRACTION = 0.25  # a torque limit above this fraction of the peak needs intent

# What to set on a device whose own command watchdog is off, by [device] model.
WATCHDOG_HINTS = {
    "odrive": "on the ODrive set axis.config.enable_watchdog = True and axis.config.watchdog_timeout (s, e.g. 0.1), "
              "and feed it (our cyclic set-points do)",
    "vesc": "in VESC Tool set App Settings > General > Timeout (app_conf timeout_msec, e.g. 100 ms)",
    "cascadia": "on the Cascadia inverter keep the CAN command message timeout (CAN Timeout parameter) enabled",
}


def device_watchdog_refusal(port) -> str | None:
    """Why armed torque must not go to this device, or None: the profile does not declare the
    device's own command watchdog active (`[device] watchdog` missing, or not enabled in the
    user's device). Without it, torque stays on the last command if this process stops sending."""
    wd = port.profile.device.watchdog
    model = port.profile.device.model
    if wd is not None and wd.active:
        return None
    if wd is None:
        what = "declares no device watchdog ([device] watchdog missing)"
    elif wd.timeout_s is None:
        what = "declares the device watchdog without its timeout (timeout_ms)"
    else:
        default = "not declared" if wd.enabled_by_default is None else f"= {str(wd.enabled_by_default).lower()}"
        what = (f"declares the device's own watchdog off (enabled_by_default {default}, "
                f"enabled {'= false' if wd.enabled is False else 'not set'})")
    device = WATCHDOG_HINTS.get(model or "", "enable the device's own command timeout (see its manual)")
    timeout = f"{wd.timeout_s * 1e3:g}" if wd is not None and wd.timeout_s else "N"
    return (f"profile {port.name} {what}: the device would hold its last torque if the bench stopped sending; "
            f"{device}, then declare it in the profile: [device] watchdog = {{ timeout_ms = {timeout}, enabled = true }}; "
            "or give --accept-no-device-watchdog")


def confirm_raised_limits(bench: Bench, yes: bool, stdin=None, prompt_to=None) -> None:
    """A torque limit above 25 % of the peak, or a rate above the peak per second, needs intent:
    `--yes`, or the limit typed back on a terminal. No terminal and no `--yes`: refused (one line)."""
    stdin = stdin if stdin is not None else sys.stdin
    prompt_to = prompt_to if prompt_to is not None else sys.stderr
    peak = bench.port.peak_torque
    raised = []
    if bench.max_torque > RAISE_TORQUE_FRACTION * peak:
        raised.append(("--max-torque", bench.max_torque, "N*m",
                       f"{100 * bench.max_torque / peak:.0f} % of the {peak:g} N*m peak, above "
                       f"{100 * RAISE_TORQUE_FRACTION:g} %"))
    if bench.max_rate > peak:
        raised.append(("--max-torque-rate", bench.max_rate, "N*m/s",
                       f"{bench.max_rate / peak:.3g} x the peak per second ({peak:g} N*m/s)"))
    if not raised or yes:
        return
    what = "; ".join(f"{opt} {v:g} {unit} is {why}" for opt, v, unit, why in raised)
    try:
        tty = stdin.isatty()
    except (AttributeError, ValueError):
        tty = False
    if not tty:
        raise HilError(f"{what}: no terminal to confirm it on; give --yes to raise the limits")
    for opt, v, unit, why in raised:
        print(f"{bench.tag}: {opt} {v:g} {unit} is {why}.\n{bench.tag}: type the limit ({v:g}) to confirm: ",
              end="", file=prompt_to, flush=True)
        answer = stdin.readline()
        try:
            ok = float(answer.strip()) == v
        except ValueError:
            ok = False
        if not ok:
            raise HilError(f"{opt} {v:g} {unit} not confirmed (typed {answer.strip()!r}); nothing was sent")
