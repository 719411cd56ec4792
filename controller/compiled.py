"""The optional compiled twins of a few hot Python functions (the plant's derivative and RK4
sub-steps, the checked frame encoder, the EKF's tyre forces, the MPC relinearisation's scalar and
element-wise parts): each a C extension built by setup.py beside its
source where a C compiler is, each giving the same results bit for bit as the Python function
it repeats, which stays the reference. Here: loading one, and the switch that turns them all
off (`YRIC_PURE_PYTHON=1`)."""

from __future__ import annotations

import hashlib
import importlib
import os
import warnings
from pathlib import Path
from types import ModuleType


def load_extension(module: str, source: Path, what: str) -> ModuleType | None:
    """The extension `module` built from the C file `source`, or None: not built (no C compiler
    at install), or built from another version of `source` (an editable install after a pull
    changed it; said in a warning). `what` says in the warning what runs instead."""
    try:
        ext = importlib.import_module(module)
    except ImportError:
        return None
    # a source tree holds the C file (an installed package does not): its hash against the build's
    if source.is_file() and hashlib.sha256(source.read_bytes()).hexdigest() != getattr(ext, "source_sha256", ""):
        warnings.warn(f"{source.parent.name}/{source.name} changed since its extension was built: {what} "
                      "(rebuild: pip install -e .)", RuntimeWarning, stacklevel=2)
        return None
    return ext


def pure_python() -> bool:
    """`YRIC_PURE_PYTHON=1`: every compiled twin off, the Python functions run."""
    return os.environ.get("YRIC_PURE_PYTHON") == "1"
