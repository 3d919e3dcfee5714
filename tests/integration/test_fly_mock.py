"""`gs fly` end to end: real cflib over loopback UDP to simulated Crazyflies, the target through the
rosbridge client from the simulated Turtlebot3 server, in real time."""

import json

import pytest

from groundstation.apps.cli import main

pytestmark = pytest.mark.integration


def fly(tmp_path, *argv):
    code = main(["fly", "--quiet", "--out", str(tmp_path), "--set", "mock.base_port=0", *argv])
    return code, json.loads((tmp_path / "summary.json").read_text())


def test_gs_fly_with_four_uavs_detects_the_failure_and_the_survivors_reform(tmp_path):
    code, s = fly(tmp_path, "--uavs", "4", "--fail-at", "5", "--duration", "12")
    assert code == 0
    assert s["uavs"] == ["cf1", "cf2", "cf3", "cf4"] and s["completed"]
    assert s["collisions"] == [] and s["min_separation_m"]["distance_m"] > 0.4
    (f,) = s["failures"]
    assert f["uav"] == "cf4" and f["t_fail_s"] == pytest.approx(5.0, abs=0.06)
    assert 0 < f["t_detected_s"] - f["t_fail_s"] < 1.5
    assert f["t_reconverged_s"] is not None
    assert s["active_final"] == ["cf1", "cf2", "cf3"]
    assert s["final_modes"] == {"cf1": "landed", "cf2": "landed", "cf3": "landed", "cf4": "failed"}
    assert s["centroid_error_final_m"] < 0.1
    assert s["ground_truth"] and s["target_estimate_error"]["pos_rms_m"] < 0.05
    # Wall-clock figures, bounded against a real regression only: today p50 15 ms (p99 32 ms), 0 late ticks of 331.
    assert s["state_to_setpoint_ms_p50"] < 100
    lat = s["state_to_setpoint"]  # measured by the link per UAV and setpoint, with each hop (drivers/cflib/latency.py)
    assert lat["samples"] > 3 * 12 * 20 and lat["p50_ms"] == s["state_to_setpoint_ms_p50"]
    assert {"tick_p99_ms", "hop_p99_ms", "cflib_p99_ms"} <= set(lat)
    assert s["ticks"] > 12 * 20 and s["late_ticks"] <= 0.05 * s["ticks"]
    # The ticks woke on the estimates' arrival (scheduler.wake_on_state), cf4's lost estimates included,
    # and none fired after its deadline (lateness counts from the deadline; early is not late).
    wake = s["timing"]["wake_on_state"]
    assert wake["on_state_ticks"] > 0.5 * s["ticks"] and wake["early_ms_max"] < 50.0 + 1e-6
    assert (tmp_path / "figures" / "xy_tracks.png").exists()


@pytest.mark.slow  # the same detections are rows of the fault matrix (tests/integration/test_fault_matrix.py)
@pytest.mark.parametrize("mode,max_detect_s", [("link", 0.6), ("motors", 0.5)])
def test_gs_fly_detects_a_silent_link_and_a_motor_failure_by_itself(tmp_path, mode, max_detect_s):
    code, s = fly(tmp_path, "--uavs", "3", "--fail-at", "3", "--fail-mode", mode, "--duration", "6")
    (f,) = s["failures"]
    assert f["uav"] == "cf3"
    assert 0 < f["t_detected_s"] - f["t_fail_s"] <= max_detect_s
    assert s["active_final"] == ["cf1", "cf2"]
    assert s["collisions"] == []
    assert code == 0


def test_stale_odometry_in_gs_fly_holds_the_formation_then_lands_it(tmp_path):
    """The simulated Turtlebot3 stops publishing /odom 3 s into tracking (a stall): after
    target.stale_hold_s the UAVs hold in place, after target.stale_land_s they land."""
    from groundstation.record.reader import read_log

    code, s = fly(
        tmp_path,
        "--uavs",
        "3",
        "--duration",
        "20",
        "--set",
        "target.sim_server.events=[{t_s: 3, fault: stall, value: 10}]",
    )
    arrays, _, _ = read_log(tmp_path / "log.mcap")
    ev = {e.kind: e for e in reversed(arrays.events)}
    assert "target_stale" in ev and "target_lost" in ev
    hold_to_land = ev["target_lost"].t_s - ev["target_stale"].t_s
    assert hold_to_land == pytest.approx(3.0 - 0.5, abs=0.15)  # stale_land_s - stale_hold_s
    holding = [e for e in arrays.events if e.kind == "mode" and "-> holding" in e.message]
    assert len(holding) == 3
    assert s["final_modes"] == {"cf1": "landed", "cf2": "landed", "cf3": "landed"}
    assert s["duration_s"] < 10 and s["collisions"] == []
