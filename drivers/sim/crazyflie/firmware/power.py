"""Power distribution and motors as the firmware runs them, and the motor model behind them.

Firmware side (power_distribution_quadrotor.c, motors.c, stabilizer.c; Crazyflie 2.1+ propeller
constants of platform_defaults_cf2.h, the cf2 default): legacy quad-X mixing with truncating int16
halves of roll/pitch, battery compensation (the PWM-scale command read as a thrust fraction of
THRUST_MAX, inverted through the motor-voltage cubic), then capping (the same reduction on every
motor so the differences survive; below the idle thrust, 0 on a cf2, the idle thrust).
Motor layout: M1 front-right, M2 back-right, M3 back-left, M4 front-left.

Model side: a motor given a PWM ratio sees `pwm / 65535 * supply_V` and produces the thrust of
that same cubic (so a compensated command gives the thrust the firmware meant), and a yaw
reaction torque THRUST2TORQUE * thrust (M1, M3 spin counter-clockwise, M2, M4 clockwise).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from . import layout as L

f32 = np.float32

# platform_defaults_cf2.h, CONFIG_CRAZYFLIE_21_PLUS.
VMOTOR2THRUST0 = f32(-0.02476537915958403)
VMOTOR2THRUST1 = f32(0.06523793527519485)
VMOTOR2THRUST2 = f32(-0.026792504967750107)
VMOTOR2THRUST3 = f32(0.006776789303971145)
THRUST_MIN_N = f32(0.012817578393224994)  # per motor
THRUST_MAX_N = f32(0.12)  # per motor
THRUST2TORQUE_M = 0.0069928948992470565
IDLE_THRUST_PWM = 0  # cf2 without CONFIG_MOTORS_REQUIRE_ARMING
PWM_MAX = 65535
BATTERY_LPF_B = f32(0.01)  # stabilizer.c: per 1 kHz tick, from 4.2 V

_P = -VMOTOR2THRUST2 / (f32(3.0) * VMOTOR2THRUST3)
_R = VMOTOR2THRUST1 / (f32(3.0) * VMOTOR2THRUST3)
_UINT16_MAX_F = f32(65535.0)


@njit(cache=True)
def power_distribution_legacy(ctl, uncapped):
    """powerDistributionLegacy: control row -> int32 motor commands (uncapped)."""
    t = ctl[L.CT_THRUST]
    r = f32(int(ctl[L.CT_ROLL] / f32(2.0)))
    p = f32(int(ctl[L.CT_PITCH] / f32(2.0)))
    y = ctl[L.CT_YAW]
    uncapped[0] = int(t - r + p + y)
    uncapped[1] = int(t - r - p - y)
    uncapped[2] = int(t + r - p + y)
    uncapped[3] = int(t + r + p - y)


@njit(cache=True)
def compensate_battery_voltage(i_thrust, supply_v):
    """motorsCompensateBatteryVoltage: PWM-scale command -> PWM ratio giving that thrust at supply_v."""
    return ratio_from_motor_volts(motor_volts(i_thrust), supply_v)


@njit(cache=True)
def motor_volts(i_thrust):
    """The voltage-independent half of `compensate_battery_voltage`: the motor voltage that gives the
    thrust of PWM-scale command i_thrust (the motor-voltage cubic inverted), or -1 below THRUST_MIN_N."""
    thrust = (f32(i_thrust) / _UINT16_MAX_F) * THRUST_MAX_N
    if thrust < THRUST_MIN_N:
        return f32(-1.0)
    q = _P * _P * _P + (VMOTOR2THRUST2 * VMOTOR2THRUST1 - f32(3.0) * VMOTOR2THRUST3 * (VMOTOR2THRUST0 - thrust)) / (
        f32(6.0) * VMOTOR2THRUST3 * VMOTOR2THRUST3
    )
    rp = _R - _P * _P
    qrp = np.sqrt(q * q + rp * rp * rp)
    return np.cbrt(q + qrp) + np.cbrt(q - qrp) + _P


@njit(cache=True)
def ratio_from_motor_volts(motor_v, supply_v):
    """The rest of `compensate_battery_voltage`: the PWM ratio of motor_v (from `motor_volts`) at supply_v."""
    v = f32(supply_v)
    if v < f32(2.0):
        return f32(0.0)
    if motor_v == f32(-1.0):  # below the minimum thrust
        return f32(0.0)
    ratio = motor_v / v
    return _UINT16_MAX_F * ratio


@njit(cache=True)
def power_distribution_cap(cmd, pwm):
    """powerDistributionCap: int32 commands -> uint16 PWM; returns whether it capped."""
    highest = 0
    for m in range(4):
        if cmd[m] > highest:
            highest = cmd[m]
    reduction = 0
    capped = False
    if highest > PWM_MAX:
        reduction = highest - PWM_MAX
        capped = True
    for m in range(4):
        v = cmd[m] - reduction
        pwm[m] = IDLE_THRUST_PWM if v < IDLE_THRUST_PWM else v
    return capped


@njit(cache=True)
def motors_from_control(ctl, supply_v, cmd, pwm):
    """The stabilizer's order: mix -> battery compensation -> cap. cmd (int64[4]) is scratch."""
    power_distribution_legacy(ctl, cmd)
    for m in range(4):
        cmd[m] = int(compensate_battery_voltage(cmd[m], supply_v))
    return power_distribution_cap(cmd, pwm)


MEMO_WIDTH = 2 * L.CT_WIDTH + 1  # control row seen, motor volts per motor, valid flag


@njit(cache=True)
def motors_from_control_memo(ctl, supply_v, cmd, pwm, memo):
    """`motors_from_control`, same bits, remembering the motor volts of the last control row in memo
    (float32[MEMO_WIDTH], valid flag last): the controller changes its output on attitude ticks only,
    so every other tick only the battery voltage has changed and the cubic's inversion is reused."""
    same = memo[2 * L.CT_WIDTH] != f32(0.0)
    for k in range(L.CT_WIDTH):
        if memo[k] != ctl[k]:
            same = False
    if not same:
        power_distribution_legacy(ctl, cmd)
        for m in range(4):
            memo[L.CT_WIDTH + m] = motor_volts(cmd[m])
        for k in range(L.CT_WIDTH):
            memo[k] = ctl[k]
        memo[2 * L.CT_WIDTH] = f32(1.0)
    for m in range(4):
        cmd[m] = int(ratio_from_motor_volts(memo[L.CT_WIDTH + m], supply_v))
    return power_distribution_cap(cmd, pwm)


@njit(cache=True)
def motor_thrust_n(pwm, supply_v):
    """Steady thrust [N] of one motor at PWM ratio pwm (0..65535) and supply voltage supply_v."""
    if pwm <= 0:
        return 0.0
    u = pwm / 65535.0 * supply_v
    f = VMOTOR2THRUST0 + u * (VMOTOR2THRUST1 + u * (VMOTOR2THRUST2 + u * VMOTOR2THRUST3))
    return max(float(f), 0.0)
