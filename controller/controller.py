"""The YRIC controller (Section 3, Figure 5) and the baselines of Section 4 (DYC, no control).

One `step(state)` per controller period:

1. Validate the input (any non-finite field -> counted fallback, see below).
2. Wheel force limits (Section 3.6 / Table 2) and the no-control allocation u_ref of the driver's
   demand (allocator with dM_tar = 0).
3. Every `refresh_every` steps (and after a fallback) linearise the model of eq. 17 at the
   current state and the applied input, discretise with T = `mpc_dt` (eq. 20) and rebuild the
   prediction matrices (`controller.mpc.Prediction`).
4. Decision layer (Section 3.4): predict beta, beta_dot, phi, phi_dot over the horizon with the
   applied input held, evaluate YI and RI at every predicted point, pick the Table 4 mode. At
   the current point beta_dot is the measured one (Section 4 takes it as known; here from ay,
   ax: `stability.sideslip_rate`), at the predicted points the forward difference of the
   predicted beta. (With eq. 19's linear tyres the predicted beta_dot of a saturated car is far
   too stabilising: without the measured current point the yaw criterion never fired on the
   `hil perf` trajectory, even at 7 deg of sideslip.)
5. Upper MPC (Section 3.5) unless the mode is "no control": weights of the mode (P is updated
   only when the mode or the model changes; W_LTR = |LTR - 0.6|/0.2 with the LTR of eq. 11 at
   that moment, or at every step with `ltr_weight_update = "step"`), omega_d of eq. 16, solve, dM_tar from the first optimal move (Section 3.6).
   In "no control" mode the QP is not solved: its solution would be u_ref (dM_tar = 0) unless the
   soft LTR bound were violated, which the rhombus criterion (RI >= 1 at far lower roll) flags
   first.
6. Lower allocator (Section 3.6) with the driver's demand Fd and dM_tar; torque = Fx * rw.

Period and sample. The MPC samples at T = `mpc_dt` (the paper's 1 ms) whatever the controller
period. A command is held for one period, so the prediction holds each of the Nc moves for
hold = round(period / T) samples (exactly the paper's structure when period = T). The input-rate
bound is a force slew rate (N/s): between two moves of the prediction |du| <= rate * hold * T,
and the first move differs from the previous first move by at most rate * period. The periods,
horizon, moves, refresh and the per-move input weight of a run come from
`controller.timing.resolve_periods` (see docs/controller-timing.md).

Delay compensation (optional, `delay_compensation`; on in `hil run`): before the decision layer
and the MPC the measured state is predicted forward over the loop's latency with the commands
already sent (`controller.delay`).

Fallback. A solver failure (any status other than solved / solved inaccurate / iteration limit
with a finite result), a non-finite solution, a non-finite input or a friction coefficient
outside (0, 2] (status NAN_INPUT, reason "invalid_input") never produces an invalid output: dM_tar decays from its last good value with time constant `fallback_tau` (so the output
goes from the previous allocation to the no-control split), allocated with the current demand and
limits. If the demand itself (Fd, Fz, mu, wheel speeds, delta_f) is not finite, the previous wheel
forces decay towards zero with the same time constant. Every fallback is counted by reason and
flagged in the output.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, fields, replace

import numpy as np

from controller.allocator import allocate, equal_split, wheel_force_limits, yaw_moment
from controller.compiled import controller_kernels
from controller.decision import LTR_WEIGHT_FORMULAS, assess_held, mode_weights
from controller.delay import DelayCompensator
from controller.decision import select_mode as _select_mode
from controller.model import LTR_OUTPUTS, discretize, ltr_from_load_transfer, ltr_output_row, with_measured_offset
from controller.mpc import Blocking, CondensedQP, Prediction, QPSettings, SparseQP
from controller.params import Params
from controller.reference import yaw_rate_reference
from controller.stability import ltr_estimate, roll_index, sideslip_rate, yaw_index
from controller.types import ControlOutput, Mode, SolverStatus, VehicleState

KINDS = ("yric", "dyc", "off")
_max = np.maximum.reduce  # = ndarray.max() of a 1-D array (what it calls), without its Python layer
_STATUS = {"solved": SolverStatus.OK, "inaccurate": SolverStatus.INACCURATE, "max_iter": SolverStatus.MAX_ITER}


# Named controllers beyond the three kinds (`hil run --controller NAME`): kind plus settings.
PRESETS = {
    "yric": {"kind": "yric"},
    "dyc": {"kind": "dyc"},  # the paper's reading (dyc_reading "paper")
    "dyc-gated": {"kind": "dyc", "dyc_reading": "gated"},  # the earlier reading
    # not the paper's: Roll mode keeps the yaw weights (docs/controller.md, the roll-causes study)
    "yric-roll-yaw": {"kind": "yric", "roll_mode_yaw_weights": True},
    "off": {"kind": "off"},
}
# Settings the period plan owns (`controller.timing.resolve_periods`): not options.
_PLAN_FIELDS = ("kind", "period", "mpc_dt", "np", "nc", "solver", "delay_compensation", "sensor_delay",
                "command_delay", "status_hold")


# Largest cost weight a config takes: 1e12 is ten orders above every weight of the paper and of
# our variants, and keeps the QP's Hessian (weights x (180/pi)^2 x the prediction's squares)
# finite, where 1e300 made OSQP's set-up fail in the middle of a run.
MAX_WEIGHT = 1e12


def parse_controller_options(options) -> dict:
    """KEY=VALUE strings (`hil run --controller-option`) to `ControllerConfig` overrides, each value
    converted to the type of the field's default (None: a number or "none"). ValueError, one
    line, for an unknown key, a setting the period plan owns or a value of the wrong type; the
    values themselves are checked by `ControllerConfig`."""
    fields = ControllerConfig.__dataclass_fields__
    out = {}
    for item in options:
        key, sep, text = str(item).partition("=")
        key, text = key.strip(), text.strip()
        if not sep or not key:
            raise ValueError(f"controller option {item!r}: expected KEY=VALUE")
        if key in _PLAN_FIELDS:
            raise ValueError(f"controller option {key}: set by the period plan (use --controller-period, "
                             f"--mpc-dt, --horizon, --delay-compensation)")
        if key not in fields:
            known = ", ".join(k for k in fields if k not in _PLAN_FIELDS)
            raise ValueError(f"controller option {key!r} is unknown (one of {known})")
        default = fields[key].default
        try:
            if isinstance(default, bool):
                if text.lower() not in ("true", "false", "on", "off", "1", "0"):
                    raise ValueError
                value = text.lower() in ("true", "on", "1")
            elif isinstance(default, int):
                value = int(text)
            elif isinstance(default, float) or default is None:
                value = None if text.lower() == "none" else float(text)
            else:
                value = text
        except ValueError:
            raise ValueError(f"controller option {key}={text!r}: not a valid "
                             f"{type(default).__name__ if default is not None else 'number'}") from None
        out[key] = value
    return out


def motor_force_rate_limit(params: Params) -> float:
    """Fastest wheel-force slew the motor of eq. 12 can follow, N/s.

    G(s) = 1/(2 xi^2 s^2 + 2 xi s + 1) has omega_n = 1/(sqrt(2) xi), damping 1/sqrt(2); the
    steepest slope of its step response is omega_n exp(-pi/4) per unit step. For a full step of
    peak torque that is peak_torque/rw * omega_n * exp(-pi/4) (6.4e5 N/s, 645 N per 1 ms)."""
    omega_n = 1.0 / (math.sqrt(2.0) * params.motor.xi)
    return params.motor.peak_torque / params.vehicle.rw * omega_n * math.exp(-math.pi / 4.0)


@dataclass(frozen=True)
class ControllerConfig:
    """Validated controller settings. Defaults: the paper's configuration (Sections 3.4-3.5, 4)."""

    kind: str = "yric"  # "yric" | "dyc" (roll weights zero) | "off" (equal split, no yaw moment)
    # How the DYC baseline applies the yaw weights (Section 4: "the same MPC framework as YRIC, but
    # the roll-related weight coefficients ... set to zero, while the two yaw-related weight
    # coefficients remain consistent with those of YRIC"). "paper": [W_beta, W_omega, 0, W_Fx] at
    # every step, a yaw-rate tracking DYC that acts in every cell, as the paper's Tables 5-7 show
    # it acting (dlc case 1: RMS sideslip 0.22 -> 0.07 deg). "gated": through YRIC's decision
    # layer with W_LTR = 0 (Table 4 rows with W_LTR zeroed), so it acts only when the yaw criterion
    # fires (the earlier reading; docs/controller.md).
    dyc_reading: str = "paper"
    # The MPC's LTR output row C_b (controller.model.ltr_output_row): "paper" (eq. 11's roll term,
    # Section 3.5.1) or "loads" (the whole load transfer, with the roll-axis and unsprung terms the
    # plant has; not in the paper). Also the LTR in W_LTR (eq. 11 for "paper").
    ltr_output: str = "paper"
    ltr_weight_formula: str = "paper"  # W_LTR: "paper" |LTR - 0.6|/0.2, "rising" |LTR|/0.2 (decision.ltr_weight)
    # A factor on W_LTR in the QP (not in the paper, 1 = the paper's weight): the paper gives the
    # LTR term no units, so its size against the yaw terms is a reading (as `ltr_units`); the
    # trade-off study (benchmarks/paper_tradeoff.py) scales it x0.25..x16.
    ltr_weight_scale: float = 1.0
    # When W_LTR = ||LTR| - 0.6|/0.2 is taken from the current LTR. "rebuild": when the cost is
    # rebuilt (a mode change or a model refresh, every `refresh_every` steps); "step": at every
    # controller step, as Section 3.4's decision layer gives the weights at every sample (the
    # cost is then rebuilt whenever W_LTR changes). docs/controller.md measures both.
    ltr_weight_update: str = "rebuild"
    # Units in which the LTR enters the cost under W_LTR (eq. 23). The paper does not say (as for
    # the angles, `weight_units`): "percent" (0..100, like the degrees of the yaw terms) or
    # "fraction" (as in its tables, 0..1: the term 1e4 times smaller, swamped by W_Fx per N^2).
    # W_LTR itself (Section 3.4's formula) is the same in both.
    ltr_units: str = "percent"
    # Table 4's Roll mode is [0, 0, W_LTR, W_Fx]: the yaw weights off. True (not in the paper): Roll
    # mode keeps W_beta, W_omega (= the Yaw-Roll weights), so YRIC never tracks the yaw rate less
    # than the paper's DYC does.
    roll_mode_yaw_weights: bool = False
    # Not in the paper: the yaw weights in every mode (no control -> Yaw's, Roll -> Yaw-Roll's), so
    # YRIC is the paper's DYC plus the roll term wherever the decision layer adds it; the
    # reported mode stays the decided one. Isolates what the roll term costs in yaw tracking from
    # what Table 4's gating of the yaw weights costs (benchmarks/paper_tradeoff.py).
    yaw_weights_every_mode: bool = False
    period: float = 0.005  # controller call period, s
    mpc_dt: float = 0.001  # the paper's sample T, s
    np: int = 50  # prediction horizon Np, samples
    nc: int = 10  # control horizon Nc, moves
    refresh_every: int = 5  # model refresh every N controller steps
    # Table 4 / Section 3.4 weights.
    w_beta: float = 0.2
    w_yaw_rate: float = 20.0
    # W_Fx, per wheel, on (Fx - Fx_ref) in `force_units`: the paper's 1e-4, read per N^2 (SI).
    w_fx: float = 1e-4
    ltr_weight_center: float = 0.6  # W_LTR = |LTR - 0.6| / 0.2
    ltr_weight_span: float = 0.2
    # Units in which the beta and yaw-rate errors enter the cost with Table 4's weights. The paper
    # does not say; "deg" (deg, deg/s, CarSim's output units and the units of its tables) or "rad".
    weight_units: str = "deg"
    # Units of the wheel forces under W_Fx. The paper gives W_Fx = 1e-4 and no units; we read it
    # per N^2. With the LTR as a fraction under W_LTR that swamps the LTR term (a 3350 N*m yaw
    # moment moves the predicted LTR by only 0.01 over the 50 ms horizon): Roll mode commands about
    # 1 N*m; hence `ltr_units = "percent"` below. The earlier reading, W_Fx = 1e-2 per kN^2
    # (1e-8 per N^2, chosen by trying values) made Roll mode act with the LTR as a fraction, but
    # left the force changes almost free: the controllers that track the yaw rate at every step
    # (the paper's DYC) then command the rate bound back and forth, a limit cycle
    # (docs/controller.md, "Chattering"). The options force_units=kN, w_fx=1e-2 and
    # ltr_units=fraction give it back.
    force_units: str = "N"
    # With W_Fx read per kN^2 the four forces are barely penalised and the QP is ill-conditioned
    # along the force combinations that make no yaw moment (OSQP then needs ~5x the iterations).
    # Those combinations are discarded by the lower allocator (it re-solves the forces from dM_tar
    # and Fd, Section 3.6), so they get W_Fx = 1e-4 read per N^2 (the paper's number in N). This
    # changes dM_tar only through the small sin(delta_f)/cos(delta_f) couplings. Condensed only.
    w_fx_null: float = 1e-4
    # The input term of eq. 23 as a time integral: each move's W_Fx (and W_Fx null) scaled by the
    # time it is held over `w_fx_move_time` (s), so the balance of input and output cost does not
    # change with the period. None: per move, as the paper (every move is one sample there).
    # `controller.timing` sets 2 ms, the period at which W_Fx above was chosen: identical there.
    w_fx_move_time: float | None = None
    fx_rate_max: float | None = None  # N/s; None: the motor's slew limit (motor_force_rate_limit)
    ltr_max: float = 0.8  # soft bound |LTR| <= ltr_max + slack (Section 3.5.2)
    ltr_constraint_every: int = 5  # impose the LTR bound at every 5th predicted sample (and the last)
    ltr_slack_weight: float = 1e5  # quadratic penalty on the slack
    # Linear penalty on the slack (an exact penalty). Default 0: with it the bound s >= 0 is active
    # with multiplier rho_l at every step, and OSQP then needs 100-200 iterations from a cold start
    # instead of about 10 (measured); the quadratic penalty alone already makes violations costly.
    ltr_slack_linear: float = 0.0
    vx_min: float = 2.0  # m/s; below it no MPC (the model has 1/vx), no-control allocation
    allocator_priority: str = "yaw"  # "yaw" (moment first) | "force" (total force first)
    fallback_tau: float = 0.1  # s, decay of the fallback output
    formulation: str = "condensed"  # "condensed" | "sparse" (see controller.mpc)
    # "none": the paper's prediction (eq. 17 with eq. 19's linear tyres). "measured": add the
    # offset between the measured (ay, ax) and the model's derivative at each refresh, held over
    # the horizon (offset-free MPC; not in the paper, see controller.model.measured_offset).
    prediction_correction: str = "none"
    # OSQP settings (iteration-based only: no time limits, so results are reproducible), passed
    # straight to the MPC's QP (`controller.mpc.QPSettings`, validated there).
    solver: QPSettings = field(default_factory=QPSettings)
    # Loop-delay compensation (`controller.delay`, not in the paper): predict the state forward
    # from the measurement over the known latency, s, with the commands already sent and the
    # motor of eq. 12, before the decision layer and the MPC. Off by default here; a run's
    # settings come from `controller.timing.resolve_periods` (`PeriodPlan.controller_config`).
    delay_compensation: bool = False
    sensor_delay: float = 0.0  # age of the measured state when the controller runs
    command_delay: float = 0.0  # command sent -> the inverter's reference
    status_hold: float = 0.0  # the vehicle is driven by the inverters' status frames, held this long

    def __post_init__(self):
        def bad(msg):
            raise ValueError(f"controller config: {msg}")

        if self.kind not in KINDS:
            bad(f"kind must be one of {', '.join(KINDS)}, not {self.kind!r}")
        for name in ("period", "mpc_dt", "fallback_tau", "ltr_max", "ltr_weight_span", "vx_min"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                bad(f"{name} must be a positive number, not {value!r}")
        if not isinstance(self.solver, QPSettings):
            bad(f"solver must be a controller.mpc.QPSettings, not {type(self.solver).__name__}")
        for name in ("np", "nc", "refresh_every", "ltr_constraint_every"):
            value = getattr(self, name)
            if not (isinstance(value, int) and value >= 1):
                bad(f"{name} must be a positive integer, not {value!r}")
        for name in ("w_beta", "w_yaw_rate", "w_fx", "ltr_slack_weight", "ltr_slack_linear"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0):
                bad(f"{name} must be a non-negative number, not {value!r}")
        if self.w_fx <= 0:
            bad("w_fx must be positive (it makes the QP strictly convex)")
        if self.nc > self.np:
            bad(f"nc ({self.nc}) must not exceed np ({self.np})")
        if (self.nc - 1) * self.hold >= self.np:
            bad(f"{self.nc} moves held {self.hold} samples (period/mpc_dt) do not fit np = {self.np}")
        if self.force_units not in ("N", "kN"):
            bad(f"force_units must be 'N' or 'kN', not {self.force_units!r}")
        if self.weight_units not in ("deg", "rad"):
            bad(f"weight_units must be 'deg' or 'rad', not {self.weight_units!r}")
        if self.allocator_priority not in ("yaw", "force"):
            bad(f"allocator_priority must be 'yaw' or 'force', not {self.allocator_priority!r}")
        if self.dyc_reading not in ("paper", "gated"):
            bad(f"dyc_reading must be 'paper' or 'gated', not {self.dyc_reading!r}")
        if self.ltr_output not in LTR_OUTPUTS:
            bad(f"ltr_output must be one of {', '.join(LTR_OUTPUTS)}, not {self.ltr_output!r}")
        if self.ltr_weight_formula not in LTR_WEIGHT_FORMULAS:
            bad(f"ltr_weight_formula must be one of {', '.join(LTR_WEIGHT_FORMULAS)}, not {self.ltr_weight_formula!r}")
        if not (isinstance(self.ltr_weight_scale, (int, float)) and math.isfinite(self.ltr_weight_scale)
                and self.ltr_weight_scale > 0):
            bad(f"ltr_weight_scale must be a positive number, not {self.ltr_weight_scale!r}")
        if self.ltr_weight_update not in ("rebuild", "step"):
            bad(f"ltr_weight_update must be 'rebuild' or 'step', not {self.ltr_weight_update!r}")
        if self.ltr_units not in ("fraction", "percent"):
            bad(f"ltr_units must be 'fraction' or 'percent', not {self.ltr_units!r}")
        if self.prediction_correction not in ("none", "measured"):
            bad(f"prediction_correction must be 'none' or 'measured', not {self.prediction_correction!r}")
        if self.formulation not in ("condensed", "sparse"):
            bad(f"formulation must be 'condensed' or 'sparse', not {self.formulation!r}")
        for name in ("sensor_delay", "command_delay", "status_hold"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0):
                bad(f"{name} must be a non-negative number of seconds, not {value!r}")
        if self.w_fx_move_time is not None and not (math.isfinite(self.w_fx_move_time) and self.w_fx_move_time > 0):
            bad(f"w_fx_move_time must be a positive number of seconds or None, not {self.w_fx_move_time!r}")
        if self.fx_rate_max is not None and not (math.isfinite(self.fx_rate_max) and self.fx_rate_max > 0):
            bad(f"fx_rate_max must be a positive number or None, not {self.fx_rate_max!r}")
        for f in fields(self):  # every number finite: a NaN passes no range test above and fails none
            value = getattr(self, f.name)
            if isinstance(value, float) and not math.isfinite(value):
                bad(f"{f.name} must be a finite number, not {value!r}")
        for name in ("w_beta", "w_yaw_rate", "w_fx", "w_fx_null", "ltr_slack_weight", "ltr_slack_linear",
                     "ltr_weight_scale"):
            if abs(getattr(self, name)) > MAX_WEIGHT:  # the QP's matrices must stay finite for OSQP
                bad(f"{name} must be at most {MAX_WEIGHT:g}, not {getattr(self, name)!r}")

    @property
    def hold(self) -> int:
        """MPC samples per controller period (each move is held this long in the prediction)."""
        return max(1, int(self.period / self.mpc_dt + 0.5))

    @property
    def w_fx_si(self) -> float:
        """W_Fx per N^2 (the QP works in N-consistent units)."""
        return self.w_fx / 1e6 if self.force_units == "kN" else self.w_fx

    @property
    def ltr_scale(self) -> float:
        """The LTR in the cost per unit LTR (`ltr_units`)."""
        return 100.0 if self.ltr_units == "percent" else 1.0

    @property
    def angle_scale(self) -> float:
        return 180.0 / math.pi if self.weight_units == "deg" else 1.0


@dataclass
class ControllerStats:
    steps: int = 0
    qp_solves: int = 0
    refreshes: int = 0
    fallbacks: int = 0
    fallback_reasons: dict = field(default_factory=dict)
    mode_steps: dict = field(default_factory=lambda: {m.name: 0 for m in Mode})


def _finite(state: VehicleState) -> bool:
    """All numeric fields finite (a NaN or inf anywhere makes the sum non-finite)."""
    try:
        total = (
            state.t + state.vx + state.beta + state.yaw_rate + state.phi + state.phi_dot + state.ay
            + state.delta_f + state.mu + state.fx_demand + state.ax + sum(state.fz) + sum(state.wheel_speed)
        )
        return math.isfinite(total) and len(state.fz) == 4 and len(state.wheel_speed) == 4
    except TypeError:  # a missing (None) or non-numeric field
        return False


def _demand_finite(state: VehicleState) -> bool:
    try:
        total = state.fx_demand + state.delta_f + state.mu + sum(state.fz) + sum(state.wheel_speed)
        return math.isfinite(total) and len(state.fz) == 4 and len(state.wheel_speed) == 4
    except TypeError:
        return False


class Controller:
    """YRIC / DYC / no control. Build with `make_controller`."""

    def __init__(self, params: Params, config: ControllerConfig):
        self.params = params
        self.config = config
        v = params.vehicle
        self._bs, self._rw = v.bs, v.rw
        self._rate = config.fx_rate_max if config.fx_rate_max is not None else motor_force_rate_limit(params)
        self._decay = math.exp(-config.period / config.fallback_tau)
        self.stats = ControllerStats()
        # the compiled kernels (controller/_kernels.c) or None, decided once (YRIC_PURE_PYTHON=1 now)
        self._kernels = controller_kernels()
        self._delay = None
        if config.delay_compensation and config.kind != "off":
            self._delay = DelayCompensator(config.mpc_dt, config.sensor_delay, config.command_delay,
                                           config.status_hold or config.mpc_dt, params.motor.xi)
        if config.kind != "off":
            self._blocking = Blocking.uniform(config.np, config.nc, config.hold)
            self._pred = Prediction(self._blocking, config.mpc_dt)
            settings = config.solver
            qp_cls = CondensedQP if config.formulation == "condensed" else SparseQP

            def make_qp():
                qp = qp_cls(self._blocking, ltr_output_row(v, config.ltr_output), settings,
                            config.ltr_constraint_every)
                if config.formulation == "condensed" and config.force_units == "kN":
                    qp.w_null = config.w_fx_null
                qp.set_move_weights(self.move_weights())
                # Representative setup data: straight driving at 20 m/s, static loads, mu 1,
                # the yaw-roll weights (all terms present).
                x0 = np.array([20.0, 0.0, 0.0, 0.0, 0.0])
                ad, bd, f0 = discretize(x0, np.zeros(4), 0.0, v, config.mpc_dt)
                pred = Prediction(self._blocking, config.mpc_dt)
                pred.build(ad, bd, f0, x0, np.zeros(4))
                w = mode_weights(Mode.YAW_ROLL, 0.0, w_beta=config.w_beta, w_yaw_rate=config.w_yaw_rate,
                                 w_fx=config.w_fx_si, ltr_center=config.ltr_weight_center,
                                 ltr_span=config.ltr_weight_span)
                lim = np.array(wheel_force_limits(v.static_fz(), 1.0, (20.0 / v.rw,) * 4, params.motor, v.rw))
                qp.initialize(pred, w, config.angle_scale, config.ltr_slack_weight, config.ltr_slack_linear,
                              -lim, lim, self._rate * config.hold * config.mpc_dt)
                return qp

            self._make_qp = make_qp
        else:
            self._make_qp = lambda: None
        self.qp = None
        self.reset()

    def move_weights(self) -> np.ndarray:
        """Weight of each move's input term (`ControllerConfig.w_fx_move_time`): the samples it
        is held for (the last one: to the end of the horizon at most one period) times T."""
        cfg, b = self.config, self._blocking
        if cfg.w_fx_move_time is None:
            return np.ones(b.nc)
        held = np.minimum(b.hold, b.np_ - b.starts)
        return held * cfg.mpc_dt / cfg.w_fx_move_time

    # ------------------------------------------------------------------ state
    def reset(self) -> None:
        """Back to the state after construction: previous inputs, model, mode and counters
        cleared, and a new solver (OSQP adapts rho as it runs, so keeping the old one would make
        the outputs after a reset differ from those of a new controller)."""
        self._u_applied = np.zeros(4)  # forces sent last step (allocator output), N
        self._u_prev_mpc = np.zeros(4)  # first MPC move of last step, N
        self._dm_last = 0.0
        self._since_refresh = 0
        self._model_valid = False
        self._qp_model_stale = True
        self._cost_key = None
        self._qp_warm = False  # the solver's own warm start (its last solution) is current
        self.stats = ControllerStats()
        self._r_prev = None  # (t, yaw rate) of the last step (delay compensation)
        if self._delay is not None:
            self._delay.reset()
        self.qp = self._make_qp()

    # ------------------------------------------------------------------ step
    def step(self, state: VehicleState, sensor_age: float | None = None) -> ControlOutput:
        """One controller period. `sensor_age`: measured age of the state, s (real time); None: the
        configured `sensor_delay`. Used only by the delay compensation."""
        out = self._step(state, sensor_age)
        if self._delay is not None:
            fx = out.fx
            if math.isfinite(fx[0] + fx[1] + fx[2] + fx[3]) and math.isfinite(state.t):
                self._delay.sent(state.t, fx)
        return out

    def _step(self, state: VehicleState, sensor_age: float | None) -> ControlOutput:
        t0 = time.perf_counter()
        self.stats.steps += 1
        if not _finite(state):
            return self._fallback(state, "nan_input", SolverStatus.NAN_INPUT, t0)
        if not 0.0 < state.mu <= 2.0:  # eq. 14 and the limits need a physical friction coefficient
            return self._fallback(state, "invalid_input", SolverStatus.NAN_INPUT, t0)
        cfg, p = self.config, self.params
        v = p.vehicle
        limits = wheel_force_limits(state.fz, state.mu, state.wheel_speed, p.motor, v.rw, state.wheel_available,
                                    kernels=self._kernels)
        if cfg.kind == "off":
            return self._no_control_output(state, limits, t0)

        ref = allocate(state.fx_demand, 0.0, state.delta_f, state.fz, state.mu, limits, v.bs, cfg.allocator_priority,
                       kernels=self._kernels)
        u_ref = np.array(ref.fx)
        ltr_now = self._ltr_now(state)
        if state.vx < cfg.vx_min:
            self._model_valid = False
            self._qp_warm = False
            self._u_prev_mpc = u_ref
            return self._finish(state, ref, Mode.NO_CONTROL, SolverStatus.NOT_RUN, 0.0, limits, t0,
                                yi=0.0, ri=roll_index(state.phi, state.phi_dot, p.stability),
                                ltr_pred=abs(ltr_now), omega_d=0.0,
                                extra={"reason": "below vx_min", "yaw_index_valid": False})

        x = np.array([state.vx, state.beta, state.yaw_rate, state.phi_dot, state.phi])
        refreshed = False
        if not self._model_valid or self._since_refresh >= cfg.refresh_every:
            ad, bd, f0 = discretize(x, self._u_applied, state.delta_f, v, cfg.mpc_dt, kernels=self._kernels)
            if cfg.prediction_correction == "measured":
                f0 = with_measured_offset(x, f0, state.ay, state.ax, v, kernels=self._kernels)
            self._pred.build(ad, bd, f0, x, self._u_applied)
            self._model_valid, self._since_refresh, self._qp_model_stale = True, 0, True
            self._cost_key = None
            refreshed = True
            self.stats.refreshes += 1
        self._since_refresh += 1
        pred = self._pred
        z0 = x - pred.x0
        if self._delay is not None:
            # The state the next command acts on (controller.delay); the decision layer and the
            # MPC start there. beta_dot at sample 0 stays the measured one.
            z0, n_delay = self._delay.predict(pred, z0, state.t, sensor_age, self._measured_derivative(state, x))
            x_acts = pred.x0 + z0
        else:
            n_delay = 0
            x_acts = x
        free = pred.free(z0)
        held = free + pred.held_input_effect(self._u_applied)

        # Decision layer over the predicted horizon (Section 3.4).
        # beta_dot: measured now (sample 0), from the prediction after (forward differences).
        a = assess_held(held, sideslip_rate(state.vx, state.beta, state.yaw_rate, state.ay, state.ax),
                        1.0 / cfg.mpc_dt, state.mu, p.stability, kernels=self._kernels)
        decided = _select_mode(a.yaw_unstable, a.roll_unstable)
        # The paper's DYC (ControllerConfig.dyc_reading "paper"): the yaw weights at every step.
        mode = Mode.YAW if cfg.kind == "dyc" and cfg.dyc_reading == "paper" else decided
        yaw_always = cfg.yaw_weights_every_mode and cfg.kind == "yric"
        weight_mode = Mode.YAW_ROLL if mode == Mode.ROLL and (cfg.roll_mode_yaw_weights or yaw_always) else mode
        if yaw_always and mode == Mode.NO_CONTROL:
            weight_mode = Mode.YAW
        omega_d = yaw_rate_reference(state.vx, state.delta_f, state.mu, v)
        self.stats.mode_steps[mode.name] += 1
        yi_now, ri_now = float(a.yaw_index[0]), float(a.roll_index[0])
        extra = {"refreshed": refreshed, "yi_max": a.yaw_index_max, "ri_max": a.roll_index_max,
                 "c1": a.c1, "ltr_now": ltr_now, "delay_samples": n_delay, "decided_mode": decided.name,
                 "x_compensated": x_acts}
        if weight_mode == Mode.NO_CONTROL:
            self._u_prev_mpc = u_ref
            self._qp_warm = False
            self._dm_last = 0.0
            ltr_h = held[:, 2] * self.qp.c_ltr[0] + held[:, 3] * self.qp.c_ltr[1]
            return self._finish(state, ref, mode, SolverStatus.NOT_RUN, 0.0, limits, t0, yi=yi_now, ri=ri_now,
                                ltr_pred=float(_max(np.abs(ltr_h))), omega_d=omega_d, extra=extra)

        # Upper MPC (Section 3.5).
        weights = mode_weights(weight_mode, ltr_now, w_beta=cfg.w_beta, w_yaw_rate=cfg.w_yaw_rate, w_fx=cfg.w_fx_si,
                               ltr_center=cfg.ltr_weight_center, ltr_span=cfg.ltr_weight_span,
                               roll_weights=cfg.kind == "yric", ltr_formula=cfg.ltr_weight_formula)
        if self._qp_model_stale:
            self.qp.set_model(pred)
            self._qp_model_stale = False
            self._cost_key = None
        cost_key = mode if cfg.ltr_weight_update == "rebuild" else (mode, weights.w_ltr)
        if self._cost_key != cost_key:
            # the QP's W_LTR on the LTR in `ltr_units`, times `ltr_weight_scale` (the weights
            # reported stay Table 4's)
            qp_scale = cfg.ltr_scale ** 2 * cfg.ltr_weight_scale
            qp_weights = weights if qp_scale == 1.0 else replace(weights, w_ltr=weights.w_ltr * qp_scale)
            self.qp.set_cost(qp_weights, cfg.angle_scale, cfg.ltr_slack_weight, cfg.ltr_slack_linear)
            self._cost_key = cost_key
            self._weights = weights
        lo0, hi0, prev = self.qp.input_bounds(limits, self._u_prev_mpc, self._rate * cfg.period,
                                              self._rate * cfg.hold * cfg.mpc_dt)
        if not self._qp_warm:
            self.qp.warm_start_moves(prev)
        res = self.qp.solve(pred, z0, free, omega_d, u_ref, cfg.ltr_max)
        self._qp_warm = res.ok
        self.stats.qp_solves += 1
        if not res.ok:
            return self._fallback(state, res.status, SolverStatus.FAILED, t0, limits=limits)
        u0 = np.minimum(np.maximum(res.u0, lo0), hi0)
        dm = float(yaw_moment(u0, state.delta_f, v.bs))
        alloc = allocate(state.fx_demand, dm, state.delta_f, state.fz, state.mu, limits, v.bs, cfg.allocator_priority,
                         kernels=self._kernels)
        self._u_prev_mpc = u0
        self._dm_last = dm
        extra.update(iterations=res.iterations, qp_status=res.status, slack=res.slack,
                     weights=self._weights.as_tuple(), fx_mpc=tuple(u0.tolist()))
        return self._finish(state, alloc, mode, _STATUS[res.status], dm, limits, t0, yi=yi_now, ri=ri_now,
                            ltr_pred=float(_max(np.abs(res.ltr_pred))), omega_d=omega_d, extra=extra)

    def _ltr_now(self, state: VehicleState) -> float:
        """The LTR in W_LTR (Section 3.4): eq. 11, or the load transfer with the roll-axis and
        unsprung terms for `ltr_output = "loads"` (the same quantity the MPC's output row is)."""
        v = self.params.vehicle
        if self.config.ltr_output == "loads":
            return float(ltr_from_load_transfer(state.ay, state.phi, state.phi_dot, v))
        return ltr_estimate(state.ay, state.phi, v)

    def _measured_derivative(self, state: VehicleState, x: np.ndarray):
        """For the delay compensation: dx/dt from the measurements, as a function of the model's
        (which fills what is not measured). beta', phi'' from ay and ax (`measured_offset`); the
        yaw acceleration from the last two yaw rates (a backward difference over one period);
        phi' = phi_dot exactly."""
        prev, self._r_prev = self._r_prev, (state.t, state.yaw_rate)
        v, kernels = self.params.vehicle, self._kernels

        def measured(f_model):
            f = with_measured_offset(x, f_model, state.ay, state.ax, v, kernels=kernels)
            if prev is not None and 0.0 < state.t - prev[0] <= 2.5 * self.config.period:
                f[2] = (state.yaw_rate - prev[1]) / (state.t - prev[0])
            return f

        return measured

    # ------------------------------------------------------------------ outputs
    def _finish(self, state, alloc, mode, status, dm, limits, t0, *, yi, ri, ltr_pred, omega_d, extra):
        fx = alloc.fx
        self._u_applied = np.array(fx)
        extra["allocation_limited"] = bool(alloc.limited)
        rw = self._rw
        extra["fallback_count"] = self.stats.fallbacks
        return ControlOutput(
            torque=(fx[0] * rw, fx[1] * rw, fx[2] * rw, fx[3] * rw),
            fx=fx,
            mode=mode,
            yaw_index=yi,
            roll_index=ri,
            ltr_pred=ltr_pred,
            yaw_rate_ref=omega_d,
            dm_target=dm,
            solver_status=status,
            step_time_s=time.perf_counter() - t0,
            fallback=False,
            residual_fx=float(alloc.residual_fx),
            residual_mz=float(alloc.residual_mz),
            diagnostics=extra,
        )

    def _no_control_output(self, state, limits, t0) -> ControlOutput:
        """Baseline 'no control' (Section 4): equal split of the driver's demand, no yaw moment."""
        p = self.params
        fx = equal_split(state.fx_demand, limits)
        self._u_applied = np.array(fx)
        self.stats.mode_steps[Mode.NO_CONTROL.name] += 1
        rw = self._rw
        fx_total = (fx[0] + fx[1]) * math.cos(state.delta_f) + fx[2] + fx[3]
        yi = 0.0  # not evaluated below vx_min (beta_dot needs 1/vx); outputs are never NaN
        if state.vx >= self.config.vx_min:
            beta_dot = sideslip_rate(state.vx, state.beta, state.yaw_rate, state.ay, state.ax)
            yi = yaw_index(state.beta, beta_dot, p.stability.k1(state.mu))
        return ControlOutput(
            torque=(fx[0] * rw, fx[1] * rw, fx[2] * rw, fx[3] * rw),
            fx=fx,
            mode=Mode.NO_CONTROL,
            yaw_index=yi,
            roll_index=roll_index(state.phi, state.phi_dot, p.stability),
            ltr_pred=abs(ltr_estimate(state.ay, state.phi, p.vehicle)),
            yaw_rate_ref=0.0,
            dm_target=0.0,
            solver_status=SolverStatus.NOT_RUN,
            step_time_s=time.perf_counter() - t0,
            fallback=False,
            residual_fx=state.fx_demand - fx_total,
            residual_mz=-yaw_moment(fx, state.delta_f, p.vehicle.bs),
            diagnostics={"fallback_count": self.stats.fallbacks},
        )

    def _fallback(self, state, reason: str, status: SolverStatus, t0, limits=None) -> ControlOutput:
        cfg, p = self.config, self.params
        self.stats.fallbacks += 1
        self.stats.fallback_reasons[reason] = self.stats.fallback_reasons.get(reason, 0) + 1
        self._model_valid = False
        self._qp_warm = False
        rw = self._rw
        dm = self._dm_last * self._decay
        if _demand_finite(state):
            if limits is None:
                limits = wheel_force_limits(state.fz, state.mu, state.wheel_speed, p.motor, p.vehicle.rw,
                                            state.wheel_available)
            if cfg.kind == "off":
                fx = equal_split(state.fx_demand, limits)
                dm, res_fx, res_mz = 0.0, 0.0, 0.0
            else:
                alloc = allocate(state.fx_demand, dm, state.delta_f, state.fz, state.mu, limits, p.vehicle.bs,
                                 cfg.allocator_priority)
                fx, res_fx, res_mz = alloc.fx, alloc.residual_fx, alloc.residual_mz
            self._u_prev_mpc = np.array(fx)
        else:
            # No valid demand: the previous forces decay towards zero. The residuals are reported
            # as 0 (there is no demand to miss); diagnostics say the demand was invalid.
            fx = tuple(float(f) * self._decay for f in self._u_applied)
            res_fx = res_mz = 0.0
            dm = 0.0
        self._dm_last = dm
        self._u_applied = np.array(fx)
        return ControlOutput(
            torque=(fx[0] * rw, fx[1] * rw, fx[2] * rw, fx[3] * rw),
            fx=tuple(fx),
            mode=Mode.NO_CONTROL,
            dm_target=dm,
            solver_status=status,
            step_time_s=time.perf_counter() - t0,
            fallback=True,
            residual_fx=res_fx,
            residual_mz=res_mz,
            diagnostics={"fallback_reason": reason, "fallback_count": self.stats.fallbacks,
                         "demand_valid": _demand_finite(state)},
        )


def make_controller(params: Params, config: ControllerConfig | None = None) -> Controller:
    """The controller the CAN node calls: `make_controller(params, config).step(state)`."""
    return Controller(params, config if config is not None else ControllerConfig())
