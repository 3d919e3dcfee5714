"""control_stacked gives every run of a stack the very bits controller.control gives it alone.

The batched campaign's tracking tick (issue 14): runs grouped by the number of UAVs in their sum,
one call per group; a run's rows must not change by being computed beside others.
"""

from __future__ import annotations

import numpy as np
import pytest

from groundstation.core.controller import ControlParams, control
from groundstation.core.controller_batch import control_stacked

FIELDS = ("u_m_s2", "pd_m_s2", "feedforward_m_s2", "avoidance_m_s2", "h", "e_m", "accel_limited")


def _runs(rng, r_runs: int, m: int, spread_m: float):
    pos = rng.normal(0.0, spread_m, (r_runs, m, 3)) + (0.0, 0.0, 0.5)
    vel = rng.normal(0.0, 0.3, (r_runs, m, 3))
    tgt = rng.normal(0.0, 1.0, (3, r_runs, 3)) * np.array([1.0, 0.2, 0.5])[:, None, None]
    tgt[:, :, 2] = 0.0
    return pos, vel, tgt


@pytest.mark.parametrize("planar", [True, False])
@pytest.mark.parametrize("m", [1, 2, 3, 5, 7, 8])
def test_each_stacked_run_equals_the_controller_alone_bit_for_bit(m, planar):
    rng = np.random.default_rng(m * 10 + planar)
    # 0.05 m spread: close pairs, so the acceleration limit clamps some UAVs and not others.
    p = ControlParams(k1=1.0, k2=1.0, lam=1.5, a=1.0, altitude_m=0.5, max_accel_m_s2=2.0, planar=planar)
    for spread_m in (0.05, 0.6):
        pos, vel, (tp, tv, ta) = _runs(rng, 6, m, spread_m)
        got = control_stacked(pos, vel, tp, tv, ta, p)
        for k in range(len(pos)):
            want = control(pos[k], vel[k], np.ones(m, bool), tp[k], tv[k], ta[k], p)
            for name in FIELDS:
                a, b = getattr(got, name)[k], getattr(want, name)
                assert a.dtype == b.dtype and np.array_equal(a, b), (k, name)
                assert a.tobytes() == b.tobytes(), (k, name)  # the sign of zero too
            assert got.lyapunov[k] == want.lyapunov, k


def test_a_run_with_failed_uavs_stacks_its_active_rows_with_runs_of_that_size():
    """control() of a run with inactive UAVs computes on its active rows: stacked with other runs of
    that many active UAVs, the rows are the same, and control's zeros fill the inactive ones."""
    rng = np.random.default_rng(3)
    p = ControlParams(k1=1.0, k2=1.0, lam=1.5, a=1.0, max_accel_m_s2=2.0)
    pos8, vel8, (tp, tv, ta) = _runs(rng, 1, 8, 0.5)
    active = np.array([1, 1, 0, 1, 1, 1, 0, 1], bool)  # 6 of 8 still in the sum
    alone = control(pos8[0], vel8[0], active, tp[0], tv[0], ta[0], p)
    pos6, vel6, (tp6, tv6, ta6) = _runs(rng, 3, 6, 0.5)
    pos6[1], vel6[1], tp6[1], tv6[1], ta6[1] = pos8[0][active], vel8[0][active], tp[0], tv[0], ta[0]
    got = control_stacked(pos6, vel6, tp6, tv6, ta6, p)
    for name in FIELDS:
        assert np.array_equal(getattr(got, name)[1], getattr(alone, name)[active]), name
        assert not getattr(alone, name)[~active].any(), name
    assert got.lyapunov[1] == alone.lyapunov


def test_neighbour_taper_runs_stack_too():
    rng = np.random.default_rng(5)
    p = ControlParams(k1=1.0, k2=1.0, lam=1.5, a=1.0, max_accel_m_s2=0.0, neighbour_radius_m=1.5)
    pos, vel, (tp, tv, ta) = _runs(rng, 4, 8, 0.8)
    got = control_stacked(pos, vel, tp, tv, ta, p)
    for k in range(4):
        want = control(pos[k], vel[k], np.ones(8, bool), tp[k], tv[k], ta[k], p)
        assert np.array_equal(got.u_m_s2[k], want.u_m_s2) and got.lyapunov[k] == want.lyapunov
