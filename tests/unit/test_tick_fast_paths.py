"""The per-tick fast paths (every UAV active, nothing close, nothing limited) give exactly what the
general paths give: same values, bit for bit."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from groundstation.core.controller import ControlParams, control
from groundstation.core.safety import close_pairs
from groundstation.core.setpoints import Reference, clamp_norm, step_reference
from groundstation.core.types import UavMode
from groundstation.mission.modes import _In

coords = st.floats(-3, 3, allow_nan=False, allow_infinity=False)
PARAMS = ControlParams(k1=1.0, k2=1.0, lam=1.5, a=1.0, altitude_m=0.5, max_accel_m_s2=2.0)


def swarm(n_min=2, n_max=7):
    return st.integers(n_min, n_max).flatmap(
        lambda n: st.tuples(
            arrays(float, (n, 3), elements=coords),
            arrays(float, (n, 3), elements=coords),
            arrays(bool, n, elements=st.booleans()),
        )
    )


@settings(max_examples=60)
@given(swarm())
def test_a_partial_swarm_gets_exactly_the_command_of_its_active_subset_and_zeros_elsewhere(s):
    pos, vel, active = s
    tgt = (np.array([0.2, -0.1, 0.0]), np.array([0.1, 0.0, 0.0]), np.array([0.0, 0.05, 0.0]))
    full = control(pos, vel, active, *tgt, PARAMS)
    sub = control(pos[active], vel[active], np.ones(int(active.sum()), bool), *tgt, PARAMS)
    for name in ("u_m_s2", "pd_m_s2", "feedforward_m_s2", "avoidance_m_s2", "h", "e_m"):
        got = getattr(full, name)
        assert np.array_equal(got[active], getattr(sub, name)), name
        assert not got[~active].any(), name
    assert np.array_equal(full.accel_limited[active], sub.accel_limited)
    assert full.lyapunov == sub.lyapunov


def test_the_terms_of_a_partial_swarm_are_independent_arrays():
    pos = np.array([[0.0, 0.0, 0.5], [1.0, 0.0, 0.5], [0.0, 1.0, 0.5]])
    terms = control(pos, np.zeros((3, 3)), np.array([True, False, True]), np.zeros(3), np.zeros(3), np.zeros(3), PARAMS)
    pd = terms.pd_m_s2.copy()
    terms.u_m_s2[:] = 99.0
    assert np.array_equal(terms.pd_m_s2, pd)


def _close_pairs_by_loop(pos, mask, d):
    out = []
    for i in range(len(pos)):
        for j in range(i + 1, len(pos)):
            if mask[i] and mask[j] and np.isfinite(pos[i]).all() and np.isfinite(pos[j]).all():
                r2 = float(((pos[i] - pos[j]) ** 2).sum())
                if r2 < d * d:
                    out.append((i, j))
    return out


@settings(max_examples=80)
@given(swarm(1, 8), st.floats(0.0, 2.0))
def test_close_pairs_finds_exactly_the_pairs_a_loop_finds_with_or_without_a_close_pair(s, d):
    pos, _, mask = s
    pos = pos.copy()
    if len(pos) > 3:
        pos[::3, 1] = np.nan  # some UAVs never heard from
    got = close_pairs(pos, mask, d)
    assert [(i, j) for i, j, _ in got] == _close_pairs_by_loop(pos, mask, d)
    assert all(r < d for _, _, r in got)


def _step_reference_merged(ref, u, active, dt_s, max_speed_m_s):
    """step_reference's general path (the masked merge), written out."""
    v_new, _ = clamp_norm(ref.vel_m_s + u * dt_s, max_speed_m_s)
    acc = (v_new - ref.vel_m_s) / dt_s
    p_new = ref.pos_m + 0.5 * (ref.vel_m_s + v_new) * dt_s
    keep = active[:, None]
    return np.where(keep, p_new, ref.pos_m), np.where(keep, v_new, ref.vel_m_s), np.where(keep, acc, 0.0)


@settings(max_examples=60)
@given(swarm(1, 6))
def test_step_reference_equals_the_masked_merge_for_a_full_and_a_partial_swarm(s):
    pos, vel, active = s
    u = pos[::-1].copy()
    ref = Reference(pos, vel)
    for mask in (np.ones(len(pos), bool), active):
        new, acc, _ = step_reference(ref, u, mask, 0.05, 1.0)
        want_pos, want_vel, want_acc = _step_reference_merged(ref, u, mask, 0.05, 1.0)
        assert np.array_equal(new.pos_m, want_pos) and np.array_equal(new.vel_m_s, want_vel)
        assert np.array_equal(acc, want_acc)


def test_each_mode_table_holds_exactly_the_modes_it_names():
    codes = {m: k for k, m in enumerate(UavMode)}
    expect = {
        "FORMATION": {UavMode.TRACKING, UavMode.HOLDING},
        "AIRBORNE": {UavMode.TAKING_OFF, UavMode.TRACKING, UavMode.HOLDING},
        "WATCHED": {UavMode.TAKING_OFF, UavMode.TRACKING, UavMode.HOLDING, UavMode.LANDING},
        "OUT_OF_FORMATION": {UavMode.FAILED, UavMode.LANDING},
        "LANDED_OR_FAILED": {UavMode.LANDED, UavMode.FAILED},
        **{
            m.name: {m}
            for m in (
                UavMode.IDLE,
                UavMode.TAKING_OFF,
                UavMode.TRACKING,
                UavMode.HOLDING,
                UavMode.FAILED,
                UavMode.LANDING,
            )
        },
    }
    for name, modes in expect.items():
        table = getattr(_In, name)
        assert {m for m in UavMode if table[codes[m]]} == modes, name


@settings(max_examples=30, deadline=None)
@given(
    arrays(np.float64, st.tuples(st.integers(1, 12), st.just(3)), elements=st.floats(-50, 50)),
    arrays(np.float64, st.tuples(st.integers(1, 6), st.just(3)), elements=st.floats(-50, 50)),
)
def test_the_unwrapped_kernels_give_what_the_public_functions_give_bit_for_bit(a, b):
    from scipy.spatial.distance import cdist

    from groundstation.core import kernels

    planar = a[:, :2]  # a strided view, as the controller passes it
    assert np.array_equal(kernels.euclidean(planar, planar), cdist(planar, planar))
    assert np.array_equal(kernels.euclidean(a, b), cdist(a, b))
    assert np.array_equal(kernels.sqeuclidean(a, a), cdist(a, a, "sqeuclidean"))
    assert np.array_equal(kernels.einsum("ij,ij->i", a, a), np.einsum("ij,ij->i", a, a))
    assert kernels.count_nonzero(a > 0) == np.count_nonzero(a > 0)


@pytest.mark.parametrize(
    "m, k, d",
    [
        (16, 16, 3),
        (15, 17, 3),  # 256 pairs and 255: both sides of kernels._PLANES_MIN_PAIRS
        (17, 15, 2),
        (100, 100, 3),
        (100, 100, 2),
        (64, 7, 3),
    ],
)
def test_large_distance_matrices_summed_plane_by_plane_are_cdists_bit_for_bit(m, k, d):
    from scipy.spatial.distance import cdist

    from groundstation.core import kernels

    rng = np.random.default_rng(m * k + d)
    a, b = rng.normal(0, 5, (m, 3))[:, :d], rng.normal(0, 5, (k, 3))[:, :d]  # strided views when d = 2
    assert np.array_equal(kernels.sqeuclidean(a, b), cdist(a, b, "sqeuclidean"))
    assert np.array_equal(kernels.euclidean(a, a), cdist(a, a))


def test_a_kept_mode_mask_is_read_only_and_a_mode_change_gives_a_new_one():
    from groundstation.mission.modes import ModeBook

    events = []
    book = ModeBook(("a", "b", "c"), lambda *e: events.append(e))
    first = book.mask(_In.IDLE)
    assert book.mask(_In.IDLE) is first and book.count(_In.IDLE) == 3
    assert not first.flags.writeable
    modes_before = book.modes_tuple()
    book.set(1, UavMode.TRACKING, 0.0)
    assert first.tolist() == [True, True, True]  # what was handed out earlier is unchanged
    assert book.mask(_In.IDLE).tolist() == [True, False, True] and book.count(_In.IDLE) == 2
    assert book.mask(_In.TRACKING).tolist() == [False, True, False]
    assert book.modes_tuple() == (UavMode.IDLE, UavMode.TRACKING, UavMode.IDLE) != modes_before
