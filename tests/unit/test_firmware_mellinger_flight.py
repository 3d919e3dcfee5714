"""A simulated Crazyflie under the Mellinger controller in closed loop (stabilizer kernel + rigid body).

The controller itself is checked bit for bit against the firmware in test_firmware_mellinger.py;
here the whole loop flies: stabilizer.controller = 2 hovers, and full-state setpoints (built as the
firmware's fullStateDecoder builds them from what cflib's send_full_state_setpoint packs, the
quaternion through quatcompress) are followed, better with their velocity and acceleration
feed-forward than without. Tolerances are physical (mm to cm), far outside numerical noise; the
margins are stated at each assert.
"""

from __future__ import annotations

import math

import numpy as np

from gs_drivers.sim.crazyflie.firmware import layout as L
from gs_drivers.sim.crazyflie.firmware import mellinger as mel
from gs_drivers.sim.crazyflie.firmware.physics import default_params
from gs_drivers.sim.crazyflie.firmware.quatcompress import quatcompress, quatdecompress
from gs_drivers.sim.crazyflie.firmware.stabilizer import StabilizerArrays, run_ticks

SETPOINT_PERIOD_TICKS = 10  # a 100 Hz setpoint stream


class _Fleet:
    """n UAVs on the stabilizer kernel, motors enabled, Mellinger selected, at rest at start_m."""

    def __init__(self, start_m):
        self.a = StabilizerArrays(np.asarray(start_m, float))
        n = len(self.a.tick)
        for i in range(n):
            self.a.set_controller(i, L.CONTROLLER_MELLINGER)
        self.a.enabled[:] = True
        self.pos = np.asarray(start_m, float).copy()
        self.vel, self.acc = np.zeros((n, 3)), np.zeros((n, 3))
        self.battery_v = np.full(n, 4.0)
        self.params = default_params()

    def run(self, ticks):
        a = self.a
        run_ticks(ticks, a.tick, a.ctrl_id, a.sp, a.pid_state, a.mel_state, a.ctl, a.st, a.gyro_lpf,
                  self.pos, self.vel, self.acc, a.quat, a.omega, a.motor_f, a.pwm, a.enabled, self.battery_v,
                  a.vbat_filt, self.params, a.impact)  # fmt: skip

    def yaw_deg(self, i):
        x, y, z, w = self.a.quat[i]
        return math.degrees(math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z)))


def full_state_row(pos_m, vel_m_s, acc_m_s2, yaw_deg):
    """setpoint_t as fullStateDecoder fills it: mm/mm-per-s integers, the yaw as a compressed quaternion."""
    row = np.zeros(L.SP_WIDTH, np.float32)
    for col in (L.SP_MODE_X, L.SP_MODE_Y, L.SP_MODE_Z, L.SP_MODE_QUAT):
        row[col] = L.MODE_ABS  # roll, pitch, yaw: modeDisable
    for base, v in ((L.SP_POS, pos_m), (L.SP_VEL, vel_m_s), (L.SP_ACC, acc_m_s2)):
        row[base : base + 3] = np.array([int(c * 1000) for c in v], np.float32) / np.float32(1000.0)  # cflib truncates
    h = math.radians(yaw_deg) / 2
    q = np.zeros(4, np.float32)
    quatdecompress(quatcompress(np.array([0.0, 0.0, math.sin(h), math.cos(h)], np.float32)), q)
    row[L.SP_QUAT : L.SP_QUAT + 4] = q
    return row


def _hover_row(pos_m):
    return full_state_row(pos_m, (0, 0, 0), (0, 0, 0), 0.0)


def test_mellinger_takes_off_and_holds_a_hover():
    f = _Fleet([[0.0, 0.0, 0.0], [0.5, -0.3, 0.0]])
    f.a.sp[0] = _hover_row((0.0, 0.0, 0.5))
    f.a.sp[1] = _hover_row((0.5, -0.3, 0.8))
    f.run(6000)
    assert (f.a.ctrl_id == L.CONTROLLER_MELLINGER).all()
    # The controller's mass (29 g) is below the plant's (32 g): the z integrator closes the gap slowly.
    assert np.abs(f.pos[:, 2] - (0.5, 0.8)).max() < 0.03
    assert np.abs(f.pos[1, :2] - (0.5, -0.3)).max() < 0.005
    assert np.abs(f.pos[0, :2]).max() < 0.001
    assert np.abs(f.vel).max() < 0.02  # holding, not drifting through
    assert abs(f.a.mel_state[0, mel.MEL_I_ERR + 2]) > 0  # the z integrator at work
    f.run(1000)
    assert np.abs(f.pos[:, 2] - (0.5, 0.8)).max() < 0.03


def _track(ff: bool, seconds=4.0):
    """Fly x(t) = 0.3 sin(w t) at 1 m (0.3 m/s peak, w = 1 rad/s) from a hover at the start point;
    returns the position errors [m] and the yaw at the end."""
    f = _Fleet([[0.0, 0.0, 0.0]])
    f.a.sp[0] = _hover_row((0.0, 0.0, 1.0))
    f.run(4000)  # takeoff and settle
    amp, w = 0.3, 1.0
    errs = []
    for k in range(int(seconds * 1000 / SETPOINT_PERIOD_TICKS)):
        t = k * SETPOINT_PERIOD_TICKS / 1000
        pos = (amp * math.sin(w * t), 0.0, 1.0)
        vel = (amp * w * math.cos(w * t), 0.0, 0.0) if ff else (0.0, 0.0, 0.0)
        acc = (-amp * w * w * math.sin(w * t), 0.0, 0.0) if ff else (0.0, 0.0, 0.0)
        f.a.sp[0] = full_state_row(pos, vel, acc, 30.0)
        f.run(SETPOINT_PERIOD_TICKS)
        errs.append(f.pos[0] - np.array([amp * math.sin(w * (t + 0.01)), 0.0, 1.0]))
    return np.array(errs), f.yaw_deg(0)


def test_mellinger_follows_a_full_state_setpoint_better_with_its_feed_forward():
    ff_err, ff_yaw = _track(ff=True)
    noff_err, _ = _track(ff=False)
    ff_x = np.sqrt(np.mean(ff_err[100:, 0] ** 2))  # after the first second (the yaw turn to 30 deg)
    noff_x = np.sqrt(np.mean(noff_err[100:, 0] ** 2))
    assert ff_x < 0.01  # within 1 cm RMS along a 0.3 m / 0.3 m/s sweep
    assert noff_x > 3 * ff_x  # position-only: the error grows with the speed the setpoint does not say
    assert abs(ff_yaw - 30.0) < 1.0  # the yaw comes from the full-state quaternion (mode.quat)
    assert np.abs(ff_err[:, 1:]).max() < 0.03


def test_selecting_mellinger_again_zeroes_its_integrators_and_keeps_its_ctrlmel_gains():
    """stabilizer.controller written: controllerMellingerInit resets only the integrators (the firmware
    copies its instance onto itself), so a ctrlMel.* parameter written before the switch survives it."""
    a = StabilizerArrays(np.zeros((1, 3)))
    a.mel_state[0, mel.MEL_KP_XY] = 0.6
    a.mel_state[0, mel.MEL_I_ERR : mel.MEL_I_ERR + 3] = 0.1
    a.mel_state[0, mel.MEL_I_ERR_M + 2] = 0.2
    a.set_controller(0, L.CONTROLLER_MELLINGER)
    assert a.mel_state[0, mel.MEL_KP_XY] == np.float32(0.6)
    assert a.mel_state[0, mel.MEL_MASS_THRUST] == 132000.0
    assert (a.mel_state[0, mel.MEL_I_ERR : mel.MEL_I_ERR + 3] == 0).all() and a.mel_state[0, mel.MEL_I_ERR_M + 2] == 0


def test_on_the_fleet_mellinger_tracks_full_state_setpoints_where_the_pid_lags():
    """CrazyflieFleet (the model behind sim:// and gs mock), stabilizer.controller = 2 on cf1 and the
    default PID on cf2, both after a high-level takeoff, fed the same 20 Hz full-state stream of a
    0.3 m / 0.3 m/s sweep: Mellinger uses the feed-forward (about 6 mm RMS here), the PID in modeAbs
    ignores it and trails (about 0.1 m RMS), the firmware comparison of issue 13 item 1."""
    from groundstation.config import load_config
    from gs_drivers.sim.crazyflie.model import CrazyflieFleet

    f = CrazyflieFleet([[0, 0, 0], [1, 0, 0]], load_config().sim, np.random.default_rng(0))
    f.set_controller(0, "mellinger")
    for i in (0, 1):
        f.hl_takeoff(i, 0.0, 0.5, 2.0)
    f.step_to(3.0)
    t, amp, w, errs = 3.0, 0.3, 1.0, []
    for k in range(120):
        tau = 0.05 * k
        for i in (0, 1):
            pos = (i + amp * math.sin(w * tau), 0.0, 0.5)
            f.set_full_state(i, t, pos, (amp * w * math.cos(w * tau), 0, 0), (-amp * w * w * math.sin(w * tau), 0, 0))
        t += 0.05
        f.step_to(t)
        errs.append(f.pos[:, 0] - np.array([0.0, 1.0]) - amp * math.sin(w * (tau + 0.05)))
    rms = np.sqrt(np.mean(np.array(errs)[20:] ** 2, axis=0))
    assert rms[0] < 0.015  # Mellinger
    assert rms[1] > 5 * rms[0]  # PID, no feed-forward in modeAbs
