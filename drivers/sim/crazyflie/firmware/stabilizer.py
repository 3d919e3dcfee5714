"""The stabilizer loop for a fleet: one numba kernel advancing N Crazyflies by k 1-ms ticks.

Each tick, per UAV, in stabilizer.c's order: the state from ground truth (the controller sees the
true state; only the gyro goes through the sensor driver's lpf2p, 80 Hz at 1 kHz), the controller
chosen by the UAV's controller id (`controller_step`, the one dispatch), power distribution with
battery compensation (battery voltage low-passed as stabilizer.c does) and capping, then 1 ms of
rigid-body physics. A UAV whose motors are not enabled (supervisor: locked, stopped, failed) gets
PWM 0 whatever the controller says. The firmware's stabilizerTask starts counting ticks at 1.
"""

from __future__ import annotations

import os
import threading

import numpy as np
from numba import njit, prange
from numba.core import cgutils
from numba.extending import intrinsic

from . import layout as L
from .lpf2p import LPF2P_WIDTH, lpf2p_apply, lpf2p_init
from .mellinger import MEL_STATE_WIDTH, mellinger_reset, mellinger_reset_integrators, mellinger_update
from .physics import PHYS_TAU_MOTOR, arm_xy_m, motor_lag, physics_step_fixed
from .pid import PID_STATE_WIDTH, pid_reads_attitude_odd, pid_reset, pid_update
from .power import BATTERY_LPF_B, MEMO_WIDTH, motors_from_control_memo

FIRST_TICK = 1  # stabilizerTask: stabilizerStep starts at 1
GYRO_LPF_HZ = 80.0
SENSOR_RATE_HZ = 1000.0
GYRO_LPF_WIDTH = 3 * LPF2P_WIDTH
TICK_S = 0.001
PARALLEL_MIN_UAVS = 32  # from here on run_ticks_parallel beats the serial kernel (measured crossover)
_DEG = 180.0 / np.pi


@njit(cache=True)
def controller_step(cid, pid_state, mel_state, sp, st, tick, out):
    """The controller of one UAV for one tick (stabilizer.controller: PID or Mellinger)."""
    if cid == L.CONTROLLER_MELLINGER:
        mellinger_update(mel_state, sp, st, tick, out)
    else:
        pid_update(pid_state, sp, st, tick, out)


@njit(cache=True)
def controller_reset(cid, pid_state, mel_state):
    """controllerInit of the selected controller (at boot, and when stabilizer.controller changes)."""
    if cid == L.CONTROLLER_MELLINGER:  # controllerMellingerInit: integrators to 0, ctrlMel gains kept
        mellinger_reset_integrators(mel_state)
    else:
        pid_reset(pid_state)


@njit(cache=True)
def gyro_lpf_init(buf):
    """Fresh sensor filters for every UAV: buf is (N, GYRO_LPF_WIDTH) float32."""
    for i in range(buf.shape[0]):
        for a in range(3):
            lpf2p_init(buf[i], a * LPF2P_WIDTH, SENSOR_RATE_HZ, GYRO_LPF_HZ)


@njit(cache=True)
def fill_state(st, pos, vel, acc, q, omega, gyro_lpf):
    """state_t + sensorData_t row of one UAV from its ground truth (the gyro filter steps once)."""
    fill_state_core(st, pos, vel, acc, q, omega, gyro_lpf)
    fill_state_attitude(st, acc, q)


@njit(cache=True)
def fill_state_core(st, pos, vel, acc, q, omega, gyro_lpf):
    """The part of `fill_state` needed on every tick: position, velocity, acceleration, quaternion, and
    the gyro (its filter has to step every tick)."""
    for k in range(3):
        st[L.ST_POS + k] = pos[k]
        st[L.ST_VEL + k] = vel[k]
        st[L.ST_ACC + k] = acc[k] / 9.81
    st[L.ST_QUAT], st[L.ST_QUAT + 1], st[L.ST_QUAT + 2], st[L.ST_QUAT + 3] = q[0], q[1], q[2], q[3]
    for k in range(3):
        st[L.ST_GYRO + k] = lpf2p_apply(gyro_lpf, k * LPF2P_WIDTH, np.float32(omega[k] * _DEG))


@njit(cache=True)
def fill_state_attitude(st, acc, q):
    """The rest of `fill_state`: Euler angles and the body-frame accelerometer (pure functions of q, acc)."""
    x, y, z, w = q[0], q[1], q[2], q[3]
    st[L.ST_ATT] = np.arctan2(2.0 * (y * z + w * x), w * w - x * x - y * y + z * z) * _DEG
    s = min(1.0, max(-1.0, 2.0 * (w * y - x * z)))
    st[L.ST_ATT + 1] = -np.arcsin(s) * _DEG  # legacy CF2 pitch: positive = nose up
    st[L.ST_ATT + 2] = np.arctan2(2.0 * (x * y + w * z), w * w + x * x - y * y - z * z) * _DEG
    # Specific force in the body frame [g]: R^T (acc + g).
    fx, fy, fz = acc[0] / 9.81, acc[1] / 9.81, acc[2] / 9.81 + 1.0
    st[L.ST_SENS_ACC] = (1 - 2 * (y * y + z * z)) * fx + 2 * (x * y + w * z) * fy + 2 * (x * z - w * y) * fz
    st[L.ST_SENS_ACC + 1] = 2 * (x * y - w * z) * fx + (1 - 2 * (x * x + z * z)) * fy + 2 * (y * z + w * x) * fz
    st[L.ST_SENS_ACC + 2] = 2 * (x * z + w * y) * fx + 2 * (y * z - w * x) * fy + (1 - 2 * (x * x + y * y)) * fz


@njit(cache=True)
def attitude_read(cid, pid_state, sp, tick):
    """Whether the controller reads the state's attitude or accelerometer on this tick. Both controllers
    read them on attitude ticks (even); on odd ticks only the PID does, when it reinitialises (a setpoint
    mode change, or a zero thrust). A superset is harmless: skipping is only an economy, the values are
    the same whenever computed."""
    if tick % 2 == 0:
        return True
    return cid != L.CONTROLLER_MELLINGER and pid_reads_attitude_odd(pid_state, sp)


@intrinsic
def _unowned(typingctx, arr):
    """arr without its owner (no meminfo): taking views of it and passing it on then skip the atomic
    reference counting numba does for owned arrays (~2/3 of a UAV-tick's cost when it was done per tick
    for every row view and call argument). Only for arrays that outlive the kernel call, which its
    arguments do (the caller holds them)."""

    def codegen(context, builder, signature, args):
        ary = context.make_array(signature.args[0])(context, builder, value=args[0])
        ary.meminfo = cgutils.get_null_value(ary.meminfo.type)
        ary.parent = cgutils.get_null_value(ary.parent.type)
        return ary._getvalue()

    return arr(arr), codegen


@njit(cache=True)
def run_uav(
    i, n_ticks, tick, ctrl_id, sp, pid_state, mel_state, ctl, st, gyro_lpf,
    pos, vel, acc, quat, omega, motor_f, pwm, enabled, battery_v, vbat_filt, params, impact, lag, arm,
):  # fmt: skip
    """UAV i's n_ticks stabilizer ticks (one UAV touches only its own rows: UAVs are independent).

    Its rows are taken once per call, unowned (no reference counting in the tick loop), and its scalars
    (tick, filtered battery voltage) kept in locals; battery_v and enabled are constant over a call."""
    cmd = np.zeros(4, np.int64)  # (owned: an unowned copy of a temporary would outlive its memory)
    memo = np.zeros(MEMO_WIDTH, np.float32)  # motors_from_control's memo, fresh per call
    cid = ctrl_id[i]
    st_i, q_i, acc_i, sp_i = _unowned(st[i]), _unowned(quat[i]), _unowned(acc[i]), _unowned(sp[i])
    pid_i, mel_i, ctl_i = _unowned(pid_state[i]), _unowned(mel_state[i]), _unowned(ctl[i])
    pos_i, vel_i, omega_i, gyro_i = _unowned(pos[i]), _unowned(vel[i]), _unowned(omega[i]), _unowned(gyro_lpf[i])
    motor_f_i, pwm_i, impact_i, prm = (
        _unowned(motor_f[i]),
        _unowned(pwm[i]),
        _unowned(impact[i : i + 1]),
        _unowned(params),
    )
    on, supply_v, vbat, t = enabled[i], battery_v[i], vbat_filt[i], tick[i]
    for k in range(n_ticks):
        fill_state_core(st_i, pos_i, vel_i, acc_i, q_i, omega_i, gyro_i)
        # The Euler angles and the accelerometer only where read, and on the call's last tick (st is the
        # last state row the controller saw).
        if k == n_ticks - 1 or attitude_read(cid, pid_i, sp_i, t):
            fill_state_attitude(st_i, acc_i, q_i)
        controller_step(cid, pid_i, mel_i, sp_i, st_i, t, ctl_i)
        vbat = vbat + BATTERY_LPF_B * (np.float32(supply_v) - vbat)
        if on:
            motors_from_control_memo(ctl_i, vbat, cmd, pwm_i, memo)
        else:
            pwm_i[:] = 0
        physics_step_fixed(pos_i, vel_i, acc_i, q_i, omega_i, motor_f_i, pwm_i, supply_v, TICK_S,
                           prm, impact_i, lag, arm)  # fmt: skip
        t += 1
    tick[i] = t
    vbat_filt[i] = vbat


@njit(cache=True)
def run_ticks(
    n_ticks, tick, ctrl_id, sp, pid_state, mel_state, ctl, st, gyro_lpf,
    pos, vel, acc, quat, omega, motor_f, pwm, enabled, battery_v, vbat_filt, params, impact,
):  # fmt: skip
    """Advance every UAV by n_ticks stabilizer ticks of 1 ms.

    Per UAV i: tick[i] (int64, the next stabilizerStep), ctrl_id[i], sp[i] (held for the whole
    call), controller states, ctl[i] (control_t, kept across calls), st[i] (the last state row the
    controller saw), gyro_lpf[i], the ground truth (float64), pwm[i] (int64 motor ratios, out),
    enabled[i] (supervisor lets the motors run), battery_v[i] [V] and its low-passed copy
    vbat_filt[i], impact[i] (most negative touchdown speed, updated).
    """
    lag, arm = motor_lag(TICK_S, params[PHYS_TAU_MOTOR]), arm_xy_m(params)
    for i in range(tick.shape[0]):
        run_uav(i, n_ticks, tick, ctrl_id, sp, pid_state, mel_state, ctl, st, gyro_lpf,
                pos, vel, acc, quat, omega, motor_f, pwm, enabled, battery_v, vbat_filt, params, impact, lag, arm)  # fmt: skip


@njit(cache=True, parallel=True)
def run_ticks_parallel(
    n_ticks, tick, ctrl_id, sp, pid_state, mel_state, ctl, st, gyro_lpf,
    pos, vel, acc, quat, omega, motor_f, pwm, enabled, battery_v, vbat_filt, params, impact,
):  # fmt: skip
    """`run_ticks` with the UAVs spread over numba's threads (each UAV's arithmetic is the same, so are
    the results, bit for bit). Worth its thread start from PARALLEL_MIN_UAVS UAVs on."""
    lag, arm = motor_lag(TICK_S, params[PHYS_TAU_MOTOR]), arm_xy_m(params)
    for i in prange(tick.shape[0]):
        run_uav(i, n_ticks, tick, ctrl_id, sp, pid_state, mel_state, ctl, st, gyro_lpf,
                pos, vel, acc, quat, omega, motor_f, pwm, enabled, battery_v, vbat_filt, params, impact, lag, arm)  # fmt: skip


_PARALLEL_LOCK = threading.Lock()


def _run_ticks_parallel_one_at_a_time(*args):
    """numba's workqueue layer aborts the process if two threads launch parallel kernels at once:
    fleets stepped from two threads of one process take turns."""
    with _PARALLEL_LOCK:
        return run_ticks_parallel(*args)


def select_run_ticks(n_uavs: int):
    """The stabilizer kernel for a fleet of n_uavs: the parallel one from PARALLEL_MIN_UAVS UAVs on (and
    only with more than one numba thread), else the serial one. Campaign fleets (a few UAVs per run, one
    run per worker process) stay serial, so their workers never start threads on the shared cores."""
    import numba

    if n_uavs >= PARALLEL_MIN_UAVS and numba.config.NUMBA_NUM_THREADS > 1:
        if not os.environ.get("NUMBA_THREADING_LAYER") and numba.config.THREADING_LAYER == "default":
            # numba's own thread pool: its idle threads sleep. OpenMP's spin waiting for a while, which on a
            # busy machine (other processes on the cores) made the parallel kernel slower than the serial.
            numba.config.THREADING_LAYER = "workqueue"
        return _run_ticks_parallel_one_at_a_time
    return run_ticks


class StabilizerArrays:
    """The kernel's per-UAV arrays for a fleet of n, at rest on the floor at initial_pos_m."""

    def __init__(self, initial_pos_m):
        p0 = np.asarray(initial_pos_m, float).reshape(-1, 3)
        n = len(p0)
        self.tick = np.full(n, FIRST_TICK, np.int64)
        self.ctrl_id = np.full(n, L.CONTROLLER_PID, np.int64)
        self.sp = np.zeros((n, L.SP_WIDTH), np.float32)
        self.pid_state = np.zeros((n, PID_STATE_WIDTH), np.float32)
        self.mel_state = np.zeros((n, MEL_STATE_WIDTH), np.float32)
        for i in range(n):
            pid_reset(self.pid_state[i])
            mellinger_reset(self.mel_state[i])
        self.ctl = np.zeros((n, L.CT_WIDTH), np.float32)
        self.st = np.zeros((n, L.ST_WIDTH), np.float32)
        self.gyro_lpf = np.zeros((n, GYRO_LPF_WIDTH), np.float32)
        gyro_lpf_init(self.gyro_lpf)
        self.quat = np.zeros((n, 4))
        self.quat[:, 3] = 1.0
        self.omega = np.zeros((n, 3))
        self.motor_f = np.zeros((n, 4))
        self.pwm = np.zeros((n, 4), np.int64)
        self.enabled = np.zeros(n, np.bool_)
        self.vbat_filt = np.full(n, 4.2, np.float32)  # stabilizer.c starts its filter at 4.2 V
        self.impact = np.zeros(n)

    def set_controller(self, i: int, cid: int) -> None:
        """stabilizer.controller written: the firmware initialises the newly selected controller."""
        if int(self.ctrl_id[i]) != cid:
            self.ctrl_id[i] = cid
            controller_reset(cid, self.pid_state[i], self.mel_state[i])
