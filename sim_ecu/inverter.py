"""Simulated in-wheel motor inverter: eq. 12 torque response, Table 2 envelope, a state machine.

Pure model: no `can`, no `cantools`. `hil.nodes` turns frames into `on_command` calls (after the
codec checked CRC and counter) and `status()` into status frames.

State machine (values match the DBC's VAL_ tables)::

    OFF --valid OFF/RESET--> READY --valid ENABLE--> ENABLED
     ^                        ^  <--valid OFF/RESET--  |
     |                        |                        |
     +--valid RESET-- FAULT <-+-- watchdog / overspeed / injected fault (READY or ENABLED)

- OFF (power-up): power stage off. The first valid command requesting OFF (or RESET) means the
  controller is talking with torque disabled: READY. An ENABLE seen in OFF is ignored, so an
  inverter never starts producing torque without first seeing a disabled request.
- READY: power stage ready, zero torque. A valid ENABLE enters ENABLED.
- ENABLED: the torque reference follows the request, clipped to the envelope and (if configured)
  rate-limited. A valid OFF or RESET goes back to READY (torque ramps to zero).
- FAULT: torque ramps to zero at `ramp_down_rate`. Entered from READY or ENABLED when no valid
  command arrived for `watchdog_timeout` (WATCHDOG; COMMAND_INVALID too if the codec rejected
  frames in that time: bad CRC, frozen counter), on overspeed, or by `inject_fault`. Faults are
  latched: only a valid RESET clears them (if their cause is gone), which returns to OFF. So the
  reset sequence is RESET, then OFF (-> READY), then ENABLE (-> ENABLED).

Outside ENABLED the torque reference ramps to zero at `ramp_down_rate`; once it is zero and the
actual torque is below `gate_off_torque` the power stage gates off and the torque is exactly 0.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import IntEnum, IntFlag

from controller.params import MotorParams


class InverterState(IntEnum):
    OFF = 0
    READY = 1
    ENABLED = 2
    FAULT = 3


class InverterMode(IntEnum):
    """Requested mode in the torque command."""

    OFF = 0
    ENABLE = 1
    RESET = 2


_MODE_OF = {int(m): m for m in InverterMode}  # value -> member: what InverterMode(value) gives


class InverterFault(IntFlag):
    NONE = 0
    WATCHDOG = 1  # no valid command for watchdog_timeout
    COMMAND_INVALID = 2  # ... and the codec rejected frames (CRC, counter) in that time
    OVERSPEED = 4  # |omega| above overspeed_limit
    OVERCURRENT = 8  # not modelled physically; settable by inject_fault
    OVERTEMP = 16  # not modelled physically; settable by inject_fault


@dataclass(frozen=True)
class InverterConfig:
    """Inverter settings. Times in s, torques in N*m, rates in N*m/s.

    Defaults: the protocol's 2 ms command period (dbc/yric_hil.dbc, GenMsgCycleTime of
    INV_xx_CMD) and a 5-period watchdog (10 ms); the fault/disable ramp takes the peak torque to
    zero in 65 ms; overspeed trips at 1.2 x Table 2's peak speed (1200 r/min, about 147 km/h).
    """

    command_period: float = 0.002
    watchdog_periods: float = 5.0
    torque_rate_limit: float | None = None  # slew limit of the reference when ENABLED; None = off
    ramp_down_rate: float = 10000.0  # reference ramp to zero outside ENABLED (fault, disable)
    overspeed_factor: float = 1.2  # overspeed limit / peak speed
    regen_past_peak_speed: bool = True  # braking torque (T*omega < 0) allowed past peak speed
    gate_off_torque: float = 0.5  # |T| below which the idle power stage gates off (exact zero)

    @property
    def watchdog_timeout(self) -> float:
        return self.command_period * self.watchdog_periods

    def validate(self) -> None:
        if not (self.command_period > 0.0 and math.isfinite(self.command_period)):
            raise ValueError(f"command_period must be > 0 s, got {self.command_period}")
        if not (self.watchdog_periods > 0.0 and math.isfinite(self.watchdog_periods)):
            raise ValueError(f"watchdog_periods must be > 0, got {self.watchdog_periods}")
        if self.torque_rate_limit is not None and not self.torque_rate_limit > 0.0:
            raise ValueError(f"torque_rate_limit must be > 0 N*m/s or None, got {self.torque_rate_limit}")
        if not self.ramp_down_rate > 0.0:
            raise ValueError(f"ramp_down_rate must be > 0 N*m/s, got {self.ramp_down_rate}")
        if not self.overspeed_factor >= 1.0:
            raise ValueError(f"overspeed_factor must be >= 1, got {self.overspeed_factor}")


@dataclass(frozen=True)
class InverterStatus:
    """What the status frame reports (actual, not requested, torque), plus display values."""

    torque: float  # actual electromagnetic torque, N*m
    speed: float  # motor (= wheel, direct drive) speed, rad/s
    state: InverterState
    faults: InverterFault
    torque_limited: bool  # the reference was clipped by the envelope or the rate limit
    available_torque: float  # drive torque magnitude available at this speed, N*m
    available_regen_torque: float  # braking torque magnitude available at this speed, N*m
    torque_request: float  # last valid request, N*m
    torque_reference: float  # reference into the eq. 12 response after limits, N*m
    valid_commands: int
    invalid_commands: int
    command_age: float  # s since the last valid command (inf before the first)
    rated_torque: float  # Table 2, for display
    rated_power: float
    rated_speed: float  # rad/s
    peak_torque: float
    peak_power: float
    peak_speed: float  # rad/s

    @property
    def rated_speed_rpm(self) -> float:
        return self.rated_speed * 60.0 / (2.0 * math.pi)

    @property
    def speed_rpm(self) -> float:
        return self.speed * 60.0 / (2.0 * math.pi)


def motor_response_coefficients(xi: float, dt: float) -> tuple[float, float, float, float, float, float]:
    """Exact zero-order-hold discretisation of eq. 12, G(s) = 1 / (2 xi^2 s^2 + 2 xi s + 1).

    Section 2.4, eq. 12. State x = [T, dT/dt], input u = T_ref held over dt:
    x[k+1] = Phi x[k] + Gamma u[k]. Returns (phi11, phi12, phi21, phi22, gamma1, gamma2).

    The continuous system is T'' = (u - T - 2 xi T') / (2 xi^2): natural frequency
    w_n = 1/(xi sqrt 2), damping 1/sqrt 2 for every xi (so it is always underdamped), and the matrix
    exponential has the closed form below (e = T - u decays as e^(-s t) (cos wd t, sin wd t)).
    """
    if not (xi > 0.0 and math.isfinite(xi)):
        raise ValueError(f"motor xi must be > 0 s, got {xi}")
    if not (dt > 0.0 and math.isfinite(dt)):
        raise ValueError(f"dt must be > 0 s, got {dt}")
    wn = 1.0 / (xi * math.sqrt(2.0))
    zeta = xi * wn  # = 1/sqrt(2)
    sig = zeta * wn
    wd = wn * math.sqrt(1.0 - zeta * zeta)
    ex = math.exp(-sig * dt)
    c = math.cos(wd * dt)
    s = math.sin(wd * dt)
    # e(t) = ex*(e0*c + (ed0 + sig*e0)/wd * s);  ed(t) = ex*(ed0*c - (sig*ed0 + wn^2*e0)/wd * s)
    p11 = ex * (c + sig / wd * s)
    p12 = ex * s / wd
    p21 = -ex * wn * wn / wd * s
    p22 = ex * (c - sig / wd * s)
    g1 = 1.0 - p11  # T tends to u: T(t) = u + e(t), e0 = T0 - u
    g2 = -p21
    return (p11, p12, p21, p22, g1, g2)


def motor_step_response(t: float, xi: float) -> float:
    """Analytic unit-step response of eq. 12 at time t >= 0 (for tests and documentation)."""
    if t <= 0.0:
        return 0.0
    wn = 1.0 / (xi * math.sqrt(2.0))
    zeta = xi * wn
    sig = zeta * wn
    wd = wn * math.sqrt(1.0 - zeta * zeta)
    return 1.0 - math.exp(-sig * t) * (math.cos(wd * t) + sig / wd * math.sin(wd * t))


class InverterModel:
    """One in-wheel motor inverter. Time `now` is the simulation clock (s) shared with `on_command`.

    `step(dt, now, wheel_speed)` advances [now, now + dt] with the reference computed at `now`
    held (zero-order hold, exact for eq. 12) and returns the actual torque at now + dt.
    """

    _CACHE_SIZE = 32

    def __init__(self, motor: MotorParams, config: InverterConfig | None = None):
        self.motor = motor
        self.config = config if config is not None else InverterConfig()
        self.config.validate()
        self._coef: dict[float, tuple[float, ...]] = {}
        self._coef_last: tuple = (None, None)
        self.state = InverterState.OFF
        self.faults = InverterFault.NONE
        self._torque = 0.0  # actual torque state (before the output clamp)
        self._torque_dot = 0.0
        self._out = 0.0  # actual torque reported (clamped to the envelope)
        self._ref = 0.0  # reference after limits
        self._request = 0.0
        self._requested_mode = InverterMode.OFF
        self._last_valid = -math.inf
        self._invalid_since_valid = 0
        self._now = 0.0
        self._speed = 0.0
        self._limited = False
        self.valid_commands = 0
        self.invalid_commands = 0

    # ------------------------------------------------------------------ commands
    def on_command(self, now: float, torque_request: float, mode: InverterMode | int, valid: bool) -> None:
        """A torque command arrived at `now`. valid=False: the codec rejected it (counted only)."""
        if valid and not math.isfinite(torque_request):
            valid = False
        if valid:
            try:
                mode = _MODE_OF.get(int(mode))  # InverterMode(int(mode)) without the enum call
            except ValueError:
                mode = None
            if mode is None:
                valid = False
        if not valid:
            self.invalid_commands += 1
            self._invalid_since_valid += 1
            return
        self.valid_commands += 1
        self._invalid_since_valid = 0
        self._last_valid = now
        self._request = float(torque_request)
        self._requested_mode = mode
        st = self.state
        if st is InverterState.OFF:
            if mode is not InverterMode.ENABLE:
                self.state = InverterState.READY
        elif st is InverterState.READY:
            if mode is InverterMode.ENABLE:
                self.state = InverterState.ENABLED
        elif st is InverterState.ENABLED:
            if mode is not InverterMode.ENABLE:
                self.state = InverterState.READY
        elif st is InverterState.FAULT:
            if mode is InverterMode.RESET:
                still = self._active_causes()
                if still:
                    self.faults = still
                else:
                    self.faults = InverterFault.NONE
                    self.state = InverterState.OFF

    def inject_fault(self, fault: InverterFault = InverterFault.OVERTEMP) -> None:
        """Fault injection for tests and benches: latch `fault` and go to FAULT."""
        self._trip(InverterFault(fault))

    def _active_causes(self) -> InverterFault:
        if abs(self._speed) > self.config.overspeed_factor * self.motor.peak_speed:
            return InverterFault.OVERSPEED
        return InverterFault.NONE

    def _trip(self, fault: InverterFault) -> None:
        self.faults |= fault
        self.state = InverterState.FAULT

    # ------------------------------------------------------------------ limits
    def drive_limit(self, omega: float) -> float:
        """Motoring torque magnitude at wheel speed omega (Table 2): min(650, P/|w|), 0 past peak speed."""
        return self.motor.torque_limit(omega)

    def regen_limit(self, omega: float) -> float:
        """Braking torque magnitude (torque against the rotation) at omega.

        Choice: the same peak-torque and peak-power limits as motoring, and, with
        `regen_past_peak_speed`, still available past the peak speed (a PMSM in field weakening
        can brake above its base speed); otherwise zero there too.
        """
        w = abs(omega)
        m = self.motor
        if w >= m.peak_speed and not self.config.regen_past_peak_speed:
            return 0.0
        if w <= 1e-9:
            return m.peak_torque
        return min(m.peak_torque, m.peak_power / w)

    def torque_bounds(self, omega: float) -> tuple[float, float]:
        """(lowest, highest) torque allowed at omega; positive torque drives forward."""
        if omega > 1e-9:
            return (-self.regen_limit(omega), self.drive_limit(omega))
        if omega < -1e-9:
            return (-self.drive_limit(omega), self.regen_limit(omega))
        t = self.motor.peak_torque
        return (-t, t)

    # ------------------------------------------------------------------ time
    def _coefficients(self, dt: float) -> tuple[float, ...]:
        last = self._coef_last  # (dt, its coefficients): the step before's, in the usual fixed step
        if last[0] == dt:
            return last[1]
        key = round(dt, 12)
        c = self._coef.get(key)
        if c is None:
            if len(self._coef) >= self._CACHE_SIZE:
                self._coef.clear()
            c = motor_response_coefficients(self.motor.xi, key)
            self._coef[key] = c
        self._coef_last = (dt, c)
        return c

    def step(self, dt: float, now: float, wheel_speed: float) -> float:
        """Advance dt seconds from `now`; returns the actual torque (N*m) at now + dt."""
        if not (dt > 0.0 and math.isfinite(dt)):
            raise ValueError(f"inverter step dt must be > 0 s, got {dt}")
        if not math.isfinite(wheel_speed):
            raise ValueError(f"inverter wheel_speed must be finite, got {wheel_speed}")
        cfg = self.config
        self._now = now
        self._speed = wheel_speed
        st = self.state
        # Supervision at `now`.
        if st is InverterState.READY or st is InverterState.ENABLED:
            if now - self._last_valid > cfg.watchdog_timeout:
                f = InverterFault.WATCHDOG
                if self._invalid_since_valid:
                    f |= InverterFault.COMMAND_INVALID
                self._trip(f)
            cause = self._active_causes()
            if cause:
                self._trip(cause)
            st = self.state
        lo, hi = self.torque_bounds(wheel_speed)
        ref = self._ref
        limited = False
        if st is InverterState.ENABLED:
            target = self._request
            if target > hi:
                target, limited = hi, True
            elif target < lo:
                target, limited = lo, True
            rate = cfg.torque_rate_limit
            if rate is not None:
                dmax = rate * dt
                if target > ref + dmax:
                    target, limited = ref + dmax, True
                elif target < ref - dmax:
                    target, limited = ref - dmax, True
            ref = target
        else:
            dmax = cfg.ramp_down_rate * dt
            if ref > dmax:
                ref -= dmax
            elif ref < -dmax:
                ref += dmax
            else:
                ref = 0.0
            # keep the ramp inside the envelope as the speed changes
            if ref > hi:
                ref = hi
            elif ref < lo:
                ref = lo
        self._ref = ref
        self._limited = limited
        # Eq. 12, exact ZOH.
        p11, p12, p21, p22, g1, g2 = self._coefficients(dt)
        x, xd = self._torque, self._torque_dot
        x, xd = p11 * x + p12 * xd + g1 * ref, p21 * x + p22 * xd + g2 * ref
        if st is not InverterState.ENABLED and ref == 0.0 and abs(x) < cfg.gate_off_torque:
            x, xd = 0.0, 0.0  # idle power stage gates off
        self._torque, self._torque_dot = x, xd
        # The envelope is a hard limit of the machine (current / voltage): clamp the output.
        out = x
        if out > hi:
            out = hi
        elif out < lo:
            out = lo
        self._out = out
        return out

    @property
    def torque(self) -> float:
        return self._out

    def feedback(self) -> tuple[float, float, InverterState, InverterFault, bool]:
        """What a status frame carries: (torque N*m, speed rad/s, state, faults, torque limited);
        the same values as `status()`, without the envelope figures (every 2 ms per wheel)."""
        return self._out, self._speed, self.state, self.faults, self._limited

    def status(self) -> InverterStatus:
        m = self.motor
        w = self._speed
        return InverterStatus(
            torque=self._out,
            speed=w,
            state=self.state,
            faults=self.faults,
            torque_limited=self._limited,
            available_torque=self.drive_limit(w),
            available_regen_torque=self.regen_limit(w),
            torque_request=self._request,
            torque_reference=self._ref,
            valid_commands=self.valid_commands,
            invalid_commands=self.invalid_commands,
            command_age=self._now - self._last_valid,
            rated_torque=m.rated_torque,
            rated_power=m.rated_power,
            rated_speed=m.rated_speed,
            peak_torque=m.peak_torque,
            peak_power=m.peak_power,
            peak_speed=m.peak_speed,
        )


__all__ = [
    "InverterConfig",
    "InverterFault",
    "InverterMode",
    "InverterModel",
    "InverterState",
    "InverterStatus",
    "motor_response_coefficients",
    "motor_step_response",
]
