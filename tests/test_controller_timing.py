"""One resolution of periods (controller.timing) and the loop-delay compensation (controller.delay).

Held against independent things: the plant's own motor model (sim_ecu.inverter, written apart
from the controller's), the analytic step response of eq. 12, and the truth of a lockstep closed
loop (the compensated state must be nearer the state the next command really acts on than the
stale measurement is).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from controller.delay import DelayCompensator, equivalent_dead_time, motor_zoh
from controller.params import DEFAULT
from controller.timing import PeriodError, resolve_periods
from sim_ecu.inverter import motor_response_coefficients, motor_step_response

PERIODS_MS = (1, 2, 5, 10, 20)


@pytest.mark.parametrize("ms", PERIODS_MS)
def test_horizon_kept_as_50_ms_and_moves_fit(ms):
    # a 1 ms command cycle (the CAN FD protocol's): every period here is a whole multiple of it
    p = resolve_periods(0.001, ms / 1e3, tick_s=ms / 1e3)
    assert p.horizon_s == pytest.approx(0.050) and p.np == 50
    assert p.hold == ms
    assert p.nc == min(10, math.ceil(50 / ms))
    assert (p.nc - 1) * p.hold < p.np <= p.nc * p.hold or p.nc == 10
    assert p.refresh_s <= max(0.005, ms / 1e3) + 1e-12  # at least every 5 ms, or every step
    # eq. 12's steepest slope (from the plant's own analytic step response) times the period
    ts = np.linspace(0.0, 0.01, 20001)
    slope = np.max(np.diff([motor_step_response(t, DEFAULT.motor.xi) for t in ts]) / np.diff(ts))
    rate = slope * DEFAULT.motor.peak_torque / DEFAULT.vehicle.rw
    assert p.force_rate_per_period_n == pytest.approx(rate * ms / 1e3, rel=1e-3)
    cfg = p.controller_config("yric")
    assert (cfg.np, cfg.nc, cfg.hold, cfg.refresh_every) == (p.np, p.nc, p.hold, p.refresh_every)
    assert p.input_weight_per_move == pytest.approx(ms / 2.0)


def test_paper_structure_at_1_ms():
    p = resolve_periods(0.001)
    assert (p.mpc_sample_s, p.np, p.nc, p.hold, p.refresh_every) == (0.001, 50, 10, 1, 5)
    assert p.notes == ()


@pytest.mark.parametrize("args, kw, words", [
    ((0.0005, 0.0025), {}, "not a whole number of MPC samples"),
    ((0.002, 0.06), {}, "longer than the MPC horizon"),
    ((0.001, 0.005), {"tick_s": 0.002}, "not a whole number of ticks"),
    # the wheel commands keep their cycle: a controller period must be a whole multiple of it
    ((0.002, 0.001), {"tick_s": 0.001}, "shorter than profile's 2 ms command cycle"),
    ((0.002, 0.005), {"tick_s": 0.001}, "not a whole multiple of profile's 2 ms command cycle"),
    ((0.004, 0.010), {"tick_s": 0.002}, "not a whole multiple"),
    ((0.002, None, 0.001, 0.0505), {}, "horizon"),
    ((-0.002,), {}, "positive"),
    ((float("nan"),), {}, "positive"),
    ((0.002,), {"mode": "fast"}, "lockstep or realtime"),
])
def test_inconsistent_requests_are_one_line_errors(args, kw, words):
    with pytest.raises(PeriodError) as e:
        resolve_periods(*args, **kw)
    assert words in str(e.value) and "\n" not in str(e.value)


def test_a_controller_period_longer_than_the_command_cycle_is_said():
    """A 10 ms controller on a 2 ms command cycle: allowed (each command held and sent 5 times),
    said in a note. (Before, a 2 ms controller on a 10 ms profile was allowed too and flooded the
    inverters at 2 ms: now refused, test_inconsistent_requests_are_one_line_errors.)"""
    p = resolve_periods(0.002, 0.010, tick_s=0.002, command_source="profile yric")
    assert p.controller_period_s == 0.010 and p.command_period_s == 0.002
    assert any("keep the profile yric's 2 ms cycle, each command held and sent 5 times" in n for n in p.notes)
    assert any(ln.startswith("note: ") for ln in p.summary_lines())
    assert not any("held and sent" in n for n in resolve_periods(0.010, None, tick_s=0.002).notes)
    with pytest.raises(PeriodError, match="shorter than profile hx400-slow's 10 ms command cycle"):
        resolve_periods(0.010, 0.002, tick_s=0.002, command_source="profile hx400-slow")


def test_motor_discretisation_matches_the_plant():
    for dt in (0.0005, 0.001, 0.002, 0.01):
        phi, gamma = motor_zoh(DEFAULT.motor.xi, dt)
        c = motor_response_coefficients(DEFAULT.motor.xi, dt)
        np.testing.assert_allclose([phi[0, 0], phi[0, 1], phi[1, 0], phi[1, 1], gamma[0], gamma[1]], c,
                                   rtol=1e-12, atol=1e-12)


def test_equivalent_dead_time():
    xi = DEFAULT.motor.xi
    # a hold much shorter than the motor: the motor's first moment 2 xi plus half a hold
    assert equivalent_dead_time(xi, 1e-5) == pytest.approx(2 * xi + 0.5e-5, rel=1e-3)
    # a hold much longer: the motor has settled by the first sample, one hold
    assert equivalent_dead_time(xi, 0.02) == pytest.approx(0.02, rel=1e-3)


class _Pred:
    """A linear model with Ad = I and no free motion: z just integrates Bd F."""

    def __init__(self, bd):
        self.ad = np.eye(5)
        self.bd = bd
        self.w = np.zeros(5)


def test_forces_in_flight_follow_the_lockstep_chain():
    """The compensator's forces against the plant's motor (sim_ecu.inverter.InverterModel)
    stepped as the lockstep loop does: the command becomes the reference one tick after it is
    sent, the inverter integrates a tick, the vehicle holds that torque for the next tick."""
    from sim_ecu.inverter import InverterConfig, InverterMode, InverterModel

    tick, T, rw = 0.005, 0.001, DEFAULT.vehicle.rw
    comp = DelayCompensator(T, sensor=tick, command=tick, hold=tick, xi=DEFAULT.motor.xi)
    inv = InverterModel(DEFAULT.motor, InverterConfig(command_period=tick))
    inv.on_command(0.0, 0.0, InverterMode.OFF, True)
    inv.on_command(0.0, 0.0, InverterMode.ENABLE, True)
    rng = np.random.default_rng(1)
    cmds = {k: rng.uniform(-400, 400) for k in range(40)}  # N*m, wheel FL; sent at step k
    applied = {}  # force on the vehicle over [t_j, t_j+1)
    torque_fb = 0.0
    for j in range(40):
        applied[j] = torque_fb / rw
        if j >= 1:
            inv.on_command(j * tick, cmds[j - 1], InverterMode.ENABLE, True)
        torque_fb = inv.step(tick, j * tick, 10.0)
    checked = 0
    for n in range(30):  # as the controller: at step n commands 0..n-1 are out; then it sends n
        count, forces = comp.window(n * tick)
        assert count == 5 + 5 + 5  # sensor + command + (motor, then held 5 ms: 4.9 ms -> 5 samples)
        k_meas = (n - 1) * 5  # samples
        for i in range(count):
            j = (k_meas + i) // 5
            if 0 <= j < 40 and j <= n + 1:  # forces of commands already sent
                assert forces[i, 0] == pytest.approx(applied[j], abs=1e-6), (n, i)
                checked += 1
        comp.sent(n * tick, [cmds[n] / rw, 0, 0, 0])
    assert checked > 300


@pytest.mark.parametrize("ms", (2, 10))
def test_compensated_state_is_nearer_the_truth(ms, monkeypatch):
    """Lockstep double lane change: the state the compensation predicts for the moment the next
    command acts, against the recorded truth then, beside the measured (stale) state."""
    import controller.controller as cc
    from hil.loop.runner import RunConfig, run

    log = []
    step = cc.Controller.step

    def logged(self, state, sensor_age=None):
        out = step(self, state, sensor_age)
        d = out.diagnostics
        if "x_compensated" in d:
            x = np.array([state.vx, state.beta, state.yaw_rate, state.phi_dot, state.phi])
            log.append((state.t, d["delay_samples"], x, np.array(d["x_compensated"])))
        return out

    monkeypatch.setattr(cc.Controller, "step", logged)
    tick = min(ms, 2) / 1e3  # the DBC's 2 ms frames keep their cycle (a 10 ms tick is refused)
    # truth-fed: the compensation is judged against the plant's truth, not an estimate's error
    res = run(RunConfig(tick=tick, controller_period=ms / 1e3, duration=5.0, state="truth"))
    rec = res.record
    truth = np.column_stack([rec["vx"], rec["beta"], rec["yaw_rate"], rec["phi_dot"], rec["phi"]])
    e_meas, e_comp = [], []
    for t, n, x_meas, x_comp in log:
        t_acts = t - tick + n * 1e-3  # the sensor frame is one tick old
        if t_acts > rec.t[-1]:
            continue
        tr = np.array([np.interp(t_acts, rec.t, truth[:, i]) for i in range(5)])
        e_meas.append(x_meas - tr)
        e_comp.append(x_comp - tr)
    assert len(e_comp) > 100
    rms_meas = np.sqrt(np.mean(np.square(e_meas), axis=0))
    rms_comp = np.sqrt(np.mean(np.square(e_comp), axis=0))
    # beta, yaw rate, roll angle: at least twice nearer (measured 4-18x). Roll rate: 1.8x at 10 ms,
    # 3.9x at 2 ms (its derivative, eq. 4 with the measured ay, is the least certain); asked 1.4x.
    ratio = rms_comp / rms_meas
    assert np.all(ratio[[1, 2, 4]] < 0.5) and ratio[3] < 0.7, (rms_meas, rms_comp)


def _plan_lines(out: str, prefix: str) -> list[str]:
    keys = ("periods:", "MPC:", "input rate:", "note:")
    return [ln[len(prefix):] for ln in out.splitlines() if ln.startswith(prefix) and ln[len(prefix):].startswith(keys)]


def test_bench_and_run_print_the_same_periods_and_horizon(tmp_path, capsys, monkeypatch):
    """A 10 ms inverter profile: `hil bench` (dry run, simulated inverters on a virtual bus) and
    `hil run` resolve and print the same periods, horizon, moves and rate bound."""
    import uuid

    from hil.cli import main
    from simclock import use_sim_clock
    from test_bench import slow_hx400

    use_sim_clock(monkeypatch)  # the bench dry run on a simulated clock: completes at any load

    prof = slow_hx400(tmp_path)
    ch = f"periods-{uuid.uuid4().hex[:6]}"
    rc = main(["bench", "--profile", prof, "--bus", f"virtual:{ch}", "--dry-run", "--controller", "yric",
               "--duration", "0.2", "--no-log", "--max-missed", "500", "--max-gap", "500"])
    bench_out = capsys.readouterr().out
    assert rc == 0, bench_out
    rc = main(["run", "--profile", prof, "--duration", "0.2", "--json", str(tmp_path / "run.json")])
    run_out = capsys.readouterr().out
    assert rc == 0, run_out
    bench, run = _plan_lines(bench_out, "bench: "), _plan_lines(run_out, "  ")
    assert len(bench) >= 3 and bench == run, (bench, run)
    assert "controller 10 ms" in bench[0] and "Nc 5 moves held 10 samples" in bench[1]
    import json

    periods = json.loads((tmp_path / "run.json").read_text())["periods"]
    assert (periods["controller_period_s"], periods["np"], periods["nc"], periods["hold"]) == (0.01, 50, 5, 10)
