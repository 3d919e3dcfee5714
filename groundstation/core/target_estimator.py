"""Target position, velocity and acceleration at the tick time, from odometry samples.

`TargetSample` (one sample in the world frame, twist in the robot's body frame, robot clock),
`ClockSync` (the robot-to-station offset, the sliding minimum of receive − stamp) and
`TargetEstimator` (p, v, a at a station-clock time, extrapolated along the arc for at most
`max_extrapolate_s`, invalid once the newest sample is older than `stale_s`). Methods: `unicycle`
(default), `centripetal`, and finite differences for comparison (see docs/design.md). Pure: no
I/O, no clock, no threads (the rosbridge driver locks around it).
"""

from __future__ import annotations

import collections
import math
from dataclasses import dataclass

import numpy as np

from groundstation.core.types import TargetState, frozen_array

METHODS = ("unicycle", "centripetal", "fd_vel_avg", "fd_vel", "fd_pos")

# Outcomes of `TargetEstimator.update`: the first three are accepted, the rest dropped.
OK, GAP_RESET, CLOCK_JUMP = "ok", "gap_reset", "clock_jump"
DUPLICATE, OUT_OF_ORDER, NOT_FINITE = "duplicate", "out_of_order", "not_finite"
ACCEPTED = frozenset({OK, GAP_RESET, CLOCK_JUMP})


@dataclass(frozen=True)
class TargetSample:
    """One odometry sample: pose in the world frame, twist in the body frame, robot-clock stamp."""

    stamp_s: float
    x_m: float
    y_m: float
    yaw_rad: float
    vx_body_m_s: float
    vy_body_m_s: float
    omega_rad_s: float

    def is_finite(self) -> bool:
        return all(
            math.isfinite(v)
            for v in (
                self.stamp_s,
                self.x_m,
                self.y_m,
                self.yaw_rad,
                self.vx_body_m_s,
                self.vy_body_m_s,
                self.omega_rad_s,
            )
        )


@dataclass(frozen=True)
class EstimatorParams:
    method: str = "unicycle"
    pair_average: bool = True
    alpha: float = 0.5
    beta: float = 0.05
    stale_s: float = 0.5
    max_extrapolate_s: float = 0.25
    gap_reset_s: float = 0.5
    clock_jump_s: float = 0.5
    clock_sync_window: int = 100

    def __post_init__(self):
        if self.method not in METHODS:
            raise ValueError(f"method {self.method!r} is not one of {METHODS}")

    @staticmethod
    def from_config(target_cfg) -> EstimatorParams:
        e = target_cfg.estimator
        return EstimatorParams(
            method=e.method,
            pair_average=e.pair_average,
            alpha=e.alpha,
            beta=e.beta,
            stale_s=target_cfg.stale_hold_s,
            max_extrapolate_s=e.max_extrapolate_s,
            gap_reset_s=e.gap_reset_s,
            clock_jump_s=e.clock_jump_s,
            clock_sync_window=e.clock_sync_window,
        )


class ClockSync:
    """Station-minus-robot clock offset: the sliding minimum of (t_recv − stamp).

    The fastest delivery bounds the offset from above and network delay is one-sided, so the
    minimum over a window is robust to latency spikes; it overestimates ages by the minimum latency
    only (a few ms).
    """

    def __init__(self, window: int):
        self._raw = collections.deque(maxlen=window)

    def reset(self) -> None:
        self._raw.clear()

    def add(self, raw_offset_s: float) -> None:
        self._raw.append(raw_offset_s)

    @property
    def offset_s(self) -> float | None:
        return min(self._raw) if self._raw else None


class TargetEstimator:
    """Feed `update(sample, t_recv_s)` from the receive thread; ask `state(t_s)` every tick."""

    def __init__(self, params: EstimatorParams = EstimatorParams()):
        self.params = params
        self.sync = ClockSync(params.clock_sync_window)
        self.counts: collections.Counter = collections.Counter()
        self._last: TargetSample | None = None
        self._prev: TargetSample | None = None  # the sample before `_last` since the last reset
        self._v_hat = 0.0
        self._v_dot = 0.0
        self._vy = 0.0
        self._omega = 0.0
        self._vel_w = np.zeros(2)  # fd methods: world velocity and acceleration
        self._acc_w = np.zeros(2)
        self._fd_prev_vel: np.ndarray | None = None

    # --- feeding -------------------------------------------------------------------------------

    def update(self, sample: TargetSample, t_recv_s: float) -> str:
        """Take one sample received at station time t_recv_s; returns OK, a reset or a drop reason."""
        outcome = self._update(sample, t_recv_s)
        self.counts[outcome] += 1
        return outcome

    def _update(self, s: TargetSample, t_recv_s: float) -> str:
        p = self.params
        if not s.is_finite() or not math.isfinite(t_recv_s):
            return NOT_FINITE
        raw_offset = t_recv_s - s.stamp_s
        last = self._last
        if last is None:
            self.sync.reset()
            self.sync.add(raw_offset)
            self._restart(s)
            return OK
        dt = s.stamp_s - last.stamp_s
        offset = self.sync.offset_s
        if dt < -p.clock_jump_s or (offset is not None and raw_offset < offset - p.clock_jump_s):
            self.sync.reset()
            self.sync.add(raw_offset)
            self._restart(s)
            return CLOCK_JUMP
        if dt == 0:
            return DUPLICATE
        if dt < 0:
            return OUT_OF_ORDER
        self.sync.add(raw_offset)
        if dt > p.gap_reset_s:
            self._restart(s)
            return GAP_RESET
        self._step(s, dt)
        return OK

    def _restart(self, s: TargetSample) -> None:
        """Forget every derivative; start again from this sample's pose and twist."""
        self._prev = None
        self._last = s
        self._v_hat = s.vx_body_m_s
        self._v_dot = 0.0
        self._vy = s.vy_body_m_s
        self._omega = s.omega_rad_s
        self._vel_w = _rot(s.yaw_rad, s.vx_body_m_s, s.vy_body_m_s)
        self._acc_w = np.zeros(2)
        self._fd_prev_vel = None

    def _step(self, s: TargetSample, dt: float) -> None:
        p = self.params
        prev = self._last
        avg = p.pair_average
        v_meas = 0.5 * (s.vx_body_m_s + prev.vx_body_m_s) if avg else s.vx_body_m_s
        vy_meas = 0.5 * (s.vy_body_m_s + prev.vy_body_m_s) if avg else s.vy_body_m_s
        w_meas = 0.5 * (s.omega_rad_s + prev.omega_rad_s) if avg else s.omega_rad_s
        if p.method in ("unicycle", "centripetal"):
            v_pred = self._v_hat + self._v_dot * dt
            r = v_meas - v_pred
            self._v_hat = v_pred + p.alpha * r
            self._v_dot = self._v_dot + p.beta * r / dt
            self._vy, self._omega = vy_meas, w_meas
        else:
            self._omega = w_meas
            if p.method == "fd_pos":
                vel = np.array([s.x_m - prev.x_m, s.y_m - prev.y_m]) / dt
            elif p.method == "fd_vel_avg":
                vel = 0.5 * (
                    _rot(s.yaw_rad, s.vx_body_m_s, s.vy_body_m_s)
                    + _rot(prev.yaw_rad, prev.vx_body_m_s, prev.vy_body_m_s)
                )
            else:  # fd_vel
                vel = _rot(s.yaw_rad, s.vx_body_m_s, s.vy_body_m_s)
            ref = self._fd_prev_vel
            if ref is None and p.method != "fd_pos":
                ref = _rot(prev.yaw_rad, prev.vx_body_m_s, prev.vy_body_m_s)
            self._acc_w = (vel - ref) / dt if ref is not None else np.zeros(2)
            self._vel_w = vel
            self._fd_prev_vel = vel
        self._prev, self._last = prev, s

    # --- querying ------------------------------------------------------------------------------

    @property
    def has_data(self) -> bool:
        return self._last is not None

    def local_time_s(self, stamp_s: float) -> float:
        """A robot stamp on the station clock."""
        return stamp_s + (self.sync.offset_s or 0.0)

    def state(self, t_s: float) -> TargetState:
        """World p, v, a at station time t_s; `valid` False when there is no or only stale data."""
        s = self._last
        if s is None:
            nan3 = frozen_array([math.nan] * 3)
            return TargetState(t_s, nan3, nan3, nan3, age_s=math.inf, valid=False, reason="no_data")
        p = self.params
        age = t_s - self.local_time_s(s.stamp_s)
        tau = min(max(age, 0.0), p.max_extrapolate_s)
        if p.method in ("unicycle", "centripetal"):
            v, vy, w = self._v_hat, self._vy, self._omega
            v_dot = self._v_dot if p.method == "unicycle" else 0.0
            yaw = s.yaw_rad + w * tau
            if abs(w) > 1e-6:
                dx = v / w * (math.sin(yaw) - math.sin(s.yaw_rad))
                dy = -v / w * (math.cos(yaw) - math.cos(s.yaw_rad))
            else:
                dx, dy = v * tau * math.cos(s.yaw_rad), v * tau * math.sin(s.yaw_rad)
            side = _rot(s.yaw_rad, 0.0, vy) * tau  # rare lateral twist: advanced in a straight line
            pos = (s.x_m + dx + side[0], s.y_m + dy + side[1])
            vel = _rot(yaw, v, vy)
            acc = _rot(yaw, v_dot - w * vy, w * v)
        else:
            rot = _rot_matrix(self._omega * tau)
            vel = rot @ self._vel_w
            acc = rot @ self._acc_w
            pos = (s.x_m + self._vel_w[0] * tau, s.y_m + self._vel_w[1] * tau)
        valid = age <= p.stale_s
        return TargetState(
            t_s,
            frozen_array([pos[0], pos[1], 0.0]),
            frozen_array([vel[0], vel[1], 0.0]),
            frozen_array([acc[0], acc[1], 0.0]),
            age_s=max(age, 0.0),
            valid=valid,
            reason="" if valid else "stale",
        )


def _rot(yaw_rad: float, x: float, y: float) -> np.ndarray:
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    return np.array([c * x - s * y, s * x + c * y])


def _rot_matrix(angle_rad: float) -> np.ndarray:
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    return np.array([[c, -s], [s, c]])
