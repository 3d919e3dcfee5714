"""The values of every log variable of every UAV at one instant, derived from the fleet model.

`log_values` returns an (N, len(LOG_VARS)) array in TOC order, integers rounded and clipped to
their type. The variables the model computes are live (`LIVE`): the estimate (with its noise and
frame) as stateEstimate, stateEstimateZ and kalman.state*, the attitude from the acceleration
(legacy CF2 pitch: positive nose up), thrust and motors, the accelerometer, battery voltage and
power state, the controller's target (ctrltarget, posCtl, controller), the Kalman variances, the
Flow deck's range, quality and flow, and the supervisor bitfield (also as sys.*). Every other
variable of the firmware's table reads 0, as an idle firmware variable of a deck that is absent or
a module that does not run does. The noise draws from the fleet's generator in a fixed order
(attitude, thrust, battery, range, quality, flow, yaw), so a seeded run repeats.

Kalman variances: kalman.varX/Y/Z are position variances, kalman.varPX/PY/PZ velocity variances,
from the fleet's `kalman_pos_var_m2` (varX/Y/Z) and `kalman_vel_var` (varPX/PY/PZ).
"""

from __future__ import annotations

import numpy as np

from gs_drivers.sim.crazyflie import crtp
from gs_drivers.sim.crazyflie.services.base import Firmware
from gs_drivers.sim.crazyflie.services.supervisor import supervisor_bits
from gs_drivers.sim.crazyflie.state import UavState
from gs_drivers.sim.crazyflie.toc import LOG_INDEX, LOG_VARS

HOVER_THRUST_PWM = 38000.0
BATTERY_SAG_V = 0.15  # loaded-voltage sag while the motors run
VBAT_NOISE_V = 0.004
_G = 9.81
_INT_LIMITS = {
    1: (0, 255),
    2: (0, 65535),
    3: (0, 2**32 - 1),
    4: (-128, 127),
    5: (-32768, 32767),
    6: (-(2**31), 2**31 - 1),
}
_INT_COLS = np.array([j for j, v in enumerate(LOG_VARS) if v.type_id in _INT_LIMITS], int)
_INT_LO = np.array([_INT_LIMITS[LOG_VARS[j].type_id][0] for j in _INT_COLS], float)
_INT_HI = np.array([_INT_LIMITS[LOG_VARS[j].type_id][1] for j in _INT_COLS], float)


def log_values(fw: Firmware, uavs: list[UavState]) -> np.ndarray:
    """Every log variable of every UAV, (N, len(LOG_VARS)), in TOC order, clipped to its type."""
    cols = live_columns(fw, uavs)
    values = np.zeros((fw.fleet.n, len(LOG_VARS)))
    for name, col in cols.items():
        values[:, LOG_INDEX[name]] = col
    ints = values[:, _INT_COLS]  # an integer of a NaN estimate: 0 (firmware: undefined)
    values[:, _INT_COLS] = np.clip(np.round(np.nan_to_num(ints, nan=0.0)), _INT_LO, _INT_HI)
    return values


def live_columns(fw: Firmware, uavs: list[UavState]) -> dict[str, np.ndarray]:
    """The live variables by full name, each (N,)."""
    f = fw.fleet
    pos, vel = f.estimate()
    cols: dict[str, np.ndarray] = {}
    _estimate(cols, pos, vel, f.acc)
    _attitude_and_thrust(cols, f)
    _power(cols, f, uavs)
    _controller(cols, f, uavs, pos, fw.sim_cfg)
    _flow_deck(cols, f, vel)
    yaw = f.yaw_deg + f.rng.normal(0.0, 0.2, f.n)
    cols["stateEstimate.yaw"] = cols["stabilizer.yaw"] = cols["controller.yaw"] = yaw
    _quaternion_and_body_velocity(cols, vel)
    bits = supervisor_bits(f, fw.sim_cfg, np.arange(f.n))
    cols["supervisor.info"] = bits
    cols["sys.canfly"] = (bits >> crtp.SB_CAN_FLY) & 1
    cols["sys.isFlying"] = (bits >> crtp.SB_IS_FLYING) & 1
    cols["sys.isTumbled"] = (bits >> crtp.SB_IS_TUMBLED) & 1
    return cols


def _estimate(cols: dict, pos: np.ndarray, vel: np.ndarray, acc: np.ndarray) -> None:
    for k, axis in enumerate("xyz"):
        cols[f"stateEstimate.{axis}"] = cols[f"kalman.state{axis.upper()}"] = pos[:, k]
        cols[f"stateEstimate.v{axis}"] = vel[:, k]
        cols[f"stateEstimate.a{axis}"] = acc[:, k] / _G  # world frame, in g, gravity removed
        cols[f"stateEstimateZ.{axis}"] = pos[:, k] * 1000  # mm
        cols[f"stateEstimateZ.v{axis}"] = vel[:, k] * 1000  # mm/s
        cols[f"stateEstimateZ.a{axis}"] = acc[:, k] * 1000  # mm/s^2
    # stateEstimate.yaw is set with stabilizer.yaw (its noise is drawn last)


def _attitude_and_thrust(cols: dict, f) -> None:
    acc, n = f.acc, f.n
    tilt_noise = f.rng.normal(0.0, 0.3, (n, 2))
    # Legacy CF2 angles: +pitch is nose up, so accelerating along +x is a negative pitch; +roll
    # (right side down) accelerates along -y.
    pitch = -np.degrees(np.arctan2(acc[:, 0], _G + acc[:, 2])) + tilt_noise[:, 0]
    roll = -np.degrees(np.arctan2(acc[:, 1], _G + acc[:, 2])) + tilt_noise[:, 1]
    thrust = np.where(f.motors_on, HOVER_THRUST_PWM * (_G + acc[:, 2]) / _G + f.rng.normal(0, 300, n), 0.0)
    cols["stateEstimate.roll"] = cols["stabilizer.roll"] = cols["controller.roll"] = roll
    cols["stateEstimate.pitch"] = cols["stabilizer.pitch"] = cols["controller.pitch"] = pitch
    cols["stabilizer.thrust"] = cols["controller.cmd_thrust"] = cols["controller.actuatorThrust"] = thrust
    motor = np.clip(thrust, 0.0, 65535.0)
    for m in "1234":
        cols[f"motor.m{m}"] = cols[f"motor.m{m}req"] = motor
    specific_force = (_G + acc[:, 2]) / _G  # the accelerometer along body z, in g: 1 at rest, 0 falling
    cols["acc.z"] = specific_force
    cols["supervisor.accNorm"] = np.abs(specific_force)


def _power(cols: dict, f, uavs: list[UavState]) -> None:
    vbat = f.battery_v - np.where(f.motors_on, BATTERY_SAG_V, 0.0) + f.rng.normal(0.0, VBAT_NOISE_V, f.n)
    low_v = np.array([u.param("pm.lowVoltage") for u in uavs])
    crit_v = np.array([u.param("pm.criticalLowVoltage") for u in uavs])
    cols["pm.vbat"] = vbat
    cols["pm.vbatMV"] = vbat * 1000.0
    cols["pm.state"] = np.where(vbat < crit_v, 4, np.where(vbat < low_v, 3, 0))  # 4 shutdown, 3 low power, 0 battery
    cols["pm.batteryLevel"] = np.clip((vbat - 3.0) / 1.2 * 100.0, 0, 100)


def _kalman_variances(f) -> tuple[np.ndarray, np.ndarray]:
    return f.kalman_pos_var_m2(), f.kalman_vel_var()


def _controller(cols: dict, f, uavs: list[UavState], pos: np.ndarray, sim_cfg) -> None:
    ctrl = f.ctrl_target - f.est_origin + f.drift  # the controller's target, in the estimator frame
    pos_var, vel_var = _kalman_variances(f)  # large right after kalman.resetEstimation, then settling
    rp = np.array([u.ctrl_rp_deg for u in uavs], float).reshape(f.n, 2)
    low = (f.source == 2)[:, None]  # a streamed setpoint: its velocity and acceleration are the target's
    sp_vel = np.where(low, f.sp_vel, 0.0)
    sp_acc = np.where(low, f.sp_acc, 0.0)
    kp = np.array([sim_cfg.pos_gain_xy_1_s, sim_cfg.pos_gain_xy_1_s, sim_cfg.pos_gain_z_1_s])
    vel_cmd = np.where(f.motors_on[:, None], kp * (ctrl - np.nan_to_num(pos)), 0.0)  # the position loop's output
    for k, axis in enumerate("xyz"):
        a = axis.upper()
        cols[f"ctrltarget.{axis}"] = cols[f"posCtl.target{a}"] = ctrl[:, k]
        cols[f"ctrltargetZ.{axis}"] = ctrl[:, k] * 1000  # mm
        cols[f"ctrltarget.v{axis}"] = sp_vel[:, k]
        cols[f"ctrltargetZ.v{axis}"] = sp_vel[:, k] * 1000
        cols[f"ctrltarget.a{axis}"] = sp_acc[:, k]
        cols[f"ctrltargetZ.a{axis}"] = sp_acc[:, k] * 1000
        cols[f"posCtl.targetV{a}"] = vel_cmd[:, k]
        cols[f"kalman.var{a}"] = pos_var[:, k]
        cols[f"kalman.varP{a}"] = vel_var[:, k]
    cols["ctrltarget.roll"] = rp[:, 0]
    cols["ctrltarget.pitch"] = rp[:, 1]
    cols["ctrltarget.yaw"] = f.yaw_deg


def _flow_deck(cols: dict, f, vel: np.ndarray) -> None:
    rng, n = f.rng, f.n
    z_true = f.pos[:, 2]
    cols["range.zrange"] = np.maximum(z_true + rng.normal(0.0, 0.002, n), 0.0) * 1000.0
    cols["motion.squal"] = np.where(z_true > 0.08, 110 + rng.normal(0, 8, n), rng.uniform(0, 20, n))
    hz = np.maximum(z_true, 0.1)
    flow = vel[:, :2] / hz[:, None] * 4.0 + rng.normal(0, 0.5, (n, 2))
    cols["motion.deltaX"] = flow[:, 0]
    cols["motion.deltaY"] = flow[:, 1]


def _quaternion_and_body_velocity(cols: dict, vel: np.ndarray) -> None:
    """stateEstimate.q* / kalman.q0..q3 from the logged angles (body to world, right-handed, so the
    legacy pitch is negated), kalman.statePX/PY/PZ: the velocity in the body frame."""
    roll = np.radians(cols["stateEstimate.roll"])
    pitch = -np.radians(cols["stateEstimate.pitch"])
    yaw = np.radians(cols["stateEstimate.yaw"])
    cr, sr = np.cos(roll / 2), np.sin(roll / 2)
    cp, sp = np.cos(pitch / 2), np.sin(pitch / 2)
    cy, sy = np.cos(yaw / 2), np.sin(yaw / 2)
    qw = cr * cp * cy + sr * sp * sy
    qx = sr * cp * cy - cr * sp * sy
    qy = cr * sp * cy + sr * cp * sy
    qz = cr * cp * sy - sr * sp * cy
    for name, q in (("qx", qx), ("qy", qy), ("qz", qz), ("qw", qw)):
        cols[f"stateEstimate.{name}"] = q
    cols["kalman.q0"], cols["kalman.q1"], cols["kalman.q2"], cols["kalman.q3"] = qw, qx, qy, qz
    c, s = np.cos(yaw), np.sin(yaw)  # body frame, level approximation (yaw only)
    cols["kalman.statePX"] = c * vel[:, 0] + s * vel[:, 1]
    cols["kalman.statePY"] = -s * vel[:, 0] + c * vel[:, 1]
    cols["kalman.statePZ"] = vel[:, 2]
