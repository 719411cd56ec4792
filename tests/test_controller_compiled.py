"""The controller's compiled kernels (controller/_kernels.c) against the Python they repeat:
`discretize` (controller/model.py); in controller/mpc.py `Prediction.build`'s running sums,
`Prediction.output_row`, `CondensedQP.set_model`'s A values and `CondensedQP.set_cost`'s P
values, its bounds and vectors (`input_bounds`, `solve`, `_update`'s clipping); the decision
layer's indices over the horizon (`decision.assess_held`), the allocation and its force limits
(`allocator.allocate`, `wheel_force_limits`) and the measured derivative
(`model.with_measured_offset`). The same doubles, bit for bit, on random states, the cases handed back to Python, and
whole controller runs (every output the same with YRIC_PURE_PYTHON=1). Skipped where the
extension is not built (no C compiler at install time); `.ci/run` requires it, so CI runs these."""

from __future__ import annotations

import dataclasses
import random

import numpy as np
import pytest

from controller import ControllerConfig, compiled, make_controller
from controller import model as cm
from controller.params import DEFAULT

KERNELS = compiled.controller_kernels()
pytestmark = pytest.mark.skipif(KERNELS is None, reason="controller._kernels not built (no C compiler)")


def python_path(module, fn, *args, **kw):
    """`fn` of `module` with the compiled kernels off (its Python statements)."""
    saved = module.controller_kernels
    module.controller_kernels = lambda: None
    try:
        return fn(*args, **kw)
    finally:
        module.controller_kernels = saved


def python_discretize(*args):
    """`discretize` with the compiled path off (its Python statements)."""
    return python_path(cm, cm.discretize, *args)


def same_bits(a, b) -> bool:
    return all(np.asarray(x).tobytes() == np.asarray(y).tobytes() for x, y in zip(a, b, strict=True))


def random_point(rng: random.Random):
    vx = rng.choice([rng.uniform(0.5, 45.0), rng.uniform(1e-3, 0.5), -rng.uniform(0.5, 20.0)])
    x = np.array([vx, rng.uniform(-0.6, 0.6), rng.uniform(-1.5, 1.5), rng.uniform(-1.0, 1.0), rng.uniform(-0.3, 0.3)])
    u = np.array([rng.uniform(-4000.0, 4000.0) for _ in range(4)])
    return x, u, rng.uniform(-0.4, 0.4), rng.choice([0.001, 0.002, 0.0013, 0.005])


@pytest.mark.parametrize("vehicle", ["table 1", "other"])
def test_discretize_gives_the_python_functions_bits(vehicle):
    v = DEFAULT.vehicle if vehicle == "table 1" else dataclasses.replace(
        DEFAULT.vehicle, m=1530.0, ms=1300.0, hs=0.61, a=1.21, b=1.49, kf=-81000.0, kr=-95000.0, c_phi=3500.0)
    rng = random.Random(len(vehicle))
    for _ in range(20000):
        x, u, delta_f, dt = random_point(rng)
        fast = cm.discretize(x, u, delta_f, v, dt)
        assert same_bits(fast, python_discretize(x, u, delta_f, v, dt)), (x, u, delta_f, dt)
    # the constants follow the vehicle (not the first one's, cached)
    x, u, delta_f, dt = random_point(rng)
    assert same_bits(cm.discretize(x, u, delta_f, DEFAULT.vehicle, dt),
                     python_discretize(x, u, delta_f, DEFAULT.vehicle, dt))


def test_what_the_compiled_discretize_leaves_to_python():
    """A zero speed (Python divides by it), inputs that are not finite, lists rather than arrays,
    an integer angle, a short state: the Python function's answer or its error."""
    v = DEFAULT.vehicle
    x, u = np.array([20.0, 0.05, 0.3, 0.02, 0.01]), np.array([100.0, -100.0, 50.0, 0.0])
    with pytest.raises(ZeroDivisionError):
        cm.discretize(np.array([0.0, 0.0, 0.1, 0.0, 0.0]), u, 0.01, v, 0.001)
    with pytest.raises(ValueError):  # math.sin(inf)
        cm.discretize(np.array([20.0, 0.0, 0.1, 0.0, np.inf]), u, 0.01, v, 0.001)
    nan = cm.discretize(x, u, float("nan"), v, 0.001)
    assert same_bits(nan, python_discretize(x, u, float("nan"), v, 0.001)) and np.isnan(nan[0]).any()
    for args in ((list(x), list(u), 0.01, v, 0.001), (x, u, 0, v, 0.001), (x, u, np.float64(0.01), v, 0.001),
                 (x.astype(np.float32), u, 0.01, v, 0.001)):
        assert same_bits(cm.discretize(*args), python_discretize(*args))
    with pytest.raises(ValueError):
        cm.discretize(x[:4], u, 0.01, v, 0.001)
    relin = KERNELS
    assert relin.discretize(cm._kernel_constants(KERNELS, v), x[:4], u, 0.01, 0.001, np.empty(25), np.empty(20),
                            np.empty(5)) is False
    assert relin.discretize(cm._kernel_constants(KERNELS, v), x, u, 0.01, 0.001, np.empty(24), np.empty(20),
                            np.empty(5)) is False
    with pytest.raises(TypeError):
        relin.discretize(x, u)


def test_the_qp_helpers_refuse_what_does_not_fit():
    """Indices out of range, wrong types or sizes: False (the Python statements run), nothing
    written where an index is out of range."""
    relin = KERNELS
    cs = np.arange(3 * 16, dtype=float).reshape(3, 4, 4)
    out = np.zeros((2, 4, 4))
    assert relin.pair_differences(cs, np.array([2, 1]), np.array([0, 0]), out) is True
    assert np.array_equal(out, np.subtract(cs.take([2, 1], axis=0), cs.take([0, 0], axis=0)))
    out[:] = 7.0
    assert relin.pair_differences(cs, np.array([3, 1]), np.array([0, 0]), out) is False and (out == 7.0).all()
    assert relin.pair_differences(cs, np.array([2.0, 1.0]), np.array([0, 0]), out) is False
    assert relin.pair_differences(cs, np.array([2, 1], dtype=np.int32), np.array([0, 0]), out) is False
    src, rows = np.empty((2, 4)), np.full(3, 5.0)
    assert relin.output_row(out, 2, 1.0, 2.0, np.array([0, 7, 8]), src, rows) is False and (rows == 5.0).all()
    assert relin.output_row(out, 3, 1.0, 2.0, np.array([0, 7, 1]), src, rows) is False
    assert relin.output_row(out, 2, 1.0, 2.0, np.array([0, 7, 1]), src, rows) is True
    ax = np.zeros(4)
    assert relin.place_scaled(np.ones(3), 2.0, np.empty(3), np.array([0, 3]), np.array([0, 1]), ax) is False
    assert relin.place_scaled(np.ones(3), 2.0, np.empty(3), np.array([0, 2]), np.array([0, 4]), ax) is False
    assert (ax == 0.0).all()
    assert relin.place_scaled(np.ones(3), 2.0, np.empty(3), np.array([0, 2]), np.array([3, 1]), ax) is True
    assert list(ax) == [0.0, 2.0, 0.0, 2.0]
    h, px = np.empty((2, 2)), np.full(3, 9.0)
    g = np.arange(4.0).reshape(2, 2)
    assert relin.hessian_values(h, ((g, 2.0),), np.ones(2), 0.5, np.ones((2, 2)), 0.0, np.array([0, 3, 4]), 2.0,
                                px) is False and (px == 9.0).all()
    assert relin.hessian_values(h, ((g, 2.0), (g, 1.0)), np.ones(2), 0.5, np.ones((2, 2)), 0.25,
                                np.array([0, 1, 3]), 2.0, px) is True
    want = g * 2.0 + g * 1.0
    want[[0, 1], [0, 1]] += 0.5 * np.ones(2)
    want += 0.25 * np.ones((2, 2))
    assert list(px) == list(want.reshape(-1)[[0, 1, 3]] * 2.0)
    with pytest.raises(TypeError):
        relin.hessian_values(h, [(g, 2.0)], np.ones(2), 0.5, np.ones((2, 2)), 0.0, np.array([0]), 2.0, px)


def assessment_bits(a) -> list:
    return [a.yaw_index.tobytes(), a.roll_index.tobytes(), np.float64(a.c1).tobytes(), a.yaw_unstable,
            a.roll_unstable, np.float64(a.yaw_index_max).tobytes(), np.float64(a.roll_index_max).tobytes()]


def test_the_decision_layers_indices_give_the_python_bits():
    """`decision.assess_held` on random predicted trajectories (some beyond the criteria, some with
    a NaN): YI and RI at every sample, their maxima and the two flags, bit for bit."""
    from controller import decision

    stab = DEFAULT.stability
    rng = random.Random(5)
    unstable = [0, 0]
    for _ in range(5000):
        n = rng.choice([2, 11, 51])
        k = rng.choice([0.05, 0.2, 1.0])  # inside both criteria mostly, about them, beyond them
        held = np.array([[rng.gauss(0.0, 0.04 * k), rng.gauss(0.0, 0.5), rng.gauss(0.0, 0.3 * k), rng.gauss(0.0, 0.08 * k)]
                         for _ in range(n)])
        if rng.random() < 0.05:
            held[rng.randrange(n), rng.randrange(4)] = np.nan
        args = (held, rng.gauss(0.0, 0.3 * k), 1.0 / rng.choice([0.001, 0.002]), rng.uniform(0.2, 1.2), stab)
        fast = decision.assess_held(*args)
        slow = python_path(decision, decision.assess_held, *args)
        assert assessment_bits(fast) == assessment_bits(slow), args
        unstable[0] += fast.yaw_unstable
        unstable[1] += fast.roll_unstable
    assert min(unstable) > 500 and max(unstable) < 4500  # both ways of both criteria
    # what does not fit the kernel: the Python statements (a float32 trajectory, a short one)
    held = np.zeros((3, 4), dtype=np.float32)
    assert assessment_bits(decision.assess_held(held, 0.1, 1000.0, 0.8, stab)) == assessment_bits(
        python_path(decision, decision.assess_held, held, 0.1, 1000.0, 0.8, stab))
    assert KERNELS.horizon_indices(np.zeros((1, 4)), 1.0, 0.0, 1.0, 1.0, 1.0, np.empty(0), np.empty(1)) is None


def allocation_bits(a) -> list:
    return [np.array(a.fx).tobytes(), np.float64(a.fx_total).tobytes(), np.float64(a.mz).tobytes(),
            np.float64(a.residual_fx).tobytes(), np.float64(a.residual_mz).tobytes(), a.limited]


def test_the_allocation_gives_the_python_bits():
    """`allocator.allocate` on random demands, loads and limits (within reach and beyond it, a
    wheel unavailable or unloaded, both priorities): the four forces, the achieved force and
    moment, the residuals and the flag, bit for bit; what it leaves to Python."""
    from controller import allocator

    rng = random.Random(6)
    limited = 0
    for _ in range(20000):
        fz = tuple(rng.choice([rng.uniform(500.0, 9000.0), 0.0, rng.randrange(0, 9000)]) for _ in range(4))
        limits = tuple(rng.choice([rng.uniform(0.0, 6000.0), 0.0, 3000.0]) for _ in range(4))
        args = (rng.uniform(-9000.0, 9000.0), rng.choice([rng.uniform(-8000.0, 8000.0), 0.0]),
                rng.uniform(-0.5, 0.5), fz, rng.uniform(0.2, 1.2), limits, 1.6)
        priority = rng.choice(["yaw", "force"])
        fast = allocator.allocate(*args, priority)
        assert allocation_bits(fast) == allocation_bits(python_path(allocator, allocator.allocate, *args, priority))
        limited += fast.limited
    assert 2000 < limited < 18000
    ok = (1000.0, 200.0, 0.1, (4000.0,) * 4, 0.8, (3000.0,) * 4, 1.6)
    with pytest.raises(ZeroDivisionError):  # bs = 0: Python's error
        allocator.allocate(*ok[:6], 0.0)
    with pytest.raises(ValueError):
        allocator.allocate(*ok, "none")
    for args in ((*ok[:3], [4000.0] * 4, *ok[4:]), (*ok[:2], np.float64(0.1), *ok[3:]), (*ok[:2], float("nan"), *ok[3:]),
                 (*ok[:5], (3000.0, 3000.0, 3000, 3000.0), 1.6)):
        assert allocation_bits(allocator.allocate(*args)) == allocation_bits(
            python_path(allocator, allocator.allocate, *args))
    with pytest.raises(OverflowError):  # a load no double holds: Python's error
        allocator.allocate(*ok[:3], (4000, 4000, 2**1100, 4000), *ok[4:])
    assert KERNELS.allocate(*ok, "yaw") is None


def test_the_force_limits_and_the_measured_derivative_give_the_python_bits():
    """`allocator.wheel_force_limits` (loads as decoded, ints, or floats; wheels unavailable,
    unloaded, past the peak speed, at standstill) and `model.with_measured_offset` on random
    inputs: the same bits; what they leave to Python."""
    from controller import allocator

    motor, rw, v = DEFAULT.motor, DEFAULT.vehicle.rw, DEFAULT.vehicle
    rng = random.Random(8)
    for _ in range(20000):
        fz = tuple(rng.choice([rng.uniform(-100.0, 9000.0), rng.randrange(0, 9000), 0.0]) for _ in range(4))
        ws = tuple(rng.choice([rng.uniform(-150.0, 150.0), 0.0, 1e-10, motor.peak_speed]) for _ in range(4))
        available = rng.choice([None, tuple(rng.random() < 0.8 for _ in range(4))])
        args = (fz, rng.uniform(0.1, 1.2), ws, motor, rw, available)
        fast = allocator.wheel_force_limits(*args)
        assert np.array(fast).tobytes() == np.array(
            python_path(allocator, allocator.wheel_force_limits, *args)).tobytes(), args
        x = np.array([rng.choice([rng.uniform(0.5, 40.0), -3.0]), *(rng.gauss(0.0, 0.2) for _ in range(4))])
        f = np.array([rng.gauss(0.0, 3.0) for _ in range(5)])
        ay, ax = rng.gauss(0.0, 5.0), rng.gauss(0.0, 2.0)
        assert cm.with_measured_offset(x, f, ay, ax, v).tobytes() == python_path(
            cm, cm.with_measured_offset, x, f, ay, ax, v).tobytes()
    for args in (([4000.0] * 4, 0.8, (50.0,) * 4, motor, rw, None), ((4000.0,) * 4, 1, (50.0,) * 4, motor, rw, None),
                 ((4000.0,) * 4, 0.8, (50.0,) * 4, motor, rw, (1, 1, 1, 1))):
        assert np.array(allocator.wheel_force_limits(*args)).tobytes() == np.array(
            python_path(allocator, allocator.wheel_force_limits, *args)).tobytes()
    with pytest.raises(ZeroDivisionError):  # a zero speed: Python's error
        cm.with_measured_offset(np.zeros(5), np.zeros(5), 1.0, 0.0, v)
    x = np.array([20.0, 0.0, 0.1, 0.0, 0.0])
    assert cm.with_measured_offset(x, np.zeros(5), 1, 0.0, v).tobytes() == python_path(
        cm, cm.with_measured_offset, x, np.zeros(5), 1, 0.0, v).tobytes()  # an int: the Python statements


def twin_qps(trajectory):
    """Two controllers' condensed QPs after the same steps, the second on the Python statements."""
    pair = []
    for pure in (False, True):
        ctl = make_controller(DEFAULT, ControllerConfig(kind="yric"))
        if pure:
            ctl.qp._kernels = None
        for st in trajectory[:600]:
            ctl.step(st)
        pair.append(ctl)
    assert pair[0].qp._kernels is not None
    return pair


def qp_vector_bits(qp) -> list:
    return [a.tobytes() for a in (qp.l, qp.u, qp.q, qp._err, qp._l_c, qp._u_c)]


def test_the_qps_bounds_and_vectors_give_the_python_bits(trajectory):
    """`_QPBase.input_bounds` (limits, the previous move within them, the first move's window,
    zero limits where numpy's choice between -0.0 and 0.0 is handed back) and `CondensedQP.solve`'s
    errors, LTR bounds, gradient and clipped bounds on random inputs: the same bits in every
    vector the solver is given, and the same solution."""
    fast, slow = twin_qps(trajectory)
    assert qp_vector_bits(fast.qp) == qp_vector_bits(slow.qp)
    rng = random.Random(7)
    for _ in range(400):
        limits = tuple(rng.choice([rng.uniform(100.0, 6000.0), 0.0, 2500.0]) for _ in range(4))
        u_prev = np.array([rng.choice([rng.uniform(-7000.0, 7000.0), 2500.0, -2500.0, 0.0, np.nan])
                           for _ in range(4)])
        r0, du_max = rng.uniform(0.0, 900.0), rng.uniform(0.0, 2000.0)
        a = fast.qp.input_bounds(limits, u_prev, r0, du_max)
        b = slow.qp.input_bounds(limits, u_prev, r0, du_max)
        assert [x.tobytes() for x in a] == [x.tobytes() for x in b], (limits, u_prev)
        free = fast._pred.free(np.array([rng.gauss(0.0, s) for s in (0.5, 0.02, 0.1, 0.05, 0.02)]))
        u_ref = np.array([rng.uniform(-3000.0, 3000.0) for _ in range(4)])
        args = (fast._pred, None, free, rng.gauss(0.0, 0.3), u_ref, rng.choice([0.6, 0.8, np.inf]))
        ra = fast.qp.solve(*args)
        rb = slow.qp.solve(slow._pred, *args[1:])
        assert qp_vector_bits(fast.qp) == qp_vector_bits(slow.qp)
        assert (ra.u0.tobytes(), ra.status, ra.iterations, ra.ltr_pred.tobytes()) == (
            rb.u0.tobytes(), rb.status, rb.iterations, rb.ltr_pred.tobytes())
    kernels = fast.qp._kernels
    lo0 = np.empty(4)
    assert kernels.input_bounds((1.0, 1.0, 1.0, 1), np.zeros(4), 1.0, 1.0, 1e-3, fast.qp.l, fast.qp.u, 0, 40, 76,
                                lo0, np.empty(4), np.empty(4)) is False  # an int limit
    assert kernels.input_bounds((1.0,) * 4, np.zeros(4), 1.0, 1.0, 1e-3, fast.qp.l, fast.qp.u, 0, 40, 10 ** 6,
                                lo0, np.empty(4), np.empty(4)) is False  # rows beyond the bounds
    assert kernels.qp_errors(free, 1.0, 1.0, 0.0, np.array([10 ** 6]), 0.6, fast.qp._err, fast.qp.l, fast.qp.u,
                             fast.qp._r_hi, fast.qp._r_hi + 1) is False  # a sample out of range
    assert kernels.qp_gradient(fast.qp.q[:-1], fast.qp.move_weight, np.zeros(4), 0.0, fast.qp.q[:-1]) is False


CONFIGS = {
    "yric 5 ms (the default)": {},
    "yric 1 ms, refresh 5 (hil perf --controller-only)": {"period": 0.001, "mpc_dt": 0.001, "np": 50, "nc": 10,
                                                            "refresh_every": 5},
    "yric 2 ms, refresh 2 (hil run)": {"period": 0.002, "refresh_every": 2},
    "dyc (yaw weights: two Gram terms)": {"kind": "dyc"},
    "yric, the null-space weight": {"w_fx_null": 1e-4},
    "yric, loads LTR output": {"ltr_output": "loads"},
}


@pytest.fixture(scope="module")
def trajectory():
    from sim_ecu.reduced_plant import synthetic_trajectory

    return synthetic_trajectory(2400)


@pytest.mark.parametrize("name", CONFIGS)
def test_whole_controller_runs_are_the_same_with_and_without_it(name, trajectory, monkeypatch):
    """Every output of the controller over a synthetic manoeuvre, compiled or YRIC_PURE_PYTHON=1:
    torques, the MPC's forces, the predicted LTR, the mode (refreshes every few steps)."""
    kw = {"kind": "yric", **CONFIGS[name]}

    def run(pure: bool):
        if pure:
            monkeypatch.setenv("YRIC_PURE_PYTHON", "1")
        else:
            monkeypatch.delenv("YRIC_PURE_PYTHON", raising=False)
        ctl = make_controller(DEFAULT, ControllerConfig(**kw))
        assert (ctl._kernels is None) is pure and (ctl._pred._kernels is None) is pure and (ctl.qp._kernels is None) is pure
        outs = [ctl.step(st) for st in trajectory]
        return ([(o.torque, o.diagnostics.get("fx_mpc"), o.ltr_pred, o.mode) for o in outs],
                ctl.stats.refreshes, ctl.stats.qp_solves)

    compiled, refreshes, solves = run(False)
    python, _, _ = run(True)
    assert refreshes > 100 and solves > 500  # the relinearisation and the QP ran
    assert compiled == python
