"""Which of a command's options name files it reads and which files it writes, so that no command
overwrites its own input, or writes two outputs to one file: `hil decode x.log --csv x.log` would
have replaced the log by a CSV header and exited 0. Each subcommand declares its files with
`declare_files`; `hil.cli.main` calls `check_files` before the command runs, so nothing is
written when the check fails. It also checks that each output can be made where it is named
(its directory exists and is writable), so that a long run does not end by failing to write."""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

from hil.errors import HilError


@dataclass(frozen=True)
class FileRoles:
    """A subcommand's file options by role: argparse dest -> how the user spells it."""

    inputs: dict[str, str]
    outputs: dict[str, str]
    dirs: dict[str, str]
    made: dict[str, str]


def declare_files(parser, inputs: dict[str, str] | None = None, outputs: dict[str, str] | None = None,
                  dirs: dict[str, str] | None = None, made: dict[str, str] | None = None) -> None:
    """argparse dest -> how the user spells it (`--csv`, `LOG`), for the files the command reads
    (`inputs`), writes into an existing directory (`outputs`), writes making the directories
    above it (`made`: a sweep's results), and the directories it writes into, making them
    (`dirs`)."""
    parser.set_defaults(_file_roles=FileRoles(dict(inputs or {}), dict(outputs or {}), dict(dirs or {}),
                                              dict(made or {})))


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


def _writable_place(label: str, path: str, is_dir: bool, makes_parents: bool) -> None:
    """The output can be made where it is named: not a directory where a file is written (nor a
    file where a directory is), its directory there (or, when the command makes the directories
    above it, the nearest one that is) and writable. Checked before the work, so that a run does
    not end by failing to write its result."""
    p = Path(path)
    if is_dir:
        if p.exists() and not p.is_dir():
            raise HilError(f"{label} {path}: a file is there; give a directory")
    elif p.is_dir():
        raise HilError(f"{label} {path} is a directory; give a file name")
    parent = p if is_dir and p.is_dir() else p.parent
    if makes_parents:
        while not parent.exists() and parent != parent.parent:
            parent = parent.parent
    if parent.exists() and not parent.is_dir():
        raise HilError(f"cannot write {label} {path}: {parent} is not a directory")
    if not parent.is_dir():
        raise HilError(f"cannot write {label} {path}: no directory {parent}")
    if not os.access(parent, os.W_OK):
        raise HilError(f"cannot write {label} {path}: {parent} is not writable")


def check_files(args) -> None:
    """A one-line HilError when an output of the command is one of its inputs (an existing file)
    or another of its outputs, or cannot be made where it is named."""
    roles = getattr(args, "_file_roles", None)
    if not roles:
        return
    for dest, label in {**roles.inputs, **roles.outputs, **roles.dirs, **roles.made}.items():
        value = getattr(args, dest, None)
        if any(isinstance(v, str) and not v.strip() for v in (value if isinstance(value, (list, tuple)) else (value,))):
            raise HilError(f"{label}: an empty file name (give a path)")
    inputs, outputs, made = _given(args, roles.inputs), _given(args, roles.outputs), _given(args, roles.made)
    for label, path in outputs:
        _writable_place(label, path, False, False)
    for label, path in made:
        _writable_place(label, path, False, True)
    for label, path in _given(args, roles.dirs):
        _writable_place(label, path, True, True)
    outputs += made
    for i, (olabel, out) in enumerate(outputs):
        for ilabel, inp in inputs:
            if Path(inp).is_file() and same_file(out, inp):
                raise HilError(f"{olabel} {out} is the file {ilabel} reads: it would be overwritten (give another name)")
        for olabel2, out2 in outputs[i + 1:]:
            if same_file(out, out2):
                raise HilError(f"{olabel} and {olabel2} name the same file {out}: one would overwrite the other")
