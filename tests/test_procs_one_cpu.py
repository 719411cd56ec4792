"""`hil.loop.procs.one_cpu`: a `--processes` lockstep run on a kernel CAN interface holds the
master and its node processes on one CPU (why: benchmarks/vcan_race.py, docs/vcan-and-adapters.md)."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

from hil.loop.procs import one_cpu

needs_two = pytest.mark.skipif(not hasattr(os, "sched_getaffinity") or len(os.sched_getaffinity(0)) < 2,
                               reason="needs two CPUs")


@needs_two
def test_held_on_one_cpu_children_too_and_given_back():
    before = os.sched_getaffinity(0)
    with one_cpu(True) as cpu:
        assert cpu == min(before) and os.sched_getaffinity(0) == {cpu}
        child = subprocess.run([sys.executable, "-c", "import os; print(sorted(os.sched_getaffinity(0)))"],
                               capture_output=True, text=True, check=True)
        assert child.stdout.strip() == f"[{cpu}]"  # a node process started here inherits it
    assert os.sched_getaffinity(0) == before


def test_not_asked_nothing_changes():
    before = os.sched_getaffinity(0) if hasattr(os, "sched_getaffinity") else None
    with one_cpu(False) as cpu:
        assert cpu is None
        if before is not None:
            assert os.sched_getaffinity(0) == before


@needs_two
def test_given_back_after_an_error():
    before = os.sched_getaffinity(0)
    with pytest.raises(RuntimeError):
        with one_cpu(True):
            raise RuntimeError("the run failed")
    assert os.sched_getaffinity(0) == before
