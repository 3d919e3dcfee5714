"""The values of every log variable of every UAV at one instant, derived from the fleet model.

`log_values` returns an (N, len(LOG_VARS)) array in TOC order, integers rounded and clipped to
their type. The estimate (with its noise and frame), the attitude from the acceleration, thrust,
battery voltage and power state, the controller's target, the Kalman variances, the Flow deck's
range, quality and flow, and the supervisor bitfield. The noise draws from the fleet's generator
in a fixed order (attitude, thrust, battery, range, quality, flow, yaw), so a seeded run repeats.
"""

from __future__ import annotations

import numpy as np

from gs_drivers.sim.crazyflie.services.base import Firmware
from gs_drivers.sim.crazyflie.services.supervisor import supervisor_bits
from gs_drivers.sim.crazyflie.state import UavState
from gs_drivers.sim.crazyflie.toc import LOG_VARS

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


def log_values(fw: Firmware, uavs: list[UavState]) -> np.ndarray:
    """Every log variable of every UAV, (N, len(LOG_VARS)), in TOC order, clipped to its type."""
    f = fw.fleet
    pos, vel = f.estimate()
    cols: dict[str, np.ndarray] = {}
    _estimate(cols, pos, vel)
    _attitude_and_thrust(cols, f)
    _power(cols, f, uavs)
    _controller(cols, f, uavs)
    _flow_deck(cols, f, vel)
    yaw = f.yaw_deg + f.rng.normal(0.0, 0.2, f.n)
    cols["stateEstimate.yaw"] = cols["stabilizer.yaw"] = yaw
    cols["supervisor.info"] = supervisor_bits(f, fw.sim_cfg, np.arange(f.n))
    values = np.column_stack([cols[v.full_name] for v in LOG_VARS]).astype(float)
    for j, v in enumerate(LOG_VARS):
        lim = _INT_LIMITS.get(v.type_id)
        if lim is not None:  # an integer of a NaN estimate: 0 (firmware: undefined)
            values[:, j] = np.clip(np.round(np.nan_to_num(values[:, j], nan=0.0)), *lim)
    return values


def _estimate(cols: dict, pos: np.ndarray, vel: np.ndarray) -> None:
    for k, axis in enumerate("xyz"):
        cols[f"stateEstimate.{axis}"] = pos[:, k]
        cols[f"stateEstimate.v{axis}"] = vel[:, k]
        cols[f"stateEstimateZ.{axis}"] = pos[:, k] * 1000  # mm
    # stateEstimate.yaw is set with stabilizer.yaw (its noise is drawn last)


def _attitude_and_thrust(cols: dict, f) -> None:
    acc, n = f.acc, f.n
    tilt_noise = f.rng.normal(0.0, 0.3, (n, 2))
    pitch = np.degrees(np.arctan2(acc[:, 0], _G + acc[:, 2])) + tilt_noise[:, 0]
    roll = -np.degrees(np.arctan2(acc[:, 1], _G + acc[:, 2])) + tilt_noise[:, 1]
    thrust = np.where(f.motors_on, HOVER_THRUST_PWM * (_G + acc[:, 2]) / _G + f.rng.normal(0, 300, n), 0.0)
    cols["stateEstimate.roll"] = cols["stabilizer.roll"] = roll
    cols["stateEstimate.pitch"] = cols["stabilizer.pitch"] = pitch
    cols["stabilizer.thrust"] = thrust


def _power(cols: dict, f, uavs: list[UavState]) -> None:
    vbat = f.battery_v - np.where(f.motors_on, BATTERY_SAG_V, 0.0) + f.rng.normal(0.0, VBAT_NOISE_V, f.n)
    low_v = np.array([u.param("pm.lowVoltage") for u in uavs])
    crit_v = np.array([u.param("pm.criticalLowVoltage") for u in uavs])
    cols["pm.vbat"] = vbat
    cols["pm.state"] = np.where(vbat < crit_v, 4, np.where(vbat < low_v, 3, 0))  # 4 shutdown, 3 low power, 0 battery
    cols["pm.batteryLevel"] = np.clip((vbat - 3.0) / 1.2 * 100.0, 0, 100)


def _controller(cols: dict, f, uavs: list[UavState]) -> None:
    ctrl = f.ctrl_target - f.est_origin + f.drift  # the controller's target, in the estimator frame
    var = f.kalman_var_m2()  # large right after kalman.resetEstimation, settled within ~1 s
    rp = np.array([u.ctrl_rp_deg for u in uavs], float).reshape(f.n, 2)
    for k, axis in enumerate("xyz"):
        cols[f"ctrltarget.{axis}"] = ctrl[:, k]
        cols[f"kalman.varP{axis.upper()}"] = var[:, k]
    cols["ctrltarget.roll"] = rp[:, 0]
    cols["ctrltarget.pitch"] = rp[:, 1]


def _flow_deck(cols: dict, f, vel: np.ndarray) -> None:
    rng, n = f.rng, f.n
    z_true = f.pos[:, 2]
    cols["range.zrange"] = np.maximum(z_true + rng.normal(0.0, 0.002, n), 0.0) * 1000.0
    cols["motion.squal"] = np.where(z_true > 0.08, 110 + rng.normal(0, 8, n), rng.uniform(0, 20, n))
    hz = np.maximum(z_true, 0.1)
    flow = vel[:, :2] / hz[:, None] * 4.0 + rng.normal(0, 0.5, (n, 2))
    cols["motion.deltaX"] = flow[:, 0]
    cols["motion.deltaY"] = flow[:, 1]
