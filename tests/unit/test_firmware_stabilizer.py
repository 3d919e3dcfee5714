"""The stabilizer kernel flies the rigid body: takeoff and hover, step response, motor signs, lock.

Behavioural checks of the closed loop (the controller itself is checked against golden data in
test_firmware_pid.py): tolerances are physical (cm), chosen well outside numerical noise.
"""

from __future__ import annotations

import numpy as np
import pytest

from gs_drivers.sim.crazyflie.firmware import layout as L
from gs_drivers.sim.crazyflie.firmware.physics import default_params, physics_step
from gs_drivers.sim.crazyflie.firmware.stabilizer import FIRST_TICK, StabilizerArrays, run_ticks


class _Fleet:
    def __init__(self, n):
        self.a = StabilizerArrays(np.zeros((n, 3)))
        self.pos, self.vel, self.acc = np.zeros((n, 3)), np.zeros((n, 3)), np.zeros((n, 3))
        self.bv = np.full(n, 4.0)
        self.p = default_params()

    def hover_setpoint(self, i, pos_m):
        for j in (0, 1, 2, 5):
            self.a.sp[i, L.SP_MODE_X + j] = L.MODE_ABS
        self.a.sp[i, L.SP_POS : L.SP_POS + 3] = pos_m

    def run(self, ticks):
        a = self.a
        run_ticks(ticks, a.tick, a.ctrl_id, a.sp, a.pid_state, a.mel_state, a.ctl, a.st, a.gyro_lpf,
                  self.pos, self.vel, self.acc, a.quat, a.omega, a.motor_f, a.pwm, a.enabled, self.bv,
                  a.vbat_filt, self.p, a.impact)  # fmt: skip


def test_pid_takes_off_hovers_and_steps():
    f = _Fleet(2)
    f.a.enabled[:] = True
    f.hover_setpoint(0, (0.0, 0.0, 0.5))
    f.hover_setpoint(1, (0.3, -0.2, 0.5))
    f.run(4000)
    assert np.abs(f.pos[:, 2] - 0.5).max() < 0.06  # z integrators still settling
    assert np.abs(f.pos[1, :2] - (0.3, -0.2)).max() < 0.02
    assert np.abs(f.pos[0, :2]).max() < 1e-3
    assert f.a.tick[0] == FIRST_TICK + 4000
    assert 30000 < f.a.pwm[0].mean() < 50000  # a 32 g Crazyflie hovers near 40k


def test_disabled_motors_stay_on_the_floor():
    f = _Fleet(1)
    f.hover_setpoint(0, (0.0, 0.0, 0.5))
    f.run(500)
    assert f.pos[0, 2] == 0.0 and (f.a.pwm == 0).all()


def test_motor_torque_signs_follow_the_mixer():
    """More thrust on M3+M4 (left) rolls right-handed positive; on M2+M4 yaws positive."""
    p = default_params()
    for pwm, axis in (((30000, 30000, 40000, 40000), 0), ((30000, 40000, 30000, 40000), 2)):
        pos, vel, acc = np.array([0.0, 0, 1]), np.zeros(3), np.zeros(3)
        q, w, f = np.array([0.0, 0, 0, 1]), np.zeros(3), np.zeros(4)
        for _ in range(20):
            physics_step(pos, vel, acc, q, w, f, np.array(pwm, np.int64), 4.0, 0.001, p, np.zeros(1))
        assert w[axis] > 0 and abs(w[1]) < 1e-9


@pytest.mark.slow  # compiles the parallel kernel (seconds, once per source change)
def test_the_parallel_kernel_gives_the_serial_kernels_bits_and_two_threads_may_step_fleets_at_once():
    import threading

    from gs_drivers.sim.crazyflie.firmware import stabilizer as S

    n = S.PARALLEL_MIN_UAVS + 8
    fleets = [_Fleet(n) for _ in range(3)]
    for f in fleets:
        f.a.enabled[:] = True
        for i in range(n):
            f.hover_setpoint(i, (0.1 * i, -0.05 * i, 0.3 + 0.01 * i))
    import numba

    if numba.config.NUMBA_NUM_THREADS < 2:
        pytest.skip("one numba thread: the fleet keeps the serial kernel")
    parallel = S.select_run_ticks(n)  # as a fleet gets it (numba's workqueue layer, one launch at a time)
    assert parallel is S._run_ticks_parallel_one_at_a_time

    def step(f, kernel, ticks=300):
        a = f.a
        kernel(ticks, a.tick, a.ctrl_id, a.sp, a.pid_state, a.mel_state, a.ctl, a.st, a.gyro_lpf,
               f.pos, f.vel, f.acc, a.quat, a.omega, a.motor_f, a.pwm, a.enabled, f.bv,
               a.vbat_filt, f.p, a.impact)  # fmt: skip

    step(fleets[0], S.run_ticks)
    threads = [threading.Thread(target=step, args=(f, parallel)) for f in fleets[1:]]  # at once
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    for f in fleets[1:]:
        assert np.array_equal(f.pos, fleets[0].pos) and np.array_equal(f.a.pwm, fleets[0].a.pwm)
        assert np.array_equal(f.a.st, fleets[0].a.st)
