"""The mission's parts, each on its own: the mode book, the supervisor's decisions, the separation
monitor, the operator queue, the phases, the end of the land phase and the pure obstacle helpers."""

import importlib
import logging
import pkgutil
from unittest.mock import Mock

import numpy as np
import pytest

import groundstation.mission as mission_pkg
from groundstation.config import load_config
from groundstation.core.clock import VirtualClock
from groundstation.core.interfaces import SwarmLink, TargetSource
from groundstation.core.obstacles import failed_obstacles, out_of_formation
from groundstation.core.records import MODE_CODES, PHASES
from groundstation.core.safety import Fence
from groundstation.core.types import SwarmSnapshot, UavMode
from groundstation.mission import Failure, Mission, ModeBook, OperatorQueue, Phase, SeparationMonitor, Supervisor
from groundstation.mission.events import EventLog
from groundstation.mission.machine import land_phase_over
from groundstation.mission.modes import _In

NAMES = ("cf1", "cf2", "cf3")
CFG = load_config("lab-s1")
ALT = CFG.controller.altitude_m


def snap(t_s=1.0, pos=None, vel=None, age_s=0.0, battery_v=4.0, flying=True, locked=False):
    n = len(NAMES)
    pos = np.array(pos if pos is not None else [[0.0, 0.0, ALT], [1.0, 0.0, ALT], [0.0, 1.0, ALT]], float)
    vel = np.zeros((n, 3)) if vel is None else np.array(vel, float)
    return SwarmSnapshot(
        t_s,
        NAMES,
        pos,
        vel,
        t_s - np.broadcast_to(np.asarray(age_s, float), n),
        np.broadcast_to(np.asarray(battery_v, float), n).copy(),
        np.broadcast_to(np.asarray(flying, bool), n).copy(),
        np.broadcast_to(np.asarray(locked, bool), n).copy(),
        np.zeros(n, bool),
    )


def book(*modes):
    events = []
    b = ModeBook(NAMES, lambda *a: events.append(a))
    for i, m in enumerate(modes):
        b.set(i, m, 0.0)
    events.clear()
    return b, events


# --- phases and the mode book ----------------------------------------------------------------


def test_the_phases_are_the_strings_the_log_carries_in_the_recorders_order():
    assert tuple(p.value for p in Phase) == PHASES
    assert str(Phase.TRACK) == "track" and f"{Phase.LAND}" == "land" and Phase.DONE == "done"


def test_a_mode_change_is_said_once_with_its_reason_and_shows_in_the_masks():
    b, events = book()
    b.set(1, UavMode.HOLDING, 2.0, "operator hold")
    b.set(1, UavMode.HOLDING, 2.5, "again")
    assert events == [(2.0, "mode", "cf2", "cf2: idle -> holding (operator hold)")]
    assert b.codes[1] == MODE_CODES[UavMode.HOLDING]
    assert b.mask(_In.FORMATION).tolist() == [False, True, False]
    assert b.names_in(b.mask(_In.IDLE)) == ["cf1", "cf3"]


def test_the_events_go_to_the_mission_logger_and_every_module_of_the_package_uses_it(caplog):
    rec = Mock(spec=["put", "event", "close"])
    log = EventLog([rec])
    with caplog.at_level(logging.INFO, logger="groundstation.mission"):
        log.emit(1.0, "separation", None, "cf1-cf2 0.20 m apart", "warning")
    assert [(r.name, r.levelname) for r in caplog.records] == [("groundstation.mission", "WARNING")]
    assert rec.event.call_args.args[0].kind == "separation" and list(log.latest)[0].message == "cf1-cf2 0.20 m apart"
    for info in pkgutil.iter_modules(mission_pkg.__path__):
        mod = importlib.import_module(f"groundstation.mission.{info.name}")
        loggers = [v for v in vars(mod).values() if isinstance(v, logging.Logger)]
        assert all(lg.name == "groundstation.mission" for lg in loggers), info.name


# --- the end of the land phase ---------------------------------------------------------------


@pytest.mark.parametrize(
    "landing,failed_up,timed_out,over",
    [
        (True, False, False, False),  # still landing: wait
        (False, True, False, False),  # a failed UAV is still seen in the air: wait
        (True, True, False, False),
        (False, False, False, True),  # everything down: done
        (True, False, True, True),  # timed out: done whatever is still up
        (False, True, True, True),
        (True, True, True, True),
    ],
)
def test_the_land_phase_ends_on_its_timeout_or_once_nothing_is_landing_or_failed_in_the_air(
    landing, failed_up, timed_out, over
):
    assert land_phase_over(landing, failed_up, timed_out) is over


def landing_mission(*modes):
    link = Mock(spec=SwarmLink)
    link.names = NAMES
    m = Mission(CFG, link, Mock(spec=TargetSource), VirtualClock())
    for i, mode in enumerate(modes):
        m.uavs.set(i, mode, 0.0)
    m.phase, m.phase_t0 = Phase.LAND, 0.0
    return m, link


UP, DOWN = [0.0, 0.0, 0.4], [0.0, 0.0, 0.0]


def test_the_land_phase_waits_for_a_uav_still_landing():
    m, link = landing_mission(UavMode.LANDING, UavMode.LANDED, UavMode.LANDED)
    m._land(snap(1.0, [UP, DOWN, DOWN]), 1.0)
    assert m.phase is Phase.LAND and not link.stop.called


def test_the_land_phase_waits_for_a_failed_uav_still_seen_in_the_air_but_not_for_one_unheard():
    m, link = landing_mission(UavMode.LANDED, UavMode.FAILED, UavMode.LANDED)
    m._land(snap(1.0, [DOWN, UP, DOWN]), 1.0)
    assert m.phase is Phase.LAND
    m._land(snap(1.05, [DOWN, UP, DOWN], age_s=[0.0, 1.0, 0.0]), 1.05)
    assert m.phase is Phase.DONE
    link.stop.assert_called_once_with(["cf1", "cf3"])  # motors off for what is on the floor


def test_the_land_phase_ends_on_its_timeout_with_a_uav_still_landing():
    m, link = landing_mission(UavMode.LANDING, UavMode.FAILED, UavMode.LANDED)
    t = CFG.mission.land_timeout_s + 0.05
    m._land(snap(t, [UP, UP, DOWN]), t)
    assert m.phase is Phase.DONE
    assert [(e.kind, e.uav) for e in m.events if e.kind in ("land_timeout", "phase")] == [
        ("land_timeout", "cf1"),
        ("phase", None),
    ]
    assert m.events[-1].message == "done (land timeout)"


# --- the supervisor --------------------------------------------------------------------------


def supervisor():
    init = np.array([CFG.uavs[nm].initial_pos_m for nm in NAMES], float)
    return Supervisor(CFG, NAMES, Fence.from_config(CFG.safety.fence, init, ALT, 0.0))


def decide(sup, b, s):
    return list(sup.decide(s, s.t_s, b, b.mask(_In.WATCHED)))


def test_the_supervisor_decides_who_failed_and_why_without_changing_a_mode():
    b, events = book(UavMode.TRACKING, UavMode.TRACKING, UavMode.TRACKING)
    sup = supervisor()
    assert decide(sup, b, snap(1.0)) == []
    got = decide(sup, b, snap(1.05, age_s=[0.0, 0.5, 0.0], vel=[[0, 0, 0], [0, 0, 0], [0, 0, -0.5]]))
    assert got == [
        Failure(1, "state estimate 0.50 s old (link lost)"),
        Failure(2, "descending at 0.50 m/s while it should hold the formation altitude"),
    ]
    assert b.modes == [UavMode.TRACKING] * 3 and events == []


def test_the_supervisor_names_a_jump_of_the_estimate_and_a_locked_supervisor():
    b, _ = book(UavMode.TRACKING, UavMode.TRACKING, UavMode.TRACKING)
    sup = supervisor()
    decide(sup, b, snap(1.0))
    moved = [[0.5, 0.0, ALT], [1.0, 0.0, ALT], [0.0, 1.0, ALT]]
    got = decide(sup, b, snap(1.05, moved, locked=[False, False, True]))
    assert got == [
        Failure(0, "state estimate jumped 0.50 m in one tick (estimator fault)"),
        Failure(2, "supervisor reports locked/tumbled"),
    ]


def test_a_landing_uav_is_failed_only_when_it_is_no_longer_heard():
    b, _ = book(UavMode.LANDING, UavMode.LANDING, UavMode.IDLE)
    sup = supervisor()
    low = [[0.0, 0.0, 0.1], [1.0, 0.0, 0.1], [0.0, 1.0, 0.0]]
    assert decide(sup, b, snap(1.0, low, vel=[[0, 0, -0.5]] * 3)) == []
    assert [f.uav for f in decide(sup, b, snap(1.05, low, age_s=[0.0, 0.4, 5.0]))] == [1]  # cf3 idle: not watched


def test_a_low_battery_is_a_failure_only_after_the_debounce():
    b, _ = book(UavMode.TRACKING, UavMode.TRACKING, UavMode.TRACKING)
    sup = supervisor()
    crit = CFG.uav_type("cf2").battery_critical_v
    volts = [4.0, crit - 0.1, 4.0]
    debounce = CFG.safety.battery_debounce_s
    assert decide(sup, b, snap(1.0, battery_v=volts)) == []
    assert decide(sup, b, snap(1.0 + debounce - 0.05, battery_v=volts)) == []
    (f,) = decide(sup, b, snap(1.0 + debounce, battery_v=volts))
    assert f.uav == 1 and f.reason.startswith(f"battery {crit - 0.1:.2f} V below critical")
    assert decide(sup, b, snap(1.0 + debounce + 0.05)) == []  # recovered: the debounce starts over
    assert decide(sup, b, snap(1.0 + debounce + 0.1, battery_v=volts)) == []


# --- the separation monitor ------------------------------------------------------------------


def pair_at(d_m):
    return np.array([[0.0, 0.0, ALT], [d_m, 0.0, ALT], [5.0, 5.0, ALT]])


def test_a_close_pair_is_said_once_and_cleared_only_beyond_the_hysteresis():
    events = []
    mon = SeparationMonitor(CFG.safety, NAMES, lambda *a: events.append(a))
    all_up = np.ones(3, bool)
    min_m = CFG.safety.min_separation_m
    for t, d in enumerate([min_m * 0.9, min_m * 1.1, min_m * 0.95, min_m * 1.3, min_m * 0.9]):
        assert mon.update(pair_at(d), all_up, float(t)) is None
    assert [(e[0], e[1]) for e in events] == [(0.0, "separation"), (4.0, "separation")]
    assert events[0][3] == f"cf1-cf2 {min_m * 0.9:.2f} m apart (below {min_m} m)" and events[0][4] == "warning"
    assert mon.update(pair_at(min_m * 0.9), np.array([True, False, True]), 5.0) is None
    assert mon.close_pairs == set()  # a pair with a UAV no longer watched is not watched


def test_a_collision_risk_is_returned_once_per_pair_entering_the_zone():
    mon = SeparationMonitor(CFG.safety, NAMES, lambda *a: None)
    all_up = np.ones(3, bool)
    near = CFG.safety.collision_distance_m * 0.5
    i, j, d = mon.update(pair_at(near), all_up, 0.0)
    assert (i, j) == (0, 1) and d == pytest.approx(near)
    assert mon.update(pair_at(near), all_up, 1.0) is None
    assert mon.update(pair_at(CFG.safety.min_separation_m * 2), all_up, 2.0) is None
    assert mon.update(pair_at(near), all_up, 3.0)[:2] == (0, 1)


# --- the operator queue ----------------------------------------------------------------------


def test_operator_commands_are_checked_when_asked_and_handled_in_order_at_the_tick():
    calls, events = [], []

    def handler(name):
        return lambda who, uav, s, t_s: calls.append((name, who, uav, t_s))

    q = OperatorQueue(NAMES, {c: handler(c) for c in ("land", "hold", "resume", "kill")}, lambda *a: events.append(a))
    with pytest.raises(ValueError, match=r"unknown operator command 'fly' \(land, hold, resume, kill\)"):
        q.request("fly")
    with pytest.raises(ValueError, match="unknown UAV 'cf9'"):
        q.request("hold", "cf9")
    q.request("hold", "cf2")
    q.request("land")
    assert calls == []  # nothing happens before the tick
    q.apply(snap(), 3.0)
    assert calls == [("hold", [1], "cf2", 3.0), ("land", [0, 1, 2], None, 3.0)]
    assert [e[3] for e in events] == ["operator: hold cf2", "operator: land all"]
    q.apply(snap(), 3.05)
    assert len(calls) == 2


def test_mission_request_is_the_operator_queue_entry():
    link = Mock(spec=SwarmLink)
    link.names = NAMES
    m = Mission(CFG, link, Mock(spec=TargetSource), VirtualClock())
    with pytest.raises(ValueError, match="unknown operator command"):
        m.request("jump")
    m.uavs.set(0, UavMode.TRACKING, 0.0)
    m.request("hold", "cf1")
    m.operator.apply(snap(), 1.0)
    assert m.uavs.modes[0] is UavMode.HOLDING and m.tracker.operator_hold[0]
    m.request("kill")
    m.operator.apply(snap(), 1.05)
    link.emergency_stop.assert_called_once_with(list(NAMES))
    assert m.phase is Phase.DONE and m.uavs.modes[0] is UavMode.FAILED and m.uavs.modes[1] is UavMode.IDLE


# --- the pure obstacle helpers (core.obstacles) ----------------------------------------------


def test_the_obstacles_are_the_failed_or_landing_uavs_still_up_and_heard_and_the_inputs_are_untouched():
    codes = np.array([MODE_CODES[m] for m in (UavMode.TRACKING, UavMode.FAILED, UavMode.LANDING)])
    out = out_of_formation(codes)
    assert out.tolist() == [False, True, True]
    pos = np.array([[0.0, 0.0, ALT], [1.0, 0.0, ALT], [0.0, 1.0, 0.0]])
    age = np.zeros(3)
    before = pos.copy(), age.copy(), out.copy()
    got = failed_obstacles(pos, age, out, CFG)
    assert got.tolist() == [[1.0, 0.0, ALT]]  # cf3 is on the floor
    assert all(np.array_equal(a, b) for a, b in zip((pos, age, out), before))
    assert failed_obstacles(pos, np.full(3, 1e3), out, CFG) is None  # unheard for long: gone
    assert mission_pkg.failed_obstacles is failed_obstacles


def test_a_collision_hold_moves_the_close_pair_apart_to_the_minimum_separation():
    """Held where they were found, two UAVs closer than the collision distance would stay that close."""
    from groundstation.mission.tracking import Tracker

    cfg = load_config(uavs=3)
    tr = Tracker(cfg, ("cf1", "cf2", "cf3"), lambda *a: None)
    pos = np.array([[0.0, 0.0, 0.5], [0.1, 0.0, 0.45], [2.0, 0.0, 0.5]])
    tr.hold_pos = pos.copy()
    tr.separate(0, 1, pos, 0.3, np.array([True, True, True]))
    np.testing.assert_allclose(tr.hold_pos[0], [-0.1, 0.0, 0.5])  # each takes half, x-y only
    np.testing.assert_allclose(tr.hold_pos[1], [0.2, 0.0, 0.45])
    tr.hold_pos = pos.copy()
    tr.separate(0, 1, pos, 0.3, np.array([False, True, True]))  # cf1 is not held (landing): cf2 takes it all
    np.testing.assert_allclose(tr.hold_pos[0], pos[0])
    np.testing.assert_allclose(tr.hold_pos[1], [0.3, 0.0, 0.45])
    tr.hold_pos = pos.copy()
    tr.separate(0, 2, pos, 0.3, np.array([True, True, True]))  # far enough: nothing moves
    np.testing.assert_allclose(tr.hold_pos, pos)
