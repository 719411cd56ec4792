"""`hil bench`: the controller and the simulated vehicle in real time against real inverters
(the runtime is `hil.bench.runtime`), and `hil bench commission`: each wheel alone, a small torque step,
checked (the runtime is `hil.bench.commission`). This module parses the arguments, runs them, prints."""

from __future__ import annotations

from hil.bench.runtime import (  # noqa: F401  (the former place)
    RAISE_TORQUE_FRACTION,
    Bench,
    BenchConfig,
    BenchResult,
    SimulatedInverters,
    bench_plan,
    confirm_raised_limits,
)
from hil.errors import HilError
from hil.loop.options import profile_file_help
from hil.loop.realtime import add_realtime_arguments, policy_from_args
from hil.validate import flag, ranged
from hil.cli._files import declare_files

NAME = "bench"
HELP = "run the controller and the simulated vehicle in real time against real inverters (safe by construction)"


def _profile_of(args) -> str:
    """--profile, or yric-fd for --fd (both: only if they agree)."""
    profile = args.profile
    if args.fd:
        if profile not in (None, "yric-fd"):
            raise HilError(f"--fd selects profile yric-fd; it cannot be combined with --profile {profile}")
        profile = "yric-fd"
    if profile is None:
        raise HilError("give the inverters' profile: --profile PROFILE.toml (or --fd for yric-fd)")
    return profile


def _log_of(args) -> str | None:
    """The log's path, None for the dated default, "" for none (`--no-log`)."""
    if args.no_log:
        if args.log is not None:
            raise HilError("--log and --no-log contradict each other: give one")
        return ""
    return args.log


def config_from_args(args) -> BenchConfig:
    profile = _profile_of(args)
    return BenchConfig(profile=profile, bus=args.bus, bitrate=args.bitrate, data_bitrate=args.data_bitrate,
                       bus_opts=dict(args.bus_opt or []),
                       scenario=args.scenario, speed_kmh=args.speed, mu=args.mu, controller=args.controller,
                       duration=args.duration, arm=args.arm, max_torque=args.max_torque,
                       max_torque_rate=args.max_torque_rate, dry_run=args.dry_run, log=_log_of(args),
                       max_missed=args.max_missed, max_gap=args.max_gap / 1e3,
                       print_every=args.print_every, realtime=policy_from_args(args),
                       state=args.state, sensors=args.sensors)


def cmd_bench(args) -> int:
    if args.arm and args.dry_run:
        print("bench: --arm with --dry-run: the printed frames carry the limited torques; nothing is sent")
    bench = Bench(config_from_args(args))
    bench.check_arming(accept_no_device_watchdog=args.accept_no_device_watchdog,
                       skip_commission=args.skip_commission, state_dir=args.state_dir)
    confirm_raised_limits(bench, args.yes)
    res = bench.run()
    return res.exit_code


def commission_config_from_args(args):
    from hil.bench.commission import CommissionConfig

    profile = _profile_of(args)
    return CommissionConfig(profile=profile, bus=args.bus, bitrate=args.bitrate, data_bitrate=args.data_bitrate,
                            # a dry run steps only the simulated inverters (nothing is sent): it needs
                            # no --arm, as `hil bench --dry-run` needs none to rehearse
                            bus_opts=dict(args.bus_opt or []), arm=args.arm or args.dry_run, max_torque=args.max_torque,
                            max_torque_rate=args.max_torque_rate, dry_run=args.dry_run, log=_log_of(args),
                            max_missed=args.max_missed, max_gap=args.max_gap / 1e3, print_every=args.print_every,
                            realtime=policy_from_args(args), step_fraction=args.step_fraction, step_s=args.step_s,
                            wheel_inertia=args.wheel_inertia, direction_check=not args.no_direction_check,
                            sim_profile=args.sim_profile, state_dir=args.state_dir)


def cmd_commission(args) -> int:
    from hil.bench.commission import Commission

    com = Commission(commission_config_from_args(args))
    com.check_arming(accept_no_device_watchdog=args.accept_no_device_watchdog, state_dir=args.state_dir)
    confirm_raised_limits(com, args.yes)
    return com.run().exit_code


def _safety_arguments(p, what: str) -> None:
    p.add_argument("--max-torque", type=ranged("torque_nm"), default=None, metavar="NM",
                   help="bench torque limit per wheel (default 10 %% of the profile's peak torque)")
    p.add_argument("--max-torque-rate", type=ranged("torque_rate_nmps"), default=None, metavar="NMPS",
                   help="bench torque-rate limit per wheel, N*m/s (default: the peak torque per second)")
    p.add_argument("--yes", action="store_true",
                   help="raise the limits above 25 %% of peak torque / the peak per second without the typed "
                        "confirmation (needed when there is no terminal)")
    p.add_argument("--accept-no-device-watchdog", action="store_true",
                   help="--arm a device whose own command watchdog the profile does not declare active "
                        "([device] watchdog); without it such an --arm is refused")
    p.add_argument("--state-dir", default=None, metavar="DIR",
                   help="where the commissioning record commissioning.json lives (default $HIL_STATE_DIR, else "
                        "$XDG_STATE_HOME/yric-hil, else ~/.local/state/yric-hil)")
    p.add_argument("--log", default=None, metavar="FILE", help=f"log every frame here (default {what}-DATE-TIME.log)")
    p.add_argument("--no-log", action="store_true", help="keep no log of the frames (a rehearsal; not on a real bench)")
    p.add_argument("--print-every", type=flag(0.0, 3600.0, "s"), default=0.5, metavar="S",
                   help="dry run: an unchanged cyclic frame is printed again after S s (default 0.5; 0: every "
                        "frame); event frames and every change are always printed")
    p.add_argument("--max-missed", type=ranged("max_missed"), default=25, metavar="N",
                   help="stop when more than N ticks are missed within one second (default 25)")
    p.add_argument("--max-gap", type=ranged("max_gap_ms"), default=25.0, metavar="MS",
                   help="stop when one tick is later than this (default 25 ms)")


def add_subparser(sub) -> None:
    from hil.buses.bus import add_bus_arguments

    p = sub.add_parser(NAME, help=HELP, description=HELP)
    p.add_argument("--profile", default=None, metavar="PROFILE.toml",
                   help=f"the inverters' profile ({profile_file_help()})")
    add_bus_arguments(p, fd_help="the CAN FD protocol: profile yric-fd, the adapter opened with python-can's fd=True")
    p.add_argument("--scenario", default="dlc", choices=("dlc", "sine", "fishhook"))
    p.add_argument("--speed", type=ranged("speed_kmh"), default=80.0, metavar="KMH")
    p.add_argument("--mu", type=ranged("mu"), default=0.6)
    p.add_argument("--controller", default="yric", choices=("yric", "dyc", "off"))
    p.add_argument("--state", default="estimated", choices=("truth", "estimated"),
                   help="what feeds the controller's state (as `hil run --state`): the estimator on the simulated "
                        "vehicle's sensor frames and the real inverters' torque feedback (default), or its truth frames")
    p.add_argument("--sensors", default=None, choices=("production", "ideal"),
                   help="the simulated vehicle's sensor frames (as `hil run --sensors`)")
    p.add_argument("--duration", type=ranged("duration_s"), default=None, metavar="S",
                   help="seconds after the start-up completed (default: the scenario's)")
    p.add_argument("--arm", action="store_true", help="allow non-zero torque once the start-up sequence completed")
    p.add_argument("--skip-commission", action="store_true",
                   help="--arm a profile that has not passed `hil bench commission` on this bus (refused without it)")
    p.add_argument("--dry-run", action="store_true",
                   help="send nothing: listen on the bus, print what would be sent, simulated inverters answer")
    _safety_arguments(p, "bench")
    add_realtime_arguments(p, "the bench loop")
    p.set_defaults(func=cmd_bench)
    declare_files(p, inputs={"profile": "--profile"}, outputs={"log": "--log"})
    sub2 = p.add_subparsers(dest="bench_command", metavar="SUBCOMMAND")
    _add_commission(sub2)


COMMISSION_HELP = ("commission a profile on the bench: each wheel alone, a small torque step forward then back; "
                   "checks sign, scale, mapping and direction; records a pass (required by `hil bench --arm`)")


def _add_commission(sub) -> None:
    from hil.buses.bus import add_bus_arguments
    from hil.bench.commission_defaults import STEP_FRACTION, STEP_S, WHEEL_INERTIA

    p = sub.add_parser("commission", help=COMMISSION_HELP, description=COMMISSION_HELP)
    p.add_argument("--profile", default=None, metavar="PROFILE.toml",
                   help=f"the inverters' profile ({profile_file_help()})")
    add_bus_arguments(p, fd_help="the CAN FD protocol: profile yric-fd, the adapter opened with python-can's fd=True")
    p.add_argument("--arm", action="store_true", help="allow the torque steps once the start-up sequence completed "
                                                        "(required on a real bus; a --dry-run needs none)")
    p.add_argument("--dry-run", action="store_true",
                   help="send nothing: simulated inverters on a simulated stand (wheels lifted) answer in-process; "
                        "the stand's wheel-speed sensor witnesses the direction; recorded as a dry run")
    p.add_argument("--step-fraction", type=ranged("step_fraction"), default=STEP_FRACTION, metavar="F",
                   help=f"the step torque as a fraction of the profile's peak torque (default {STEP_FRACTION:g})")
    p.add_argument("--step-s", type=ranged("step_s"), default=STEP_S, metavar="S",
                   help=f"how long each step lasts, s (default {STEP_S:g})")
    p.add_argument("--wheel-inertia", type=ranged("wheel_inertia"), default=WHEEL_INERTIA, metavar="J",
                   help=f"spin inertia of one wheel with tyre and motor rotor, kg*m^2, for the expected speed "
                        f"change (default {WHEEL_INERTIA:g})")
    p.add_argument("--no-direction-check", action="store_true",
                   help="a real bench without an operator at a terminal: do not ask whether each wheel turned "
                        "forward; the rows say 'direction not observed' (a wrong sign is then not caught)")
    p.add_argument("--sim-profile", default=None, metavar="PROFILE.toml",
                   help="dry run: the profile the simulated inverters speak (default: the profile itself); give the "
                        f"device's known-good profile to rehearse an edited copy against it ({profile_file_help()})")
    _safety_arguments(p, "commission")
    add_realtime_arguments(p, "the commissioning loop")
    p.set_defaults(func=cmd_commission)
    declare_files(p, inputs={"profile": "--profile", "sim_profile": "--sim-profile"})
