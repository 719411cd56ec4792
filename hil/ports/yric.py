"""The port for our own protocol, `dbc/yric_hil.dbc`, and its CAN FD variant `dbc/yric_hil_fd.dbc`.

DBC names live here and nowhere else. Units on the bus are SI already (see the DBC comments).
The CAN FD protocol carries the same signals under the same names, packed into fewer frames
(VEH_SENSORS = VEH_IMU + VEH_CHASSIS + DRIVER_DEMAND, SIM_TRUTH = SIM_TRUTH_STATE +
SIM_TRUTH_FZ); `framing_of(protocol)` gives the `Framing` a protocol's DBC uses (a
`hil.protocol.codec.Protocol`, a codec, or message names), and the nodes ask it which frames to send and need.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from controller.params import WHEELS
from controller.types import ControlOutput
from sim_ecu.inverter import InverterMode, InverterState

SYNC = "SYNC"
NODES = ("CTRL", "INV_FL", "INV_FR", "INV_RL", "INV_RR", "VEH_ECU")
INVERTER_NODES = tuple(f"INV_{w}" for w in WHEELS)
ACK = {n: f"STEP_DONE_{n}" for n in NODES}
CMD = tuple(f"INV_{w}_CMD" for w in WHEELS)
STATUS = tuple(f"INV_{w}_STATUS" for w in WHEELS)
IMU = "VEH_IMU"  # the sensor frame whose stamp gives the state's age (controller_node.sensor_age)
VEHICLE_TX = (IMU, "VEH_CHASSIS", "DRIVER_DEMAND", "VEH_WHEEL_SPEEDS", "SIM_TRUTH_STATE", "SIM_TRUTH_FZ")
# What the controller must have, valid and fresh, to compute (otherwise: zero torque).
CONTROLLER_NEEDS = ("VEH_IMU", "VEH_CHASSIS", "DRIVER_DEMAND", "SIM_TRUTH_STATE", "SIM_TRUTH_FZ")

# Command mode field (VAL_ of INV_xx_CMD.Mode): our DBC numbers modes and states as the
# abstract interface does (sim_ecu.inverter.InverterMode / InverterState; test_dbc checks it).
MODE_OFF, MODE_ENABLE, MODE_RESET = (int(InverterMode.OFF), int(InverterMode.ENABLE), int(InverterMode.RESET))


# SYNC with this StepCounter ends a lockstep run: every node shuts down (zero torque) and exits.
END_STEP = 0xFFFFFFFF


def sync_signals(step: int, sim_time: float) -> dict:
    return {"StepCounter": step, "SimTime": sim_time % 4294.967295}


def parse_sync(data: bytes) -> tuple[int, float] | None:
    """(StepCounter, SimTime s) of a SYNC frame (DBC: two little-endian u32, SimTime in us)."""
    if len(data) != 8:
        return None
    return int.from_bytes(data[:4], "little"), int.from_bytes(data[4:8], "little") * 1e-6


def ack_frame_data(step: int) -> bytes:
    return (step & 0xFFFFFFFF).to_bytes(4, "little")


# -- inverters ---------------------------------------------------------------------------------
WHEEL_SPEEDS = "VEH_WHEEL_SPEEDS"
_WHEEL_SPEED_SIGNALS = ("WheelSpeedFL", "WheelSpeedFR", "WheelSpeedRL", "WheelSpeedRR")


def wheel_speed_of(s: dict, wheel: int) -> float:
    """The speed of one wheel (rad/s) from a decoded VEH_WHEEL_SPEEDS frame."""
    return float(s[_WHEEL_SPEED_SIGNALS[wheel]])

INV_STATE_ENABLED = int(InverterState.ENABLED)  # InvState of INV_xx_STATUS (VAL_: 0 OFF, 1 READY, 2 ENABLED, 3 FAULT)


def command_signals(torque: float, mode: int) -> dict:
    return {"Mode": int(mode), "TorqueReq": float(torque)}


def vehicle_signals(out, fx_demand: float, sensed=None) -> dict[str, dict]:
    """Signals of every VEH_ECU message from the plant outputs (`sim_ecu.vehicle.PlantOutputs`);
    the sensor frames from the sensor models' readings (`sim_ecu.sensors.SensorReadings`) when
    given, else the exact plant values (`--sensors ideal`). The truth frames are always exact."""
    fz = out.fz
    src = out if sensed is None else None
    if src is not None:
        ws = out.wheel_speed
        imu = {"YawRate": out.yaw_rate, "Ay": out.ay, "RollRate": out.phi_dot}
        chassis = {"SteeringWheelAngle": out.delta_sw, "VehicleSpeed": out.vx, "Ax": out.ax}
    else:
        ws = sensed.wheel_speed
        imu = {"YawRate": sensed.yaw_rate, "Ay": sensed.ay, "RollRate": sensed.roll_rate}
        chassis = {"SteeringWheelAngle": sensed.delta_sw, "VehicleSpeed": sensed.vx, "Ax": sensed.ax}
    return {
        "VEH_IMU": imu,
        "VEH_CHASSIS": chassis,
        "DRIVER_DEMAND": {"StabCtrlRequest": 1, "FxDemand": fx_demand},
        "VEH_WHEEL_SPEEDS": {
            "WheelSpeedFL": ws[0], "WheelSpeedFR": ws[1], "WheelSpeedRL": ws[2], "WheelSpeedRR": ws[3],
        },
        "SIM_TRUTH_STATE": {"Mu": out.mu, "Sideslip": out.beta, "RollAngle": out.phi, "RollRate": out.phi_dot},
        "SIM_TRUTH_FZ": {"FzFL": fz[0], "FzFR": fz[1], "FzRL": fz[2], "FzRR": fz[3]},
        "SIM_TRUTH_MOTION": {"TrueYawRate": out.yaw_rate, "TrueAy": out.ay, "TrueAx": out.ax},
    }


@dataclass
class VehicleInputs:
    """The latest decoded values the controller node assembles a `VehicleState` from."""

    yaw_rate: float = 0.0
    ay: float = 0.0
    roll_rate: float = 0.0
    delta_sw: float = 0.0
    vx: float = 0.0
    ax: float = 0.0
    fx_demand: float = 0.0
    beta: float = 0.0
    phi: float = 0.0
    phi_dot_truth: float = 0.0
    mu: float = 0.0
    fz: tuple = (0.0, 0.0, 0.0, 0.0)
    wheel_speed: tuple = (0.0, 0.0, 0.0, 0.0)


def update_vehicle_inputs(inp: VehicleInputs, name: str, s: dict) -> None:
    """Fold one decoded frame into `inp` (frames the controller does not read are ignored)."""
    if name == "VEH_IMU":
        inp.yaw_rate, inp.ay, inp.roll_rate = s["YawRate"], s["Ay"], s["RollRate"]
    elif name == "VEH_CHASSIS":
        inp.delta_sw, inp.vx, inp.ax = s["SteeringWheelAngle"], s["VehicleSpeed"], s["Ax"]
    elif name == "DRIVER_DEMAND":
        inp.fx_demand = s["FxDemand"]
    elif name == "SIM_TRUTH_STATE":
        inp.mu, inp.beta, inp.phi, inp.phi_dot_truth = s["Mu"], s["Sideslip"], s["RollAngle"], s["RollRate"]
    elif name == "SIM_TRUTH_FZ":
        inp.fz = (s["FzFL"], s["FzFR"], s["FzRL"], s["FzRR"])
    elif name == "VEH_WHEEL_SPEEDS":
        inp.wheel_speed = (s["WheelSpeedFL"], s["WheelSpeedFR"], s["WheelSpeedRL"], s["WheelSpeedRR"])


# -- controller --------------------------------------------------------------------------------
CONTROLLER_TX = ("CTRL_STATUS", "CTRL_TARGET")
# The estimator's frames: sent only when the controller runs on estimated states (--state estimated)
ESTIMATE_TX = ("CTRL_EST_STATE", "CTRL_EST_FZ", "CTRL_EST_SIGMA")
# The truth frames: the controller's input only with --state truth
TRUTH = ("SIM_TRUTH_STATE", "SIM_TRUTH_FZ", "SIM_TRUTH")
# The exact yaw rate and accelerations: sent only when the sensor frames carry modelled sensors
TRUTH_MOTION = "SIM_TRUTH_MOTION"


def estimate_signals(est) -> dict[str, dict]:
    """Signals of the estimator's frames from a `controller.estimator.Estimate` (clamped to the
    DBC ranges: a diverged estimate is logged at the range's end, never refused)."""
    def clamp(x, lo, hi):
        return lo if x < lo else hi if x > hi else x
    fz = [clamp(f, 0.0, 16382.0) for f in est.fz]
    return {
        "CTRL_EST_STATE": {"Mu": clamp(est.mu, 0.0, 2.55), "Sideslip": clamp(est.beta, -3.2768, 3.2767),
                           "RollAngle": clamp(est.phi, -0.8192, 0.8191), "RollRate": clamp(est.phi_dot, -1.6384, 1.6382)},
        "CTRL_EST_FZ": {"FzFL": fz[0], "FzFR": fz[1], "FzRL": fz[2], "FzRR": fz[3]},
        "CTRL_EST_SIGMA": {"SigmaMu": clamp(est.sigma_mu, 0.0, 0.51), "SigmaSideslip": clamp(est.sigma_beta, 0.0, 0.20475),
                           "SigmaRollAngle": clamp(est.sigma_phi, 0.0, 0.20475), "SigmaFz": clamp(est.sigma_fz, 0.0, 4095.0),
                           "MuExcited": int(bool(est.mu_excited)), "GyroYawOffset": clamp(est.yaw_rate_bias, -0.064, 0.063)},
    }
# What `hil replay` compares of the controller's frames: message -> signals (physical values,
# exact after the codec's quantisation).
REPLAY_COMPARED = {
    **{n: ("Mode", "TorqueReq") for n in CMD},
    "CTRL_STATUS": ("CtrlMode", "SolverStatus", "Fallback"),
    "CTRL_TARGET": ("DmTarget",),
}

def controller_signals(out: ControlOutput, step_time_s: float) -> dict[str, dict]:
    return {
        "CTRL_STATUS": {
            "CtrlMode": int(out.mode),
            "SolverStatus": int(out.solver_status),
            "Fallback": int(bool(out.fallback)),
            "StepTime": step_time_s,
            "YawIndex": out.yaw_index,
            "RollIndex": out.roll_index,
            "LtrPred": out.ltr_pred,
        },
        "CTRL_TARGET": {
            "DmTarget": out.dm_target,
            "YawRateRef": out.yaw_rate_ref,
            "AllocResidualFx": out.residual_fx,
            "AllocResidualMz": out.residual_mz,
        },
    }


# -- recording a run from the bus -----------------------------------------------------------------
_STATUS_WHEEL = {n: i for i, n in enumerate(STATUS)}
_CMD_WHEEL = {n: i for i, n in enumerate(CMD)}
_ZEROS = (0.0,) * 4


def record_frame(sampler, name: str, s: dict) -> None:
    """Fold a decoded frame into a `hil.logs.record.Sampler` (series names of `hil.logs.record`)."""
    i = _STATUS_WHEEL.get(name)  # the eight per-wheel frames first: most of the traffic
    if i is not None:
        latest = sampler.latest  # (`Sampler.update` written out: these come with every step)
        act = list(latest.get("torque_act", _ZEROS))
        spd = list(latest.get("motor_speed", _ZEROS))
        act[i], spd[i] = s["TorqueAct"], s["MotorSpeed"]
        latest["torque_act"], latest["motor_speed"] = tuple(act), tuple(spd)
        return
    i = _CMD_WHEEL.get(name)
    if i is not None:
        latest = sampler.latest
        cmd = list(latest.get("torque_cmd", _ZEROS))
        cmd[i] = s["TorqueReq"]
        latest["torque_cmd"] = tuple(cmd)
        return
    if name == "VEH_IMU":
        # with modelled sensors (SIM_TRUTH_MOTION on the bus) the series stay the exact ones and
        # the readings go to *_meas
        if getattr(sampler, "truth_motion", False):
            sampler.update(yaw_rate_meas=s["YawRate"], ay_meas=s["Ay"], phi_dot_meas=s["RollRate"])
        else:
            sampler.update(yaw_rate=s["YawRate"], ay=s["Ay"], phi_dot=s["RollRate"])
    elif name == "VEH_CHASSIS":
        if getattr(sampler, "truth_motion", False):
            sampler.update(delta_sw=s["SteeringWheelAngle"], vx=s["VehicleSpeed"], ax_meas=s["Ax"])
        else:
            sampler.update(delta_sw=s["SteeringWheelAngle"], vx=s["VehicleSpeed"], ax=s["Ax"])
    elif name == "SIM_TRUTH_MOTION":
        if not getattr(sampler, "truth_motion", False):
            sampler.truth_motion = True
            for k in ("yaw_rate", "ay", "phi_dot", "ax"):  # the readings folded so far were the sensors'
                if k in sampler.latest:
                    sampler.latest[k + "_meas"] = sampler.latest[k]
        sampler.update(yaw_rate=s["TrueYawRate"], ay=s["TrueAy"], ax=s["TrueAx"])
    elif name == "DRIVER_DEMAND":
        sampler.update(fx_demand=s["FxDemand"])
    elif name == "INV_CMD":  # CAN FD (dbc/yric_hil_fd.dbc): the four wheels' commands in one frame
        sampler.update(torque_cmd=(s["TorqueReqFL"], s["TorqueReqFR"], s["TorqueReqRL"], s["TorqueReqRR"]))
    elif name == "SIM_TRUTH_STATE":
        sampler.update(mu=s["Mu"], beta=s["Sideslip"], phi=s["RollAngle"])
        if getattr(sampler, "truth_motion", False):
            sampler.update(phi_dot=s["RollRate"])
    elif name == "SIM_TRUTH_FZ":
        sampler.update(fz=(s["FzFL"], s["FzFR"], s["FzRL"], s["FzRR"]))
    elif name == "VEH_WHEEL_SPEEDS":
        sampler.update(wheel_speed=(s["WheelSpeedFL"], s["WheelSpeedFR"], s["WheelSpeedRL"], s["WheelSpeedRR"]))
    elif name == "CTRL_STATUS":
        sampler.update(mode=s["CtrlMode"], yaw_index=s["YawIndex"], roll_index=s["RollIndex"], ltr_pred=s["LtrPred"])
    elif name == "CTRL_TARGET":
        sampler.update(dm_target=s["DmTarget"], yaw_rate_ref=s["YawRateRef"])
    elif name == "CTRL_EST_STATE":
        sampler.update(mu_est=s["Mu"], beta_est=s["Sideslip"], phi_est=s["RollAngle"], phi_dot_est=s["RollRate"])
    elif name == "CTRL_EST_FZ":
        sampler.update(fz_est=(s["FzFL"], s["FzFR"], s["FzRL"], s["FzRR"]))
    elif name == "CTRL_EST_SIGMA":
        sampler.update(mu_sigma=s["SigmaMu"], beta_sigma=s["SigmaSideslip"], phi_sigma=s["SigmaRollAngle"],
                       fz_sigma=s["SigmaFz"], mu_excited=s["MuExcited"])


# -- the framing a DBC uses: classic frames, or the CAN FD packing ----------------------------
@dataclass(frozen=True)
class Framing:
    """Which frames carry the vehicle's signals. `packs`: an FD frame -> the classic messages
    whose signals it carries (the same signal names), so that one set of functions above serves
    both protocols."""

    name: str
    vehicle_tx: tuple[str, ...]  # what VEH_ECU sends (on its DBC cycle times)
    controller_needs: tuple[str, ...]  # valid and fresh, or the controller commands zero torque
    controller_rx: tuple[str, ...]  # everything the controller listens to
    trigger: str  # the sensor frame that times a log without SYNC frames (hil.logs.record.Recorder)
    packs: dict = field(default_factory=dict)

    def vehicle_signals(self, out, fx_demand: float, sensed=None) -> dict[str, dict]:
        classic = vehicle_signals(out, fx_demand, sensed)
        if not self.packs:
            return classic
        res = {}
        for name in self.vehicle_tx:
            sig: dict = {}
            for m in self.packs.get(name, (name,)):
                sig.update(classic[m])
            res[name] = sig
        res[TRUTH_MOTION] = classic[TRUTH_MOTION]  # its own frame in both protocols
        return res

    def __post_init__(self) -> None:
        if not self.packs:  # the classic framing: the module's functions themselves (one call less per frame)
            object.__setattr__(self, "update_vehicle_inputs", update_vehicle_inputs)
            object.__setattr__(self, "record_frame", record_frame)

    def update_vehicle_inputs(self, inp: VehicleInputs, name: str, s: dict) -> None:
        for m in self.packs.get(name, (name,)):
            update_vehicle_inputs(inp, m, s)

    def record_frame(self, sampler, name: str, s: dict) -> None:
        for m in self.packs.get(name, (name,)):
            record_frame(sampler, m, s)


CLASSIC = Framing("classic", VEHICLE_TX, CONTROLLER_NEEDS, CONTROLLER_NEEDS + ("VEH_WHEEL_SPEEDS",), "VEH_IMU")
FD = Framing(
    "fd",
    vehicle_tx=("VEH_SENSORS", "VEH_WHEEL_SPEEDS", "SIM_TRUTH"),
    controller_needs=("VEH_SENSORS", "SIM_TRUTH"),
    controller_rx=("VEH_SENSORS", "SIM_TRUTH", "VEH_WHEEL_SPEEDS"),
    trigger="VEH_SENSORS",
    packs={"VEH_SENSORS": ("VEH_IMU", "VEH_CHASSIS", "DRIVER_DEMAND"),
           "SIM_TRUTH": ("SIM_TRUTH_STATE", "SIM_TRUTH_FZ")},
)


def framing_of(protocol) -> Framing:
    """The framing of a protocol's (a codec's, a list of message names') DBC: FD if it has VEH_SENSORS."""
    names = protocol.names if hasattr(protocol, "names") else protocol
    return FD if "VEH_SENSORS" in names else CLASSIC
