"""Properties of the paper's controller (eq. 3-5) and its analytic equilibria."""

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from scipy.optimize import brentq

from groundstation.core.controller import (
    ControlParams,
    control,
    control_loop_reference,
    equilibrium_residual,
    pairwise_gradient,
)

coords = st.floats(-3, 3, allow_nan=False, allow_infinity=False)


def positions(n_min=2, n_max=8, dim=3):
    return st.integers(n_min, n_max).flatmap(lambda n: arrays(float, (n, dim), elements=coords))


def well_separated(p, d=0.05):
    diff = p[:, None] - p[None]
    r = np.linalg.norm(diff, axis=-1) + np.eye(len(p)) * 1e9
    return r.min() > d


PARAMS = ControlParams(k1=1.0, k2=1.0, lam=1.5, a=1.0, altitude_m=0.5, planar=False)


@given(positions())
def test_pairwise_terms_cancel_so_the_sum_of_h_is_zero(p):
    assume(well_separated(p))
    h, _ = pairwise_gradient(p, 1.0)
    scale = max(1.0, np.abs(h).max())
    assert np.allclose(h.sum(axis=0), 0.0, atol=1e-9 * scale * len(p))


@given(positions(2, 6), st.floats(0.2, 2.0))
def test_h_is_the_gradient_of_the_potential_by_finite_differences(p, a):
    assume(well_separated(p, 0.2))
    h, _ = pairwise_gradient(p, a)
    eps = 1e-6
    grad = np.zeros_like(p)
    for i in range(len(p)):
        for k in range(3):
            dp = np.zeros_like(p)
            dp[i, k] = eps
            w_plus = 0.5 * pairwise_gradient(p + dp, a)[1]
            w_minus = 0.5 * pairwise_gradient(p - dp, a)[1]
            grad[i, k] = (w_plus - w_minus) / (2 * eps)
    assert np.allclose(h, grad, rtol=1e-4, atol=1e-4)


@given(positions(1, 8), arrays(float, (8, 3), elements=st.floats(-2, 2)), st.floats(0.1, 5.0))
def test_the_acceleration_limit_is_never_exceeded(p, v, limit):
    assume(well_separated(p, 0.01) if len(p) > 1 else True)
    params = ControlParams(1.0, 1.0, 1.5, 1.0, max_accel_m_s2=limit)
    t = control(p, v[: len(p)], np.ones(len(p), bool), np.zeros(3), np.zeros(3), np.zeros(3), params)
    assert np.all(np.linalg.norm(t.u_m_s2, axis=1) <= limit * (1 + 1e-12))


@given(positions(2, 7), st.data())
def test_a_failed_uav_contributes_nothing_and_gets_no_command(p, data):
    assume(well_separated(p))
    n = len(p)
    dead = data.draw(st.integers(0, n - 1))
    v = np.zeros_like(p)
    active = np.ones(n, bool)
    active[dead] = False
    tgt = (np.array([0.3, -0.2, 0.0]), np.array([0.1, 0.0, 0.0]), np.array([0.0, 0.05, 0.0]))
    full = control(p, v, active, *tgt, PARAMS)
    keep = np.flatnonzero(active)
    sub = control(p[keep], v[keep], np.ones(n - 1, bool), *tgt, PARAMS)
    assert np.allclose(full.u_m_s2[keep], sub.u_m_s2)
    assert np.all(full.u_m_s2[dead] == 0)
    assert full.lyapunov == pytest.approx(sub.lyapunov)


@given(positions(2, 7), st.booleans())
@settings(max_examples=50)
def test_the_vectorised_controller_equals_a_per_pair_python_loop(p, planar):
    assume(well_separated(p))
    params = ControlParams(1.0, 0.7, 1.2, 0.8, altitude_m=0.5, max_accel_m_s2=3.0, planar=planar)
    v = np.cos(p)
    active = np.ones(len(p), bool)
    active[0] = len(p) < 4
    tgt = (np.array([0.1, 0.2, 0.0]), np.array([0.1, 0.0, 0.0]), np.array([0.0, 0.05, 0.0]))
    fast = control(p, v, active, *tgt, params).u_m_s2
    slow = control_loop_reference(p, v, active, *tgt, params)
    assert np.allclose(fast, slow, atol=1e-9)


def test_the_planar_potential_leaves_z_to_the_pd_term():
    p = np.array([[0.0, 0.0, 0.4], [0.3, 0.0, 0.6]])
    params = ControlParams(1.0, 1.0, 1.5, 1.0, altitude_m=0.5, planar=True)
    t = control(p, np.zeros_like(p), np.ones(2, bool), np.zeros(3), np.zeros(3), np.zeros(3), params)
    assert np.all(t.avoidance_m_s2[:, 2] == 0)
    assert t.u_m_s2[0, 2] == pytest.approx(0.1) and t.u_m_s2[1, 2] == pytest.approx(-0.1)


def ring_radius(n, k1, k2, a):
    """Analytic equilibrium of K1 e_i + K2 h_i = 0 for n UAVs on a regular ring around the target."""
    k = np.arange(1, n)
    s = np.sin(np.pi * k / n)
    return brentq(lambda r: k1 * r - k2 * np.sum((a / (4 * r * r * s * s) - 1) * s), 1e-3, 10)


@pytest.mark.parametrize("n", [2, 3])
def test_the_controller_is_at_rest_on_the_analytic_ring(n):
    r = ring_radius(n, 1.0, 1.0, 1.0)
    ang = 2 * np.pi * np.arange(n) / n
    p = np.stack([r * np.cos(ang), r * np.sin(ang), np.full(n, 0.5)], axis=1)
    t = control(p, np.zeros_like(p), np.ones(n, bool), np.zeros(3), np.zeros(3), np.zeros(3), PARAMS)
    assert np.allclose(t.u_m_s2, 0.0, atol=1e-9)
    assert equilibrium_residual(t, np.ones(n, bool), PARAMS) < 1e-9


@given(positions(1, 5), positions(1, 3), st.floats(0.3, 2.0))
def test_an_obstacle_only_pushes_away_and_only_within_sqrt_a(p, obs, a):
    from groundstation.core.controller import obstacle_gradient

    assume(well_separated(np.vstack([p, obs]), 0.05))
    h, v = obstacle_gradient(p, obs, a)
    d = np.linalg.norm(p[:, None] - obs[None], axis=2)
    far = (d >= np.sqrt(a)).all(axis=1)
    assert np.allclose(h[far], 0.0)
    # The push has no component towards any obstacle closer than sqrt(a) when it is the only one.
    for i in range(len(p)):
        close = np.flatnonzero(d[i] < np.sqrt(a))
        if len(close) == 1:
            towards = obs[close[0]] - p[i]
            assert -h[i] @ towards <= 1e-9  # acceleration -k2 h points away
    assert v >= 0.0


def test_obstacles_change_the_push_but_not_the_formation_terms():
    p = np.array([[0.0, 0.0, 0.5], [0.8, 0.0, 0.5]])
    obs = np.array([[0.4, 0.3, 0.5]])
    args = (p, np.zeros_like(p), np.ones(2, bool), np.zeros(3), np.zeros(3), np.zeros(3), PARAMS)
    free, pushed = control(*args), control(*args, obstacles_m=obs)
    assert np.allclose(free.h, pushed.h)  # h and the equilibrium residual: the formation only
    assert pushed.avoidance_m_s2[0, 1] < free.avoidance_m_s2[0, 1]  # pushed away from y = 0.3
    assert pushed.lyapunov > free.lyapunov


@given(positions(2, 8), st.floats(0.5, 3.0))
def test_the_neighbour_taper_keeps_the_pairwise_terms_equal_and_opposite(p, radius):
    assume(well_separated(p))
    h, _ = pairwise_gradient(p, 1.0, radius)
    assert np.allclose(h.sum(axis=0), 0.0, atol=1e-9 * max(1.0, np.abs(h).max()) * len(p))
    far = np.linalg.norm(p[:, None] - p[None], axis=2) + np.eye(len(p)) * 1e9
    isolated = (far >= radius).all(axis=1)
    assert np.allclose(h[isolated], 0.0)


def test_auto_neighbour_radius_is_the_paper_up_to_eight_uavs():
    from groundstation.core.controller import resolve_neighbour_radius

    assert resolve_neighbour_radius("auto", 1.0, 8) == 0.0
    assert resolve_neighbour_radius("auto", 1.0, 9) == pytest.approx(1.5)
    assert resolve_neighbour_radius("auto", 0.25, 100) == pytest.approx(0.75)
    assert resolve_neighbour_radius(2.0, 1.0, 3) == 2.0
