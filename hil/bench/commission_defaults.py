"""The commissioning's default torque step, apart from `hil.bench.commission` so that the
command line can show them in its help without importing the commissioning, the controller node
and the controller behind it (half a second of every `hil` command's start-up)."""

STEP_FRACTION = 0.05  # of the peak torque
STEP_S = 0.5  # s
WHEEL_INERTIA = 1.2  # kg*m^2, as sim_ecu.vehicle.VehicleParams.wheel_inertia
