"""Failure supervision: which UAVs have failed, judged from what is observed (estimate age and
sanity, supervisor flags, altitude and descent, the fence, the battery). It decides; the mission
acts on its decisions (fails and lands those UAVs)."""

from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple

import numpy as np

from groundstation.core.kernels import count_nonzero, einsum
from groundstation.core.safety import Fence
from groundstation.core.types import SwarmSnapshot
from groundstation.mission.modes import ModeBook, _In


class Failure(NamedTuple):
    uav: int  # index in the mission's names
    reason: str


NO_FAILURE: tuple[Failure, ...] = ()


class Supervisor:
    """Watches the UAVs in flight (or landing) each tick. Remembers only what a judgement needs
    across ticks: the previous estimate (jumps) and since when a battery is low (debounce)."""

    def __init__(self, config, names: tuple[str, ...], fence: Fence):
        self.cfg = config
        self.names = names
        self.fence = fence
        n = len(names)
        self.last_pos = np.full((n, 3), np.nan)
        self.low_battery_since = np.full(n, np.nan)
        self._crit_v = np.array([config.uav_type(nm).battery_critical_v for nm in names])
        self._jump2 = config.safety.estimate_jump_m**2

    def decide(self, snap: SwarmSnapshot, t_s: float, modes: ModeBook, watched: np.ndarray) -> Sequence[Failure]:
        """The UAVs that failed this tick, each with why, in index order; `watched` is
        `modes.mask(_In.WATCHED)`. Call it every tick (it remembers this tick's estimates)."""
        out = self._decide(snap, t_s, modes, watched) if count_nonzero(watched) else NO_FAILURE
        self.last_pos = snap.pos_m
        return out

    def _decide(self, snap: SwarmSnapshot, t_s: float, modes: ModeBook, watched: np.ndarray) -> Sequence[Failure]:
        d = self.cfg.detection
        age = snap.age_s
        stale = age > d.stale_s
        finite_pos, finite_vel = np.isfinite(snap.pos_m), np.isfinite(snap.vel_m_s)
        if count_nonzero(finite_pos) + count_nonzero(finite_vel) == finite_pos.size + finite_vel.size:
            nonfinite = np.zeros(len(age), bool)  # the usual tick: no row to reduce
        else:
            nonfinite = ~(finite_pos.all(axis=1) & finite_vel.all(axis=1))
        locked = snap.is_locked | snap.is_tumbled
        flying_modes = modes.mask(_In.FORMATION)
        grounded = flying_modes & ~snap.is_flying
        low = flying_modes & (
            (snap.pos_m[:, 2] < self.cfg.controller.altitude_m - d.altitude_drop_m)
            | (snap.vel_m_s[:, 2] < -d.descent_m_s)
        )
        landing = modes.mask(_In.LANDING)
        airborne = modes.mask(_In.AIRBORNE)
        fence = airborne & self.fence.breached(snap.pos_m)
        step = snap.pos_m - self.last_pos  # NaN rows compare False below: no warning, no failure
        jump = airborne & (einsum("ij,ij->i", step, step) > self._jump2)
        battery = self._battery(snap, t_s, airborne)
        bad = watched & (stale | nonfinite | locked | grounded | low | fence | jump | battery)
        bad &= ~landing | stale  # a landing UAV is only failed when we cannot hear it any more
        if not count_nonzero(bad):
            return NO_FAILURE
        flags = (stale, nonfinite, jump, fence, battery, locked, grounded)
        return [Failure(int(i), self._why(snap, int(i), flags)) for i in bad.nonzero()[0]]

    def _why(self, snap: SwarmSnapshot, i: int, flags: tuple[np.ndarray, ...]) -> str:
        """The first reason that applies, in order of what explains the others best."""
        stale, nonfinite, jump, fence, battery, locked, grounded = flags
        d = self.cfg.detection
        if stale[i]:
            return f"state estimate {snap.age_s[i]:.2f} s old (link lost)"
        if nonfinite[i]:
            return "state estimate is not finite"
        if jump[i]:
            return (
                f"state estimate jumped {np.linalg.norm(snap.pos_m[i] - self.last_pos[i]):.2f} m in one tick"
                " (estimator fault)"
            )
        if fence[i]:
            return f"estimate {np.round(snap.pos_m[i], 2).tolist()} left the fence (+{self.fence.margin_m} m margin)"
        if battery[i]:
            return (
                f"battery {snap.battery_v[i]:.2f} V below critical "
                f"{self.cfg.uav_type(self.names[i]).battery_critical_v} V for {self.cfg.safety.battery_debounce_s} s"
            )
        if locked[i]:
            return "supervisor reports locked/tumbled"
        if grounded[i]:
            return "supervisor reports not flying"
        if snap.vel_m_s[i, 2] < -d.descent_m_s:
            return f"descending at {-snap.vel_m_s[i, 2]:.2f} m/s while it should hold the formation altitude"
        return f"altitude {snap.pos_m[i, 2]:.2f} m, {d.altitude_drop_m} m below the formation"

    def _battery(self, snap: SwarmSnapshot, t_s: float, airborne: np.ndarray) -> np.ndarray:
        low = airborne & (snap.battery_v < self._crit_v)
        if not count_nonzero(low) and count_nonzero(np.isnan(self.low_battery_since)) == len(low):
            return low
        self.low_battery_since = np.where(
            low, np.where(np.isnan(self.low_battery_since), t_s, self.low_battery_since), np.nan
        )
        return low & (t_s - self.low_battery_since >= self.cfg.safety.battery_debounce_s - 1e-9)
