"""Which of a command's options name files it reads and which files it writes, so that no command
overwrites its own input, or writes two outputs to one file: `hil decode x.log --csv x.log` would
have replaced the log by a CSV header and exited 0. Each subcommand declares its files with
`declare_files`; `hil.cli.main` calls `check_files` before the command runs, so nothing is
written when the check fails."""

from __future__ import annotations

import os
from pathlib import Path

from hil.errors import HilError


def declare_files(parser, inputs: dict[str, str] | None = None, outputs: dict[str, str] | None = None) -> None:
    """`inputs` / `outputs`: argparse dest -> how the user spells it (`--csv`, `LOG`)."""
    parser.set_defaults(_file_roles=(dict(inputs or {}), dict(outputs or {})))


def _given(args, roles: dict[str, str]) -> list[tuple[str, str]]:
    out = []
    for dest, label in roles.items():
        value = getattr(args, dest, None)
        for v in value if isinstance(value, (list, tuple)) else (value,):
            if isinstance(v, (str, os.PathLike)) and str(v) not in ("", "-"):
                out.append((label, str(v)))
    return out


def same_file(a: str | Path, b: str | Path) -> bool:
    """The same file: by device and inode where both exist (links, other spellings), else by the
    absolute path with symbolic links resolved."""
    pa, pb = Path(a), Path(b)
    try:
        if pa.exists() and pb.exists():
            return os.path.samefile(pa, pb)
        return pa.resolve() == pb.resolve()
    except (OSError, RuntimeError, ValueError):
        return False


def check_files(args) -> None:
    """A one-line HilError when an output of the command is one of its inputs (an existing file)
    or another of its outputs."""
    roles = getattr(args, "_file_roles", None)
    if not roles:
        return
    inputs, outputs = _given(args, roles[0]), _given(args, roles[1])
    for i, (olabel, out) in enumerate(outputs):
        for ilabel, inp in inputs:
            if Path(inp).is_file() and same_file(out, inp):
                raise HilError(f"{olabel} {out} is the file {ilabel} reads: it would be overwritten (give another name)")
        for olabel2, out2 in outputs[i + 1:]:
            if same_file(out, out2):
                raise HilError(f"{olabel} and {olabel2} name the same file {out}: one would overwrite the other")
