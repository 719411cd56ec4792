"""`hil profile check|show|export-dbc PROFILE`: validate, describe, or expand an inverter profile."""

from __future__ import annotations

from hil.errors import HilError
from hil.cli._files import same_file

NAME = "profile"
HELP = "inverter profiles: check one against its DBC, show its mapping, export its expanded DBC"


def cmd_check(args) -> int:
    from hil.profiles.schema import check, resolve_profile_path

    path = resolve_profile_path(args.profile)
    prof, problems = check(path)
    from hil.validate import escape

    for p in problems:
        print(escape(p.format(str(path)), 2000))  # a profile's strings never reach the terminal raw
    errors = sum(p.severity == "error" for p in problems)
    warnings = len(problems) - errors
    if errors or prof is None:
        print(f"{path}: {errors} error(s), {warnings} warning(s)")
        return 1
    from hil.profiles.vectors import coverage, duplicates

    table = coverage(prof)
    width = max((len(label) for label, _ in table), default=0)
    done = sum(line is not None for _, line in table)
    print(f"{path}: golden-vector coverage, {done} of {len(table)} covered:")
    for label, line in table:
        print(f"  {escape(label, 200):<{width}}  {f'line {line}' if line is not None else 'NOT COVERED'}")
    strict = getattr(args, "strict", False)
    kind = "error" if strict else "warning"
    gaps = []
    for label, line in table:
        if line is None:
            why = ": a wrong CRC or data ID would pass" if label.startswith("E2E ") else ""
            gaps.append(f"{path}: {kind}: vectors: {escape(label, 200)} is not covered by a golden vector{why}")
    for line, first in duplicates(prof):
        gaps.append(f"{path}:{line}: {kind}: vectors: the same vector as line {first} (it checks nothing more)")
    for g in gaps:
        print(g)
    nv = len(prof.vectors)
    if strict and gaps:
        print(f"{path}: {len(gaps)} error(s) (--strict: every item covered, no duplicate), {warnings} warning(s)")
        return 1
    warnings += len(gaps)
    vec = f"{nv} golden vector(s) match" if nv else "no golden vectors ([[vectors]]: frames from the manual or a log)"
    print(f"{path}: profile {prof.name!r} OK against {prof.dbc_path}; {vec}, {done} of {len(table)} items covered "
          f"({warnings} warning(s))")
    return 0


def cmd_show(args) -> int:
    from hil.profiles import get_port

    port = get_port(args.profile)
    prof = port.profile
    print(f"profile {prof.name}: {prof.description}")
    print(f"  DBC {prof.dbc_path}; command period {prof.command_period * 1e3:g} ms; peak torque {prof.peak_torque:g} N*m")
    db = prof.db

    def fid(n: str) -> str:
        m = db.get_message_by_name(n)
        return f"{m.frame_id:#05x}" + ("x" if m.is_extended_frame else "")

    for w in prof.wheels:
        node = f" node {w.node_id}" if w.node_id is not None else ""
        sign = " (mirrored: sign -1)" if w.sign < 0 else ""
        mode = f"mode {w.mode.signal} {w.mode.to_raw}" + (" (enable lockout)" if w.lockout else "") if w.mode else \
            "no enable in the command frame"
        print(f"  {w.wheel}{node}{sign}: command {w.command_message} ({fid(w.command_message)}) {w.torque.signal} = "
              f"T * {w.torque.k:g} + {w.torque.b:g}, {mode}")
        if w.request:
            r = w.request
            print(f"      state request {r.message} ({fid(r.message)}) {r.signal} {r.values}")
        fb = ", ".join(f"{n} ({fid(n)})" for n in w.feedback_messages)
        if w.fb_state is None:
            state = "no state signal (ENABLED while its feedback is valid)"
        else:
            state = "; ".join(f"{st} if " + " and ".join(f"{sig} in {sorted(v)}" for sig, v in conds)
                              for st, conds in w.fb_state.rules)
            if w.fb_state.fault_on_faults:
                state += "; FAULT if any fault bit"
        tq = f"{w.fb_torque.signal} ({w.torque_source})" if w.fb_torque else "NOT MEASURED (commanded torque through eq. 12)"
        print(f"      feedback {fb}: torque {tq}, speed {w.fb_speed.signal} "
              f"(x {w.fb_speed.k:.6g} per rad/s), state: {state}")
    protected = [(name, s) for name, s in prof.schemes.items() if s is not None]
    print("  E2E: " + (f"{len(protected)} protected messages" if protected else
                       "none (no message of this profile carries a counter or CRC)"))
    for name, s in protected:
        did = s.data_id if not isinstance(s.data_id, tuple) else f"list of {len(s.data_id)}"
        from hil.protocol.e2e import crc16_ccitt

        if s.checksum is None:
            crc = (f"poly {s.crc_poly:#04x} init {s.crc_init:#04x} xor {s.crc_xor_out:#04x} "
                   f"refl {s.crc_reflect_in}/{s.crc_reflect_out}")
        elif s.checksum is crc16_ccitt:
            crc = "CRC-16/CCITT-FALSE (AUTOSAR E2E profile 5)"
        else:
            crc = f"vendor checksum {getattr(s.checksum, '__name__', type(s.checksum).__name__)}"

        print(f"    {name}: counter {s.counter_signal} mod {s.counter_modulo}, max_delta_counter {s.max_delta_counter} "
              f"(a larger jump is a sequence error), CRC {s.crc_signal} {crc}, crc_byte_order {s.crc_byte_order}, "
              f"data ID {did} ({s.data_id_mode}, {s.data_id_position}), bytes {s.crc_range or 'all but the CRC'}")
    for title, steps in (("start-up", prof.startup), ("shutdown", prof.shutdown), ("reset", prof.reset)):
        print(f"  {title}: " + ("; ".join(s.describe() for s in steps) or "(none)"))
    if prof.excluded:
        print(f"  excluded DBC messages: {', '.join(prof.excluded)}")
    for v in prof.vectors:
        print(f"  vector line {v['line']}: {v['message']} {v['id']:#x} {v['data'].hex(' ').upper()} ({v['source']})")
    return 0


def cmd_keys(args) -> int:
    from hil.profiles.keys import reference_markdown

    text = reference_markdown()
    if args.write:
        try:
            with open(args.write, "w") as f:
                f.write(text)
        except OSError as exc:
            raise HilError(f"cannot write {args.write}: {exc.strerror or exc}") from None
        print(f"{args.write}: the reference of every profile key")
    else:
        print(text, end="")
    return 0


def cmd_export(args) -> int:
    from hil.profiles import get_port

    out = _export_path(args)
    port = get_port(args.profile)
    for what, path in (("the profile", port.profile.path), ("the profile's DBC", port.profile.dbc_path)):
        if path is not None and same_file(out, path):
            raise HilError(f"{out} is {what}: export-dbc would overwrite it (give another name)")
    try:
        text = port.profile.db.as_dbc_string()
    except Exception as exc:  # cantools cannot write everything it reads
        raise HilError(f"cannot write the expanded DBC: {type(exc).__name__}: {exc}") from None
    try:
        with open(out, "w") as f:
            f.write(text)
    except OSError as exc:
        raise HilError(f"cannot write {args.output}: {exc.strerror or exc}") from None
    print(f"{args.output}: {len(port.profile.db.messages)} messages (node-addressed ones expanded per node); "
          f"decode bench logs with `hil decode LOG --dbc {args.output}`")
    return 0


def _export_path(args) -> str:
    """`hil profile export-dbc P -o OUT.dbc` (the spelling of every command) or `... P OUT.dbc`."""
    if args.output and args.output_pos and args.output != args.output_pos:
        raise HilError("give the output DBC once: -o OUT.dbc or OUT.dbc")
    out = args.output or args.output_pos
    if not out:
        raise HilError("export-dbc needs the output DBC: -o OUT.dbc")
    args.output = out
    return out


def add_subparser(sub) -> None:
    from hil.loop.options import profile_file_help

    p = sub.add_parser(NAME, help=HELP, description=HELP)
    ps = p.add_subparsers(dest="action", metavar="ACTION")
    ps.required = True
    c = ps.add_parser("check", help="validate a profile against its DBC (every problem with its line)")
    c.add_argument("profile", metavar="PROFILE.toml", help=profile_file_help())
    c.add_argument("--strict", action="store_true",
                   help="an item no golden vector covers (or a duplicate vector) is an error, not a warning")
    c.set_defaults(func=cmd_check)
    s = ps.add_parser("show", help="print a profile's mapping, frame IDs, E2E schemes and sequences")
    s.add_argument("profile", metavar="PROFILE.toml", help=profile_file_help())
    s.set_defaults(func=cmd_show)
    e = ps.add_parser("export-dbc", help="write the profile's DBC with node-addressed messages expanded")
    e.add_argument("profile", metavar="PROFILE.toml", help=profile_file_help())
    e.add_argument("output_pos", nargs="?", metavar="OUT.dbc", help="the DBC to write (or -o OUT.dbc)")
    e.add_argument("-o", "--output", default=None, metavar="OUT.dbc", help="the DBC to write")
    e.set_defaults(func=cmd_export)
    k = ps.add_parser("keys", help="print (or --write) the reference of every profile key, from the schema")
    k.add_argument("--write", metavar="FILE.md", default=None, help="write it to FILE.md (docs/profile-reference.md)")
    k.set_defaults(func=cmd_keys)
