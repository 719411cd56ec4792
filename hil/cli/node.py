"""`hil node ROLE`: serve one node (or, for sim-ecu, the four inverters and the vehicle) as a process."""

from __future__ import annotations

from hil.errors import HilError
from hil.validate import ranged
from hil.cli._files import declare_files

NAME = "node"
HELP = "run one node as its own process (controller, inverters, vehicle, or sim-ecu = inverters + vehicle)"


def cmd_node(args) -> int:
    from hil.buses.bus import merge_bus_options, open_bus
    from hil.loop.options import config_from_args
    from hil.loop.procs import serve_nodes
    from hil.loop.runner import build_nodes
    from hil.loop.session import Session, resolve

    if args.session:
        import sys

        try:
            if args.session == "-":
                if sys.stdin is None:
                    raise HilError("--session -: standard input is closed")
                text = sys.stdin.read()
            else:
                with open(args.session, encoding="utf-8") as f:
                    text = f.read()
        except OSError as exc:
            raise HilError(f"cannot read the session {args.session}: {exc.strerror or exc}") from None
        except UnicodeDecodeError:
            raise HilError(f"cannot read the session {args.session}: not UTF-8 text (a session is JSON)") from None
        session = Session.from_json(text)
    else:
        session = resolve(config_from_args(args), controller=args.role == "controller")
    cfg = session.config
    opened = []

    def bus_factory():
        b = open_bus(cfg.bus, cfg.bitrate, **merge_bus_options(cfg.bus_opts, session.bus_options, "the profile"))  # fd=True for FD
        opened.append(b)
        return b

    lockstep = cfg.mode == "lockstep"
    try:
        nodes = build_nodes(session, bus_factory, lockstep, args.role)
        return serve_nodes(nodes, lockstep, cfg.tick, cfg.duration, idle_timeout=args.idle_timeout,
                           rt_policy=cfg.realtime)
    finally:
        for b in opened:
            b.shutdown()


def add_subparser(sub) -> None:
    from hil.loop.options import add_run_arguments

    p = sub.add_parser(NAME, help=HELP, description=HELP)
    p.add_argument("role", choices=("controller", "inverters", "vehicle", "sim-ecu"))
    add_run_arguments(p)
    p.add_argument("--session", default=None, metavar="JSON|-",
                   help="the resolved session a parent run hands over (a file, or - for stdin); "
                        "replaces the run options")
    p.add_argument("--idle-timeout", type=ranged("ack_timeout_s"), default=30.0, metavar="S",
                   help="lockstep: give up when no SYNC arrives for this long (default 30 s; before the "
                        "first SYNC at least 180 s, the time `hil run --processes` gives the nodes to start)")
    p.set_defaults(func=cmd_node)
    declare_files(p, inputs={"session": "--session"}, outputs={})
