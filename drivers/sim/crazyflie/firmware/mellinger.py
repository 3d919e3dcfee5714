"""The firmware's Mellinger controller (controller_mellinger.c), re-implemented as numba kernels.

One controller per UAV, its gains and helpers in a float32 row of width `MEL_STATE_WIDTH` (columns
`MEL_*` below; `CTRLMEL_PARAMS` and `CTRLMEL_LOGS` map the firmware's ctrlMel parameter and log
names to them).
`mellinger_update` is the firmware's `controllerMellinger` for one UAV and one 1 kHz stabilizer tick:

- it runs the whole controller at ATTITUDE_RATE (500 Hz: even ticks), the position integrators
  included (dt = 0.002 s); on odd ticks it returns without touching the control row;
- position, velocity and acceleration feed-forward are used only when `mode.x == modeAbs`; manual
  attitude (roll and pitch abs, z disabled) flies the setpoint's attitude; any other combination
  holds the setpoint's z at the current yaw (so a velocity-mode setpoint is ignored);
- yaw comes from attitude.yaw (abs), the state's yaw plus rate * dt (velocity), or the setpoint
  quaternion (`mode.quat`, as the full-state packet sets it); the state's attitude is read from
  its quaternion (roll and pitch of `state.attitude` are not used);
- roll/pitch/yaw are clamped to +-32000 and truncated to int16; they are 0, and the integrators
  reset, when thrust <= 0; with `mode.z == modeDisable` the thrust is the setpoint's.

Arithmetic is float32 in the firmware's order, so the outputs match its own code (golden data).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from . import layout as L

# Gains (ctrlMel parameters), defaults below.
MEL_MASS = 0  # kg
MEL_MASS_THRUST = 1  # PWM per N
MEL_KP_XY, MEL_KD_XY, MEL_KI_XY, MEL_I_RANGE_XY = 2, 3, 4, 5
MEL_KP_Z, MEL_KD_Z, MEL_KI_Z, MEL_I_RANGE_Z = 6, 7, 8, 9
MEL_KR_XY, MEL_KW_XY, MEL_KI_M_XY, MEL_I_RANGE_M_XY = 10, 11, 12, 13
MEL_KR_Z, MEL_KW_Z, MEL_KI_M_Z, MEL_I_RANGE_M_Z = 14, 15, 16, 17
MEL_KD_OMEGA_RP = 18
# Helpers and log values.
MEL_I_ERR = 19  # position integrators x, y, z [m s]
MEL_PREV_OMEGA_ROLL, MEL_PREV_OMEGA_PITCH = 22, 23  # [rad/s]
MEL_PREV_SP_OMEGA_ROLL, MEL_PREV_SP_OMEGA_PITCH = 24, 25  # [rad/s]
MEL_I_ERR_M = 26  # attitude integrators x, y, z [rad s]
MEL_Z_AXIS_DES = 29  # desired body z axis x, y, z (world)
MEL_CMD_THRUST, MEL_CMD_ROLL, MEL_CMD_PITCH, MEL_CMD_YAW = 32, 33, 34, 35
MEL_R_ROLL, MEL_R_PITCH, MEL_R_YAW = 36, 37, 38  # [rad/s], pitch with the legacy sign
MEL_ACCELZ = 39  # [g]
MEL_STATE_WIDTH = 40

# The static initialiser of the firmware's instance (cf2: CF_MASS 0.029 kg).
MEL_DEFAULTS = {
    MEL_MASS: 0.029,
    MEL_MASS_THRUST: 132000.0,
    MEL_KP_XY: 0.4,
    MEL_KD_XY: 0.2,
    MEL_KI_XY: 0.05,
    MEL_I_RANGE_XY: 2.0,
    MEL_KP_Z: 1.25,
    MEL_KD_Z: 0.4,
    MEL_KI_Z: 0.05,
    MEL_I_RANGE_Z: 0.4,
    MEL_KR_XY: 70000.0,
    MEL_KW_XY: 20000.0,
    MEL_KI_M_XY: 0.0,
    MEL_I_RANGE_M_XY: 1.0,
    MEL_KR_Z: 60000.0,
    MEL_KW_Z: 12000.0,
    MEL_KI_M_Z: 500.0,
    MEL_I_RANGE_M_Z: 1500.0,
    MEL_KD_OMEGA_RP: 200.0,
}
# The ctrlMel parameter and log tables: firmware name -> column of the state row.
CTRLMEL_PARAMS = {
    "kp_xy": MEL_KP_XY,
    "kd_xy": MEL_KD_XY,
    "ki_xy": MEL_KI_XY,
    "i_range_xy": MEL_I_RANGE_XY,
    "kp_z": MEL_KP_Z,
    "kd_z": MEL_KD_Z,
    "ki_z": MEL_KI_Z,
    "i_range_z": MEL_I_RANGE_Z,
    "mass": MEL_MASS,
    "massThrust": MEL_MASS_THRUST,
    "kR_xy": MEL_KR_XY,
    "kR_z": MEL_KR_Z,
    "kw_xy": MEL_KW_XY,
    "kw_z": MEL_KW_Z,
    "ki_m_xy": MEL_KI_M_XY,
    "ki_m_z": MEL_KI_M_Z,
    "kd_omega_rp": MEL_KD_OMEGA_RP,
    "i_range_m_xy": MEL_I_RANGE_M_XY,
    "i_range_m_z": MEL_I_RANGE_M_Z,
}
CTRLMEL_LOGS = {
    "cmd_thrust": MEL_CMD_THRUST,
    "cmd_roll": MEL_CMD_ROLL,
    "cmd_pitch": MEL_CMD_PITCH,
    "cmd_yaw": MEL_CMD_YAW,
    "r_roll": MEL_R_ROLL,
    "r_pitch": MEL_R_PITCH,
    "r_yaw": MEL_R_YAW,
    "accelz": MEL_ACCELZ,
    "zdx": MEL_Z_AXIS_DES,
    "zdy": MEL_Z_AXIS_DES + 1,
    "zdz": MEL_Z_AXIS_DES + 2,
    "i_err_x": MEL_I_ERR,
    "i_err_y": MEL_I_ERR + 1,
    "i_err_z": MEL_I_ERR + 2,
}
_DEFAULT_ROW = np.zeros(MEL_STATE_WIDTH, np.float32)
for _col, _value in MEL_DEFAULTS.items():
    _DEFAULT_ROW[_col] = _value

_F0, _F1, _F2 = np.float32(0.0), np.float32(1.0), np.float32(2.0)
_DT_S = np.float32(np.float32(1.0) / np.float32(500.0))  # 1.0f / ATTITUDE_RATE
_PI = np.float32(math.pi)  # M_PI_F
_DEG2RAD = np.float32(_PI / np.float32(180.0))  # radians(): (M_PI_F / 180.0f) * deg
_RAD2DEG = np.float32(np.float32(180.0) / _PI)
_G = np.float32(9.81)  # GRAVITY_MAGNITUDE
_MOMENT_LIMIT = np.float32(32000.0)
_MODE_ABS = np.float32(L.MODE_ABS)
_MODE_VELOCITY = np.float32(L.MODE_VELOCITY)
_MODE_DISABLE = np.float32(L.MODE_DISABLE)


@njit(cache=True)
def mellinger_reset(state):
    """The controller as the firmware boots it: default gains, every helper and log value at 0."""
    for k in range(MEL_STATE_WIDTH):  # a loop: a slice assignment costs seconds of compile time
        state[k] = _DEFAULT_ROW[k]


@njit(cache=True)
def mellinger_reset_integrators(state):
    """controllerMellingerReset: the six integrators to 0 (what controllerMellingerInit does on a switch)."""
    for k in range(3):
        state[MEL_I_ERR + k] = _F0
        state[MEL_I_ERR_M + k] = _F0


@njit(cache=True)
def _clamp(value, lo, hi):
    if value < lo:
        return lo
    if value > hi:
        return hi
    return value


@njit(cache=True)
def _normalize(x, y, z):
    inv = _F1 / np.float32(math.sqrt(x * x + y * y + z * z))  # vdiv: multiply by the reciprocal
    return inv * x, inv * y, inv * z


@njit(cache=True)
def _axes_from_thrust(tx, ty, tz, yaw_deg):
    """z_des = F/|F|; y_des = normalize(z_des x [cos yaw, sin yaw, 0]); x_des = y_des x z_des."""
    zx, zy, zz = _normalize(tx, ty, tz)
    cx = np.float32(math.cos(_DEG2RAD * yaw_deg))
    cy = np.float32(math.sin(_DEG2RAD * yaw_deg))
    yx, yy, yz = _normalize(zy * _F0 - zz * cy, zz * cx - zx * _F0, zx * cy - zy * cx)
    return yy * zz - yz * zy, yz * zx - yx * zz, yx * zy - yy * zx, yx, yy, yz, zx, zy, zz


@njit(cache=True)
def _axes_from_rpy(roll_rad, pitch_rad, yaw_rad):
    """Columns of quat2rotmat(rpy2quat(rpy)): the desired axes of manual attitude flight."""
    h = _F2
    cr, sr = np.float32(math.cos(roll_rad / h)), np.float32(math.sin(roll_rad / h))
    cp, sp = np.float32(math.cos(pitch_rad / h)), np.float32(math.sin(pitch_rad / h))
    cy, sy = np.float32(math.cos(yaw_rad / h)), np.float32(math.sin(yaw_rad / h))
    x = sr * cp * cy - cr * sp * sy
    y = cr * sp * cy + sr * cp * sy
    z = cr * cp * sy - sr * sp * cy
    w = cr * cp * cy + sr * sp * sy
    t = _F2
    xd = (_F1 - t * y * y - t * z * z, t * x * y + t * z * w, t * x * z - t * y * w)
    yd = (t * x * y - t * z * w, _F1 - t * x * x - t * z * z, t * y * z + t * x * w)
    zd = (t * x * z + t * y * w, t * y * z - t * x * w, _F1 - t * x * x - t * y * y)
    return xd[0], xd[1], xd[2], yd[0], yd[1], yd[2], zd[0], zd[1], zd[2]


@njit(cache=True)
def _yaw_deg_from_quat(x, y, z, w):
    """degrees(quat2rpy(q).z)."""
    return _RAD2DEG * np.float32(math.atan2(_F2 * (w * z + x * y), _F1 - _F2 * (y * y + z * z)))


@njit(cache=True)
def _attitude_error(q, xd, yd, zd):
    """eR of the firmware's 'fast version' (vee of Rdes^T R - R^T Rdes), in its own term order; y negated."""
    x, y, z, w = q
    t, one = _F2, _F1
    ex = (
        (-one + t * (x * x) + t * (y * y)) * yd[2]
        + zd[1]
        - t * (x * yd[0] * z + y * yd[1] * z - x * y * zd[0] + (x * x) * zd[1] + (z * z) * zd[1] - y * z * zd[2])
        + t * w * (-(y * yd[0]) - z * zd[0] + x * (yd[1] + zd[2]))
    )
    ey = (
        xd[2]
        - zd[0]
        - t
        * (
            (x * x) * xd[2]
            + y * (xd[2] * y - xd[1] * z)
            - ((y * y) + (z * z)) * zd[0]
            + x * (-(xd[0] * z) + y * zd[1] + z * zd[2])
            + w * (x * xd[1] + z * zd[1] - y * (xd[0] + zd[2]))
        )
    )
    ez = (
        yd[0]
        - t * (y * (x * xd[0] + y * yd[0] - x * yd[1]) + w * (x * xd[2] + y * yd[2]))
        + t * (-(xd[2] * y) + w * (xd[0] + yd[1]) + x * yd[2]) * z
        - t * yd[0] * (z * z)
        + xd[1] * (-one + t * (x * x) + t * (z * z))
    )
    return ex, -ey, ez


@njit(cache=True)
def _integrate(state, col, err, lim):
    state[col] = _clamp(state[col] + err * _DT_S, -lim, lim)


@njit(cache=True)
def _desired_yaw_deg(sp, st):
    if sp[L.SP_MODE_YAW] == _MODE_VELOCITY:
        return st[L.ST_ATT + 2] + sp[L.SP_ATT_RATE + 2] * _DT_S
    if sp[L.SP_MODE_YAW] == _MODE_ABS:
        return sp[L.SP_ATT + 2]
    if sp[L.SP_MODE_QUAT] == _MODE_ABS:
        q = L.SP_QUAT
        return _yaw_deg_from_quat(sp[q], sp[q + 1], sp[q + 2], sp[q + 3])
    return _F0


@njit(cache=True)
def _position_part(state, sp, st, zb):
    """Integrators, desired axes and the thrust along the current body z (the three mode branches)."""
    ep = (sp[L.SP_POS] - st[L.ST_POS], sp[L.SP_POS + 1] - st[L.ST_POS + 1], sp[L.SP_POS + 2] - st[L.ST_POS + 2])
    ev = (sp[L.SP_VEL] - st[L.ST_VEL], sp[L.SP_VEL + 1] - st[L.ST_VEL + 1], sp[L.SP_VEL + 2] - st[L.ST_VEL + 2])
    _integrate(state, MEL_I_ERR + 2, ep[2], state[MEL_I_RANGE_Z])
    _integrate(state, MEL_I_ERR, ep[0], state[MEL_I_RANGE_XY])
    _integrate(state, MEL_I_ERR + 1, ep[1], state[MEL_I_RANGE_XY])
    yaw_deg = _desired_yaw_deg(sp, st)
    m, ie = state[MEL_MASS], MEL_I_ERR
    kpz, kdz, kiz = state[MEL_KP_Z], state[MEL_KD_Z], state[MEL_KI_Z]
    thrust = _F0
    if sp[L.SP_MODE_X] == _MODE_ABS:
        kp, kd, ki = state[MEL_KP_XY], state[MEL_KD_XY], state[MEL_KI_XY]
        tx = m * sp[L.SP_ACC] + kp * ep[0] + kd * ev[0] + ki * state[ie]
        ty = m * sp[L.SP_ACC + 1] + kp * ep[1] + kd * ev[1] + ki * state[ie + 1]
        tz = m * (sp[L.SP_ACC + 2] + _G) + kpz * ep[2] + kdz * ev[2] + kiz * state[ie + 2]
        thrust = tx * zb[0] + ty * zb[1] + tz * zb[2]
        axes = _axes_from_thrust(tx, ty, tz, yaw_deg)
    elif sp[L.SP_MODE_PITCH] == _MODE_ABS and sp[L.SP_MODE_ROLL] == _MODE_ABS and sp[L.SP_MODE_Z] == _MODE_DISABLE:
        axes = _axes_from_rpy(_DEG2RAD * sp[L.SP_ATT], -(_DEG2RAD * sp[L.SP_ATT + 1]), _DEG2RAD * yaw_deg)
    else:  # the firmware's safe fallback: hold z at the current yaw
        tz = m * _G + kpz * ep[2] + kdz * ev[2] + kiz * state[ie + 2]
        axes = _axes_from_thrust(_F0, _F0, tz, st[L.ST_ATT + 2])
        thrust = _F0 * zb[0] + _F0 * zb[1] + tz * zb[2]
    for k in range(3):
        state[MEL_Z_AXIS_DES + k] = axes[6 + k]
    return axes, thrust


@njit(cache=True)
def _rate_part(state, sp, st):
    """ew and the roll/pitch D term (the firmware's NaN check on prev_omega_roll is kept)."""
    rr = _DEG2RAD * st[L.ST_GYRO]
    pr = -(_DEG2RAD * st[L.ST_GYRO + 1])
    yr = _DEG2RAD * st[L.ST_GYRO + 2]
    sp_r = _DEG2RAD * sp[L.SP_ATT_RATE]
    sp_p = _DEG2RAD * sp[L.SP_ATT_RATE + 1]
    sp_y = _DEG2RAD * sp[L.SP_ATT_RATE + 2]
    ew = (sp_r - rr, -sp_p - pr, sp_y - yr)
    d_roll, d_pitch = _F0, _F0
    if state[MEL_PREV_OMEGA_ROLL] == state[MEL_PREV_OMEGA_ROLL]:
        d_roll = ((sp_r - state[MEL_PREV_SP_OMEGA_ROLL]) - (rr - state[MEL_PREV_OMEGA_ROLL])) / _DT_S
        d_pitch = (-(sp_p - state[MEL_PREV_SP_OMEGA_PITCH]) - (pr - state[MEL_PREV_OMEGA_PITCH])) / _DT_S
    state[MEL_PREV_OMEGA_ROLL] = rr
    state[MEL_PREV_OMEGA_PITCH] = pr
    state[MEL_PREV_SP_OMEGA_ROLL] = sp_r
    state[MEL_PREV_SP_OMEGA_PITCH] = sp_p
    return ew, d_roll, d_pitch


@njit(cache=True)
def mellinger_update(state, sp, st, tick, out):
    """controllerMellinger for one UAV at stabilizer tick `tick`: rows per layout, `out` a control row."""
    if tick % 2 != 0:  # RATE_DO_EXECUTE(ATTITUDE_RATE, tick)
        return
    q = (st[L.ST_QUAT], st[L.ST_QUAT + 1], st[L.ST_QUAT + 2], st[L.ST_QUAT + 3])
    x, y, z, w = q
    zb = (_F2 * x * z + _F2 * y * w, _F2 * y * z - _F2 * x * w, _F1 - _F2 * x * x - _F2 * y * y)  # column 2 of R
    axes, thrust = _position_part(state, sp, st, zb)
    e_r = _attitude_error(q, axes[0:3], axes[3:6], axes[6:9])
    ew, d_roll, d_pitch = _rate_part(state, sp, st)
    for k in range(3):
        lim = state[MEL_I_RANGE_M_XY] if k < 2 else state[MEL_I_RANGE_M_Z]
        _integrate(state, MEL_I_ERR_M + k, -e_r[k], lim)
    ie = MEL_I_ERR_M
    kr, kw, ki, kd = state[MEL_KR_XY], state[MEL_KW_XY], state[MEL_KI_M_XY], state[MEL_KD_OMEGA_RP]
    m_x = -kr * e_r[0] + kw * ew[0] + ki * state[ie] + kd * d_roll
    m_y = -kr * e_r[1] + kw * ew[1] + ki * state[ie + 1] + kd * d_pitch
    m_z = -state[MEL_KR_Z] * e_r[2] + state[MEL_KW_Z] * ew[2] + state[MEL_KI_M_Z] * state[ie + 2]
    if sp[L.SP_MODE_Z] == _MODE_DISABLE:
        out[L.CT_THRUST] = sp[L.SP_THRUST]
    else:
        out[L.CT_THRUST] = state[MEL_MASS_THRUST] * thrust
    state[MEL_CMD_THRUST] = out[L.CT_THRUST]
    state[MEL_R_ROLL] = _DEG2RAD * st[L.ST_GYRO]
    state[MEL_R_PITCH] = -(_DEG2RAD * st[L.ST_GYRO + 1])
    state[MEL_R_YAW] = _DEG2RAD * st[L.ST_GYRO + 2]
    state[MEL_ACCELZ] = st[L.ST_SENS_ACC + 2]
    if out[L.CT_THRUST] > _F0:  # clamp, then the int16 store truncates toward zero
        out[L.CT_ROLL] = np.float32(int(_clamp(m_x, -_MOMENT_LIMIT, _MOMENT_LIMIT)))
        out[L.CT_PITCH] = np.float32(int(_clamp(m_y, -_MOMENT_LIMIT, _MOMENT_LIMIT)))
        out[L.CT_YAW] = np.float32(int(_clamp(-m_z, -_MOMENT_LIMIT, _MOMENT_LIMIT)))
    else:
        out[L.CT_ROLL] = _F0
        out[L.CT_PITCH] = _F0
        out[L.CT_YAW] = _F0
        mellinger_reset_integrators(state)
    state[MEL_CMD_ROLL] = out[L.CT_ROLL]
    state[MEL_CMD_PITCH] = out[L.CT_PITCH]
    state[MEL_CMD_YAW] = out[L.CT_YAW]
