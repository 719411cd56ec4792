"""`hil run`: one closed loop over CAN (controller, four inverters, vehicle), then its metrics."""

from __future__ import annotations

import math

from hil.errors import HilError, write_json
from hil.loop.options import _Given, add_run_arguments, config_from_args, default_tick  # noqa: F401 (their former place)
from hil.validate import image_path, ranged
from hil.cli._files import declare_files

NAME = "run"
HELP = "run the closed loop over CAN (default: double lane change, 80 km/h, mu 0.6, YRIC, lockstep)"

METRIC_ROWS = (
    ("rms_beta_deg", "RMS sideslip angle", "deg"),
    ("rms_yaw_rate_degps", "RMS yaw rate", "deg/s"),
    ("rms_yaw_rate_error_degps", "RMS yaw-rate error (yaw_rate - omega_d)", "deg/s"),
    ("yaw_rate_rms_diff_degps", "RMS(yaw_rate) - RMS(omega_d) (paper's signed 'error')", "deg/s"),
    ("max_abs_beta_deg", "max |sideslip angle|", "deg"),
    ("max_abs_yaw_rate_degps", "max |yaw rate|", "deg/s"),
    ("max_ltr", "max |LTR| (from Fz)", "-"),
    ("max_ltr_eq11", "max |LTR| (eq. 11 estimate)", "-"),
    ("max_wheel_torque_nm", "max |wheel torque| (inverter actual)", "N*m"),
    ("wheel_lift", "wheel lift", ""),
    ("time_outside_yaw_region_s", "time outside the yaw region (YI >= c1)", "s"),
    ("time_outside_roll_region_s", "time outside the roll region (RI >= 1)", "s"),
    ("max_roll_index", "max RI (eq. 15, 0.5 safety factor)", "-"),
    ("time_ri_ge_1_no_factor_s", "time with RI >= 1 without the 0.5 factor", "s"),
    ("time_ltr_above_s", "time with |LTR| >= 0.4 (from Fz)", "s"),
)



def _step_times(st: dict) -> str:
    """'median .. ms, p99 .. ms, max .. ms', or what was timed when nothing was (no step reached
    the controller: a node process stopped, a run cut short), where NaN was printed."""
    if not all(math.isfinite(st[k]) for k in ("median", "p99", "max")):
        return "times: none (no controller step was timed)"
    return f"median {st['median']:.3f} ms, p99 {st['p99']:.3f} ms, max {st['max']:.3f} ms"

def format_metrics(result, bus_from: str | None = None) -> str:
    """The run's summary as `hil run` prints it, line by line in the printed order (the run, the
    metrics, the bus, the controller, real time); long because it is that flat list of lines:
    each branch adds one line the run may or may not have, and splitting it would scatter the
    printed order over several functions."""
    c = result.config
    prof = "" if c.profile is None else f", inverter profile {result.profile_name}"
    mirror = " (mirrored)" if getattr(c, "mirror", False) else ""
    opts = "".join(f" {o}" for o in getattr(c, "controller_options", ()))
    state = "" if c.state == "truth" and c.sensor_kind == "ideal" else f", state {c.state} ({c.sensor_kind} sensors)"
    lines = [f"{c.scenario}{mirror} at {c.speed_kmh:g} km/h on mu {c.mu:g}, controller {c.controller}{opts}, "
             f"{c.mode}{prof}{state}"]
    if c.scenario == "dlc-mu-step":
        from sim_ecu.scenarios import MU_STEP, MU_STEP_TIME_S

        lines.append(f"  the road's friction steps from {MU_STEP[0]:g} to {MU_STEP[1]:g} at {MU_STEP_TIME_S:g} s")
    if bus_from is not None:
        lines.append(f"  bus: {c.bus} ({BUS_FROM.get(bus_from, bus_from)})")
    if getattr(c, "scenario_overrides", ()):
        what = " and ".join({"speed_kmh": "--speed", "mu": "--mu"}[k] for k in c.scenario_overrides)
        lines.append(f"  {what} from the command line, over the scenario file's own value")
    if result.periods is not None:  # the session's one resolution (controller.timing.PeriodPlan)
        lines += [f"  {ln}" for ln in result.periods.summary_lines()]
    for key, label, unit in METRIC_ROWS:
        v = result.metrics.get(key)
        if isinstance(v, bool):
            txt = "yes" if v else "no"
        elif isinstance(v, float):
            txt = f"{v:.3f}" if math.isfinite(v) else "n/a"
        else:
            txt = str(v)
        if key == "max_wheel_torque_nm" and result.metrics.get("torque_measured") is False:
            label = "max |wheel torque| (NOT MEASURED: command through eq. 12)"
        lines.append(f"  {label:<56} {txt:>9} {unit}")
    if getattr(result, "estimation", None):
        from hil.report.estimation import format_rows

        lines += format_rows(result.estimation)
    t = result.timing
    st = t["controller_step_ms"]
    if t.get("planned_s") is not None and t["sim_s"] < t["planned_s"] - 1e-9:
        lines.append(f"  stopped early: simulated {t['sim_s']:.3f} s of the planned {t['planned_s']:.2f} s")
    lines.append(f"  simulated {t['sim_s']:.2f} s in {t['wall_s']:.2f} s wall "
                 f"({t['realtime_factor']:.2f}x real time); controller step " + _step_times(st))
    if "estimator_step_ms" in t:
        lines.append("  estimator step (in the controller step) " + _step_times(t["estimator_step_ms"]))
    cs = result.can_stats
    lines.append(f"  CAN: {cs['frames']} frames, {cs['e2e_rejected']} E2E rejections, "
                 f"{cs['deadline_misses']} deadline misses")
    if result.saturated:
        lines.append("  saturated (limited to the DBC range, frames): "
                     + ", ".join(f"{k} {v}" for k, v in result.saturated.items()))
    if result.faults:
        lines.append("  faults injected: " + ", ".join(f"{v} {k}" for k, v in result.faults.items()))
    if "flood_frames" in cs:
        lines.append(f"  flood: {cs['flood_frames']} foreign frames; {cs['unknown_frames']} frames of unknown ID seen")
    ctrl = next((n for n in result.nodes if n.get("node") == "CTRL"), None)
    if ctrl is not None:
        from controller.params import WHEELS

        since = ctrl.get("unavailable_since") or [None] * 4
        marked = [f"{w} from t = {since[i]:.3f} s ({ctrl['lost_wheel_steps'][i]} controller steps)"
                  for i, w in enumerate(WHEELS) if since[i] is not None]
        if marked:
            lines.append("  wheels marked unavailable (demand carried by the others): " + "; ".join(marked))
        if ctrl.get("trip_reason"):
            lines.append(f"  controller stopped: {ctrl['trip_reason']}")
        counts = (f"  controller: invalid-input steps {ctrl.get('invalid_input_steps', 0)} (zero torque), "
                  f"solver fallbacks {ctrl.get('fallback_steps', 0)}, stale command frames "
                  f"{ctrl.get('stale_command_frames', 0)} (sent as zero)")
        if ctrl.get("estimator_reacquired") is not None:
            counts += f", estimator re-acquisitions {ctrl['estimator_reacquired']} (after input gaps)"
        lines.append(counts)
    if c.mode == "realtime":
        lt = t["tick_lateness_ms"]
        lines.append(f"  real time: tick lateness median {lt['median']:.3f} ms, p99 {lt['p99']:.3f} ms, "
                     f"max {lt['max']:.3f} ms; {t['late_ticks']} late, {t['missed_ticks']} missed ticks")
    return "\n".join(lines)


def bus_from_python_can_config(args) -> str:
    """Where the run's bus comes from ("option", "python-can configuration" or "default"), with
    `args.bus` set to it: `--bus` (or -i/-c) as given;
    omitted, python-can's configuration (`can.util.load_config`: can.rc, CAN_INTERFACE /
    CAN_CHANNEL / CAN_BITRATE / CAN_CONFIG, ~/can.conf, /etc/can.conf, ~/.can, ~/.canrc) when
    it names an interface, as `hil log`, `monitor` and `bench` open it; else `local`, our
    in-process bus. Other settings of that configuration (bitrate, fd, ...) reach can.Bus as
    python-can merges them."""
    import can

    if args.bus is not None:
        return "option"
    opts = list(args.bus_opt or [])
    channel = next((v for k, v in opts if k == "channel"), None)  # -c without -i
    try:
        found = can.util.load_config(config={"channel": channel} if channel is not None else None)
    except can.CanInterfaceNotImplementedError as exc:
        if channel is None and "None" in str(exc):
            args.bus = "local"
            return "default"
        why = " ".join(str(exc).split())
        raise HilError(f"python-can's configuration: {why}" + (" (-c without -i)" if channel is not None else "")) from None
    except (ValueError, TypeError, KeyError) as exc:
        raise HilError(f"python-can's configuration: {' '.join(str(exc).split()) or type(exc).__name__}") from None
    iface, chan = found.get("interface"), found.get("channel")
    args.bus = f"{iface}:{chan}" if chan not in (None, "") else str(iface)
    args.bus_opt = [(k, v) for k, v in opts if k != "channel"]
    return "python-can configuration"


BUS_FROM = {"option": "as given", "python-can configuration": "from python-can's configuration",
            "default": "the default: python-can has no interface configured"}


def cmd_run(args) -> int:
    from hil.loop.runner import run

    bus_from = bus_from_python_can_config(args)
    cfg = config_from_args(args)
    if getattr(args, "plot_estimation", None) and cfg.state != "estimated":
        raise HilError("--plot-estimation needs --state estimated (a truth-fed run has no estimate)")
    result = run(cfg)
    print(format_metrics(result, bus_from))
    if args.json:
        data = result.to_json()
        data["bus"] = {"spec": cfg.bus, "from": bus_from}
        write_json(args.json, data)
    if args.plot:
        from dataclasses import replace

        from hil.report.plotting import plot_figure14

        runs = {cfg.controller.upper(): result.record}
        if args.overlay:
            # As the paper's Figure 14: the same run without control and with DYC, drawn beside it.
            for other in ("off", "dyc", "yric"):
                if other != cfg.controller:
                    r = run(replace(cfg, controller=other, log=None, progress=False))
                    print(format_metrics(r))
                    runs[other.upper()] = r.record
            runs = {k: runs[k] for k in ("OFF", "DYC", "YRIC")}
        plot_figure14(runs, cfg.params, args.plot,
                      title=f"{cfg.scenario}, {cfg.speed_kmh:g} km/h, mu {cfg.mu:g}, "
                            + ("no control / DYC / YRIC" if args.overlay else cfg.controller))
        print(f"plot: {args.plot}")
    if getattr(args, "plot_estimation", None):
        from hil.report.estimation import plot_estimation

        plot_estimation(result.record, cfg.params, args.plot_estimation,
                        title=f"{cfg.scenario}, {cfg.speed_kmh:g} km/h, mu {cfg.mu:g}: estimate vs truth")
        print(f"plot: {args.plot_estimation}")
    if args.log:
        print(f"log: {args.log} ({result.can_stats['frames']} frames)")
    if result.error:
        raise HilError(result.error)
    return 0


def add_subparser(sub) -> None:
    p = sub.add_parser(NAME, help=HELP, description=HELP)
    add_run_arguments(p)
    from hil.logs.logio import log_formats_help

    p.add_argument("--log", default=None, metavar="FILE", help=f"record every frame ({log_formats_help()})")
    p.add_argument("--plot", type=image_path, default=None, metavar="FILE.png", help="Figure-14-style panels")
    p.add_argument("--plot-estimation", type=image_path, default=None, metavar="FILE.png",
                   help="with --state estimated: the estimate against the truth with its +/- 2 sigma band "
                        "(sideslip, roll angle, friction, the four loads)")
    p.add_argument("--overlay", action="store_true",
                   help="with --plot: also run the other two controllers and draw all three, as Figure 14")
    p.add_argument("--processes", action="store_true",
                   help="each node as its own `hil node` process (controller; sim-ecu = inverters + "
                        "vehicle); needs a bus shared between processes, e.g. --bus socketcan:vcan0")
    p.add_argument("--ack-timeout", type=ranged("ack_timeout_s"), default=5.0, metavar="S",
                   help="lockstep: a node that does not acknowledge a step within S s ends the run")
    p.add_argument("--json", default=None, metavar="FILE", help="the metrics, timing, periods and counts as JSON (- for standard output)")
    p.set_defaults(func=cmd_run)
    declare_files(p, inputs={"scenario": "--scenario", "stability_params": "--stability-params", "profile": "--profile"}, outputs={"log": "--log", "json": "--json", "plot": "--plot", "plot_estimation": "--plot-estimation"})
