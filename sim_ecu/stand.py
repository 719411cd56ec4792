"""A commissioning stand: the four wheels lifted off the ground, each turned freely by its motor.

Frame-free, like the other plant models. The stand is the *installation's* truth, independent of
any profile: which way each motor is mounted (`mounting`: +1, or -1 for a motor mounted mirrored,
whose positive torque turns the wheel backwards) and how fast each wheel really turns, in the
vehicle's convention (positive: forward). `wheel_speed()` is what an independent wheel-speed
sensor of the stand reports (a dyno encoder, the car's ABS sensors): commissioning checks a
profile's sign, scale and wheel mapping against it.

Each wheel: J * d(omega)/dt = mounting * T_motor - c * omega, with J the spin inertia of wheel,
tyre and hub-motor rotor (`sim_ecu.vehicle.VehicleParams.wheel_inertia`, 1.2 kg*m^2) and c a small
viscous drag of the bearings and the free-spinning tyre.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

WHEEL_INERTIA = 1.2  # kg*m^2, as sim_ecu.vehicle.VehicleParams.wheel_inertia
BEARING_DRAG = 0.05  # N*m*s/rad: about 0.5 N*m at 10 rad/s (our choice; small against a 5 % step)


@dataclass
class WheelStand:
    mounting: tuple[int, int, int, int] = (1, 1, 1, 1)  # motor frame -> vehicle frame, per wheel FL FR RL RR
    inertia: float = WHEEL_INERTIA  # kg*m^2
    drag: float = BEARING_DRAG  # N*m*s/rad
    omega: list[float] = field(default_factory=lambda: [0.0] * 4)  # rad/s, vehicle frame

    def __post_init__(self) -> None:
        if any(m not in (1, -1) for m in self.mounting):
            raise ValueError(f"mounting must be +1 or -1 per wheel, got {self.mounting}")
        if not (self.inertia > 0.0 and math.isfinite(self.inertia)) or not (self.drag >= 0.0 and math.isfinite(self.drag)):
            raise ValueError("inertia must be > 0 and drag >= 0")

    def motor_speed(self, wheel: int) -> float:
        """The speed the motor of `wheel` sees in its own frame, rad/s."""
        return self.mounting[wheel] * self.omega[wheel]

    def step(self, wheel: int, motor_torque: float, dt: float) -> None:
        """Advance one wheel by dt under its motor's torque (N*m, the motor's own frame)."""
        torque = self.mounting[wheel] * motor_torque
        w = self.omega[wheel]
        # exact for constant torque over dt (a first-order lag towards torque / drag)
        if self.drag > 0.0:
            w_inf = torque / self.drag
            self.omega[wheel] = w_inf + (w - w_inf) * math.exp(-self.drag / self.inertia * dt)
        else:
            self.omega[wheel] = w + torque / self.inertia * dt

    def wheel_speed(self) -> tuple[float, float, float, float]:
        """The stand's independent wheel-speed sensor: rad/s per wheel, vehicle frame."""
        return tuple(self.omega)
