"""A rigid-body Crazyflie 2.1 with a Flow deck v2: the plant the re-implemented firmware flies.

World frame x, y, z with z up; body frame x forward, y left, z up; quaternion (x, y, z, w) body
to world. Per UAV (float64 ground truth): position, velocity, acceleration [m, m/s, m/s^2, world],
quaternion, body rates [rad/s], and the four motors' thrusts [N], each a first-order lag behind
the thrust its PWM command gives (power.motor_thrust_n).

Parameters (PHYS_* indices into a float64 vector, defaults in `default_params`):
- mass 0.032 kg: the Crazyflie 2.1+ with battery as the firmware takes it (CF_MASS 0.029 kg),
  plus the Flow deck v2 (1.6 g) and its pin headers (about 1 g).
- inertia diag(1.66e-5, 1.66e-5, 2.93e-5) kg m^2: the CF2 values identified by Förster (ETH 2015)
  and used by the Crazyswarm simulator; the Flow deck sits near the centre and adds little.
- arm length 0.046 m (ARM_LENGTH, centre to motor), motors at 45 degrees (quad X).
- motor time constant 0.03 s: brushed 7x16 mm motors with 45 mm propellers spin up in a few tens
  of ms (rise-time identifications put the first-order constant at 20 to 50 ms); an assumption,
  not a measurement, and one parameter.
Ground: z >= 0. On the ground the UAV cannot sink, and while the thrust is below its weight it
rests level (yaw kept, no rates, no horizontal motion). `impact` keeps the most negative vertical
speed at touchdown (for the tumble check).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from .power import THRUST2TORQUE_M, motor_thrust_n

G_M_S2 = 9.81
PHYS_MASS, PHYS_IXX, PHYS_IYY, PHYS_IZZ, PHYS_ARM, PHYS_TAU_MOTOR = 0, 1, 2, 3, 4, 5
PHYS_WIDTH = 6


def default_params() -> np.ndarray:
    p = np.zeros(PHYS_WIDTH)
    p[PHYS_MASS] = 0.032
    p[PHYS_IXX], p[PHYS_IYY], p[PHYS_IZZ] = 1.657171e-5, 1.6655602e-5, 2.9261652e-5
    p[PHYS_ARM] = 0.046
    p[PHYS_TAU_MOTOR] = 0.03
    return p


@njit(cache=True)
def body_z_world(q):
    """Third column of the rotation matrix of quaternion q (x, y, z, w): the body z axis in world."""
    x, y, z, w = q[0], q[1], q[2], q[3]
    return 2.0 * (x * z + w * y), 2.0 * (y * z - w * x), 1.0 - 2.0 * (x * x + y * y)


@njit(cache=True)
def _level_keep_yaw(q):
    x, y, z, w = q[0], q[1], q[2], q[3]
    yaw = np.arctan2(2.0 * (x * y + w * z), w * w + x * x - y * y - z * z)
    q[0] = 0.0
    q[1] = 0.0
    q[2] = np.sin(0.5 * yaw)
    q[3] = np.cos(0.5 * yaw)


@njit(cache=True)
def motor_lag(dt, tau):
    """The motors' first-order lag factor over dt (constant for a fixed tick: hoist it out of loops)."""
    return 1.0 - np.exp(-dt / tau)


@njit(cache=True)
def arm_xy_m(p):
    """The motors' x/y offset from the centre [m] (arm at 45 degrees)."""
    return p[PHYS_ARM] / np.sqrt(2.0)


@njit(cache=True)
def _motors(motor_f, pwm, supply_v, a):
    for m in range(4):
        motor_f[m] += (motor_thrust_n(pwm[m], supply_v) - motor_f[m]) * a


@njit(cache=True)
def _rotate(q, omega, dt):
    """q <- q * exp(omega dt / 2) (first order), renormalised."""
    x, y, z, w = q[0], q[1], q[2], q[3]
    hx, hy, hz = 0.5 * omega[0] * dt, 0.5 * omega[1] * dt, 0.5 * omega[2] * dt
    nx = x + w * hx + y * hz - z * hy
    ny = y + w * hy + z * hx - x * hz
    nz = z + w * hz + x * hy - y * hx
    nw = w - x * hx - y * hy - z * hz
    n = np.sqrt(nx * nx + ny * ny + nz * nz + nw * nw)
    q[0], q[1], q[2], q[3] = nx / n, ny / n, nz / n, nw / n


@njit(cache=True)
def physics_step(pos, vel, acc, q, omega, motor_f, pwm, supply_v, dt, p, impact):
    """Advance one UAV by dt seconds with the motors at PWM ratios pwm (semi-implicit Euler)."""
    physics_step_fixed(pos, vel, acc, q, omega, motor_f, pwm, supply_v, dt, p, impact,
                       motor_lag(dt, p[PHYS_TAU_MOTOR]), arm_xy_m(p))  # fmt: skip


@njit(cache=True)
def physics_step_fixed(pos, vel, acc, q, omega, motor_f, pwm, supply_v, dt, p, impact, lag, d):
    """`physics_step` with its per-dt constants given: lag = motor_lag(dt, tau), d = arm_xy_m(p)
    (the same values, computed once per call of the stabilizer instead of on every tick)."""
    _motors(motor_f, pwm, supply_v, lag)
    f1, f2, f3, f4 = motor_f[0], motor_f[1], motor_f[2], motor_f[3]
    thrust = f1 + f2 + f3 + f4
    # M1 (+d,-d), M2 (-d,-d), M3 (-d,+d), M4 (+d,+d); M1, M3 counter-clockwise.
    tx = d * (-f1 - f2 + f3 + f4)
    ty = d * (-f1 + f2 + f3 - f4)
    tz = THRUST2TORQUE_M * (-f1 + f2 - f3 + f4)
    ixx, iyy, izz = p[PHYS_IXX], p[PHYS_IYY], p[PHYS_IZZ]
    wx, wy, wz = omega[0], omega[1], omega[2]
    omega[0] += (tx - (wy * izz * wz - wz * iyy * wy)) / ixx * dt
    omega[1] += (ty - (wz * ixx * wx - wx * izz * wz)) / iyy * dt
    omega[2] += (tz - (wx * iyy * wy - wy * ixx * wx)) / izz * dt
    bx, by, bz = body_z_world(q)
    m = p[PHYS_MASS]
    acc[0] = bx * thrust / m
    acc[1] = by * thrust / m
    acc[2] = bz * thrust / m - G_M_S2
    for k in range(3):
        vel[k] += acc[k] * dt
        pos[k] += vel[k] * dt
    _rotate(q, omega, dt)
    if pos[2] <= 0.0:
        pos[2] = 0.0
        if vel[2] < impact[0]:
            impact[0] = vel[2]
        if vel[2] < 0.0:
            vel[2] = 0.0
        if thrust * bz < m * G_M_S2:  # resting: the floor holds it level
            vel[0] = vel[1] = vel[2] = 0.0
            acc[0] = acc[1] = acc[2] = 0.0
            omega[0] = omega[1] = omega[2] = 0.0
            _level_keep_yaw(q)
