"""The optional compiled twins of a few hot Python functions (the plant's derivative and RK4
sub-steps, the checked frame encoder, the EKF's tyre forces, the controller's scalar and
element-wise kernels): each a C extension built by setup.py beside its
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


_kernels: ModuleType | None = None
_kernels_loaded = False
# The default of a `kernels` argument: look the kernels up (`controller_kernels`) at the call. A
# caller that decided once (the controller, at its construction) passes what it decided.
LOOK_UP = object()


def controller_kernels() -> ModuleType | None:
    """The controller's compiled kernels (controller/_kernels.c: the relinearisation's scalar and
    element-wise parts, the QP's bounds and vectors, the measured state derivative, the decision
    layer's indices over the horizon, the allocation and its force limits; the file's header
    lists them), or None: not built, built from another source (said once), or
    `YRIC_PURE_PYTHON=1`. Loaded on first use."""
    global _kernels, _kernels_loaded
    if pure_python():
        return None
    if not _kernels_loaded:
        _kernels = load_extension("controller._kernels", Path(__file__).with_name("_kernels.c"),
                                  "the controller's kernels run in Python")
        _kernels_loaded = True
    return _kernels
