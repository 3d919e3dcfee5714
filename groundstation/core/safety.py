"""The safety layer: what every outgoing setpoint passes through, and the checks behind it.

Pure functions and small frozen types; the mission calls them once per tick.

* `Fence` — a box (config `safety.fence`). Every outgoing setpoint is clamped into it; a UAV whose
  *estimate* leaves the fence by more than `margin_m` is failed and landed.
* `limit_setpoints` — the one place where setpoints are limited: fence clamp, commanded speed and
  per-tick position step (`safety.max_step_m`). Reports which UAVs were limited and why.
* `close_pairs` — pairs closer than a distance (separation monitor).
* `preflight_checks` — pass/fail checks before takeoff from what the link reports.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from groundstation.core.frozen import fast_init
from groundstation.core.kernels import count_nonzero, einsum, sqeuclidean
from groundstation.core.types import SetpointBatch


@dataclass(frozen=True)
class Fence:
    min_m: np.ndarray  # (3,)
    max_m: np.ndarray  # (3,)
    margin_m: float

    @staticmethod
    def from_config(
        f, initial_pos_m: np.ndarray | None = None, altitude_m: float | None = None, formation_radius_m: float = 0.0
    ) -> Fence:
        lo, hi = np.array(f.min_m, float), np.array(f.max_m, float)
        if f.auto_grow and initial_pos_m is not None and len(initial_pos_m):
            # Generated fleets: the arena grows to hold every start position with a 1 m border,
            # and by the settled formation's radius beyond 1 m on every side (a large swarm's
            # lattice spreads over metres around the target: groundstation.core.formation).
            lo[:2] = np.minimum(lo[:2], initial_pos_m[:, :2].min(axis=0) - 1.0)
            hi[:2] = np.maximum(hi[:2], initial_pos_m[:, :2].max(axis=0) + 1.0)
            grow = max(0.0, formation_radius_m - 1.0)
            lo[:2] -= grow
            hi[:2] += grow
        if altitude_m is not None:
            hi[2] = max(hi[2], altitude_m + 0.3)
        return Fence(lo, hi, float(f.margin_m))

    def clamp(self, pos_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        out = np.clip(pos_m, self.min_m, self.max_m)
        return out, np.any(out != pos_m, axis=1)

    def __post_init__(self):
        # The breach bounds, once (breached() runs every tick): min - margin, max + margin.
        object.__setattr__(self, "_breach_lo", self.min_m - self.margin_m)
        object.__setattr__(self, "_breach_hi", self.max_m + self.margin_m)

    def breached(self, pos_m: np.ndarray) -> np.ndarray:
        """Rows whose position is outside the fence by more than the margin (NaN rows: False,
        since comparisons with NaN are false)."""
        out = (pos_m < self._breach_lo) | (pos_m > self._breach_hi)
        return out.any(axis=1) if count_nonzero(out) else np.zeros(len(pos_m), bool)


@fast_init
@dataclass(frozen=True)
class Limited:
    """Which UAVs of a batch a limit touched this tick."""

    fence: np.ndarray  # (M,) bool
    step: np.ndarray
    speed: np.ndarray

    @property
    def any(self) -> bool:
        # count_nonzero: a C fast path, a quarter of ndarray.any() on a tick's few UAVs
        return bool(count_nonzero(self.fence) or count_nonzero(self.step) or count_nonzero(self.speed))


def limit_setpoints(
    batch: SetpointBatch, prev_pos_m: np.ndarray | None, fence: Fence, max_step_m: float, max_speed_m_s: float
) -> tuple[SetpointBatch, Limited]:
    """Clamp a batch: per-tick position step (vs `prev_pos_m`, rows aligned with the batch; NaN
    rows: no previous setpoint), commanded speed, then the fence (last, so nothing leaves it).
    Returns the batch itself when no limit acts (the common case: this runs every tick)."""
    pos, vel, acc = batch.pos_m, batch.vel_m_s, batch.acc_m_s2
    m = len(pos)
    none = np.zeros(m, bool)
    step_lim = speed_lim = none
    if prev_pos_m is not None and max_step_m > 0 and m:
        d = pos - prev_pos_m
        d2 = einsum("ij,ij->i", d, d)  # NaN rows (no previous setpoint) compare False
        step_lim = d2 > max_step_m * max_step_m
        if count_nonzero(step_lim):
            pos = pos.copy()
            norm = np.sqrt(d2[step_lim])
            pos[step_lim] = prev_pos_m[step_lim] + d[step_lim] * (max_step_m / norm)[:, None]
    if max_speed_m_s > 0 and m:
        sp2 = einsum("ij,ij->i", vel, vel)
        speed_lim = sp2 > (max_speed_m_s * (1 + 1e-9)) ** 2
        if count_nonzero(speed_lim):
            vel = vel.copy()
            vel[speed_lim] *= (max_speed_m_s / np.sqrt(sp2[speed_lim]))[:, None]
    outside = (pos < fence.min_m) | (pos > fence.max_m)
    fence_lim = none
    if count_nonzero(outside):
        fence_lim = outside.any(axis=1)
        pos = np.clip(pos, fence.min_m, fence.max_m)
        # At the wall: no velocity or acceleration feedforward pushing through it.
        out_lo = pos <= fence.min_m
        out_hi = pos >= fence.max_m
        vel = np.where((out_lo & (vel < 0)) | (out_hi & (vel > 0)), 0.0, vel)
        acc = np.where((out_lo & (acc < 0)) | (out_hi & (acc > 0)), 0.0, acc)
    limited = Limited(fence_lim, step_lim, speed_lim)
    if pos is batch.pos_m and vel is batch.vel_m_s and acc is batch.acc_m_s2:  # no limit acted
        return batch, limited
    return SetpointBatch(batch.names, batch.kind, pos, vel, acc, batch.yaw_deg), limited


def close_pairs(pos_m: np.ndarray, mask: np.ndarray, distance_m: float) -> list[tuple[int, int, float]]:
    """Pairs (i, j, r) among `mask` with r < distance_m (3-D distance on the given positions)."""
    idx = (mask & np.logical_and.reduce(np.isfinite(pos_m), 1)).nonzero()[0]  # .all(axis=1), without its wrapper
    if len(idx) < 2:
        return []
    p = pos_m if len(idx) == len(pos_m) else pos_m[idx]
    d2 = sqeuclidean(p, p)
    close = d2 < distance_m * distance_m
    close.flat[:: len(idx) + 1] = False  # not a UAV with itself
    if not count_nonzero(close):  # the usual tick: every UAV keeps its distance
        return []
    a, b = close.nonzero()
    keep = a < b  # each pair once
    return [(int(idx[i]), int(idx[j]), float(np.sqrt(d2[i, j]))) for i, j in zip(a[keep], b[keep])]


@dataclass(frozen=True)
class Check:
    name: str
    ok: bool
    detail: str


def preflight_checks(info: dict, cfg, uav_type) -> list[Check]:
    """Pass/fail checks for one UAV from what its link reports (`SwarmLink.preflight_info`).

    Keys understood (a missing key is a failed check, except where the link cannot know):
    connected, protocol_version, flow_deck, battery_v, kalman_var_m2 ([x, y, z] variances),
    can_fly, estimate_age_s.
    """
    p = cfg.preflight
    checks = [Check("link up", bool(info.get("connected")), "connected" if info.get("connected") else "no link")]
    pv = info.get("protocol_version")
    checks.append(
        Check(
            "protocol version",
            pv is not None and pv >= p.min_protocol_version,
            f"{pv} (need >= {p.min_protocol_version})",
        )
    )
    if p.require_flow_deck:
        fd = info.get("flow_deck")
        checks.append(Check("Flow deck", fd is True, "deck.bcFlow2 = 1" if fd else f"deck.bcFlow2 = {fd}"))
    vb = info.get("battery_v")
    checks.append(
        Check(
            "battery",
            vb is not None and np.isfinite(vb) and vb >= uav_type.battery_warn_v,
            f"{vb:.2f} V (warning below {uav_type.battery_warn_v} V)" if vb is not None else "unknown",
        )
    )
    var = info.get("kalman_var_m2")
    ok_var = var is not None and np.all(np.isfinite(var)) and float(np.max(var)) <= p.max_kalman_var_m2
    checks.append(
        Check(
            "estimator converged",
            bool(ok_var),
            f"max variance {float(np.max(var)):.2e} m² (limit {p.max_kalman_var_m2:.0e})"
            if var is not None
            else "unknown",
        )
    )
    cf = info.get("can_fly")
    checks.append(Check("supervisor can fly", cf is True, "can fly" if cf else f"can_fly = {cf}"))
    return checks
