"""The full mission loop in virtual time on the in-process simulated world (sim://)."""

import json
import subprocess
import sys

import numpy as np
import pytest
from scipy.optimize import brentq

from groundstation.analysis.metrics import summarize
from groundstation.apps.cli import main, run_sim
from groundstation.config import load_config, scenario_names

pytestmark = pytest.mark.integration

SHIPPED = ["gazebo-s1", "gazebo-s2", "lab-s1", "lab-s2", "matlab-s1", "matlab-s2", "stationary"]


def fly(scenario=None, overrides=(), uavs=None):
    cfg = load_config(scenario, overrides=list(overrides), uavs=uavs)
    result, trace = run_sim(cfg)
    return cfg, result, summarize(trace.arrays(), cfg), trace


def test_every_paper_scenario_is_shipped():
    assert set(SHIPPED) <= set(scenario_names())


@pytest.mark.parametrize("scenario", SHIPPED)
def test_every_shipped_scenario_tracks_without_collision_and_handles_its_failure(scenario):
    cfg, result, s, _ = fly(scenario)
    assert result.completed, result.aborted_reason
    assert s["collisions"] == []
    assert s["min_separation_m"]["distance_m"] > 0.4
    assert s["converged_at_s"] is not None and s["converged_at_s"] < 15
    assert s["centroid_error_rms_m"] < 0.05
    assert s["centroid_error_final_m"] < 0.05
    expected_failed = [] if cfg.failure.at_s is None else [cfg.failure.uav or cfg.uav_names[-1]]
    assert [f["uav"] for f in s["failures"]] == expected_failed
    for f in s["failures"]:
        assert f["t_fail_s"] == pytest.approx(cfg.failure.at_s, abs=0.051)
        assert 0 <= f["t_detected_s"] - f["t_fail_s"] < 1.5
        assert f["t_reconverged_s"] is not None and f["t_reconverged_s"] - f["t_detected_s"] < 10
    survivors = [n for n in cfg.uav_names if n not in expected_failed]
    assert s["active_final"] == survivors
    assert all(m.value in ("landed", "failed") for m in result.final_modes.values())


def ring_spacing(n, k1=1.0, k2=1.0, a=1.0):
    k = np.arange(1, n)
    sn = np.sin(np.pi * k / n)
    r = brentq(lambda r: k1 * r - k2 * np.sum((a / (4 * r * r * sn * sn) - 1) * sn), 1e-3, 10)
    return r, 2 * r * np.sin(np.pi / n)


@pytest.mark.parametrize("n", [2, 3])
def test_the_ideal_swarm_settles_on_the_analytic_equilibrium_to_a_millimetre(n):
    # The UAVs start in a line, an unstable equilibrium that only rounding noise breaks (at ~28 s with the
    # old min-jerk takeoff, ~36 s with the firmware's float32 7th-order one): 60 s leaves time to settle.
    cfg, result, s, _ = fly("stationary", ["mission.duration_s=60"], uavs=n)
    r, d = ring_spacing(n)
    dists = list(s["pairwise_distances_final_m"].values())
    assert np.allclose(dists, d, atol=1e-3)
    pos = np.array([s["final_positions_m"][u] for u in cfg.uav_names])
    tgt = np.array(s["final_target_m"])
    assert np.allclose(np.linalg.norm(pos[:, :2] - tgt[:2], axis=1), r, atol=1e-3)
    assert np.allclose(pos[:, 2], cfg.controller.altitude_m, atol=1e-3)
    assert s["equilibrium_residual"] < 1e-3


def test_lyapunov_h_does_not_increase_for_a_constant_velocity_target_in_ideal_mode():
    """Ḣ = -λk1 Σ|ė|² ≤ 0 holds for the continuous law; the sampled (zero-order-hold) law can
    raise H by O(dt²) where ė ≈ 0. So: no increase beyond that bound at 20 Hz, and the increase
    vanishes like dt² as the rate grows."""
    common = [
        "sim.model=ideal",
        "controller.max_speed_m_s=0",
        "controller.max_accel_m_s2=0",
        "target.profile=[[0.15, 0.0, 100.0]]",
        "mission.duration_s=30",
    ]
    inc = {}
    for rate in (20, 200):
        _, _, s, tr = fly("stationary", common + [f"scheduler.rate_hz={rate}"], uavs=4)
        h = tr.arrays().lyapunov
        inc[rate] = s["lyapunov_max_increase"]
        assert inc[rate] <= 1e-3 * np.nanmax(h)
        assert np.nanmin(h) < np.nanmax(h)  # it does go down
    assert inc[200] <= max(inc[20] / 50, 1e-9)


@pytest.mark.parametrize("mode,max_detect_s", [("land", 1.2), ("motors", 0.2), ("link", 0.45)])
def test_each_failure_mode_is_detected_from_observation_and_survivors_reform(mode, max_detect_s):
    cfg, result, s, _ = fly("lab-s1", [f"failure.mode={mode}", "failure.at_s=10", "mission.duration_s=25"])
    (f,) = s["failures"]
    assert f["uav"] == "cf3" and f["t_fail_s"] == pytest.approx(10.0, abs=0.051)
    assert 0 < f["t_detected_s"] - f["t_fail_s"] <= max_detect_s
    assert f["t_reconverged_s"] is not None
    assert s["active_final"] == ["cf1", "cf2"]
    assert s["collisions"] == []
    assert s["pairwise_distances_final_m"]["cf1-cf2"] == pytest.approx(ring_spacing(2)[1], abs=0.05)


def test_a_uav_that_is_told_nothing_about_its_failure_is_still_dropped_from_the_controller():
    cfg, result, s, trace = fly("lab-s1", ["failure.mode=link", "failure.at_s=5", "mission.duration_s=10"])
    a = trace.arrays()
    k = np.flatnonzero(np.isfinite(a.t_track_s) & (a.t_track_s > 6))[0]
    assert not a.active[k, 2] and a.active[k, :2].all()
    assert np.all(a.u_m_s2[k, 2] == 0)


def test_gs_sim_writes_summary_and_figures(tmp_path):
    code = main(["sim", "--scenario", "matlab-s2", "--duration", "25", "--out", str(tmp_path), "--quiet"])
    assert code == 0
    s = json.loads((tmp_path / "summary.json").read_text())
    for key in (
        "uavs",
        "duration_s",
        "min_separation_m",
        "collisions",
        "centroid_error_rms_m",
        "centroid_error_final_m",
        "velocity_error_final_m_s",
        "converged_at_s",
        "failures",
        "active_final",
        "final_positions_m",
        "final_target_m",
        "pairwise_distances_final_m",
        "equilibrium_residual",
        "lyapunov_max_increase",
        "ticks",
        "late_ticks",
    ):
        assert key in s
    assert s["duration_s"] == pytest.approx(25.0)
    assert s["failures"][0]["uav"] == "cf5"
    assert (tmp_path / "figures" / "xy_tracks.png").stat().st_size > 10_000
    assert (tmp_path / "figures" / "centroid.png").stat().st_size > 10_000


def test_uavs_beyond_the_config_are_generated_on_a_grid_and_fly(tmp_path):
    code = main(
        ["sim", "--uavs", "7", "--duration", "20", "--out", str(tmp_path), "--quiet", "--set", "sim.model=ideal"]
    )
    s = json.loads((tmp_path / "summary.json").read_text())
    assert code == 0 and len(s["uavs"]) == 7 and s["collisions"] == []


@pytest.mark.parametrize(
    "argv,needle",
    [
        (["sim", "--scenario", "nope"], "scenario 'nope' does not exist"),
        (["sim", "--set", "controller.k1=-2"], "controller.k1: -2 must be > 0"),
        (["sim", "--set", "controller.gain=1"], "unknown key controller.gain"),
        (["sim", "--fail-uav", "cf9", "--fail-at", "3"], "failure.uav: 'cf9'"),
        (["sim", "--set", "target.profile=[[0.5, 0, 3]]"], "exceeds target.max_speed_m_s"),
    ],
)
def test_bad_input_prints_one_line_naming_the_problem_and_exits_2(argv, needle, tmp_path):
    p = subprocess.run(
        [sys.executable, "-m", "groundstation.apps.cli", *argv, "--out", str(tmp_path)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert p.returncode == 2
    lines = [x for x in p.stderr.splitlines() if x.strip()]
    assert len(lines) == 1 and needle in lines[0], p.stderr


def test_a_silent_uav_still_hovering_is_avoided_until_its_watchdog_cuts_it():
    """Regression (Monte Carlo run 1:528): the survivors dropped a link-lost UAV from their sum at
    once and re-formed through the spot where its firmware kept it hovering for 2 s: 0.03 m apart."""
    from groundstation.apps import campaign

    # At the speed limit of the time (0.8 m/s; the default is now 0.5, under which the paper's rule alone
    # happens to miss here too).
    then = ["controller.max_speed_m_s=0.8"]
    cfg = campaign.monte_carlo_run_config("1:528", None, {"scenario": None, "file": None, "overrides": then})
    result, trace = run_sim(cfg)
    s = summarize(trace.arrays(), cfg)
    assert s["collisions"] == [] and s["min_separation_m"]["distance_m"] > 0.15
    cfg_paper = campaign.monte_carlo_run_config(
        "1:528", None, {"scenario": None, "file": None, "overrides": [*then, "safety.avoid_failed_uavs=false"]}
    )
    result, trace = run_sim(cfg_paper)
    assert summarize(trace.arrays(), cfg_paper)["collisions"]  # the paper's rule alone collides here


def test_a_hundred_uavs_keep_their_distance_with_the_auto_neighbour_radius():
    """All pairs (the paper's sum) pack 100 UAVs to 0.08 m; `auto` fades pairs beyond 1.5 m."""
    cfg, result, s, _ = fly(None, ["mission.duration_s=15", "sim.model=ideal"], uavs=100)
    assert s["collisions"] == [] and s["min_separation_m"]["distance_m"] > 0.2
    assert result.completed


def test_replay_recompute_reproduces_a_run_with_failed_uavs_as_obstacles(tmp_path):
    from groundstation.analysis.replay import run_replay
    from groundstation.apps import campaign
    from groundstation.record.writer import open_recorder

    cfg = campaign.monte_carlo_run_config("1:528", 25.0, {"scenario": None, "file": None, "overrides": []})
    run_sim(
        cfg,
        make_recorders=lambda names, clock: [
            open_recorder(tmp_path / "log.mcap", cfg, names, clock=clock, threaded=False)
        ],
    )
    rep = run_replay(tmp_path / "log.mcap", tmp_path / "r", recompute=True, figures=False)
    assert rep["replay"]["recompute"]["reproduced"]
