"""From acceleration commands to setpoints: limits hold, the reference integrates exactly."""

import numpy as np
from hypothesis import given
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from groundstation.core.safety import Fence, limit_setpoints
from groundstation.core.setpoints import Reference, measured_setpoints, reference_setpoints, step_reference
from groundstation.core.types import SetpointBatch, SetpointKind

vec = arrays(float, (4, 3), elements=st.floats(-5, 5))


@given(vec, vec, vec, st.floats(0.05, 2.0))
def test_the_commanded_speed_never_exceeds_the_limit_in_either_feedback_mode(p, v, u, vmax):
    names = ("a", "b", "c", "d")
    idx = np.arange(4)
    ref, acc, _ = step_reference(Reference.seeded(p, np.clip(v, -vmax / 2, vmax / 2)), u, np.ones(4, bool), 0.05, vmax)
    assert np.all(np.linalg.norm(ref.vel_m_s, axis=1) <= vmax * (1 + 1e-9))
    b, _ = measured_setpoints(names, p, v, u, idx, 0.05, SetpointKind.FULL_STATE, vmax, 2.0)
    assert np.all(np.linalg.norm(b.vel_m_s, axis=1) <= vmax * (1 + 1e-9))


@given(vec, st.floats(-2, 2))
def test_the_reference_integrates_a_constant_acceleration_exactly(p, a):
    u = np.full((4, 3), a)
    ref = Reference.seeded(p, np.zeros_like(p))
    for _ in range(20):
        ref, acc, _ = step_reference(ref, u, np.ones(4, bool), 0.05, 0.0)
        assert np.allclose(acc, u)
    assert np.allclose(ref.pos_m, p + 0.5 * a * 1.0**2)
    assert np.allclose(ref.vel_m_s, a * 1.0)


@given(vec, vec, st.floats(0.01, 0.5))
def test_safety_limits_keep_every_setpoint_in_the_fence_and_within_one_step(prev, target, step):
    fence = Fence(np.array([-1.0, -1.0, 0.2]), np.array([1.0, 1.0, 1.5]), 0.3)
    prev = np.clip(prev, fence.min_m, fence.max_m)
    z = np.zeros_like(target)
    b = SetpointBatch(("a", "b", "c", "d"), SetpointKind.FULL_STATE, target, z, z)
    out, lim = limit_setpoints(b, prev, fence, step, 0.0)
    assert np.all(out.pos_m >= fence.min_m) and np.all(out.pos_m <= fence.max_m)
    assert np.all(np.linalg.norm(out.pos_m - prev, axis=1) <= step * (1 + 1e-9))


def test_reference_setpoints_lead_by_velocity_over_gain_without_feedforward():
    ref = Reference.seeded(np.zeros((1, 3)), np.array([[0.4, 0.0, 0.0]]))
    b = reference_setpoints(("a",), ref, np.zeros((1, 3)), np.array([0]), SetpointKind.POSITION, 2.0)
    assert np.allclose(b.pos_m, [[0.2, 0.0, 0.0]])
