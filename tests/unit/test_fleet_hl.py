"""The fleet model's high-level commander follows the firmware's commander rules (commander.c, stabilizer.c).

A streamed setpoint (CRTP priority) stops the plan; notify-setpoint-stop hands the state to the
high-level commander and relaxes the priority, and its next 100 Hz tick outputs the null setpoint
unless a high-level command came first; a takeoff is refused (1) unless the planner is idle, every
flying command with EBUSY while the supervisor forbids flying; a landing cuts the motors when its
time is up, whatever the height. Positions: 1e-5 m on the ideal model (it follows the plan exactly),
3 cm on the PID model (its tracking lag, not the planner's; another module owns that physics).
"""

import numpy as np
import pytest

from groundstation.config import load_config
from gs_drivers.sim.crazyflie.firmware.hl_commander import EBUSY
from gs_drivers.sim.crazyflie.model import CrazyflieFleet, Source


@pytest.fixture(params=["crazyflie", "ideal"])
def fleet(request):
    cfg = load_config(overrides=[f"sim.model={request.param}"]).sim
    return CrazyflieFleet([[0, 0, 0], [1, 0, 0]], cfg, np.random.default_rng(0))


def tol(f):
    return 1e-5 if f.ideal else 0.03


def run(f, t0, t1, dt=0.01):
    for t in np.arange(t0 + dt, t1 + dt / 2, dt):
        f.step_to(float(t))
    return t1


def test_a_second_takeoff_is_refused_and_a_locked_uav_answers_ebusy(fleet):
    assert fleet.hl_takeoff(0, 0.0, 0.5, 1.0) == 0
    assert fleet.hl_takeoff(0, 0.5, 1.0, 1.0) == 1  # FLYING: refused, the plan goes on
    run(fleet, 0.0, 2.0)  # the PID's z loop trails the plan by about 0.5 s
    assert fleet.pos[0, 2] == pytest.approx(0.5, abs=tol(fleet))
    fleet.emergency_stop(1, 2.0)
    assert fleet.hl_takeoff(1, 2.0, 0.5, 1.0) == EBUSY


def test_an_ideal_uav_follows_the_plan_exactly_from_the_first_step(fleet):
    fleet.hl_takeoff(0, 0.0, 1.0, 2.0)
    run(fleet, 0.0, 1.0)
    if fleet.ideal:  # the 7th-order polynomial is at half height halfway
        assert fleet.pos[0, 2] == pytest.approx(0.5, abs=1e-5)
    assert fleet.source[0] == Source.HIGH_LEVEL and fleet.motors_on[0]


def test_a_landing_cuts_the_motors_when_its_time_is_up_even_in_the_air(fleet):
    fleet.hl_takeoff(0, 0.0, 1.0, 1.0)
    t = run(fleet, 0.0, 1.5)
    assert fleet.hl_land(0, t, 0.6, 1.0) == 0  # "land" at 0.6 m
    run(fleet, t, t + 0.95)
    assert fleet.motors_on[0]
    run(fleet, t + 0.95, t + 1.05)
    assert not fleet.motors_on[0] and fleet.source[0] == Source.NONE


def test_notify_setpoint_stop_then_a_go_to_before_the_next_tick_keeps_flying(fleet):
    fleet.hl_takeoff(0, 0.0, 0.5, 1.0)
    t = run(fleet, 0.0, 1.5)
    fleet.set_position(0, t, [0, 0, 0.5])
    assert fleet.hl_state[0] == 0  # the streamed setpoint stopped the planner
    t = run(fleet, t, t + 0.1)
    fleet.notify_setpoint_stop(0, t)
    assert fleet.hl_go_to(0, t, [0.2, 0, 0.5], 1.0) == 0  # from the state the notify handed over
    t = run(fleet, t, t + 1.5)
    assert fleet.motors_on[0] and fleet.pos[0, 0] == pytest.approx(0.2, abs=tol(fleet))
    fleet.set_position(0, t, [0.2, 0, 0.5])
    fleet.notify_setpoint_stop(0, t)  # nothing follows: the next tick's null setpoint stops the motors
    run(fleet, t, t + 0.02)
    assert not fleet.motors_on[0]
