"""Decision layer (Section 3.4, Table 4): the mode from the predicted trajectory, and its weights."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from controller.compiled import LOOK_UP, controller_kernels
from controller.params import StabilityParams
from controller.stability import roll_index, yaw_index
from controller.types import Mode


@dataclass(frozen=True)
class Weights:
    """lambda = [W_beta, W_omega, W_LTR, W_Fx] of Table 4 (W_Fx the same for all four wheels)."""

    w_beta: float
    w_yaw_rate: float
    w_ltr: float
    w_fx: float

    def as_tuple(self) -> tuple[float, float, float, float]:
        return (self.w_beta, self.w_yaw_rate, self.w_ltr, self.w_fx)


@dataclass(frozen=True)
class HorizonAssessment:
    """YI and RI at every predicted point, and whether any point violates a criterion."""

    yaw_index: np.ndarray  # YI at the predicted samples, rad/s
    roll_index: np.ndarray  # RI at the predicted samples
    c1: float
    yaw_unstable: bool  # some predicted YI >= c1
    roll_unstable: bool  # some predicted RI >= 1
    yaw_index_max: float = math.nan  # max YI over the horizon, rad/s
    roll_index_max: float = math.nan  # max RI over the horizon


LTR_WEIGHT_FORMULAS = ("paper", "rising")


def ltr_weight(ltr: float, center: float = 0.6, span: float = 0.2, formula: str = "paper") -> float:
    """W_LTR = ||LTR| - 0.6| / 0.2 (Section 3.4), formula "paper".

    The paper's LTR in this formula is a magnitude (its vehicle is left-right symmetric): a left
    turn at LTR +0.4 and a right turn at -0.4 get the same weight, 1. The signed LTR of this
    project's convention (positive in a left turn) is therefore taken by its absolute value.

    The paper's weight falls as |LTR| rises towards 0.6 (3 at 0, 1 at 0.4, 0 at 0.6) and grows
    again only past it. "rising" (not in the paper): W_LTR = |LTR| / 0.2, the same span, growing
    with |LTR| (equal to the paper's at |LTR| = 0.3; 2 at 0.4, 3 at 0.6)."""
    if formula == "paper":
        return abs(abs(ltr) - center) / span
    if formula == "rising":
        return abs(ltr) / span
    raise ValueError(f"W_LTR formula must be one of {', '.join(LTR_WEIGHT_FORMULAS)}, not {formula!r}")


def assess_horizon(beta, beta_dot, phi, phi_dot, mu: float, stability: StabilityParams) -> HorizonAssessment:
    """Evaluate eq. 13 (with eq. 14's k1, c1 at mu) and eq. 15 at every predicted point (Section 3.4).

    Arguments are numpy arrays over the predicted samples."""
    k1, c1 = stability.k1(mu), stability.c1(mu)
    yi = yaw_index(beta, beta_dot, k1)
    ri = roll_index(phi, phi_dot, stability)
    yi_max, ri_max = float(yi.max()), float(ri.max())
    return HorizonAssessment(yi, ri, c1, yi_max >= c1, ri_max >= 1.0, yi_max, ri_max)


def assess_held(held: np.ndarray, beta_dot0: float, dt_inv: float, mu: float, stability: StabilityParams, *,
                kernels=LOOK_UP) -> HorizonAssessment:
    """`assess_horizon` over a predicted trajectory `held` (Np+1, 4) of [beta, yaw rate, phi_dot,
    phi] at the MPC's samples (Section 3.4): beta_dot measured at sample 0 (`beta_dot0`), from the
    prediction after (forward differences times dt_inv = 1/T); YI at samples 0..Np-1, RI at
    0..Np. Compiled where controller/_kernels.c is built (the same doubles; `kernels` as in
    `controller.model.discretize`)."""
    if kernels is LOOK_UP:
        kernels = controller_kernels()
    if kernels is not None:
        k1, c1 = stability.k1(mu), stability.c1(mu)
        sf = stability.safety_factor
        yi, ri = np.empty(held.shape[0] - 1), np.empty(held.shape[0])
        maxima = kernels.horizon_indices(held, dt_inv, beta_dot0, k1, sf * stability.phi_cr,
                                         sf * stability.phi_dot_cr, yi, ri)
        if maxima is not None:
            yi_max, ri_max = maxima
            return HorizonAssessment(yi, ri, c1, yi_max >= c1, ri_max >= 1.0, yi_max, ri_max)
    beta = held[:, 0]
    beta_dot = (beta[1:] - beta[:-1]) * dt_inv
    beta_dot[0] = beta_dot0
    return assess_horizon(beta[:-1], beta_dot, held[:, 3], held[:, 2], mu, stability)


def select_mode(yaw_unstable: bool, roll_unstable: bool) -> Mode:
    """Table 4: YI >= c1 && RI < 1 -> Yaw; YI < c1 && RI >= 1 -> Roll; both -> Yaw-Roll; else none.

    The flags are 'some point of the predicted horizon violates the criterion' (Section 3.4)."""
    if yaw_unstable and roll_unstable:
        return Mode.YAW_ROLL
    if yaw_unstable:
        return Mode.YAW
    if roll_unstable:
        return Mode.ROLL
    return Mode.NO_CONTROL


def mode_weights(
    mode: Mode,
    ltr: float,
    *,
    w_beta: float = 0.2,
    w_yaw_rate: float = 20.0,
    w_fx: float = 1e-4,
    ltr_center: float = 0.6,
    ltr_span: float = 0.2,
    roll_weights: bool = True,
    ltr_formula: str = "paper",
) -> Weights:
    """The weights of Table 4 for a mode. `roll_weights=False` is the DYC baseline (Section 4):
    the same MPC with the roll-related weight W_LTR set to zero. `ltr` may be signed: W_LTR uses |LTR|."""
    w_ltr = ltr_weight(ltr, ltr_center, ltr_span, ltr_formula) if roll_weights else 0.0
    if mode == Mode.YAW:
        return Weights(w_beta, w_yaw_rate, 0.0, w_fx)
    if mode == Mode.ROLL:
        return Weights(0.0, 0.0, w_ltr, w_fx)
    if mode == Mode.YAW_ROLL:
        return Weights(w_beta, w_yaw_rate, w_ltr, w_fx)
    return Weights(0.0, 0.0, 0.0, w_fx)
