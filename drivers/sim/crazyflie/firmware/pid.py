"""The firmware's PID controller (controller_pid.c with its position/velocity and attitude/rate
loops, pid.c, cf2 gains from platform_defaults_cf2.h), re-implemented in float32 as it runs.

Loop rates: position+velocity at 100 Hz (tick % 10 == 0, dt 0.01 s, D term through lpf2p
20 Hz), attitude+rate at 500 Hz (tick % 2 == 0, dt 0.002 s, no filters), thrust copied every tick.
In modeAbs the position PID's output replaces the setpoint's velocity and the acceleration is
never read (no feed-forward). A change of the setpoint's mode (the first call counts, the previous
mode starts zeroed), or thrust 0, resets every PID and filter. int16 outputs saturate at +-32767
(truncating), the yaw output is negated, the yaw setpoint is wrapped by capAngle.

One UAV's controller lives in a float32 row of width PID_STATE_WIDTH (the firmware's file-static
variables); `pid_update(state, sp, st, tick, out)` reads a setpoint row and a state row
(layout.py) and writes the control row `out`, which the caller keeps across ticks like
stabilizer.c's static control_t (odd ticks leave roll/pitch/yaw as they were).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from . import layout as L
from .lpf2p import LPF2P_WIDTH, lpf2p_apply, lpf2p_init, lpf2p_reset_delays

f32 = np.float32

# One PidObject: desired, prevMeasured, integ, then the D-term filter.
_DES, _PREV, _INTEG, _FILT = 0, 1, 2, 3
PID_OBJ_WIDTH = 3 + LPF2P_WIDTH
# PidObjects, in the order of the state row.
PID_X, PID_Y, PID_Z, PID_VX, PID_VY, PID_VZ = 0, 1, 2, 3, 4, 5
PID_ROLL, PID_PITCH, PID_YAW, PID_ROLL_RATE, PID_PITCH_RATE, PID_YAW_RATE = 6, 7, 8, 9, 10, 11
_N_PID = 12
# Controller statics after the PidObjects.
PID_ATT_DES = _N_PID * PID_OBJ_WIDTH  # attitudeDesired roll, pitch, yaw [deg]
PID_RATE_DES = PID_ATT_DES + 3  # rateDesired roll, pitch, yaw [deg/s]
PID_ACT_THRUST = PID_RATE_DES + 3  # actuatorThrust
PID_PREV_MODE = PID_ACT_THRUST + 1  # previous setpoint mode x, y, z, roll, pitch, yaw, quat
PID_BODY = PID_PREV_MODE + 7  # posCtl bodyX, bodyY, bodyVX, bodyVY
PID_STATE_WIDTH = PID_BODY + 4

# Gains (kp, ki, kd), integral limits and output limits per PidObject, as float32 like the firmware.
_KP = np.array([2.0, 2.0, 2.0, 25.0, 25.0, 25.0, 6.0, 6.0, 6.0, 250.0, 250.0, 120.0], np.float32)
_KI = np.array([0.0, 0.0, 0.5, 1.0, 1.0, 15.0, 3.0, 3.0, 1.0, 500.0, 500.0, 16.7], np.float32)
_KD = np.array([0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.35, 2.5, 2.5, 0.0], np.float32)
_ILIM = np.array([5000.0] * 6 + [20.0, 20.0, 360.0, 33.3, 33.3, 166.7], np.float32)
_VEL_MAX_OVERHEAD = f32(1.10)
_RP_LIMIT = f32(20.0)  # PID_VEL_ROLL_MAX / PID_VEL_PITCH_MAX [deg]
_OLIM = np.array(
    [f32(1.0) * _VEL_MAX_OVERHEAD] * 3  # x, y, z: velocity [m/s] (z: fmaxf(zVelMax, 0.5) * 1.1)
    + [_RP_LIMIT * _VEL_MAX_OVERHEAD] * 2  # vx, vy: attitude [deg]
    + [f32(65535 // 2) / f32(1000.0)]  # vz: UINT16_MAX / 2 / thrustScale
    + [0.0] * 6,  # attitude and rate PIDs: no output limit
    np.float32,
)
_POS_DT = f32(1.0) / f32(100.0)
_ATT_DT = f32(1.0) / f32(500.0)
_THRUST_SCALE = f32(1000.0)
_THRUST_BASE = f32(36000.0)
_THRUST_MIN = f32(20000.0)
_PWM_MAX = f32(65535.0)
_INT16_MAX = f32(32767.0)
_DEG_PER_RAD = f32(180.0) / f32(np.pi)
_PI = f32(np.pi)
_ZERO = f32(0.0)


@njit(cache=True)
def pid_reset(state):
    """controllerPidInit on a fresh process: everything zero, the pos/vel D filters initialised."""
    state[:] = f32(0.0)
    for k in range(PID_VZ + 1):
        lpf2p_init(state, k * PID_OBJ_WIDTH + _FILT, 100.0, 20.0)


@njit(cache=True)
def _constrain(v, lo, hi):
    return min(hi, max(lo, v))


@njit(cache=True)
def _pid_step(state, k, desired, measured, dt, is_yaw):
    """pidSetDesired + pidUpdate of PidObject k."""
    b = k * PID_OBJ_WIDTH
    state[b + _DES] = desired
    error = desired - measured
    if is_yaw:
        if error > f32(180.0):
            error -= f32(360.0)
        elif error < f32(-180.0):
            error += f32(360.0)
    output = _KP[k] * error
    delta = -(measured - state[b + _PREV])
    if is_yaw:
        if delta > f32(180.0):
            delta -= f32(360.0)
        elif delta < f32(-180.0):
            delta += f32(360.0)
    deriv = delta / dt
    if k <= PID_VZ:  # the position/velocity PIDs filter their D term
        deriv = lpf2p_apply(state, b + _FILT, deriv)
    if np.isnan(deriv):
        deriv = _ZERO
    output = output + _KD[k] * deriv
    integ = state[b + _INTEG] + error * dt
    integ = _constrain(integ, -_ILIM[k], _ILIM[k])
    state[b + _INTEG] = integ
    output = output + _KI[k] * integ
    output = output + _ZERO * desired  # kff is 0 for every cf2 PID
    if _OLIM[k] != _ZERO:
        output = _constrain(output, -_OLIM[k], _OLIM[k])
    state[b + _PREV] = measured
    return output


@njit(cache=True)
def _pid_reset_obj(state, k, actual):
    b = k * PID_OBJ_WIDTH
    state[b + _PREV] = actual
    state[b + _INTEG] = _ZERO


@njit(cache=True)
def _reinitialize(state, st):
    """controllerPidReinitialize: reset all PIDs to the state, pos/vel filters to zero."""
    _pid_reset_obj(state, PID_X, st[L.ST_POS])
    _pid_reset_obj(state, PID_Y, st[L.ST_POS + 1])
    _pid_reset_obj(state, PID_Z, st[L.ST_POS + 2])
    for k in range(PID_VX, PID_VZ + 1):
        _pid_reset_obj(state, k, _ZERO)
    for k in range(PID_VZ + 1):
        lpf2p_reset_delays(state, k * PID_OBJ_WIDTH + _FILT)
    _pid_reset_obj(state, PID_ROLL, st[L.ST_ATT])
    _pid_reset_obj(state, PID_PITCH, st[L.ST_ATT + 1])
    _pid_reset_obj(state, PID_YAW, st[L.ST_ATT + 2])
    for k in range(PID_ROLL_RATE, PID_YAW_RATE + 1):
        _pid_reset_obj(state, k, _ZERO)
    state[PID_ATT_DES] = st[L.ST_ATT]
    state[PID_ATT_DES + 1] = st[L.ST_ATT + 1]


@njit(cache=True)
def _cap_angle(a):
    while a > f32(180.0):
        a -= f32(360.0)
    while a < f32(-180.0):
        a += f32(360.0)
    return a


@njit(cache=True)
def _sat_int16(v):
    """saturateSignedInt16: clamp to +-32767, else truncate toward zero."""
    if v > _INT16_MAX:
        return _INT16_MAX
    if v < -_INT16_MAX:
        return -_INT16_MAX
    return f32(int(v))


@njit(cache=True)
def _mode_changed(state, sp):
    changed = False
    for j in range(7):
        if state[PID_PREV_MODE + j] != sp[L.SP_MODE_X + j]:
            changed = True
        state[PID_PREV_MODE + j] = sp[L.SP_MODE_X + j]
    return changed


@njit(cache=True)
def _position_controller(state, sp, st):
    """positionController + velocityController: attitudeDesired roll/pitch and actuatorThrust."""
    yaw_rad = st[L.ST_ATT + 2] * _PI / f32(180.0)
    cy = np.cos(yaw_rad)
    sy = np.sin(yaw_rad)
    spx, spy = sp[L.SP_POS], sp[L.SP_POS + 1]
    setp_bx = spx * cy + spy * sy
    setp_by = -spx * sy + spy * cy
    px, py = st[L.ST_POS], st[L.ST_POS + 1]
    body_x = px * cy + py * sy
    body_y = -px * sy + py * cy
    state[PID_BODY] = body_x
    state[PID_BODY + 1] = body_y
    gvx, gvy = sp[L.SP_VEL], sp[L.SP_VEL + 1]
    vx, vy, vz = gvx, gvy, sp[L.SP_VEL + 2]
    body = sp[L.SP_VEL_BODY] != _ZERO
    if sp[L.SP_MODE_X] == L.MODE_ABS:
        vx = _pid_step(state, PID_X, setp_bx, body_x, _POS_DT, False)
    elif not body:
        vx = gvx * cy + gvy * sy
    if sp[L.SP_MODE_Y] == L.MODE_ABS:
        vy = _pid_step(state, PID_Y, setp_by, body_y, _POS_DT, False)
    elif not body:
        vy = gvy * cy - gvx * sy
    if sp[L.SP_MODE_Z] == L.MODE_ABS:
        vz = _pid_step(state, PID_Z, sp[L.SP_POS + 2], st[L.ST_POS + 2], _POS_DT, False)
    # velocityController
    svx, svy = st[L.ST_VEL], st[L.ST_VEL + 1]
    body_vx = svx * cy + svy * sy
    body_vy = -svx * sy + svy * cy
    state[PID_BODY + 2] = body_vx
    state[PID_BODY + 3] = body_vy
    pitch = -_pid_step(state, PID_VX, vx, body_vx, _POS_DT, False)
    roll = -_pid_step(state, PID_VY, vy, body_vy, _POS_DT, False)
    state[PID_ATT_DES] = _constrain(roll, -_RP_LIMIT, _RP_LIMIT)
    state[PID_ATT_DES + 1] = _constrain(pitch, -_RP_LIMIT, _RP_LIMIT)
    thrust_raw = _pid_step(state, PID_VZ, vz, st[L.ST_VEL + 2], _POS_DT, False)
    thrust = thrust_raw * _THRUST_SCALE + _THRUST_BASE
    if thrust < _THRUST_MIN:
        thrust = _THRUST_MIN
    state[PID_ACT_THRUST] = _constrain(thrust, _ZERO, _PWM_MAX)


@njit(cache=True)
def _desired_yaw(state, sp):
    """The attitude tick's yaw setpoint (yawMaxDelta is 0 on cf2: no clamp to the current yaw)."""
    yaw = state[PID_ATT_DES + 2]
    if sp[L.SP_MODE_YAW] == L.MODE_VELOCITY:
        yaw = _cap_angle(yaw + sp[L.SP_ATT_RATE + 2] * _ATT_DT)
    elif sp[L.SP_MODE_YAW] == L.MODE_ABS:
        yaw = sp[L.SP_ATT + 2]
    elif sp[L.SP_MODE_QUAT] == L.MODE_ABS:
        qx, qy, qz, qw = sp[L.SP_QUAT], sp[L.SP_QUAT + 1], sp[L.SP_QUAT + 2], sp[L.SP_QUAT + 3]
        yaw_rad = np.arctan2(f32(2.0) * (qw * qz + qx * qy), f32(1.0) - f32(2.0) * (qy * qy + qz * qz))
        yaw = yaw_rad * _DEG_PER_RAD
    state[PID_ATT_DES + 2] = _cap_angle(yaw)


@njit(cache=True)
def _attitude_rate(state, sp, st, out):
    """The 500 Hz part: attitude PIDs -> rateDesired, rate PIDs on the gyro -> int16 outputs."""
    if sp[L.SP_MODE_Z] == L.MODE_DISABLE:
        state[PID_ACT_THRUST] = sp[L.SP_THRUST]
    if sp[L.SP_MODE_X] == L.MODE_DISABLE or sp[L.SP_MODE_Y] == L.MODE_DISABLE:
        state[PID_ATT_DES] = sp[L.SP_ATT]
        state[PID_ATT_DES + 1] = sp[L.SP_ATT + 1]
    rr = _pid_step(state, PID_ROLL, state[PID_ATT_DES], st[L.ST_ATT], _ATT_DT, False)
    pr = _pid_step(state, PID_PITCH, state[PID_ATT_DES + 1], st[L.ST_ATT + 1], _ATT_DT, False)
    yr = _pid_step(state, PID_YAW, state[PID_ATT_DES + 2], st[L.ST_ATT + 2], _ATT_DT, True)
    if sp[L.SP_MODE_ROLL] == L.MODE_VELOCITY:
        rr = sp[L.SP_ATT_RATE]
    if sp[L.SP_MODE_PITCH] == L.MODE_VELOCITY:
        pr = sp[L.SP_ATT_RATE + 1]
    state[PID_RATE_DES] = rr
    state[PID_RATE_DES + 1] = pr
    state[PID_RATE_DES + 2] = yr
    out[L.CT_ROLL] = _sat_int16(_pid_step(state, PID_ROLL_RATE, rr, st[L.ST_GYRO], _ATT_DT, False))
    out[L.CT_PITCH] = _sat_int16(_pid_step(state, PID_PITCH_RATE, pr, -st[L.ST_GYRO + 1], _ATT_DT, False))
    out[L.CT_YAW] = -_sat_int16(_pid_step(state, PID_YAW_RATE, yr, st[L.ST_GYRO + 2], _ATT_DT, False))


@njit(cache=True)
def pid_reads_attitude_odd(state, sp):
    """Whether `pid_update` on an odd (non-attitude) tick reads the state's attitude: only when it
    reinitialises, on a setpoint mode change or a zero actuator thrust (the thrust is set on even ticks)."""
    if state[PID_ACT_THRUST] == _ZERO:
        return True
    for j in range(7):
        if state[PID_PREV_MODE + j] != sp[L.SP_MODE_X + j]:
            return True
    return False


@njit(cache=True)
def pid_update(state, sp, st, tick, out):
    """controllerPid for one stabilizer tick."""
    if _mode_changed(state, sp):
        _reinitialize(state, st)
    attitude_tick = tick % 2 == 0
    if attitude_tick:
        _desired_yaw(state, sp)
    if tick % 10 == 0:
        _position_controller(state, sp, st)
    if attitude_tick:
        _attitude_rate(state, sp, st, out)
    out[L.CT_THRUST] = state[PID_ACT_THRUST]
    if out[L.CT_THRUST] == _ZERO:
        out[L.CT_THRUST] = _ZERO
        out[L.CT_ROLL] = _ZERO
        out[L.CT_PITCH] = _ZERO
        out[L.CT_YAW] = _ZERO
        _reinitialize(state, st)
        state[PID_ATT_DES + 2] = st[L.ST_ATT + 2]
