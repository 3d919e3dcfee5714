"""The target estimator (groundstation/core/target_estimator.py): maths, timing rules, and accuracy
against the simulated Turtlebot3's ground truth (drivers/sim/turtlebot/odometry.py, preset tb3)."""

import math

import numpy as np
import pytest

from groundstation.core.profiles import BUILTIN_PROFILES
from groundstation.core.target_estimator import (
    CLOCK_JUMP,
    DUPLICATE,
    GAP_RESET,
    NOT_FINITE,
    OK,
    OUT_OF_ORDER,
    EstimatorParams,
    TargetEstimator,
    TargetSample,
)
from gs_drivers.sim.turtlebot.odometry import estimate_along, simulate_odometry

V, W = 0.15, 0.5  # circle of radius 0.3 m


def circle_sample(t_s, stamp_offset_s=0.0, centre=(0.0, 0.3)):
    """Exact odometry on a circle starting at the origin heading +x (centre at (0, 0.3))."""
    yaw = W * t_s
    r = V / W
    return TargetSample(
        t_s + stamp_offset_s, centre[0] + r * math.sin(yaw), centre[1] - r * math.cos(yaw), yaw, V, 0.0, W
    )


def feed_circle(est, t_end_s, dt_s=0.05, stamp_offset_s=0.0, latency_s=0.005):
    t = 0.0
    while t <= t_end_s + 1e-9:
        est.update(circle_sample(t, stamp_offset_s), t + latency_s)
        t += dt_s
    return t - dt_s


@pytest.mark.parametrize("method", ["unicycle", "centripetal"])
def test_on_a_circle_acceleration_is_v_omega_pointing_at_the_centre(method):
    est = TargetEstimator(EstimatorParams(method=method))
    t_last = feed_circle(est, 5.0)
    st = est.state(t_last + 0.02)
    assert st.valid
    assert np.linalg.norm(st.acc_m_s2) == pytest.approx(V * W, rel=0.01)
    to_centre = np.array([0.0, 0.3, 0.0]) - st.pos_m
    cos = float(np.dot(to_centre, st.acc_m_s2) / np.linalg.norm(to_centre) / np.linalg.norm(st.acc_m_s2))
    assert cos > 0.999
    assert np.linalg.norm(st.vel_m_s) == pytest.approx(V, rel=0.01)


def test_query_time_extrapolation_follows_the_arc_and_is_capped():
    est = TargetEstimator(EstimatorParams(max_extrapolate_s=0.25, stale_s=1.0))
    t_last = feed_circle(est, 2.0, latency_s=0.0)
    near = est.state(t_last + 0.1)
    truth = circle_sample(t_last + 0.1)
    assert np.hypot(near.pos_m[0] - truth.x_m, near.pos_m[1] - truth.y_m) < 1e-3
    capped = est.state(t_last + 0.6)
    at_cap = circle_sample(t_last + 0.25)
    assert np.hypot(capped.pos_m[0] - at_cap.x_m, capped.pos_m[1] - at_cap.y_m) < 1e-3
    assert capped.age_s == pytest.approx(0.6, abs=1e-6)


def test_no_data_is_invalid_with_infinite_age():
    st = TargetEstimator().state(3.0)
    assert not st.valid and st.reason == "no_data" and st.age_s == math.inf


def test_data_older_than_stale_s_is_invalid_and_says_stale():
    est = TargetEstimator(EstimatorParams(stale_s=0.3))
    t_last = feed_circle(est, 1.0, latency_s=0.0)
    assert est.state(t_last + 0.29).valid
    late = est.state(t_last + 0.31)
    assert not late.valid and late.reason == "stale" and late.age_s == pytest.approx(0.31)


def test_duplicate_and_out_of_order_samples_are_dropped():
    est = TargetEstimator()
    assert est.update(circle_sample(1.0), 1.0) == OK
    assert est.update(circle_sample(1.05), 1.05) == OK
    assert est.update(circle_sample(1.05), 1.06) == DUPLICATE
    assert est.update(circle_sample(1.0), 1.07) == OUT_OF_ORDER
    assert est.counts[OK] == 2 and est.counts[DUPLICATE] == 1 and est.counts[OUT_OF_ORDER] == 1


def test_a_sample_with_nan_is_dropped_and_the_state_is_kept():
    est = TargetEstimator()
    est.update(circle_sample(1.0), 1.0)
    bad = TargetSample(1.05, math.nan, 0.0, 0.0, 0.1, 0.0, 0.0)
    assert est.update(bad, 1.05) == NOT_FINITE
    assert np.all(np.isfinite(est.state(1.06).pos_m))


def test_a_gap_restarts_the_derivatives_but_keeps_the_pose():
    est = TargetEstimator(EstimatorParams(gap_reset_s=0.5, stale_s=2.0))
    est.update(TargetSample(0.00, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0), 0.00)
    est.update(TargetSample(0.05, 0.0, 0.0, 0.0, 0.2, 0.0, 0.0), 0.05)  # a big speed step: v_dot > 0
    assert est.state(0.05).acc_m_s2[0] > 0.1
    after = TargetSample(1.05, 0.5, 0.0, 0.0, 0.1, 0.0, 0.0)
    assert est.update(after, 1.05) == GAP_RESET
    st = est.state(1.05)
    assert st.acc_m_s2 == pytest.approx([0, 0, 0]) and st.pos_m[0] == pytest.approx(0.5)
    assert st.vel_m_s[0] == pytest.approx(0.1)


def test_a_robot_clock_far_from_the_station_clock_still_gives_true_ages():
    est = TargetEstimator()
    t_last = feed_circle(est, 2.0, stamp_offset_s=1.7e9, latency_s=0.004)
    st = est.state(t_last + 0.05)
    assert st.valid and st.age_s == pytest.approx(0.05, abs=0.005)


@pytest.mark.parametrize("jump_s", [-5.0, 5.0])
def test_a_robot_clock_step_resets_the_sync_and_ages_stay_true(jump_s):
    est = TargetEstimator()
    t_last = feed_circle(est, 2.0, latency_s=0.004)
    t_next = t_last + 0.05
    assert est.update(circle_sample(t_next, stamp_offset_s=jump_s), t_next + 0.004) == CLOCK_JUMP
    assert est.update(circle_sample(t_next + 0.05, stamp_offset_s=jump_s), t_next + 0.054) == OK
    st = est.state(t_next + 0.06)
    assert st.valid and st.age_s == pytest.approx(0.006, abs=0.002)


def test_latency_spikes_do_not_move_the_clock_offset():
    est = TargetEstimator()
    rng = np.random.default_rng(0)
    for k in range(200):
        t = 0.05 * k
        est.update(circle_sample(t), t + 0.003 + (0.08 if rng.random() < 0.1 else rng.exponential(0.004)))
    assert est.sync.offset_s == pytest.approx(0.003, abs=0.002)


# --- against ground truth on the paper-like path (tb3 noise) ---------------------------------

PAPER = np.array(BUILTIN_PROFILES["paper"])
# Documented bounds (README "Target odometry", tools/bench_target.py measures the real numbers).
STEADY_ACC_RMSE_M_S2 = 0.06  # unicycle; fd_pos is > 10x worse
VEL_RMSE_M_S = 0.015
SETTLE_S = 0.5  # a (v, ω) switch makes the true tangential acceleration spike for ~0.3 s


def _steady_mask(times):
    switches = np.cumsum(PAPER[:, 2])
    return np.array([np.all(np.abs(t - switches) > SETTLE_S) and t > SETTLE_S for t in times]) & (times < switches[-1])


@pytest.fixture(scope="module")
def paper_run():
    return simulate_odometry(PAPER, float(PAPER[:, 2].sum()), "tb3", seed=3, start_pose=(0.5, -0.4, 0.6))


def _errors(run, method):
    t, est, truth = estimate_along(run, EstimatorParams(method=method))
    steady = _steady_mask(t)
    acc = np.array([e.acc_m_s2 - g.acc_m_s2 for e, g in zip(est, truth)])
    vel = np.array([e.vel_m_s - g.vel_m_s for e, g in zip(est, truth)])
    rms = lambda a: float(np.sqrt(np.mean(np.sum(a**2, axis=1))))  # noqa: E731
    return rms(acc[steady]), rms(vel[steady]), all(e.valid for e in est)


def test_unicycle_estimator_meets_the_documented_error_bounds_on_the_paper_path(paper_run):
    acc_rmse, vel_rmse, all_valid = _errors(paper_run, "unicycle")
    assert all_valid
    assert acc_rmse < STEADY_ACC_RMSE_M_S2
    assert vel_rmse < VEL_RMSE_M_S


def test_differencing_positions_is_an_order_of_magnitude_worse_than_the_unicycle(paper_run):
    uni, _, _ = _errors(paper_run, "unicycle")
    fd, _, _ = _errors(paper_run, "fd_pos")
    assert fd > 10 * uni
