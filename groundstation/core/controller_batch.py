"""The paper's controller (eq. 3-5) for many runs at once: R formations of M UAVs as (R, M, 3) arrays.

A batched campaign steps many runs together; its tracking tick stacks the runs whose formations
have the same number M of UAVs in the sum (the runs are grouped by M every tick: a failure moves a
run to another group) and calls `control_stacked` once per group. Each run gets the very bits that
`controller.control` gives it alone: every array operation here acts on each run's slice the way
control's acts on its (M, 3) arrays (the same element-wise order, reductions along the same
contiguous axis, one gemm per slice), and the scalars that control reduces over a whole matrix are
reduced per slice in the same order (tests/unit/test_controller_batch.py compares them bit for bit).

Only the common case is stacked: every UAV of the slice in the sum and no obstacles (failed UAVs
still in the air); a run with obstacles is a call of `control` of its own. Pure (numpy only).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from groundstation.core.controller import R_FLOOR_M, Z_UP, ControlParams, neighbour_taper
from groundstation.core.kernels import einsum

_add_reduce = np.add.reduce


@dataclass(frozen=True)
class StackedTerms:
    """`controller.ControlTerms` of R runs: arrays (R, M, 3), `lyapunov` (R,), `accel_limited` (R, M)."""

    u_m_s2: np.ndarray
    pd_m_s2: np.ndarray
    feedforward_m_s2: np.ndarray
    avoidance_m_s2: np.ndarray
    h: np.ndarray
    e_m: np.ndarray
    lyapunov: np.ndarray
    accel_limited: np.ndarray


def pairwise_gradient_stacked(pos_m: np.ndarray, a: float, radius_m: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """`controller.pairwise_gradient` of each run: positions (R, M, D) -> h (R, M, D), V sums (R,)."""
    r_runs, m = pos_m.shape[0], pos_m.shape[1]
    if m < 2:
        return np.zeros_like(pos_m), np.zeros(r_runs)
    d = pos_m[:, :, None, :] - pos_m[:, None, :, :]
    sq = d * d
    # kernels.euclidean per slice. For D = 2 (planar) numpy's reduction of two terms is sq0 + sq1
    # (squares: no negative zero), written out: a reduction along a 2-long axis costs 4x more.
    r = np.sqrt(sq[..., 0] + sq[..., 1] if pos_m.shape[2] == 2 else _add_reduce(sq, axis=3))
    np.maximum(r, R_FLOOR_M, out=r)
    flat = r.reshape(r_runs, m * m)
    r_sum = _add_reduce(flat, axis=1) - m * R_FLOOR_M  # per slice, as np.add.reduce(r, None)
    flat[:, :: m + 1] = np.inf  # each slice's diagonal
    inv_r = np.reciprocal(r, out=r)
    coef = inv_r * inv_r
    coef *= -a
    coef += 1.0
    coef *= inv_r
    if radius_m > 0:
        coef *= neighbour_taper(1.0 / np.where(inv_r > 0, inv_r, np.inf), radius_m)
    h = pos_m * coef.sum(axis=2, keepdims=True) - coef @ pos_m
    v_sum = r_sum + a * _add_reduce(inv_r.reshape(r_runs, m * m), axis=1)
    return h, v_sum


def control_stacked(
    pos_m: np.ndarray,
    vel_m_s: np.ndarray,
    target_pos_m: np.ndarray,
    target_vel_m_s: np.ndarray,
    target_acc_m_s2: np.ndarray,
    p: ControlParams,
) -> StackedTerms:
    """Eq. 3 for R runs of M UAVs, every UAV in the sum, no obstacles: pos_m, vel_m_s (R, M, 3); the
    targets (R, 3); one ControlParams for all. Run k's slice equals control(pos_m[k], vel_m_s[k],
    all active, target_*[k], p)."""
    x, v = pos_m, vel_m_s
    tgt = np.asarray(target_pos_m, float) + p.altitude_m * Z_UP
    e = x - tgt[:, None, :]
    e_dot = v - np.asarray(target_vel_m_s, float)[:, None, :]
    if p.planar:
        h2, v_sum = pairwise_gradient_stacked(x[:, :, :2], p.a, p.neighbour_radius_m)
        h = np.zeros(x.shape, x.dtype)
        h[:, :, :2] = h2
    else:
        h, v_sum = pairwise_gradient_stacked(x, p.a, p.neighbour_radius_m)
    pd_a = -p.k1 * (e + p.lam * e_dot)
    ff_a = np.empty_like(x)
    ff_a[:] = p.mass * np.asarray(target_acc_m_s2, float)[:, None, :]
    av_a = -p.k2 * h
    u_a = pd_a + ff_a + av_a
    lim = np.zeros(x.shape[:2], bool)
    if p.max_accel_m_s2 > 0 and x.shape[1]:
        norm = np.sqrt(einsum("rij,rij->ri", u_a, u_a))
        lim = norm > p.max_accel_m_s2
        if lim.any():
            u_a[lim] *= (p.max_accel_m_s2 / norm[lim])[:, None]
    if x.shape[1]:
        # control's einsum("ij,ij->") of a contiguous slice is one sum of products over the flattened
        # slice: the same loop per row of the flattened stack (v_obs = 0.0 kept for the same order).
        r_runs = x.shape[0]
        ed, ef = e_dot.reshape(r_runs, -1), e.reshape(r_runs, -1)
        ee_dot, ee = einsum("ri,ri->r", ed, ed), einsum("ri,ri->r", ef, ef)
        lyap = 0.5 * p.k2 * v_sum + p.k2 * 0.0 + 0.5 * p.mass * ee_dot + 0.5 * p.k1 * ee
    else:
        lyap = np.zeros(x.shape[0])
    return StackedTerms(u_a, pd_a, ff_a, av_a, h, e, lyap, lim)
