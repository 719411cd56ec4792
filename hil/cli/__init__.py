# PYTHON_ARGCOMPLETE_OK
"""The `hil` command line: discovers one module per subcommand in this package (`hil.cli.run`,
`hil.cli.bench`, ...; each has `add_subparser(sub)`), in the manner of cantools' subparsers. The
subcommands parse and print; the work is in the library below them. May import anything in `hil`;
nothing imports it but `hil.__main__` and the tests.

Shell completion comes from argcomplete where it is installed (`pip install 'yric-hil[completion]'`,
then `eval "$(register-python-argcomplete hil)"`); without it nothing changes.
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import os
import pkgutil
import sys

import hil
from hil.buses.bus import merge_bus_flags
from hil.cli._files import check_files
from hil import errors
from hil.errors import HilError
from hil.validate import escape


class UsageError(Exception):
    """A bad option or value on the command line: one line, exit 2 (like a HilError)."""


class ArgumentParser(argparse.ArgumentParser):
    """argparse with the project's one-line errors (`hil: error: argument --x: ...`) instead of
    the usage text; the subcommands' parsers are of this class too."""

    def error(self, message: str):
        if message.endswith("expected one argument"):
            # argparse reads a value such as -1,0.5 as an option
            message += " (a value that starts with '-' is written --option=VALUE)"
        raise UsageError(f"{message} (see `{self.prog} --help`)")


def build_parser() -> argparse.ArgumentParser:
    parser = ArgumentParser(
        prog="hil",
        description="HIL bridge over CAN for integrated yaw and roll stability control (YRIC).",
    )
    parser.add_argument("--version", action="version", version=f"hil {hil.__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for info in sorted(pkgutil.iter_modules(__path__), key=lambda m: m.name):
        if info.name.startswith("_"):
            continue
        module = importlib.import_module(f"hil.cli.{info.name}")
        module.add_subparser(sub)
    return parser


def _complete(parser: argparse.ArgumentParser) -> None:
    try:
        import argcomplete
    except ImportError:
        return
    argcomplete.autocomplete(parser)


def main(argv: list[str] | None = None) -> int:
    if sys.stdout is None or sys.stderr is None:  # started with >&- (Python then has no stream)
        if sys.stderr is not None:
            print("hil: error: standard output is closed (redirect it to a file or /dev/null)", file=sys.stderr)
        return 2
    parser = build_parser()
    _complete(parser)
    try:
        args, unknown = parser.parse_known_args(argv)
        if unknown:
            # A mistyped option: one line naming the (sub)command's help, and the nearest option
            # it has where one is close (argparse would print the top-level usage).
            sub = _subparser(parser, sys.argv[1:] if argv is None else argv)
            raise UsageError(f"unrecognized arguments: {' '.join(unknown)}{_nearest(sub, unknown)} "
                             f"(see `{sub.prog} --help`)")
    except UsageError as exc:
        print(f"hil: error: {escape(exc, 2000)}", file=sys.stderr)
        return 2
    if not getattr(args, "func", None):
        parser.print_help()
        return 0
    try:
        check_files(args)  # no output onto an input or onto another output, before anything is written
        merge_bus_flags(args)
        if any(getattr(args, name, None) == "-" for name in errors.STDOUT_OPTIONS):
            # Data to standard output: everything else the command prints goes to standard error.
            errors.DATA_STDOUT = sys.stdout
            try:
                with contextlib.redirect_stdout(sys.stderr):
                    return int(args.func(args) or 0)
            finally:
                errors.DATA_STDOUT = None
        return int(args.func(args) or 0)
    except HilError as exc:
        print(f"hil: error: {escape(exc, 2000)}", file=sys.stderr)  # no raw input bytes to the terminal
        return exc.exit_code
    except KeyboardInterrupt:
        print("hil: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        return 0
    except OSError as exc:  # the system refused (a full disk, standard output on /dev/full, ...): not a bug
        where = f" ({exc.filename})" if exc.filename else ""
        print(f"hil: error: {escape(exc.strerror or exc, 500)}{where}", file=sys.stderr)
        return 1
    except Exception as exc:  # a bug: one line, the traceback only on request
        if os.environ.get("HIL_DEBUG"):
            raise
        print(f"hil: internal error: {type(exc).__name__}: {escape(exc, 2000)} (set HIL_DEBUG=1 for the traceback)",
              file=sys.stderr)
        return 70


def _subparser(parser: argparse.ArgumentParser, argv: list[str]) -> argparse.ArgumentParser:
    """The innermost (sub)command parser the words of `argv` name (`hil bench commission ...`:
    the parser of `commission`)."""
    for word in argv:
        if word.startswith("-"):
            continue
        for action in parser._subparsers._group_actions if parser._subparsers else ():
            if isinstance(action, argparse._SubParsersAction) and word in action.choices:
                parser = action.choices[word]
                break
    return parser


def _nearest(parser: argparse.ArgumentParser, unknown: list[str]) -> str:
    """' (did you mean --speed?)' for a mistyped long option close to one the parser has."""
    import difflib

    options = [o for a in parser._actions for o in a.option_strings if o.startswith("--")]
    for word in unknown:
        if word.startswith("--"):
            close = difflib.get_close_matches(word.split("=", 1)[0], options, n=1, cutoff=0.85)
            if close:
                return f" (did you mean {close[0]}?)"
    return ""


if __name__ == "__main__":
    raise SystemExit(main())
