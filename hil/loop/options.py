"""The run's options, one vocabulary for every place that makes a `RunConfig`: `hil run`'s
command line (`add_run_arguments`), a sweep's spec (whose keys are these options) and a node
process's `hil node` (`config_from_args` turns the parsed options into the validated config).
"""

from __future__ import annotations

import argparse
import functools
from pathlib import Path

from hil.errors import HilError
from hil.validate import load_stability_params, ranged


class _Given(argparse.Action):
    """Store the value and note that the option was given (a scenario file's own value yields
    only to a flag the user typed, not to a default)."""

    def __call__(self, parser, namespace, values, option_string=None):
        setattr(namespace, self.dest, values)
        namespace.given_options = set(getattr(namespace, "given_options", set())) | {self.dest}



def add_controller_arguments(p) -> None:
    """The controller's settings, the same flags with the same help and ranges on every command
    that builds a controller: `hil run` (and `hil node`, a sweep point, through
    `add_run_arguments`) and `hil replay` (which must be given the logged run's own).
    `controller_settings` turns them into the run's `RunConfig` fields."""
    p.add_argument("--controller-option", action="append", default=[], metavar="KEY=VALUE",
                   help="a controller setting over the default (repeatable; e.g. ltr_output=loads, "
                        "ltr_weight_formula=rising, ltr_max=0.5, w_fx=0.001, refresh_every=1; see docs/controller.md)")
    p.add_argument("--tick", type=ranged("tick_ms"), default=None, metavar="MS",
                   help="base step of every node, ms (default: 2, or the profile's command period if shorter: "
                        "1 with --fd)")
    p.add_argument("--controller-period", type=ranged("controller_period_ms"), default=None, metavar="MS",
                   help="controller period, ms: a whole multiple of the profile's command cycle, at which the "
                        "wheel commands still go out, the last one re-sent (default: the cycle, 2 ms)")
    p.add_argument("--mpc-dt", type=ranged("mpc_dt_ms"), default=1.0, metavar="MS", help="MPC sample T, ms (paper: 1)")
    p.add_argument("--horizon", type=ranged("horizon_ms"), default=None, metavar="MS",
                   help="MPC prediction horizon Np T, ms (default: the paper's 50)")
    p.add_argument("--delay-compensation", default="on", choices=("on", "off"),
                   help="predict the state over the loop delay before solving (default on)")


def controller_settings(args, profile: str | None) -> dict:
    """`add_controller_arguments`' parsed flags as the run's `RunConfig` fields (SI: s), the one
    place that converts them: tick (default: `default_tick(profile)`), controller_period, mpc_dt,
    horizon, delay_compensation, controller_options."""
    return {"tick": args.tick / 1e3 if args.tick is not None else default_tick(profile),
            "controller_period": args.controller_period / 1e3 if args.controller_period else None,
            "mpc_dt": args.mpc_dt / 1e3,
            "horizon": args.horizon / 1e3 if args.horizon else None,
            "delay_compensation": args.delay_compensation == "on",
            "controller_options": tuple(args.controller_option or ())}


def add_run_arguments(p) -> None:
    """Every option of a run, on `p` (`hil run`, `hil node`, a sweep point's parser):
    long because it is the flat table of the options with their help, in the order `--help`
    shows them; nothing in it branches."""
    p.add_argument("--scenario", default="dlc", metavar="dlc|sine|sine-implied|fishhook|dlc-mu-step|FILE",
                   help="a built-in manoeuvre (dlc-mu-step: the double lane change with the friction stepping "
                        "0.85 -> 0.6 at 3 s; it has its own mu), or a scenario file (.json/.toml, "
                        "sim_ecu.scenarios.Scenario; its own speed and mu are used unless --speed / --mu are given)")
    p.add_argument("--speed", type=ranged("speed_kmh"), default=80.0, metavar="KMH", action=_Given,
                   help="speed, km/h (default 80, or the scenario file's)")
    p.add_argument("--mu", type=ranged("mu"), default=0.6, action=_Given,
                   help="road friction (default 0.6, or the scenario file's)")
    p.add_argument("--controller", default="yric", choices=("yric", "yric-roll-yaw", "dyc", "dyc-gated", "off"),
                   help="yric (the paper's), yric-roll-yaw (Roll mode keeping the yaw weights, not the paper's), dyc (the same MPC with the roll weights zero and the yaw weights at "
                        "every step, the paper's DYC), dyc-gated (the yaw weights only where YRIC's decision "
                        "layer applies them), off (no control)")
    p.add_argument("--mirror", action="store_true",
                   help="the scenario reflected left-right (steering, path, lanes, start; a symmetry check)")
    from hil.buses.bus import add_bus_arguments

    # --bus (virtual is python-can's; socketcan:vcan0 ...), or python-can's -i/-c/-b/--bus-kwargs,
    # as every command that opens a bus; --fd/--data-bitrate. Omitted: `hil run` asks python-can's
    # configuration (hil.cli.run.bus_from_python_can_config), else local, our fast in-process bus.
    add_bus_arguments(p, default=None,
                      fd_help="the CAN FD protocol (profile yric-fd, dbc/yric_hil_fd.dbc): the paper's 1 ms loop on "
                              "the bus, buses opened with python-can's fd=True")
    p._option_string_actions["--bus"].help = (
        "INTERFACE[:CHANNEL], e.g. local (our in-process bus), virtual, socketcan:vcan0, pcan:PCAN_USBBUS1; omitted: "
        "python-can's configuration (CAN_INTERFACE/CAN_CHANNEL, CAN_CONFIG, ~/can.conf, ~/.canrc) where it names an "
        "interface, else local; the summary and --json name the bus used")
    p.add_argument("--mode", default="lockstep", choices=("lockstep", "realtime"),
                   help="lockstep: every node steps on SYNC, simulated time (default); realtime: the wall clock")
    from hil.loop.realtime import add_realtime_arguments

    add_realtime_arguments(p, "the --mode realtime loop")
    p.add_argument("--duration", type=ranged("duration_s"), default=None, metavar="S", help="default: the scenario's")
    add_controller_arguments(p)
    p.add_argument("--stability-params", default=None, metavar="JSON",
                   help="k1/c1/phi_cr/phi_dot_cr from `hil phase-plane --write-params` instead of the paper's")
    p.add_argument("--profile", default=None, metavar="PROFILE",
                   help=f"inverter profile the simulated inverters speak ({profile_file_help('yric')})")
    p.add_argument("--state", default="estimated", choices=("truth", "estimated"),
                   help="what feeds the controller's state: estimated (the state estimator on the sensor frames "
                        "only, as on a vehicle; default; docs/estimation.md) or truth (the simulation's SIM_TRUTH "
                        "frames, the paper's known states)")
    p.add_argument("--sensors", default=None, choices=("production", "ideal"),
                   help="the vehicle ECU's sensor frames: production (modelled sensors: ASM330LHH IMU, tone-ring "
                        "wheel speeds, steering-angle sensor) or ideal (exact); default ideal with --state truth, "
                        "production with --state estimated")
    p.add_argument("--sensor-seed", type=ranged("count"), default=0, metavar="N",
                   help="seed of the sensor noise and offsets (the same seed, the same log; default 0)")
    p.add_argument("--imu-bias", type=_imu_bias, default=(0.0, 0.0, 0.0, 0.0), metavar="YAW,ROLL,AX,AY",
                   help="extra IMU offsets on top of the drawn ones: yaw and roll rate in deg/s, ax and ay in m/s^2")
    p.add_argument("--inject", action="append", default=[], metavar="SPEC",
                   help="fault injection (repeatable, comma-separated), e.g. drop:INV_*_STATUS:0.2, "
                        "corrupt:INV_FL_CMD:0.1:2, delay:GLOB:P:MS, duplicate:GLOB:P, reorder:GLOB:P, "
                        "silence:CTRL@2.0, flood:10000, fault:INV_RL@2.5:overtemp, seed:N "
                        "(times in s, windows @T0-T1; see hil/buses/faults.py)")



def _imu_bias(text: str) -> tuple[float, float, float, float]:
    """YAW_DPS,ROLL_DPS,AX_MPS2,AY_MPS2 -> offsets in SI (rad/s, m/s^2)."""
    import math

    parts = [p.strip() for p in text.split(",")]
    try:
        vals = [float(p) for p in parts]
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: four numbers YAW_DPS,ROLL_DPS,AX_MPS2,AY_MPS2") from None
    if len(vals) != 4 or not all(math.isfinite(v) and abs(v) <= 100.0 for v in vals):
        raise argparse.ArgumentTypeError(f"{text!r}: four finite numbers (|x| <= 100) YAW_DPS,ROLL_DPS,AX_MPS2,AY_MPS2")
    return (math.radians(vals[0]), math.radians(vals[1]), vals[2], vals[3])


def default_tick(profile) -> float:
    """2 ms, or the profile's command period where that is shorter (1 ms for yric-fd), s."""
    from hil.profiles import get_port

    period = get_port(profile).command_period
    return min(0.002, period) if period else 0.002



PROFILE_NOTES = {"yric": "our protocol", "yric-fd": "CAN FD at 1 ms"}


@functools.cache
def _shipped_profile_names() -> tuple[str, ...]:
    """dbc/profiles/'s names, read once per process (every command's parser asks)."""
    import dbc

    return tuple(sorted(q.stem for q in (Path(dbc.__file__).resolve().parent / "profiles").glob("*.toml")))


def profile_file_help(default: str | None = None) -> str:
    """What a profile option takes, for its help: "a .toml file or a shipped name: ..."."""
    return f"a .toml file or a shipped name: {shipped_profile_help(default)}"


def shipped_profile_help(default: str | None = "yric") -> str:
    """The shipped profiles' names for a --profile's help, as dbc/profiles/ has them (read there,
    without loading them: a help text is no reason to parse six TOML files); `default`: the one
    the option takes when omitted (None: the option has no default)."""
    names = _shipped_profile_names()
    first = [n for n in PROFILE_NOTES if n in names]

    def note(n: str) -> str:
        said = (["default"] if n == default else []) + ([PROFILE_NOTES[n]] if n in PROFILE_NOTES else [])
        return f"{n} ({', '.join(said)})" if said else n

    return ", ".join(note(n) for n in first + [n for n in names if n not in first])


def config_from_args(args):
    from controller.params import DEFAULT
    from hil.loop.realtime import policy_from_args
    from hil.loop.runner import RunConfig

    params = DEFAULT
    if args.stability_params:
        try:
            params = params.with_stability(load_stability_params(args.stability_params))
        except (OSError, ValueError, TypeError) as exc:
            raise HilError(f"cannot read stability parameters {args.stability_params}: {exc}") from None
    from hil.loop.runner import is_scenario_file
    from hil.validate import bus_options

    given = getattr(args, "given_options", set())
    overrides = tuple(k for k, opt in (("speed_kmh", "speed"), ("mu", "mu")) if opt in given) \
        if is_scenario_file(args.scenario) else ()
    bus_opts = dict(getattr(args, "bus_opt", None) or [])
    bus_options(args.bus.partition(":")[0].strip().lower() if args.bus else None, bus_opts)
    profile = getattr(args, "profile", None)
    if getattr(args, "fd", False):
        if profile not in (None, "yric-fd"):
            raise HilError(f"--fd selects profile yric-fd; it cannot be combined with --profile {profile}")
        profile = "yric-fd"
    policy = policy_from_args(args) if hasattr(args, "rt_priority") else None
    return RunConfig(scenario=args.scenario, speed_kmh=args.speed, mu=args.mu, controller=args.controller,
                     bus_opts=bus_opts, scenario_overrides=overrides,
                     bus=args.bus if args.bus is not None else "local", bitrate=args.bitrate, data_bitrate=getattr(args, "data_bitrate", None),
                     mode=args.mode, duration=args.duration, **controller_settings(args, profile),
                     log=getattr(args, "log", None), params=params, progress=True,
                     processes=getattr(args, "processes", False), stability_params_file=args.stability_params,
                     ack_timeout=getattr(args, "ack_timeout", 5.0), profile=profile,
                     inject=tuple(getattr(args, "inject", None) or ()), mirror=getattr(args, "mirror", False),
                     state=getattr(args, "state", "truth"), sensors=getattr(args, "sensors", None),
                     sensor_seed=getattr(args, "sensor_seed", 0),
                     imu_bias=tuple(getattr(args, "imu_bias", None) or (0.0, 0.0, 0.0, 0.0)),
                     # checked in either mode (a lockstep run has no use for it, but a bad value is a mistake)
                     realtime=policy if args.mode == "realtime" else None)
