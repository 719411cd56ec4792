"""Which checkout a benchmark's child process measures, and proof that it measures that one.

The A/B benchmarks (`floor_instructions.py`, `loop_ab.py`, `codec_instructions.py`) run the same
workload in two checkouts of this repository: today's layout (`hil/loop`, `hil/protocol`) or the
flat `hil/` before the layout move. The layout is told by the tree's files, not by an import
that falls back (a fallback could pick up the installed checkout's module instead), and every
module handed out is checked to come from the tree.
"""

from __future__ import annotations

import importlib
import sys
from pathlib import Path


def use(tree: str) -> str:
    """Put the tree first on sys.path (before the installed checkout); its resolved path."""
    root = str(Path(tree).resolve())
    sys.path.insert(0, root)
    return root


def new_layout(tree: str) -> bool:
    """Today's hil/ (hil/loop, hil/protocol, hil/cli) or the flat one of the baseline."""
    return (Path(tree) / "hil" / "loop" / "runner.py").exists()


def module(tree: str, new: str, old: str):
    """The tree's module `new` (today's layout) or `old` (the flat one), checked to be the tree's."""
    mod = importlib.import_module(new if new_layout(tree) else old)
    if not str(Path(mod.__file__).resolve()).startswith(str(Path(tree).resolve())):
        sys.exit(f"{tree}: {mod.__name__} was imported from {mod.__file__}, not from the tree")
    return mod


def runner(tree: str):
    """(RunConfig, run) of the tree's own closed-loop runner. The loop is compared truth-fed in
    every tree: a tree whose RunConfig has a `state` gets `state="truth"` unless the caller gives
    one (the estimator became the default after the baselines these benchmarks compare with)."""
    import functools

    mod = module(tree, "hil.loop.runner", "hil.runner")
    cfg = mod.RunConfig
    if "state" in getattr(cfg, "__dataclass_fields__", {}):
        cfg = functools.partial(cfg, state="truth")
    return cfg, mod.run


def has_estimator(tree: str) -> bool:
    """The tree's closed loop can run on estimated states (controller/estimator.py exists)."""
    return (Path(tree) / "controller" / "estimator.py").exists()


def codec(tree: str):
    """The tree's codec module (`hil.protocol.codec`, or `hil.codec` before the layout move)."""
    return module(tree, "hil.protocol.codec", "hil.codec")
