"""From the controller's acceleration command to setpoints a Crazyflie can follow.

`controller.feedback` chooses how: `measured` turns u into the state the UAV should have one tick
later (vel = v + u·dt, pos = x + v·dt + ½u·dt², acc = u; with `setpoint: position`, no feedforward,
the position leads by vel/kp so the firmware's P loop asks for that velocity); `reference`
integrates u on a per-UAV reference seeded from the estimate, streams it, and re-seeds it on a
deviation alarm. Velocities are clamped to `max_speed_m_s`. Pure: the mission owns the reference
state and passes it in. Why `reference` is the default: docs/design.md.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from groundstation.core.frozen import fast_init
from groundstation.core.kernels import count_nonzero
from groundstation.core.types import SetpointBatch, SetpointKind


@fast_init
@dataclass(frozen=True)
class Reference:
    """The reference double integrators of `reference` feedback, one row per UAV."""

    pos_m: np.ndarray  # (N, 3)
    vel_m_s: np.ndarray  # (N, 3)

    @staticmethod
    def seeded(pos_m: np.ndarray, vel_m_s: np.ndarray) -> Reference:
        return Reference(np.array(pos_m, float), np.array(vel_m_s, float))

    def reseed(self, mask: np.ndarray, pos_m: np.ndarray, vel_m_s: np.ndarray) -> Reference:
        p, v = self.pos_m.copy(), self.vel_m_s.copy()
        p[mask], v[mask] = pos_m[mask], vel_m_s[mask]
        return Reference(p, v)


def _names_at(names, idx: np.ndarray) -> tuple[str, ...]:
    return tuple([names[i] for i in idx.tolist()])  # plain ints: a third of iterating the array


def clamp_norm(v: np.ndarray, limit: float) -> tuple[np.ndarray, np.ndarray]:
    """Scale rows of v whose norm exceeds limit (0: no limit); returns (clamped, which rows)."""
    if limit <= 0:
        return v, np.zeros(len(v), bool)
    norm = np.sqrt((v * v).sum(axis=1))  # np.linalg.norm(v, axis=1), exactly, without its overhead
    over = norm > limit
    if count_nonzero(over):
        v = v.copy()
        v[over] *= (limit / norm[over])[:, None]
    return v, over


def step_reference(
    ref: Reference, u_m_s2: np.ndarray, active: np.ndarray, dt_s: float, max_speed_m_s: float
) -> tuple[Reference, np.ndarray, np.ndarray]:
    """Advance the active references one tick under u, speed-clamped.

    Returns the new reference, the acceleration actually applied over the tick (u, or less where
    the speed clamp bit: the setpoint's feedforward must match the reference it leads to), and
    which UAVs were speed-limited. Exact for a constant acceleration over the tick."""
    active = np.asarray(active, bool)
    v_new = ref.vel_m_s + u_m_s2 * dt_s
    v_new, limited = clamp_norm(v_new, max_speed_m_s)
    acc = (v_new - ref.vel_m_s) / dt_s
    p_new = ref.pos_m + 0.5 * (ref.vel_m_s + v_new) * dt_s
    if count_nonzero(active) == len(active):  # the common case: every UAV is tracking
        return Reference(p_new, v_new), acc, limited
    pos = np.where(active[:, None], p_new, ref.pos_m)
    vel = np.where(active[:, None], v_new, ref.vel_m_s)
    acc = np.where(active[:, None], acc, 0.0)
    return Reference(pos, vel), acc, limited & active


def reference_setpoints(
    names, ref: Reference, acc_m_s2: np.ndarray, idx: np.ndarray, kind: SetpointKind, position_gain_1_s: float
) -> SetpointBatch:
    """Setpoints for the UAVs `idx` from their reference state at this tick and the acceleration
    that takes the reference to the next tick (from `step_reference`)."""
    pos, vel, acc = ref.pos_m[idx], ref.vel_m_s[idx], acc_m_s2[idx]
    if kind is SetpointKind.POSITION:
        pos = pos + vel / position_gain_1_s
    return SetpointBatch(_names_at(names, idx), kind, pos, vel, acc)


def measured_setpoints(
    names,
    pos_m: np.ndarray,
    vel_m_s: np.ndarray,
    u_m_s2: np.ndarray,
    idx: np.ndarray,
    dt_s: float,
    kind: SetpointKind,
    max_speed_m_s: float,
    position_gain_1_s: float,
) -> tuple[SetpointBatch, np.ndarray]:
    """Setpoints for UAVs `idx` from their measured state and u; also which were speed-limited."""
    x, v, u = pos_m[idx], vel_m_s[idx], u_m_s2[idx]
    v_next, limited = clamp_norm(v + u * dt_s, max_speed_m_s)
    if kind is SetpointKind.POSITION:
        pos = x + v_next / position_gain_1_s
    else:
        pos = x + 0.5 * (v + v_next) * dt_s
    return SetpointBatch(_names_at(names, idx), kind, pos, v_next, u), limited


def hold_setpoints(names, hold_pos_m: np.ndarray, idx: np.ndarray, kind: SetpointKind) -> SetpointBatch:
    """Stand still at `hold_pos_m` (used when the target is stale or on an operator hold)."""
    z = np.zeros((len(idx), 3))
    return SetpointBatch(_names_at(names, idx), kind, hold_pos_m[idx], z, z)
