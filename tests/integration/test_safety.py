"""The safety layer on the simulated world: fence, limits, battery, separation, estimator sanity,
operator stop levels and pre-flight checks. Virtual time: each test is a whole mission."""

import numpy as np
import pytest

from groundstation.analysis.metrics import summarize
from groundstation.apps.backends import RunContext, open_swarm, open_target
from groundstation.apps.cli import sim_uris
from groundstation.config import load_config
from groundstation.core.clock import VirtualClock
from groundstation.core.types import UavMode
from groundstation.mission import Mission
from groundstation.record.trace import Trace

pytestmark = pytest.mark.integration


class At:
    """A recorder that runs `action(mission)` once the tracking time passes t_s."""

    def __init__(self, t_s, action):
        self.t_s, self.action, self.mission, self.done = t_s, action, None, False

    def put(self, r):
        if not self.done and np.isfinite(r.t_track_s) and r.t_track_s >= self.t_s:
            self.done = True
            self.action(self.mission)

    def event(self, e):
        pass

    def close(self):
        pass


def run(overrides=(), scenario="lab-s1", at=()):
    cfg = load_config(scenario, overrides=["mission.duration_s=20", *overrides])
    clock = VirtualClock()
    ctx = RunContext(cfg, clock)
    uris, turi = sim_uris(cfg)
    link, target = open_swarm(uris, ctx), open_target(turi, ctx)
    trace = Trace(link.names, cfg.controller.k1, cfg.controller.k2)
    m = Mission(
        cfg,
        link,
        target,
        clock,
        [trace, *at],
        uav_truth=link.true_positions,
        target_truth=target.true_state,
        on_track_start=[link.arm_events],
    )
    for a in at:
        a.mission = m
    result = m.run()
    return cfg, m, result, trace.arrays(), summarize(trace.arrays(), cfg)


def kinds(m, kind):
    return [e for e in m.events if e.kind == kind]


def test_every_setpoint_is_clamped_into_the_fence_and_the_clamp_is_logged():
    # The robot drives out of a small fence: the UAVs stop at its wall instead of following.
    cfg, m, result, a, s = run(
        ["safety.fence.max_m=[0.6, 5.0, 1.5]", "safety.fence.auto_grow=false", "target.profile=[[0.15, 0.0, 30]]"]
    )
    sent = a.sp_pos_m[np.isfinite(a.sp_pos_m[..., 0])]
    assert sent[:, 0].max() <= 0.6 + 1e-12
    assert kinds(m, "limit") and "fence" in kinds(m, "limit")[0].message
    assert np.nanmax(a.true_pos_m[..., 0]) < 0.6 + 0.3
    assert result.completed and s["collisions"] == []


def test_a_uav_whose_estimate_leaves_the_fence_lands_and_is_failed():
    cfg, m, result, a, s = run(
        [
            "mock.events=[{t_s: 4, uav: cf2, fault: flyaway_m_s, value: 0.8}]",
            "safety.fence.max_m=[2.5, 3.0, 1.5]",
            "safety.fence.min_m=[-2.5, -3.0, 0.2]",
            "safety.fence.auto_grow=false",
        ]
    )
    (f,) = s["failures"]
    assert f["uav"] == "cf2" and "left the fence" in f["reason"]
    assert s["active_final"] == ["cf1", "cf3"]


def test_the_per_tick_setpoint_step_is_limited():
    cfg, m, result, a, s = run(["safety.max_step_m=0.01"])
    sp = a.sp_pos_m
    steps = np.linalg.norm(np.diff(sp, axis=0), axis=2)
    assert np.nanmax(steps) <= 0.01 + 1e-9
    assert kinds(m, "limit")


def test_a_battery_critical_mid_track_lands_that_uav_after_the_debounce():
    cfg, m, result, a, s = run(["mock.events=[{t_s: 3, uav: cf1, fault: battery_drain_v_per_min, value: 6}]"])
    (f,) = s["failures"]
    assert f["uav"] == "cf1" and "battery" in f["reason"]
    low = cfg.uav_types["cf21"].battery_critical_v
    k = np.flatnonzero(a.battery_v[:, 0] < low)[0]
    assert f["t_detected_s"] - a.t_track_s[k] == pytest.approx(cfg.safety.battery_debounce_s, abs=0.06)
    assert result.final_modes["cf1"] is UavMode.FAILED and s["active_final"] == ["cf2", "cf3"]


def test_no_takeoff_below_the_battery_warning():
    cfg, m, result, a, s = run(["sim.battery_full_v=3.5"])
    assert all(mo is UavMode.FAILED for mo in result.final_modes.values())
    assert "battery" in s["failures"][0]["reason"]
    assert np.nanmax(a.true_pos_m[..., 2]) == 0.0


def test_a_pair_closer_than_the_minimum_separation_raises_an_event():
    cfg, m, result, a, s = run(["safety.min_separation_m=0.85"])
    ev = kinds(m, "separation")
    assert ev and all("below 0.85 m" in e.message for e in ev)
    assert not kinds(m, "collision_risk")


@pytest.mark.parametrize("response,mode", [("hold", UavMode.HOLDING), ("land_all", UavMode.LANDING)])
def test_a_pair_closer_than_the_collision_distance_triggers_the_configured_response(response, mode):
    cfg, m, result, a, s = run(
        [
            f"safety.collision_response={response}",
            "safety.collision_distance_m=0.85",
            "safety.min_separation_m=0.9",
            "uavs.cf2.initial_pos_m=[0.0, -1.8, 0.0]",
        ]
    )
    (ev, *_) = kinds(m, "collision_risk")
    after = [e for e in m.events if e.kind == "mode" and e.t_s >= ev.t_s]
    assert after and all(mode.value in e.message for e in after[:3])
    assert result.completed


def test_a_nan_estimate_fails_that_uav_and_its_motors_are_stopped_when_its_landing_cannot_be_seen():
    cfg, m, result, a, s = run(["mock.events=[{t_s: 4, uav: cf3, fault: estimate_nan, value: true}]"])
    (f,) = s["failures"]
    assert f["uav"] == "cf3" and "not finite" in f["reason"]
    assert kinds(m, "stopped") and kinds(m, "stopped")[0].uav == "cf3"
    assert s["active_final"] == ["cf1", "cf2"]


def test_an_estimate_jump_is_an_estimator_fault():
    # The jump: cf1's estimate moves 0.5 m in one tick (through the fleet's drift offset).
    cfg, m, result, a, s = run([], at=[At(5.0, lambda mi: mi.link.world.fleet.add_drift(0, [0.5, 0, 0]))])
    (f,) = s["failures"]
    assert f["uav"] == "cf1" and "jumped" in f["reason"]


@pytest.mark.parametrize(
    "command,uav,expect",
    [
        ("land", "cf2", {"cf2": UavMode.LANDED}),
        ("kill", "cf2", {"cf2": UavMode.FAILED}),
        ("land", None, {}),
    ],
)
def test_operator_land_and_kill_for_one_uav_or_all(command, uav, expect):
    cfg, m, result, a, s = run([], at=[At(5.0, lambda mi: mi.request(command, uav))])
    assert kinds(m, "operator")
    if uav:
        assert result.final_modes[uav] is expect[uav]
        others = [n for n in cfg.uav_names if n != uav]
        assert s["active_final"] == others
    else:
        assert s["duration_s"] < 6.0  # tracking ended at the operator's command
        assert all(mo is UavMode.LANDED for mo in result.final_modes.values())
    if command == "kill":
        k = np.flatnonzero(np.isfinite(a.t_track_s) & (a.t_track_s > 7))[0]
        assert a.true_pos_m[k, 1, 2] == 0.0 and m.link.world.fleet.locked[1]


def test_operator_kill_all_stops_every_motor_and_ends_the_mission():
    cfg, m, result, a, s = run([], at=[At(5.0, lambda mi: mi.request("kill"))])
    f = m.link.world.fleet
    assert f.locked.all() and not f.motors_on.any()
    assert all(mo is UavMode.FAILED for mo in result.final_modes.values())


def test_operator_hold_freezes_one_uav_as_an_obstacle_and_resume_rejoins_it():
    cfg, m, result, a, s = run(
        ["mission.duration_s=25"],
        at=[At(4.0, lambda mi: mi.request("hold", "cf1")), At(12.0, lambda mi: mi.request("resume", "cf1"))],
    )
    k1 = np.flatnonzero(np.isfinite(a.t_track_s) & (a.t_track_s > 6))[0]
    k2 = np.flatnonzero(np.isfinite(a.t_track_s) & (a.t_track_s > 11))[0]
    assert np.linalg.norm(a.true_pos_m[k2, 0] - a.true_pos_m[k1, 0]) < 0.05  # frozen
    assert np.linalg.norm(a.target_true_pos_m[k2] - a.target_true_pos_m[k1]) > 0.3  # while the robot moved on
    assert s["active_final"] == ["cf1", "cf2", "cf3"] and s["collisions"] == []


def test_a_failed_preflight_check_refuses_takeoff_unless_forced():
    over = ["mock.uavs={cf2: {faults: {flow_deck_missing: true}}}"]
    cfg, m, result, a, s = run(over)
    assert result.final_modes["cf2"] is UavMode.FAILED
    assert "Flow deck" in s["failures"][0]["reason"]
    assert np.nanmax(a.true_pos_m[:, 1, 2]) == 0.0  # cf2 never left the floor
    assert s["active_final"] == ["cf1", "cf3"]
    checks = [e for e in m.events if e.kind == "preflight" and e.uav == "cf2"]
    assert any("FAIL Flow deck" in e.message for e in checks) and any("pass battery" in e.message for e in checks)
    cfg, m, result, a, s = run(over + ["preflight.force=[cf2]"])
    assert result.final_modes["cf2"] is UavMode.LANDED and kinds(m, "preflight_forced")
