"""`hil plot LOG`: the Figure-14 panels of any recorded run, from the frames in the log only."""

from __future__ import annotations

from hil.errors import HilError
from hil.validate import image_path
from hil.cli._files import declare_files

NAME = "plot"
HELP = "draw the Figure-14 panels of a recorded run from its log (simulated or bench)"


def cmd_plot(args) -> int:
    from controller.params import DEFAULT
    from hil.logs.logrun import record_from_log
    from hil.report.plotting import plot_figure14

    codec = None
    if args.fd:
        from hil.protocol.canfd import fd_dbc_path
        from hil.protocol.codec import Codec

        codec = Codec(fd_dbc_path(), fast=True)
    record, counts = record_from_log(args.log, codec)
    needed = ("beta", "yaw_rate", "phi", "phi_dot", "fz", "vx", "delta_sw", "mu")
    missing = [n for n in needed if n not in record]
    if len(record) < 3 or missing:
        raise HilError(f"{args.log}: not enough of the protocol's frames to plot a run"
                       + (f" (no {', '.join(missing)})" if missing else ""))
    out = args.out or (args.log.rsplit(".", 1)[0] + ".png")
    plot_figure14({"log": record}, DEFAULT, out, title=f"{args.log} ({counts['frames']} frames)")
    print(f"plot: {out} ({len(record)} samples from {counts['frames']} frames, "
          f"{counts['e2e_rejected']} E2E rejections, {counts['unknown']} unknown frames)")
    return 1 if counts.get("partial") else 0  # drawn from a truncated/garbled log: partial


def add_subparser(sub) -> None:
    p = sub.add_parser(NAME, help=HELP, description=HELP)
    p.add_argument("log", metavar="LOG")
    p.add_argument("-o", "--output", "--out", dest="out", type=image_path, default=None, metavar="FILE.png",
                   help="image file (.png .pdf .svg ...; default: LOG with .png)")
    p.add_argument("--fd", action="store_true", help="a log of the CAN FD protocol (dbc/yric_hil_fd.dbc)")
    p.set_defaults(func=cmd_plot)
    declare_files(p, inputs={"log": "LOG"}, outputs={"out": "-o"})
