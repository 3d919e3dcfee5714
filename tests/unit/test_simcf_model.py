"""The simulated Crazyflie follows the firmware rules the ground station depends on."""

import numpy as np
import pytest

from groundstation.config import load_config
from gs_drivers.sim.crazyflie.model import CrazyflieFleet


@pytest.fixture
def fleet():
    cfg = load_config().sim
    return CrazyflieFleet([[0, 0, 0], [1, 0, 0]], cfg, np.random.default_rng(0))


def fly_up(f, t=0.0):
    f.hl_takeoff(0, t, 0.5, 2.0)
    f.step_to(t + 2.5)
    return t + 2.5


def test_takeoff_reaches_the_height_smoothly(fleet):
    fly_up(fleet)
    assert fleet.pos[0, 2] == pytest.approx(0.5, abs=0.02)
    assert fleet.is_flying[0] and not fleet.is_flying[1]


def test_a_position_setpoint_is_followed_at_most_at_the_firmware_speed_cap(fleet):
    t = fly_up(fleet)
    speeds = []
    for k in range(80):
        fleet.set_position(0, t, [3.0, 0.0, 0.5])
        t += 0.05
        fleet.step_to(t)
        speeds.append(np.linalg.norm(fleet.vel[0, :2]))
    # The firmware's position PID limits its velocity output to xVelMax * 1.1 = 1.1 m/s per axis; the
    # velocity loop overshoots that briefly (about 15 % on the faithful model) and then cruises at it.
    assert max(speeds) <= 1.1 * 1.2
    assert np.median(speeds[10:40]) == pytest.approx(1.1, abs=0.05)
    assert fleet.pos[0, 0] == pytest.approx(3.0, abs=0.1)


def test_the_watchdog_levels_at_half_a_second_and_cuts_and_locks_at_two(fleet):
    t = fly_up(fleet)
    fleet.set_full_state(0, t, [0, 0, 0.5], [0.3, 0, 0], [0, 0, 0])
    fleet.step_to(t + 0.45)
    assert not fleet.leveled[0] and fleet.motors_on[0]
    fleet.step_to(t + 0.6)
    assert fleet.leveled[0] and fleet.motors_on[0]
    # Height held while level, within 0.1 m: the handover to streaming and then the level setpoint
    # each change the setpoint's mode, and the firmware's PID then resets every integrator, so the UAV
    # sags (its 36000 thrust base is below a 32 g Crazyflie's hover) until the z integrators recover.
    assert fleet.pos[0, 2] == pytest.approx(0.5, abs=0.1)
    fleet.step_to(t + 2.1)
    assert not fleet.motors_on[0] and fleet.locked[0]
    fleet.hl_takeoff(0, t + 3, 0.5, 2.0)  # locked: must be restarted
    fleet.step_to(t + 4)
    assert not fleet.motors_on[0]


def test_notify_setpoint_stop_without_a_high_level_command_cuts_the_motors(fleet):
    t = fly_up(fleet)
    fleet.set_position(0, t, [0, 0, 0.5])
    fleet.notify_setpoint_stop(0, t + 0.05)
    fleet.step_to(t + 0.2)
    assert not fleet.motors_on[0]


def test_notify_setpoint_stop_followed_by_land_lands_softly_under_mellinger(fleet):
    fleet.set_controller(0, "mellinger")
    t = fly_up(fleet)
    fleet.set_position(0, t, [0, 0, 0.5])
    fleet.notify_setpoint_stop(0, t + 0.05)
    fleet.hl_land(0, t + 0.05, 0.0, 2.0)
    for k in range(60):
        fleet.step_to(t + 0.05 + 0.05 * (k + 1))
        assert fleet.vel[0, 2] > -0.6
    assert fleet.pos[0, 2] < 0.03 and not fleet.motors_on[0] and not fleet.locked[0]


def test_under_the_pid_a_land_cuts_the_motors_when_its_time_is_up_a_few_cm_above_the_floor(fleet):
    """The firmware's planner ends a landing on time and outputs the null setpoint; the PID's z loop
    trails the plan (about 0.5 s), so the UAV drops the last centimetres (here from about 5 cm)."""
    t = fly_up(fleet)
    fleet.set_position(0, t, [0, 0, 0.5])
    fleet.notify_setpoint_stop(0, t + 0.05)
    fleet.hl_land(0, t + 0.05, 0.0, 2.0)
    cut_at_m = None
    for k in range(60):
        fleet.step_to(t + 0.05 + 0.05 * (k + 1))
        if cut_at_m is None and not fleet.motors_on[0]:
            cut_at_m = fleet.pos[0, 2]
            assert fleet.t_s - (t + 0.05) == pytest.approx(2.0, abs=0.06)  # on time, not on touching down
    assert 0.0 < cut_at_m < 0.1
    assert fleet.pos[0, 2] == 0.0 and not fleet.locked[0]


def test_a_streamed_setpoint_overrides_a_high_level_plan(fleet):
    fleet.hl_takeoff(0, 0.0, 1.0, 2.0)
    fleet.step_to(0.5)
    fleet.set_position(0, 0.5, [0, 0, 0.3])
    for k in range(40):
        fleet.set_position(0, 0.5 + 0.05 * k, [0, 0, 0.3])
        fleet.step_to(0.55 + 0.05 * k)
    assert fleet.pos[0, 2] == pytest.approx(0.3, abs=0.03)


def test_the_estimate_is_in_the_world_frame_after_a_reset_with_initial_position_else_local(fleet):
    fleet.reset_estimator(1, [1.0, 0.0, 0.0])
    fleet.reset_estimator(0, None)
    fleet.pos[0] = [0.2, 0.1, 0.0]
    fleet.pos[1] = [1.2, 0.1, 0.0]
    pos, _ = fleet.estimate()
    assert np.allclose(pos[1], [1.2, 0.1, 0.0], atol=0.02)
    assert np.allclose(pos[0], [0.2, 0.1, 0.0], atol=0.02)  # its reset happened at the origin
    fleet.pos[1] = [1.0, 0.0, 0.0]
    fleet.reset_estimator(1, None)  # local frame: origin where it is now
    pos, _ = fleet.estimate()
    assert np.allclose(pos[1], 0.0, atol=0.02)


def test_the_battery_drains_while_flying_and_a_motor_failure_drops_the_uav(fleet):
    t = fly_up(fleet)
    v0 = fleet.battery_v[0]
    fleet.hl_go_to(0, t, [0, 0, 0.5], 1.0)
    fleet.step_to(t + 60)
    assert fleet.battery_v[0] == pytest.approx(v0 - 0.1, abs=0.01)
    assert fleet.battery_v[1] == pytest.approx(fleet.cfg.battery_full_v)
    fleet.fail_motors(0)
    fleet.step_to(t + 61)
    assert fleet.pos[0, 2] == 0.0
    fleet.step_to(t + 62.5)  # "is flying" is the supervisor's, thrust-based with a 2 s hysteresis
    assert not fleet.is_flying[0]


def test_an_emergency_stop_latches(fleet):
    t = fly_up(fleet)
    fleet.emergency_stop(0, t)
    fleet.set_position(0, t + 0.1, [0, 0, 0.5])
    fleet.step_to(t + 1)
    assert not fleet.motors_on[0] and fleet.pos[0, 2] == 0.0


def test_a_small_ideal_fleet_takes_off_and_lands_without_loading_numba():
    # numba's import and first dispatch cost `gs sim` of a few ideal UAVs ~1.5 s: its supervisor and
    # planner run the same kernels as plain Python / numpy (bit for bit: test_fw_planner, test_fw_supervisor).
    import subprocess
    import sys

    code = (
        "import sys, dataclasses, numpy as np\n"
        "from groundstation.config import load_config\n"
        "from gs_drivers.sim.crazyflie.model import CrazyflieFleet\n"
        "cfg = dataclasses.replace(load_config().sim, model='ideal')\n"
        "f = CrazyflieFleet([[0, 0, 0], [1, 0, 0]], cfg, np.random.default_rng(0))\n"
        "f.hl_takeoff(0, 0.0, 0.5, 2.0)\n"
        "for k in range(1, 51): f.step_to(0.05 * k)\n"
        "z_up = f.pos[0, 2]; f.hl_land(0, 2.5, 0.0, 2.0)\n"
        "for k in range(51, 121): f.step_to(0.05 * k)\n"
        "print(round(float(z_up), 3), round(float(f.pos[0, 2]), 3), 'numba' in sys.modules)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, timeout=60)
    assert out.stdout.split() == ["0.5", "0.0", "False"], out.stderr
