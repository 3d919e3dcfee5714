"""The firmware supervisor, commander priorities and Kalman variances follow the firmware's rules.

Expected values come from reading crazyflie-firmware 2026.08 / 2025.12 (supervisor.c,
supervisor_state_machine.c, commander.c, kalman_core.c); times are exact multiples of the 25 Hz tick.
"""

import numpy as np

from gs_drivers.sim.crazyflie.firmware.commander import PRIORITY_CRTP, PRIORITY_HIGHLEVEL, Commander
from gs_drivers.sim.crazyflie.firmware.kalman_var import KalmanVariance
from gs_drivers.sim.crazyflie.firmware.supervisor import PERIOD_S, State, Supervisor

LEVEL = np.array([[0.0, 0.0, 1.0]])


def run(sup, t, until, thrust=False, age=0.0, acc=LEVEL):
    while t < until - 1e-9:
        t += PERIOD_S
        sup.update(t, np.array([thrust]), acc, np.array([age]))
    return t


def test_cf2_auto_arms_to_ready_to_fly_in_four_ticks_and_a_brushless_waits_for_arming():
    sup = Supervisor(1)
    states = []
    for k in range(5):
        sup.update(k * PERIOD_S, np.array([False]), LEVEL, np.array([0.0]))
        states.append(State(int(sup.state[0])))
    assert states[:4] == [State.PRE_FL_CHECKS_NOT_PASSED, State.PRE_FL_CHECKS_PASSED, State.ARMING, State.READY_TO_FLY]
    assert sup.info[0] & 0b1110 == 0b1110  # armed, auto-arm, can fly
    bl = Supervisor(1, require_arming=True)
    t = run(bl, 0.0, 0.4)
    assert bl.state[0] == State.PRE_FL_CHECKS_PASSED and bl.motors_blocked[0] and not bl.can_fly[0]
    assert bl.info[0] & 1 and not bl.info[0] & 4  # can be armed, no auto-arm
    assert bl.request_arming(0, True)
    run(bl, t, t + 0.12)
    assert bl.state[0] == State.READY_TO_FLY and bl.can_fly[0]


def test_2025_12_has_no_arming_state():
    sup = Supervisor(1, has_arming_state=False)
    seen = set()
    for k in range(6):
        sup.update(k * PERIOD_S, np.array([False]), LEVEL, np.array([0.0]))
        seen.add(State(int(sup.state[0])))
    assert State.ARMING not in seen and sup.state[0] == State.READY_TO_FLY


def test_the_preflight_timeout_blocks_the_motors_briefly_and_a_cf2_rearms():
    sup = Supervisor(1)
    t = run(sup, 0.0, 0.2)
    blocked_t = []
    while t < 31.0:
        t = run(sup, t, t + PERIOD_S)
        if not sup.can_fly[0]:
            blocked_t.append(t)
    assert blocked_t and 30.0 < blocked_t[0] < 30.3
    assert len(blocked_t) == 3  # NotPassed, Passed, Arming: 120 ms in which high-level commands are refused
    assert sup.state[0] == State.READY_TO_FLY


def test_is_flying_is_thrust_based_with_two_seconds_of_hysteresis_then_landed_then_reset():
    sup = Supervisor(1)
    t = run(sup, 0.0, 0.2)
    t = run(sup, t, 1.0, thrust=True)
    assert sup.is_flying[0]
    t_off = t
    t = run(sup, t, t_off + 1.9)
    assert sup.is_flying[0]
    t = run(sup, t, t_off + 2.1)
    assert sup.state[0] == State.LANDED and not sup.is_flying[0] and sup.can_fly[0]
    run(sup, t, t + 3.3)
    assert sup.state[0] == State.READY_TO_FLY  # landed timeout -> Reset -> ... re-armed


def test_the_watchdog_levels_out_at_half_a_second_and_locks_at_two_only_when_flying():
    sup = Supervisor(1)
    t = run(sup, 0.0, 0.2)
    run(sup, t, 5.0, age=10.0)  # not flying: an old setpoint does nothing
    assert sup.state[0] == State.READY_TO_FLY
    t = run(sup, 5.0, 6.0, thrust=True, age=0.0)
    t = run(sup, t, t + 0.08, thrust=True, age=0.6)
    assert sup.level_out[0] and sup.motors_allowed[0]
    run(sup, t, t + 0.08, thrust=True, age=2.1)
    assert sup.locked[0] and sup.motors_blocked[0] and sup.info[0] >> 6 & 1


def test_emergency_stop_and_its_watchdog_lock_for_good():
    sup = Supervisor(2)
    t = 0.0
    for _ in range(6):
        t += PERIOD_S
        sup.update(t, np.zeros(2, bool), np.repeat(LEVEL, 2, 0), np.zeros(2))
    sup.emergency_stop(0)
    sup.notify_estop_watchdog(1, t)
    for _ in range(30):
        t += PERIOD_S
        sup.update(t, np.zeros(2, bool), np.repeat(LEVEL, 2, 0), np.zeros(2))
    assert sup.locked.all() and not sup.request_arming(0, True)


def test_a_uav_upside_down_for_a_tenth_of_a_second_is_tumbled_and_cannot_take_off():
    sup = Supervisor(1)
    t = run(sup, 0.0, 0.2)
    run(sup, t, t + 0.2, acc=np.array([[0.0, 0.0, -1.0]]))
    assert sup.info[0] >> 5 & 1 and sup.state[0] == State.PRE_FL_CHECKS_NOT_PASSED and not sup.can_fly[0]


def test_crtp_setpoints_override_the_high_level_commander_until_relaxed():
    c = Commander(1)
    assert c.set_setpoint(0, 1.0, PRIORITY_CRTP)
    assert not c.set_setpoint(0, 1.1, PRIORITY_HIGHLEVEL)
    assert not c.hl_tick(1.2, np.array([True]))[0] and c.age_s(1.5)[0] == 0.5
    c.relax(0)
    assert c.hl_tick(1.6, np.array([True]))[0] and c.age_s(1.6)[0] == 0.0


def test_kalman_variances_run_the_firmware_way_under_a_flow_deck():
    # Tolerance: a documented approximation of the filter; only direction and settling are asserted.
    k = KalmanVariance(2)
    pos0, vel0 = k.pos_var_m2(), k.vel_var()
    assert vel0.max() < 1e-3  # velocity variances start below cflib's threshold (issue 13 item 2)
    k.advance(0.5, np.array([0.0, 0.5]))
    mid = k.vel_var()
    k.advance(3.0, np.array([0.0, 0.5]))
    end, pos = k.vel_var(), k.pos_var_m2()
    assert np.all(pos[:, :2] == 100.0)  # x, y never observed: MAX_COVARIANCE
    assert pos0[0, 2] == 1.0 and pos[:, 2].max() < 1e-4  # z pinned by the ToF
    assert end[0, 0] < vel0[0, 0] and end[1, 0] > vel0[1, 0]  # floor: lower; hovering at 0.5 m: higher
    assert abs(end[0, 0] - mid[0, 0]) < 0.1 * end[0, 0] or abs(end[1, 0] - mid[1, 0]) < 0.5 * end[1, 0]
    k.reset(0, 3.0)
    assert k.pos_var_m2()[0, 2] == 1.0 and k.vel_var()[0, 0] == 1e-4


def test_the_plain_python_supervisor_steps_exactly_as_the_compiled_one():
    # An ideal fleet of a few UAVs runs the kernel as plain Python (no numba to load): the same kernel,
    # so every state, timer, flag and info bit must agree tick by tick, faults and watchdogs included.
    rng = np.random.default_rng(5)
    n = 4
    sups = [Supervisor(n, compiled=c, require_arming=r) for c in (True, False) for r in (False, True)]
    for k in range(300):
        t = k * PERIOD_S
        thrust = rng.random(n) < 0.6
        acc = np.where(rng.random((n, 1)) < 0.9, LEVEL, rng.normal(0.0, 0.7, (n, 3)))
        age = rng.exponential(0.4, n)
        hl = rng.random((3, n)) < 0.5
        for j, sup in enumerate(sups):
            if k == 120:
                sup.emergency_stop(1)
            if k % 50 == 10:
                sup.request_arming(k % n, True)
            if k == 200:
                sup.notify_estop_watchdog(2, t)
            sup.update(t, thrust, acc, age, hl_active=hl[0], hl_finished=hl[1], hl_disabled=hl[2])
        for compiled, plain in ((sups[0], sups[2]), (sups[1], sups[3])):
            for field in ("state", "tm", "fl", "conditions", "info"):
                np.testing.assert_array_equal(getattr(plain, field), getattr(compiled, field), err_msg=f"{field} @ {k}")
    assert len({int(s) for s in sups[0].state}) > 1  # the inputs reached more than one state


def test_the_plain_python_supervisor_on_lists_gives_the_compiled_ones_bits_every_tick():
    rng = np.random.default_rng(14)
    for n, arming in ((5, False), (3, True)):
        py, nb = Supervisor(n, compiled=False, require_arming=arming), Supervisor(n, require_arming=arming)
        seen = set()
        for k in range(600):  # 24 s: boot, arming, flying, stale setpoints, tumbles, locks
            thrust = rng.random(n) < (0.0 if k < 20 else 0.9)
            acc = np.tile((0.0, 0.0, 1.0), (n, 1)) + rng.normal(0.0, 0.05, (n, 3))
            acc[rng.random(n) < 0.02] = rng.normal(0.0, 1.0, 3)  # now and then a tumble or free fall
            age = rng.uniform(0.0, 3.0 if k % 200 < 10 else 0.3, n)
            hl = rng.random((n, 3)) < 0.5
            if arming and k == 30:
                for s in (py, nb):
                    s.request_arming(0, True)
            for s in (py, nb):
                s.update(k * 0.04, thrust, acc, age, *hl.T)
            for name in ("state", "tm", "fl", "par", "conditions", "info"):
                assert getattr(py, name).tobytes() == getattr(nb, name).tobytes(), (n, k, name)
            seen |= set(py.state.tolist())
        assert len(seen) >= 5, seen
