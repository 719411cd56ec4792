"""The compiled plant derivative (sim_ecu/_plant_deriv.c) against the Python one it repeats
(`sim_ecu.vehicle._derivative_model`): the same 19 doubles, bit for bit, on random states over
every branch (lifted either side, unloaded wheels, zero slip, reversing, the tyre variants), the
cases it hands back to Python, and whole plant runs. Skipped where the extension is not built
(no C compiler at install time); `.ci/run` requires it to be built, so CI runs these."""

from __future__ import annotations

import dataclasses
import math
import random
import struct

import numpy as np
import pytest

from controller.params import DEFAULT, TyreParams
from sim_ecu import vehicle as vm
from sim_ecu.vehicle import PlantConfig, VehiclePlant

pytestmark = pytest.mark.skipif(vm._plant_deriv is None, reason="sim_ecu._plant_deriv not built (no C compiler)")


def bits(values) -> list[bytes]:
    """Each value as its 8 bytes: equal means the same double (-0.0 and 0.0 differ, NaN is NaN)."""
    return [struct.pack("<d", float(v)) for v in values]


def flat(detail: list) -> list:
    """`deriv`'s detail (five 4-tuples and two floats) as one list of 22 floats."""
    assert len(detail) == 7
    return [v for item in detail for v in (item if isinstance(item, tuple) else (item,))]


def both(params=DEFAULT, mu=0.6, config=None):
    """(compiled, Python) derivatives of one plant's constants."""
    plant = VehiclePlant(params, mu, 20.0, config)
    k = vm.plant_constants(plant.params, plant.config, plant.geometry, plant.mu)
    py = vm._derivative_model(k, vm._tyre_model(k), vm._vertical_load_model(k), vm._body_model(k),
                              vm._lifted_roll_model(k), [0.0, 0.0, 0.0, 0.0])
    fast = vm.compiled_derivative(k, py)
    assert fast is not py, "the compiled derivative was not used"
    return fast, py


def random_state(rng: random.Random):
    vx = rng.choice([rng.uniform(-5.0, 45.0), rng.uniform(-0.5, 0.5), 0.0])
    x = [vx, rng.uniform(-3.0, 3.0), rng.uniform(-1.5, 1.5), rng.uniform(-0.2, 0.2), rng.uniform(-1.0, 1.0)]
    rw = DEFAULT.vehicle.rw
    # wheel speeds about rolling, with slip, locked or spinning
    x += [vx / rw * rng.choice([1.0, rng.uniform(0.7, 1.3), 0.0, rng.uniform(-2.0, 3.0)]) for _ in range(4)]
    df = rng.uniform(-0.3, 0.3)
    side = rng.choice([0, 0, 0, 1, -1])
    u = tuple(rng.uniform(-1500.0, 1500.0) for _ in range(4)) + (
        math.cos(df), math.sin(df), rng.uniform(-8e3, 8e3), rng.uniform(-9e3, 9e3), rng.uniform(-9e3, 9e3),
        rng.uniform(-12.0, 12.0), side, rng.uniform(-0.15, 0.15), None)
    return x, u


VARIANTS = {
    "default": {},
    "mu 1.0": {"mu": 1.0},
    "E_x not 0": {"tyre": {"e_x": 0.3}},
    "load-linear tyre": {"tyre": {"pky2": None, "pdy2": 0.0, "pdx2": 0.0}},
    "no drag, no rolling resistance": {"config": {"cd_a": 0.0, "rolling_resistance": 0.0}},
}


@pytest.mark.parametrize("variant", VARIANTS)
def test_random_states_give_the_same_bits(variant):
    spec = VARIANTS[variant]
    params = DEFAULT
    if "tyre" in spec:
        params = dataclasses.replace(DEFAULT, tyre=dataclasses.replace(DEFAULT.tyre, **spec["tyre"]))
        assert isinstance(params.tyre, TyreParams)
    config = PlantConfig(**spec["config"]) if "config" in spec else None
    fast, py = both(params, spec.get("mu", 0.6), config)
    rng = random.Random(hash(variant) & 0xFFFF)
    lifted = unloaded = 0
    for _ in range(20000):
        x, u = random_state(rng)
        a, b = fast(*x, u), py(*x, u)
        assert bits(a) == bits(b), (x, u)
        if rng.random() < 0.1:  # with `detail` (the plant's outputs): the same, and the same detail
            da, db = [], []
            assert bits(fast(*x, u, da)) == bits(a) and bits(py(*x, u, db)) == bits(b)
            assert bits(flat(da)) == bits(flat(db)), (x, u)
        lifted += u[10] != 0
    assert lifted > 4000  # the lifted branches were visited
    # zero slip (the s < 1e-12 branch) and unloaded wheels (fz <= 0) in particular
    for vx in (0.0, 3.0, 25.0):
        x = [vx, 0.0, 0.0, 0.0, 0.0] + [vx / DEFAULT.vehicle.rw] * 4
        u = (0.0,) * 4 + (1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0, 0.0, None)
        assert bits(fast(*x, u)) == bits(py(*x, u))
        u = (0.0,) * 4 + (1.0, 0.0, 1e6, 0.0, 0.0, 0.0, 0, 0.0, None)  # a huge Fx: the front unloaded
        unloaded += 1
        assert bits(fast(*x, u)) == bits(py(*x, u))
    assert unloaded == 3


class _Extendable:
    def __init__(self):
        self.items = []

    def extend(self, values):
        self.items.extend(values)


def test_what_the_compiled_path_leaves_to_python():
    """Friction brakes, inputs that are not exactly floats, a detail that is not a list, and a
    result that is not finite: the Python derivative's answer (or its error); `detail` itself is
    computed here."""
    locknet_py = [0.0] * 4
    plant = VehiclePlant(DEFAULT, 0.6, 20.0)
    k = vm.plant_constants(plant.params, plant.config, plant.geometry, plant.mu)
    py = vm._derivative_model(k, vm._tyre_model(k), vm._vertical_load_model(k), vm._body_model(k),
                              vm._lifted_roll_model(k), locknet_py)
    fast = vm.compiled_derivative(k, py)
    x = [20.0, 0.3, 0.2, 0.01, 0.02] + [20.0 / DEFAULT.vehicle.rw] * 4
    u = (100.0, 100.0, 200.0, 200.0, 1.0, 0.0, 10.0, 20.0, 30.0, 1.0, 0, 0.0, None)
    # friction brakes: the Python path, which writes the locked wheels' net torque
    ub = u[:12] + (((500.0, 0.0, 0.0, 0.0), [True, False, False, False]),)
    got = fast(*x, ub)
    assert locknet_py[0] != 0.0 and bits(got) == bits(py(*x, ub))
    # detail: filled as the Python derivative fills it
    d1, d2 = [], []
    assert bits(fast(*x, u, d1)) == bits(py(*x, u, d2)) and bits(flat(d1)) == bits(flat(d2))
    # a detail that is not a list: the Python derivative's (it extends whatever it is given)
    d3 = _Extendable()
    assert bits(fast(*x, u, d3)) == bits(py(*x, u)) and bits(flat(d3.items)) == bits(flat(d2))
    # numpy scalars and ints are not exactly floats: Python computes them (the same numbers)
    xn = [np.float64(v) for v in x]
    assert bits(fast(*xn, u)) == bits(py(*x, u))
    assert bits(fast(*x, u[:10] + (np.int64(0),) + u[11:])) == bits(py(*x, u))
    # a state that overflows: whatever Python does (here a finite call would not be reached)
    xo = [1e300] + x[1:]
    try:
        want = bits(py(*xo, u))
    except (ArithmeticError, ValueError) as exc:
        with pytest.raises(type(exc)):
            fast(*xo, u)
    else:
        assert bits(fast(*xo, u)) == want
    # a wrong call fails as the Python derivative's would
    with pytest.raises(TypeError):
        fast(*x)


def test_whole_runs_are_the_same_with_and_without_the_compiled_derivative(monkeypatch):
    """A plant driven through a steer sine with drive and braking torques on a high-grip road,
    hard enough to lift the inner wheels and roll over: every state after every step the same
    bits, compiled or YRIC_PURE_PYTHON=1."""

    def drive(pure: bool):
        if pure:
            monkeypatch.setenv("YRIC_PURE_PYTHON", "1")
        else:
            monkeypatch.delenv("YRIC_PURE_PYTHON", raising=False)
        plant = VehiclePlant(DEFAULT, 1.5, 35.0)
        assert isinstance(plant._deriv, type(len)) is not pure  # a builtin: the compiled one
        trace, lifted = [], 0
        for i in range(3000):
            t = i * 0.002
            steer = 10.0 * math.sin(2.0 * math.pi * 0.6 * t) if t > 0.5 else 0.0
            torque = (300.0, 300.0, 400.0, 400.0) if i % 400 < 200 else (-200.0, -200.0, 0.0, 0.0)
            plant.step(0.002, torque, steer)
            out = plant.outputs()
            lifted += plant.lift_side != 0
            trace.append(bits([plant.vx, plant.vy, plant.r, plant.q, plant.qd, *plant.w, plant.X, plant.Y, plant.psi,
                               out.ay, out.ltr, *out.fz]))
        return trace, lifted, plant.rolled_over

    compiled, lifted, rolled = drive(False)
    python, _, _ = drive(True)
    assert compiled == python
    assert lifted > 1000 and rolled  # the lifted branches and the roll-over were visited


def _plant_state(plant) -> list[bytes]:
    led = plant.energy_ledger
    return bits([plant.vx, plant.vy, plant.r, plant.q, plant.qd, *plant.w, plant.X, plant.Y, plant.psi, plant.t,
                 plant._fxs, plant._fyf, plant._fyr, plant._ay, plant.phi_s, led.motor, led.tyre_slip, led.rolling,
                 led.aero, led.roll_damper, led.brake]) + [bytes([plant.lift_side & 0xFF, plant.rolled_over,
                                                                 plant.substeps_last & 0xFF])]


class _CountingStep:
    """`rk4_step` that counts its calls and the ones it handed back (None)."""

    def __init__(self, fn):
        self.fn, self.calls, self.handed_back = fn, 0, 0

    def __call__(self, *args):
        self.calls += 1
        res = self.fn(*args)
        self.handed_back += res is None
        return res


def test_the_compiled_sub_steps_give_the_python_loops_bits():
    """`VehiclePlant.step` with its sub-step loop compiled (`rk4_step`) against the same plant
    with the Python loop (both on the compiled derivative): random states, torques and steering,
    one step each from the same state, every state variable, the load-transfer means, the energy
    ledger and the sub-step count the same bits. States near wheel lift are among them: there
    the compiled loop hands the step back (None) and the Python loop runs it whole."""
    rng = random.Random(28)
    fast_plant = VehiclePlant(DEFAULT, 1.0, 25.0)
    assert fast_plant._rk4 is not None, "the compiled sub-step loop was not used"
    counting = fast_plant._rk4 = _CountingStep(fast_plant._rk4)
    py_plant = VehiclePlant(DEFAULT, 1.0, 25.0)
    py_plant._rk4 = None
    names = ("vx", "vy", "r", "q", "qd", "X", "Y", "psi", "_fxs", "_fyf", "_fyr", "_ay")
    for _ in range(3000):
        vx = rng.choice([rng.uniform(0.5, 40.0), rng.uniform(-3.0, 3.0)])
        start = dict(zip(names, (vx, rng.uniform(-3.0, 3.0), rng.uniform(-1.0, 1.0), rng.uniform(-0.15, 0.15),
                                 rng.uniform(-1.0, 1.0), rng.uniform(-50.0, 50.0), rng.uniform(-50.0, 50.0),
                                 rng.uniform(-4.0, 4.0), rng.uniform(-6e3, 6e3), rng.uniform(-9e3, 9e3),
                                 rng.uniform(-9e3, 9e3), rng.uniform(-12.0, 12.0))))
        wheels = [vx / DEFAULT.vehicle.rw * rng.uniform(0.8, 1.2) for _ in range(4)]
        torque = tuple(rng.uniform(-800.0, 800.0) for _ in range(4))
        steer = rng.uniform(-4.0, 4.0)
        dt = rng.choice([0.001, 0.002, 0.005])
        for plant in (fast_plant, py_plant):
            for name, value in start.items():
                setattr(plant, name, value)
            plant.w = list(wheels)
            plant.lift_side, plant.rolled_over, plant.phi_s = 0, False, 0.0  # on its wheels
            plant.step(dt, torque, steer)
        assert _plant_state(fast_plant) == _plant_state(py_plant), (start, wheels, torque, steer, dt)
    assert counting.calls == 3000
    # both ways through: mostly computed compiled, some handed back at a wheel pair unloaded
    assert counting.handed_back > 50 and counting.calls - counting.handed_back > 2000, vars(counting)


def test_what_the_compiled_sub_steps_leave_to_the_python_loop():
    """Friction brakes, a lifted side and a rolled-over vehicle never reach `rk4_step`; an input
    that is not exactly a float, a derivative not made by `derivative` or a step whose sub-step
    count Python could not take comes back as None (the Python step runs); a call of the wrong
    shape is a TypeError."""
    plant = VehiclePlant(DEFAULT, 1.0, 25.0)
    counting = plant._rk4 = _CountingStep(plant._rk4)
    plant.step(0.002, (100.0,) * 4, 0.1, brake_torque=(50.0, 0.0, 0.0, 0.0))
    plant.lift_side, plant.q, plant.phi_s = 1, 0.01, 0.05
    plant.step(0.002, (100.0,) * 4, 0.1)
    plant.lift_side, plant.q, plant.rolled_over = 0, 0.0, True
    plant.step(0.002, (100.0,) * 4, 0.1)
    assert counting.calls == 0
    plant.rolled_over = False
    plant.vx = np.float64(25.0)  # not exactly a float: the Python loop, the same numbers
    reference = VehiclePlant(DEFAULT, 1.0, 25.0)
    reference._rk4 = None
    for name in ("vx", "vy", "r", "q", "qd", "X", "Y", "psi", "t", "_fxs", "_fyf", "_fyr", "_ay", "phi_s"):
        setattr(reference, name, float(getattr(plant, name)))
    reference.w = list(plant.w)
    reference.energy_ledger = dataclasses.replace(plant.energy_ledger)
    plant.step(0.002, (100.0,) * 4, 0.1)
    reference.step(0.002, (100.0,) * 4, 0.1)
    assert counting.calls == 1 and counting.handed_back == 1
    assert _plant_state(plant) == _plant_state(reference)
    for name in ("vx", "vy", "r", "q", "qd", "X", "Y", "psi", "_fxs", "_fyf", "_fyr", "_ay"):
        setattr(plant, name, float(getattr(plant, name)))  # (numpy's type spread) floats again
    plant.w = [float(w) for w in plant.w]
    plant.step(0.002, (100.0,) * 4, 0.1)
    assert counting.calls == 2 and counting.handed_back == 1
    args = [0.002, 0.0, 0.0, 1.0, 0.001, 2.0] + [0.0] * 23
    assert vm._plant_deriv.rk4_step(len, *args) is None  # not a compiled derivative: the loop's
    assert vm._plant_deriv.rk4_step(plant._deriv, *args[:3], 1, *args[4:]) is None  # an int: the loop's
    for bad in (float("nan"), float("inf")):  # a sub-step count math.ceil refuses: Python's error
        assert vm._plant_deriv.rk4_step(plant._deriv, bad, *args[1:]) is None
    with pytest.raises(TypeError):
        vm._plant_deriv.rk4_step(plant._deriv, *args[:-1])
