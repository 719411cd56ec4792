"""Loop-delay compensation: the state the next command will actually act on.

The controller reads a state that is already `sensor` seconds old, and the command it sends now
reaches the wheels only after the command hop (`command`: it becomes the inverter's reference),
the inverter's own eq. 12 response, and the status hop: the simulated vehicle is driven by the
torque of the inverters' status frames, each held for one status period (`hold`: the lockstep
tick). Solving the MPC from the measured state therefore plans moves for a moment that has
passed; with a long period the MPC then fights its own delay.

`DelayCompensator.predict` rolls the linearised model of eq. 20 (the matrices of the current
`controller.mpc.Prediction`) forward from the measurement with the wheel forces already on their
way: every command sent, delayed by the command hop, through the motor of eq. 12 (exact
zero-order-hold discretisation at T, Section 2.4), sampled at the status grid and held. The
window ends when the new command has, in effect, arrived: its reference starts after the command
hop and its force follows as a step delayed by the equivalent dead time of "motor, then sampled
and held", D = sum_m hold (1 - S(m hold)) with S the motor's unit-step response (about one hold
when hold >> xi; 2 xi + hold/2 when hold ~ xi). Everything is on the MPC's sample grid T.

In lockstep every part of this is exact except the last (the new command as a delayed step); in
real time the sensor age is measured, the other hops are the same estimate. This is the
classical dead-time (Smith-predictor-like) correction of the MPC's initial state; the paper
assumes the command acts at once (its Simulink loop has no bus).
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np

_L_MAX = 128  # longest motor run done with cached matrices (samples); longer ones loop

def motor_zoh(xi: float, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Eq. 12, G(s) = 1/(2 xi^2 s^2 + 2 xi s + 1), discretised exactly with the reference held over
    dt: [T, T'][k+1] = Phi [T, T'][k] + Gamma T_ref[k]. (Same closed form as the plant's
    `sim_ecu.inverter.motor_response_coefficients`, written here because the controller never
    imports the plant.)"""
    wn = 1.0 / (xi * math.sqrt(2.0))
    sig = wn / math.sqrt(2.0)  # damping 1/sqrt(2) for every xi
    wd = wn / math.sqrt(2.0)
    ex, c, s = math.exp(-sig * dt), math.cos(wd * dt), math.sin(wd * dt)
    phi = np.array([[ex * (c + sig / wd * s), ex * s / wd], [-ex * wn * wn / wd * s, ex * (c - sig / wd * s)]])
    gamma = np.array([1.0 - phi[0, 0], -phi[1, 0]])
    return phi, gamma


def equivalent_dead_time(xi: float, hold: float, tol: float = 1e-9) -> float:
    """D = integral of (1 - F) over the response F of the vehicle's force to a unit step of the
    inverter's reference: the motor of eq. 12 sampled every `hold` s and held,
    F = S(m hold) on [m hold, (m+1) hold), so D = sum_m hold (1 - S(m hold)), S(0) = 0."""
    phi, gamma = motor_zoh(xi, hold)
    m = np.zeros(2)
    total = 0.0
    for _ in range(10000):
        term = hold * (1.0 - m[0])
        total += term
        m = phi @ m + gamma
        if abs(term) < tol * hold and abs(m[1]) * hold < tol:
            break
    return total


class DelayCompensator:
    """Forces in flight and the prediction over the loop delay (module docstring).

    Delays in seconds; `sample` is the MPC's T. Times are the controller's clock (state.t); the
    status grid is aligned with t = 0 (the lockstep tick grid)."""

    def __init__(self, sample: float, sensor: float, command: float, hold: float, xi: float) -> None:
        def samples(x):
            return int(math.floor(x / sample + 0.5))

        self.sample = sample
        self.n_sensor = samples(sensor)
        self.n_command = samples(command)
        self.n_hold = max(1, samples(hold))
        self.n_dead = samples(equivalent_dead_time(xi, self.n_hold * sample))
        self._phi, self._gamma = motor_zoh(xi, sample)
        # Phi^k and the convolution matrix toep[k, i] = Phi^(k-1-i) Gamma (i < k) for `_motor`.
        self._pw = np.empty((_L_MAX + 1, 2, 2))
        self._pw[0] = np.eye(2)
        for k in range(_L_MAX):
            self._pw[k + 1] = self._phi @ self._pw[k]
        ir = self._pw[:_L_MAX] @ self._gamma  # (L, 2): Phi^j Gamma
        kk, ii = np.meshgrid(np.arange(_L_MAX + 1), np.arange(_L_MAX), indexing="ij")
        lag = kk - 1 - ii
        self._toep = np.where((lag >= 0)[..., None], ir[np.clip(lag, 0, _L_MAX - 1)], 0.0)
        self._toep_t = np.ascontiguousarray(self._toep.transpose(0, 2, 1))  # (L+1, 2, L): [k, a, i]
        self._held_idx: dict[tuple[int, int], np.ndarray] = {}
        # The window's forces as matrices on the motor state and the references, per (offset of
        # the measurement in its status sample, span): `_force_map`.
        self._force_maps: dict[tuple[int, int], tuple[np.ndarray, np.ndarray]] = {}
        self._model_maps_of = None  # (prediction, its generation, {n: maps}): `_model_maps`
        self.reset()

    def reset(self) -> None:
        self._cmds: deque = deque()  # (sample index at which it becomes the inverter's reference, forces)
        self._ref = np.zeros(4)  # reference before the first queued command
        self._m = np.zeros((2, 4))  # motor state [force, d force/dt] per wheel at sample _k_m
        self._k_m: int | None = None

    def sample_of(self, t: float) -> int:
        return int(math.floor(t / self.sample + 0.5))

    def sent(self, t: float, forces) -> None:
        """A command (wheel forces, N) sent at time t."""
        self._cmds.append((self.sample_of(t) + self.n_command, np.array(forces, dtype=float)))

    def _refs(self, k_from: int, count: int) -> np.ndarray:
        """The inverter's reference (count, 4) at samples k_from .. k_from + count - 1."""
        out = np.empty((count, 4))
        out[:] = self._ref
        for k0, f in self._cmds:
            i = k0 - k_from
            if i >= count:
                break
            out[max(i, 0):] = f
        return out

    def _motor(self, m0: np.ndarray, refs: np.ndarray) -> np.ndarray:
        """Motor states (L+1, 2, 4) at the samples 0..L from m0 with the references refs (L, 4):
        x[k] = Phi^k m0 + sum_{i<k} Phi^(k-1-i) Gamma r_i (matrices cached up to _L_MAX)."""
        n = refs.shape[0]
        if n > _L_MAX:
            x = np.empty((n + 1, 2, 4))
            x[0] = m0
            for k in range(n):
                x[k + 1] = self._phi @ x[k] + np.outer(self._gamma, refs[k])
            return x
        return np.einsum("kab,bw->kaw", self._pw[: n + 1], m0) + np.einsum("kia,iw->kaw", self._toep[: n + 1, :n], refs)

    def _motor_last(self, m0: np.ndarray, refs: np.ndarray) -> np.ndarray:
        """`_motor(m0, refs)[-1]` alone: the same two sums for the last sample only (the same
        einsum kernels over a one-sample slice; a test checks the two agree bit for bit)."""
        n = refs.shape[0]
        if n > _L_MAX:
            return self._motor(m0, refs)[-1]
        return (np.einsum("kab,bw->kaw", self._pw[n : n + 1], m0)
                + np.einsum("kia,iw->kaw", self._toep[n : n + 1, :n], refs))[0]

    def _advance(self, k_to: int) -> None:
        """Motor state to sample k_to (dropping the commands wholly in the past):
        Phi^n m + sum_i Phi^(n-1-i) Gamma r_i, the last sample of `_motor`, as two matrix products."""
        if self._k_m is None or k_to < self._k_m:  # start (or a measurement older than the last):
            self._k_m = k_to  # the motor settled at the reference in effect before
            self._m = np.array([self._refs(k_to - 1, 1)[0], np.zeros(4)])
        if k_to > self._k_m:
            n = k_to - self._k_m
            refs = self._refs(self._k_m, n)
            if n > _L_MAX:
                self._m = self._motor_last(self._m, refs)
            else:
                self._m = self._pw[n] @ self._m + self._toep_t[n, :, :n] @ refs
            self._k_m = k_to
        while len(self._cmds) > 1 and self._cmds[1][0] <= self._k_m:
            self._ref = self._cmds.popleft()[1]

    def window(self, t: float, sensor_age: float | None = None) -> tuple[int, np.ndarray]:
        """The forces on the vehicle (n, 4) at the n samples from the measurement to the moment
        the next command acts, and n."""
        n_s = self.n_sensor if sensor_age is None else max(0, int(math.floor(sensor_age / self.sample + 0.5)))
        k_meas = self.sample_of(t) - n_s
        n = n_s + self.n_command + self.n_dead
        h = self.n_hold
        k0 = (k_meas // h) * h  # the status sample held at k_meas
        self._advance(k0)
        span = k_meas + n - k0
        if span > _L_MAX:
            motor = self._motor(self._m, self._refs(k0, span))[:span, 0, :]  # force at k0 .. k_meas + n - 1
            held = motor[self._held_index(span)]  # each status sample held for h samples
            return n, held[k_meas - k0:]
        on_state, on_refs = self._force_map(k_meas - k0, span)
        return n, on_state @ self._m + on_refs @ self._refs(k0, span)

    def _force_map(self, offset: int, span: int) -> tuple[np.ndarray, np.ndarray]:
        """The window's forces (n, 4), n = span - offset, as E m + G r of the motor state m (2, 4)
        at the window's status sample and the references r (span, 4) from there: row q is the
        motor's force (`_motor`, row 0) at the status sample that holds at offset + q."""
        key = (offset, span)
        maps = self._force_maps.get(key)
        if maps is None:
            rows = self._held_index(span)[offset:]
            maps = self._force_maps[key] = (self._pw[rows, 0, :].copy(), self._toep[rows, :span, 0].copy())
        return maps

    def _held_index(self, span: int) -> np.ndarray:
        """(arange(span) // hold) * hold: the status sample that holds at each sample (cached per span)."""
        key = (span, self.n_hold)
        idx = self._held_idx.get(key)
        if idx is None:
            idx = self._held_idx[key] = (np.arange(span) // self.n_hold) * self.n_hold
        return idx

    def predict(self, pred, z0: np.ndarray, t: float, sensor_age: float | None = None,
                measured_derivative=None) -> tuple[np.ndarray, int]:
        """Deviation z (from the linearisation point of `pred`) at the moment the next command
        acts, from the measured deviation z0; and the number of samples predicted over.

        `measured_derivative(f_model)`: given the linear model's dx/dt at the measurement (with
        the force then on the vehicle), the measured one; their difference is held over the
        window (eq. 19's linear tyres over-predict the lateral force of saturating tyres: over 30
        ms that error is larger than the delay it corrects, measured in the closed loop)."""
        n, forces = self.window(t, sensor_age)
        ad = pred.ad
        maps = self._model_maps(pred, n)
        if maps is None:  # a model without the prediction's matrices, or a window beyond its horizon
            bf = forces @ pred.bd.T + pred.w  # (n, 5)
            if measured_derivative is not None and n:
                f_model = (ad @ z0 - z0 + bf[0]) / self.sample
                bf = bf + self.sample * (np.asarray(measured_derivative(f_model)) - f_model)
            z = z0
            for i in range(n):
                z = ad @ z + bf[i]
            return z, n
        # z_n = Ad^n z0 + sum_i Ad^(n-1-i) (Bd F_i + w + c) = Ad^n z0 + K F + S_n (w + c),
        # K = [Ad^(n-1) Bd, ..., Bd], S_n = sum_(i<n) Ad^i; c the measured-derivative offset
        a_n, k_mat, s_n = maps
        drift = pred.w
        if measured_derivative is not None:
            f_model = (ad @ z0 - z0 + (pred.bd @ forces[0] + drift)) / self.sample
            drift = drift + self.sample * (np.asarray(measured_derivative(f_model)) - f_model)
        return a_n @ z0 + k_mat @ forces.reshape(-1) + s_n @ drift, n

    def _model_maps(self, pred, n: int):
        """(Ad^n, K, S_n) of `predict` from the prediction's powers and Ad^i Bd blocks, made once per
        model (the prediction's `generation`) and window length; None without them or for n = 0."""
        pw, m_blocks = getattr(pred, "_pw", None), getattr(pred, "_m2", None)
        if pw is None or m_blocks is None or not 0 < n <= m_blocks.shape[0] // 5 or n >= pw.shape[0]:
            return None
        cached = self._model_maps_of
        if cached is None or cached[0] is not pred or cached[1] != pred.generation:
            cached = self._model_maps_of = (pred, pred.generation, {})
        maps = cached[2].get(n)
        if maps is None:
            blocks = m_blocks.reshape(-1, 5, 4)[:n][::-1]  # Ad^(n-1-i) Bd for i = 0..n-1
            maps = cached[2][n] = (pw[n], blocks.transpose(1, 0, 2).reshape(5, 4 * n), np.add.reduce(pw[:n], axis=0))
        return maps
