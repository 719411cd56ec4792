"""`hil replay LOG`: re-run a fresh controller on the logged inputs and report where it differs.

Offline (default): the log's sensor, driver, truth and inverter-status frames are fed to a new
controller node exactly as the bus delivered them, step by step on the log's SYNC frames; the
commands it would send are compared, step by step, with the controller frames in the log (mode,
torque per wheel, control mode, target yaw moment). A lockstep log of our own gives no difference.
`--bus SPEC` instead plays the log onto a bus with its original timing, like can-utils' canplayer.
"""

from __future__ import annotations

import math
import sys
import time

from hil.errors import HilError
from hil.ports.yric import REPLAY_COMPARED as COMPARED  # message -> signals compared
from hil.validate import ranged
from hil.cli._files import declare_files

NAME = "replay"
HELP = "re-run the controller on a log's inputs and report differences, or play a log onto a bus"


class _LogFeed:
    """Stands in for the controller node's bus: `recv` gives the log's frames the node listens to,
    in the log's order, and sorts the controller's own logged outputs by step as it passes them;
    what the replayed node sends is captured, nothing is sent anywhere."""

    def __init__(self, frames, inputs: frozenset, outputs: frozenset, ack_key, sync_key) -> None:
        self.frames = iter(frames)
        self.inputs = inputs
        self.outputs = outputs
        self.ack_key = ack_key
        self.sync_key = sync_key
        self.sent: list = []
        self.logged: dict[int, list] = {}
        self.step: int | None = None
        self.acked = False  # the controller's frames after its STEP_DONE (shutdown) are not step outputs

    def send(self, msg, timeout=None) -> None:
        self.sent.append((self.step, msg))

    def set_filters(self, filters=None) -> None:
        pass

    def recv(self, timeout=None):
        from hil.ports import yric

        for msg in self.frames:
            key = (msg.arbitration_id, bool(msg.is_extended_id))
            if key == self.ack_key:
                self.acked = True
            elif key in self.inputs:
                if key == self.sync_key:
                    sync = yric.parse_sync(msg.data)
                    if sync is not None and sync[0] != yric.END_STEP:
                        self.step, self.acked = sync[0], False
                        self.logged.setdefault(sync[0], [])
                return msg
            elif key in self.outputs and self.step is not None and not self.acked:
                self.logged[self.step].append(msg)
        return None





# With --state estimated also the estimator's frames (the estimate is the controller's input)
ESTIMATE_COMPARED = {"CTRL_EST_STATE": ("Mu", "Sideslip", "RollAngle", "RollRate"),
                     "CTRL_EST_FZ": ("FzFL", "FzFR", "FzRL", "FzRR")}


def compared_signals(port) -> dict[str, tuple[str, ...]]:
    """COMPARED for an inverter profile's command frames (yric: the same as COMPARED; yric-fd:
    INV_CMD with every wheel's mode and torque)."""
    out = {n: s for n, s in COMPARED.items() if n.startswith("CTRL_")}
    for name, idx in port.command_wheels.items():
        out[name] = tuple(sig for i in idx for sig in (port.wheels[i].mode.signal, port.wheels[i].torque.signal))
    return out


def replay_offline(path: str, controller: str, tolerance: float, max_report: int,
                   profile: str | None = None, state: str = "auto", run_options: dict | None = None
                   ) -> tuple[int, int, list[str], str, bool]:
    """Replay the log at `path` through a fresh `controller` and compare its commands with the
    logged ones: (steps replayed, differences, the first `max_report` report lines, the state
    source replayed on, the log was partial: then the step the damage cut into is not compared
    either). Its steps: the profile's own protocol, the state source (`state` "auto":
    `logged_state`, the one place it is decided), what is compared, the node fed from the log,
    the comparison. `run_options`: the run's controller settings as `RunConfig` fields (tick,
    controller_period, horizon, mpc_dt, controller_options, delay_compensation;
    `hil.loop.options.controller_settings`): a replay must use the logged run's."""
    from hil.logs.logio import LogReadStats, report_problems
    from hil.protocol.codec import Codec

    port = _own_port(profile)
    codec = Codec(port.own_protocol)
    if state == "auto":
        state = logged_state(path, port)
    compared, estimator = _compared(port, state)
    stats = LogReadStats()
    feed, steps = _feed_controller(path, stats, port, codec, controller, profile, compared, estimator,
                                   run_options or {})
    partial = report_problems(path, stats)
    if steps == 0:
        raise HilError(f"{path}: no SYNC frames: step-by-step replay needs a lockstep log")
    tx_ids = {port.own_protocol.frame_id(n): n for n in compared}
    ours: dict[int, list] = {}
    for k, m in feed.sent:
        if m.arbitration_id in tx_ids:
            ours.setdefault(k, []).append(m)
    if partial and feed.logged:
        # the step the damage cut into may lack some of its command frames: compared up to the one before
        last = max(feed.logged)
        feed.logged.pop(last, None)
        ours.pop(last, None)
    diffs, report = _differences(feed.logged, ours, codec, compared, tolerance, max_report)
    if partial:
        report.append(f"{path}: the log is partial (truncated or garbled): the steps it lacks were not compared, "
                      "nor the last step it holds (a cut may have taken some of its frames)")
    return steps, diffs, report, state, partial


ESTIMATE_WINDOW_CYCLES = 100  # CTRL_EST_STATE cycles looked at by `logged_state` (1 s at the DBC's 10 ms)


def logged_state(path: str, port) -> str:
    """What fed the logged controller's state, from the start of the log only: "estimated" at the
    first CTRL_EST_STATE frame, "truth" once the log's time has passed its first frame's by
    ESTIMATE_WINDOW_CYCLES of that message's DBC cycle (1 s at 10 ms) without one, or at the end
    of a shorter log. A controller on estimates sends CTRL_EST_STATE every cycle from its first
    estimated step (in our runs from 10 ms on); a truth-fed one never sends it. So neither source
    needs a full pass over the log before the replay's own: a long truth-fed log costs one
    second of it. (A log cut so that its first second holds no estimate, e.g. a capture started
    after a bus gap, reads as truth: give --state estimated.)"""
    from hil.logs.logio import LogReadStats, read_log

    window = ESTIMATE_WINDOW_CYCLES * (port.own_protocol.cycle_time("CTRL_EST_STATE") or 0.010)
    est_id = port.own_protocol.frame_id("CTRL_EST_STATE")
    t0 = None
    for msg in read_log(path, LogReadStats()):
        if msg.is_error_frame:
            continue
        if msg.arbitration_id == est_id:
            return "estimated"
        t0 = msg.timestamp if t0 is None else t0
        if msg.timestamp - t0 > window:
            return "truth"
    return "truth"


def _own_port(profile: str | None):
    """The profile whose log is replayed: yric (default) or yric-fd, the protocols a run logs in full."""
    from hil.profiles import get_port

    port = get_port(profile)
    if not port.native:
        raise HilError(f"replay works on logs of the project's own protocols (yric, yric-fd), not profile {port.name}")
    return port


def _compared(port, state: str):
    """(message -> signals compared, the estimator's configuration or None): with `state`
    "estimated" the controller runs on the logged sensor frames through its estimator, and the
    estimate's frames are compared too."""
    compared = compared_signals(port)
    if state != "estimated":
        return compared, None
    from controller.estimator import EstimatorConfig

    return {**compared, **ESTIMATE_COMPARED}, EstimatorConfig()


def _feed_controller(path: str, stats, port, codec, controller: str, profile: str | None, compared, estimator,
                     run_options: dict):
    """A fresh controller node served in lockstep from the log (the frames up to each SYNC, the
    step, STEP_DONE): (the feed, with the logged and the replayed outputs by step; steps run)."""
    from controller.params import DEFAULT
    from hil.logs.logio import read_log
    from hil.loop.runner import RunConfig, controller_config
    from hil.nodes.controller_node import ControllerNode
    from hil.ports import yric

    proto = port.own_protocol
    opts = dict(run_options)
    tick = opts.pop("tick", None) or min(0.002, port.command_period or 0.002)  # 1 ms for yric-fd
    ccfg = controller_config(RunConfig(controller=controller, profile=profile, tick=tick, **opts), codec)
    outputs = frozenset(proto.frame_key(n) for n in compared)
    feed = _LogFeed(read_log(path, stats), frozenset(), outputs, proto.frame_key(yric.ACK["CTRL"]),
                    proto.frame_key(yric.SYNC))
    node = ControllerNode(feed, tick, DEFAULT, ccfg, lockstep=True, port=port, estimator=estimator)
    feed.inputs = node.listened_ids()
    while not node.ended and node.service(0.0):
        pass
    return feed, node.stats.steps


def _differences(logged: dict, ours: dict, codec, compared, tolerance: float, max_report: int):
    """Step by step, the logged commands against the replayed ones: a message only on one side,
    or a compared signal further apart than `tolerance` (two NaNs agree), is one difference;
    (differences, the first `max_report` report lines)."""
    diffs = 0
    report: list[str] = []
    for k in sorted(set(logged) | set(ours)):
        la = dict(codec.decode(m) for m in logged.get(k, []))
        lb = dict(codec.decode(m) for m in ours.get(k, []))
        for name in sorted(set(la) | set(lb)):
            if name not in la or name not in lb:
                diffs += 1
                if len(report) < max_report:
                    report.append(f"step {k}: {name} {'only in the log' if name in la else 'only in the replay'}")
                continue
            for sig in compared[name]:
                x, y = float(la[name][sig]), float(lb[name][sig])
                if not (abs(x - y) <= tolerance or (math.isnan(x) and math.isnan(y))):
                    diffs += 1
                    if len(report) < max_report:
                        report.append(f"step {k}: {name}.{sig} log {x:g}, replay {y:g}")
    return diffs, report


def replay_onto_bus(path: str, spec: str, bitrate, speed: float, bus_opts: dict | None = None,
                    max_pause: float = 1.0) -> tuple[int, bool]:
    """Send the log's frames at their recorded spacing divided by `speed`. A wait longer than
    `max_pause` seconds (a log stitched from two sessions, a timestamp gone wrong) is shortened to
    it, and said on standard error, so that a replay never sleeps for hours on one gap; a
    timestamp that goes backwards sends at once."""
    import can

    from hil.buses.bus import open_bus
    from hil.logs.logio import LogReadStats, read_log, report_problems

    bus = open_bus(spec, bitrate, **(bus_opts or {}))
    stats = LogReadStats()
    n = shortened = 0
    cut = 0.0  # wall seconds taken out of the timeline by shortened gaps
    try:
        t0 = last = None
        wall0 = time.perf_counter()
        for msg in read_log(path, stats):
            if msg.is_error_frame:
                continue
            ts = msg.timestamp
            if t0 is None:
                t0 = last = ts
            if math.isfinite(ts) and math.isfinite(last) and (ts - last) / speed > max_pause:
                cut += (ts - last) / speed - max_pause
                shortened += 1
            if math.isfinite(ts):
                last = ts
                due = wall0 + (ts - t0) / speed - cut
                wait = due - time.perf_counter()
                if wait > 0:
                    time.sleep(min(wait, max_pause))
            out = type(msg)(arbitration_id=msg.arbitration_id, is_extended_id=msg.is_extended_id,
                            is_remote_frame=msg.is_remote_frame, dlc=msg.dlc, data=msg.data, is_fd=msg.is_fd,
                            bitrate_switch=msg.bitrate_switch, error_state_indicator=msg.error_state_indicator)
            try:
                bus.send(out)
            except can.CanError as exc:
                hint = " (a CAN FD frame: give --fd)" if msg.is_fd and not (bus_opts or {}).get("fd") else ""
                raise HilError(f"cannot send frame {n + 1} of {path} (ID 0x{msg.arbitration_id:X}){hint}: "
                               f"{' '.join(str(exc).split())}") from None
            n += 1
    finally:
        bus.shutdown()
    if shortened:
        print(f"hil: note: {shortened} gap(s) in {path} longer than {max_pause:g} s (after --rate) shortened to "
              f"{max_pause:g} s (--max-pause)", file=sys.stderr)
    return n, report_problems(path, stats)  # (frames sent, the log was partial)


def cmd_replay(args) -> int:
    from hil.loop.options import controller_settings

    opts = dict(args.bus_opt or [])
    if args.bus or "channel" in opts:  # --bus, -i [-c], or -c alone (python-can's configured interface)
        from hil.buses.bus import check_bus_options, fd_bus_options, merge_bus_options

        check_bus_options(args.bus, opts)
        n, partial = replay_onto_bus(args.log, args.bus, args.bitrate, args.rate,
                                     merge_bus_options(opts, fd_bus_options(args), "--fd"), args.max_pause)
        where = args.bus or f"python-can's configured interface, channel {opts['channel']}"
        print(f"replayed {n} frames onto {where}" + (" (the log is partial)" if partial else ""))
        return 1 if partial else 0
    for given, what in ((opts, "--bus-kwargs"), (args.bitrate, "-b/--bitrate"), (args.data_bitrate, "--data-bitrate"),
                        (args.rate != 1.0, "--rate"), (args.max_pause != 1.0, "--max-pause")):
        if given:
            raise HilError(f"{what} is for playback onto a bus: give --bus SPEC (or -i/-c); without one the "
                           "controller is re-run offline")
    profile = "yric-fd" if args.fd else None
    steps, diffs, report, state, partial = replay_offline(args.log, args.controller, args.tolerance, args.max_report,
                                                 profile, state=args.state,
                                          run_options=controller_settings(args, profile))
    for line in report:
        print(line)
    print(f"{steps} steps replayed with a fresh '{args.controller}' controller on {state} states: {diffs} "
          f"difference(s) from the commands in the log" + ("; the log is partial" if partial else ""))
    if diffs:
        print("(a replay reproduces the log only with the run's own controller settings: --controller, "
              "--controller-period, --controller-option, --horizon, --tick, --fd as given to `hil run`)")
    return 1 if diffs or partial else 0


def add_subparser(sub) -> None:
    from hil.buses.bus import add_bus_arguments
    from hil.loop.options import add_controller_arguments

    p = sub.add_parser(NAME, help=HELP, description=__doc__.split("\n\n")[0],
                       epilog="The controller's flags (--controller, --controller-option, --tick, --controller-period, "
                              "--mpc-dt, --horizon, --delay-compensation) are `hil run`'s: give the logged run's own, "
                              "a replay reproduces the log only with them.")
    p.add_argument("log", metavar="LOG")
    p.add_argument("--controller", default="yric", choices=("yric", "yric-roll-yaw", "dyc", "dyc-gated", "off"),
                   help="the controller the log was recorded with (default yric)")
    # the logged run's controller settings: `hil run`'s flags, the same help and ranges
    add_controller_arguments(p)
    p.add_argument("--state", default="auto", choices=("auto", "truth", "estimated"),
                   help="what fed the logged controller's state (as `hil run --state`; estimated: the estimator "
                        "runs on the logged sensor frames and its frames are compared too; auto, the default: "
                        "estimated when the log has the estimator's CTRL_EST_STATE frames, else truth)")
    p.add_argument("--tolerance", type=ranged("tolerance"), default=0.0, metavar="X",
                   help="allowed difference per compared signal, in its unit (default 0)")
    p.add_argument("--max-report", type=ranged("count"), default=50, metavar="N",
                   help="print at most N differences (default 50; all are counted)")
    p.add_argument("--rate", type=ranged("replay_speed"), default=1.0, metavar="FACTOR",
                   help="with --bus: playback rate, 1 = as recorded, 2 = twice as fast (--speed is km/h in the other commands)")
    p.add_argument("--max-pause", type=ranged("replay_pause_s"), default=1.0, metavar="S",
                   help="with --bus: the longest wait between two frames; a longer gap in the log is shortened "
                        "to it and said (default 1 s)")
    add_bus_arguments(p, fd_help="a log of the CAN FD protocol (profile yric-fd); with --bus, the bus opened with "
                                 "python-can's fd=True",
                      omitted="no playback: the controller is re-run offline on the log (-c CHANNEL alone: played "
                              "onto python-can's configured interface, on that channel)")
    p.set_defaults(func=cmd_replay)
    declare_files(p, inputs={"log": "LOG", "stability_params": "--stability-params", "profile": "--profile"}, outputs={})
