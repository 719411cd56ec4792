"""The compiled EKF tyre forces (controller/_ekf_forces.c) against the Python method they repeat
(`controller.estimator.LateralEKF.forces`): the same doubles, bit for bit, on random inputs over
every branch (unloaded wheels, zero slip, the clipped slip ratio, the 1 m/s speed floor, the
tyre variants), the cases handed back to Python, and a whole estimator run through a plant's
sine. Skipped where the extension is not built (no C compiler at install time); `.ci/run`
requires it to be built, so CI runs these."""

from __future__ import annotations

import dataclasses
import math
import random
import struct
import subprocess
import sys
import warnings

import numpy as np
import pytest

from controller import estimator as em
from controller.estimator import EstimatorConfig, LateralEKF, SensorInputs, StateEstimator
from controller.params import DEFAULT, G

pytestmark = pytest.mark.skipif(em._ekf_forces is None, reason="controller._ekf_forces not built (no C compiler)")


def bits(result) -> list[bytes]:
    """`forces`' (fy, mz, fyf, fyr, gfy, gmz) as the 10 doubles' bytes (-0.0 and 0.0 differ)."""
    fy, mz, fyf, fyr, gfy, gmz = result
    assert len(gfy) == len(gmz) == 3
    return [struct.pack("<d", float(v)) for v in (fy, mz, fyf, fyr, *gfy, *gmz)]


def ekf(params=DEFAULT) -> LateralEKF:
    f = LateralEKF(params, EstimatorConfig())
    assert f._forces is not f.forces, "the compiled forces were not used"
    return f


VARIANTS = {
    "default": {},
    "load-linear tyre": {"pky2": None, "pdy2": 0.0, "pdx2": 0.0},
    "stiffer load sensitivity": {"pky2": 3.5, "pdy2": -0.3},
    "fnomin set": {"fnomin": 4000.0},
}


def random_inputs(rng: random.Random):
    vy, r = rng.uniform(-4.0, 4.0), rng.uniform(-1.5, 1.5)
    mu = rng.choice([rng.uniform(0.15, 1.3), np.float64(rng.uniform(0.15, 1.3))])
    vx = rng.choice([rng.uniform(-5.0, 45.0), rng.uniform(0.0, 1.5), 22.0])
    delta = rng.uniform(-0.5, 0.5)
    # loads: ordinary, unloaded (<= 1 N), huge; drive forces: small, beyond the friction (clipped)
    fz = tuple(rng.choice([rng.uniform(1.0, 9000.0), rng.uniform(-200.0, 1.0), 1.0, 3e4]) for _ in range(4))
    fx = [rng.choice([rng.uniform(-500.0, 500.0), rng.uniform(-2e4, 2e4), 0.0]) for _ in range(4)]
    return vy, r, mu, vx, delta, fz, fx


@pytest.mark.parametrize("variant", VARIANTS)
def test_random_inputs_give_the_same_bits(variant):
    params = dataclasses.replace(DEFAULT, tyre=dataclasses.replace(DEFAULT.tyre, **VARIANTS[variant]))
    f = ekf(params)
    rng = random.Random(sum(map(ord, variant)))
    clipped = floor = 0
    for _ in range(20000):
        args = random_inputs(rng)
        assert bits(f._forces(*args)) == bits(f.forces(*args)), args
        clipped += any(abs(x) > args[2] * z for x, z in zip(args[6], args[5]) if z > 1.0)
        floor += args[3] < 1.0
    assert clipped > 2000 and floor > 2000  # the clipped slip ratio and the speed floor were visited
    # zero slip (the s < 1e-12 branch): straight ahead, no drive force
    for vx in (0.5, 3.0, 25.0):
        args = (0.0, 0.0, 0.8, vx, 0.0, (4000.0,) * 4, (0.0,) * 4)
        assert bits(f._forces(*args)) == bits(f.forces(*args))


def test_what_the_compiled_path_leaves_to_python():
    """A friction of zero (Python divides by it), inputs that are not finite, arguments that are
    not numbers or not four loads: the Python method's answer, warning or error."""
    f = ekf()
    fz, fx = (4000.0, 3500.0, 4200.0, 3900.0), (100.0, 120.0, -50.0, 80.0)
    with pytest.raises(ZeroDivisionError):
        f._forces(0.1, 0.2, 0.0, 20.0, 0.05, fz, fx)
    with warnings.catch_warnings(record=True) as seen:  # a numpy friction: numpy's warning, its result
        warnings.simplefilter("always")
        got = f._forces(0.1, 0.2, np.float64(0.0), 20.0, 0.05, fz, fx)
        want = f.forces(0.1, 0.2, np.float64(0.0), 20.0, 0.05, fz, fx)
    assert any(issubclass(w.category, RuntimeWarning) for w in seen)
    assert bits(got) == bits(want)
    for bad in (math.nan, math.inf):
        args = (bad, 0.2, 0.8, 20.0, 0.05, fz, fx)
        assert bits(f._forces(*args)) == bits(f.forces(*args))
    with pytest.raises(TypeError):
        f._forces("0.1", 0.2, 0.8, 20.0, 0.05, fz, fx)
    with pytest.raises((IndexError, ValueError)):
        f._forces(0.1, 0.2, 0.8, 20.0, 0.05, fz[:3], fx)
    with pytest.raises(TypeError):
        f._forces(0.1, 0.2)
    # numpy loads and forces: the same numbers
    assert bits(f._forces(0.1, 0.2, 0.8, 20.0, 0.05, np.array(fz), np.array(fx))) == bits(f.forces(0.1, 0.2, 0.8, 20.0, 0.05, fz, fx))


def sensor_run(steps: int = 4000, dt: float = 0.002):
    """The sensor inputs of a plant driven through a steer sine at 80 km/h on mu 0.6, hard enough
    for the tyres to saturate (where the EKF moves the friction)."""
    from sim_ecu.vehicle import VehiclePlant

    plant = VehiclePlant(DEFAULT, 0.6, 80.0 / 3.6)
    inputs = []
    for i in range(steps):
        t = i * dt
        steer = math.radians(110.0) * math.sin(2.0 * math.pi * 0.5 * t) if t > 0.5 else 0.0
        torque = (150.0, 150.0, 150.0, 150.0)
        plant.step(dt, torque, steer)
        out = plant.outputs()
        inputs.append(SensorInputs(t=t, vx=out.vx, yaw_rate=out.yaw_rate, roll_rate=out.phi_dot, ax=out.ax,
                                   ay=out.ay + G * math.sin(out.phi), delta_f=out.delta_f,
                                   wheel_torque=torque))
    return inputs


def test_a_whole_estimator_run_is_the_same_with_and_without_the_compiled_forces():
    compiled, python = StateEstimator(DEFAULT), StateEstimator(DEFAULT)
    assert compiled.lateral._forces is not compiled.lateral.forces
    python.lateral._forces = python.lateral.forces
    mus = []
    for m in sensor_run():
        a, b = compiled.step(m), python.step(m)
        da, db = dataclasses.asdict(a), dataclasses.asdict(b)
        assert da.keys() == db.keys()
        for k in da:
            va, vb = np.ravel(np.asarray(da[k], dtype=float)), np.ravel(np.asarray(db[k], dtype=float))
            assert va.tobytes() == vb.tobytes(), (m.t, k, da[k], db[k])
        mus.append(a.mu)
    assert max(mus) - min(mus) > 0.05  # the friction was estimated (the tyres left the linear range)


def test_pure_python_switch_and_a_stale_source(tmp_path, monkeypatch):
    monkeypatch.setenv("YRIC_PURE_PYTHON", "1")
    f = LateralEKF(DEFAULT, EstimatorConfig())
    assert f._forces == f.forces
    monkeypatch.delenv("YRIC_PURE_PYTHON")
    # an edited source beside a built extension: one warning, and the Python method
    from controller.compiled import load_extension

    src = tmp_path / "_ekf_forces.c"
    src.write_text("/* edited */\n")
    with pytest.warns(RuntimeWarning, match="changed since its extension was built"):
        assert load_extension("controller._ekf_forces", src, "x") is None
    assert load_extension("controller._no_such_extension", src, "x") is None
    # the shipped source is the one built
    assert load_extension("controller._ekf_forces", em.Path(em.__file__).with_name("_ekf_forces.c"), "x") is not None


def test_filters_are_collected():
    """The compiled function holds the filter's bound method (a cycle): the collector frees both."""
    code = ("import gc, resource\n"
            "from controller.estimator import LateralEKF, EstimatorConfig\n"
            "from controller.params import DEFAULT\n"
            "def rss(): return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss\n"
            "for _ in range(2000): LateralEKF(DEFAULT, EstimatorConfig())\n"
            "gc.collect(); r0 = rss()\n"
            "for _ in range(20000): LateralEKF(DEFAULT, EstimatorConfig())\n"
            "gc.collect(); print(rss() - r0)\n")
    grown_kib = int(subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout)
    assert grown_kib < 4096, grown_kib  # a leak: 20,000 filters hold ~40 MiB of numpy arrays
