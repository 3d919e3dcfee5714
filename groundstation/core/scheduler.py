"""A fixed-rate scheduler: tick k is due at t0 + k·dt (+ a phase offset); late ticks are counted, never burst.

If a tick runs past the next deadline, the scheduler skips the deadlines already missed and waits
for the next one ahead (counted in `skipped`), so a slow moment never becomes a burst of setpoints.

Phase lock (`PhaseLock`, optional): a Crazyflie streams its state log on its own clock at the tick
rate, so an estimate waits anything up to one period for the tick that uses it. Fed each tick with
the snapshot's estimate stamps (`Scheduler.note_arrivals`), the lock learns where in the period
the estimates arrive (every UAV's, a window of seconds) and moves the grid's offset so that the
tick comes just after them: the offset that minimises a high quantile of the estimates' age at the
tick (several UAVs at different phases: the best compromise), plus a margin. It moves slowly and
boundedly (at most `max_step_s` a tick, so two ticks are never closer than dt - max_step_s; the
rate is unchanged on average): later as soon as the arrivals creep up on the tick (a Crazyflie
clock a little slower than ours: half the margin gone), earlier only when that gains more than `hysteresis_s`. It only ever
shifts deadlines that the scheduler keeps on its own: no estimate arriving (a lost link) leaves
the offset where it is, and the ticks on their deadlines.
"""

from __future__ import annotations

import math
from array import array
from dataclasses import dataclass, field

import numpy as np

from groundstation.core.clock import Clock


def _series() -> array:
    return array("d")


@dataclass
class TickTiming:
    """Per-tick lateness (wake time minus deadline) and work time, for summaries and logs. Packed
    doubles (8 bytes a tick, 0.6 MB per series for an hour at 20 Hz), not lists of float objects."""

    lateness_s: array = field(default_factory=_series)
    work_s: array = field(default_factory=_series)
    late_ticks: int = 0
    skipped: int = 0
    phase_lock: PhaseLock | None = None  # the scheduler's, if it has one (its state goes in the summary)

    def summary(self) -> dict:
        lat = np.asarray(self.lateness_s) if self.lateness_s else np.zeros(1)
        work = np.asarray(self.work_s) if self.work_s else np.zeros(1)
        return {
            "ticks": len(self.lateness_s),
            "late_ticks": self.late_ticks,
            "skipped_deadlines": self.skipped,
            "lateness_ms_p50": float(np.percentile(lat, 50) * 1e3),
            "lateness_ms_p99": float(np.percentile(lat, 99) * 1e3),
            "lateness_ms_max": float(lat.max() * 1e3),
            "work_ms_p50": float(np.percentile(work, 50) * 1e3),
            "work_ms_p99": float(np.percentile(work, 99) * 1e3),
            **({"phase_lock": self.phase_lock.summary()} if self.phase_lock is not None else {}),
        }


@dataclass(frozen=True)
class PhaseLockParams:
    """How the phase lock estimates and moves (module docstring); defaults for 20 Hz."""

    window_ticks: int = 40  # arrivals kept per UAV (2 s at 20 Hz)
    update_ticks: int = 20  # re-estimate the best offset this often (1 s)
    min_samples: int = 40  # no estimate from fewer arrivals
    quantile: float = 0.99  # of the estimates' age at the tick: what the offset minimises
    margin_s: float = 0.001  # added after the best offset: an arrival a little later still makes it
    hysteresis_s: float = 0.002  # move only if that lowers the quantile by more than this
    max_step_s: float = 0.002  # the most the offset moves in one tick (ticks >= dt - this apart)
    bin_s: float = 0.00025  # resolution of the phase estimate


class PhaseLock:
    """Where the state estimates arrive within the tick period, and the deadline offset that follows
    them (module docstring). Pure: fed stamps and deadlines, no clock of its own."""

    def __init__(self, dt_s: float, params: PhaseLockParams = PhaseLockParams()):
        self.dt_s = dt_s
        self.p = params
        self.offset_s = 0.0  # added to every nominal deadline
        self.goal_s = 0.0
        self.updates = 0
        self.moves = 0  # how often a new goal was set
        self._n_bins = max(2, int(round(dt_s / params.bin_s)))
        self._lead = np.full((params.window_ticks, 0), np.nan)  # (window, N): nominal deadline - arrival
        self._row = 0
        self._ticks = 0
        self._last: np.ndarray | None = None

    def summary(self) -> dict:
        """The offset reached, how often it was re-aimed, and the age quantile there (ms)."""
        here = self.age_quantile_s(np.zeros(1))[0]
        return {
            "offset_ms": self.offset_s * 1e3,
            "moves": self.moves,
            "updates": self.updates,
            f"age_ms_q{self.p.quantile * 100:g}": float(here * 1e3) if np.isfinite(here) else None,
        }

    def observe(self, nominal_s: float, stamps_s: np.ndarray) -> None:
        """One tick's snapshot stamps (one per UAV; -inf or NaN: never heard) and the tick's nominal
        deadline (without the offset). Only stamps that changed since the last tick are arrivals."""
        stamps = np.asarray(stamps_s, float)
        if self._last is None or self._last.shape != stamps.shape:
            self._last = np.full(stamps.shape, np.nan)
            self._lead = np.full((self.p.window_ticks, len(stamps)), np.nan)
        new = np.isfinite(stamps) & (stamps != self._last)
        self._last = stamps.copy()
        row = self._lead[self._row % self.p.window_ticks]
        row.fill(np.nan)
        row[new] = np.mod(nominal_s - stamps[new], self.dt_s)
        self._row += 1

    def step(self) -> float:
        """After each tick: re-estimate every `update_ticks`, then move toward the goal by at most
        `max_step_s`. Returns the offset for the next deadline."""
        self._ticks += 1
        if self._ticks % self.p.update_ticks == 0:
            self._update()
        gap = self.goal_s - self.offset_s
        self.offset_s += min(max(gap, -self.p.max_step_s), self.p.max_step_s)
        return self.offset_s

    def age_quantile_s(self, shifts_s: np.ndarray) -> np.ndarray:
        """The `quantile` of the estimates' age at the tick, were the offset moved by each of
        `shifts_s` (within half a period) from the goal; NaN without enough arrivals."""
        lead = self._lead[np.isfinite(self._lead)]
        shifts = np.asarray(shifts_s, float)
        if len(lead) < self.p.min_samples:
            return np.full(shifts.shape, np.nan)
        nb, w = self._n_bins, self.dt_s / self._n_bins
        counts = np.bincount(np.floor(np.mod(lead + self.goal_s, self.dt_s) / w).astype(np.int64) % nb, minlength=nb)
        j = np.round(shifts / w).astype(np.int64)
        shifted = counts[(np.arange(nb)[None, :] - j[:, None]) % nb]  # ages with the tick j bins later
        k = np.argmax(np.cumsum(shifted, axis=1) >= self.p.quantile * len(lead), axis=1)
        return (k + 1) * w

    def _update(self) -> None:
        nb, w = self._n_bins, self.dt_s / self._n_bins
        shifts = (np.arange(nb) - nb // 2) * w  # -dt/2 .. dt/2: the shorter way round
        cost = self.age_quantile_s(shifts)
        if not np.isfinite(cost).all():
            return
        self.updates += 1
        here = float(cost[nb // 2])
        best = int(np.argmin(cost))
        shift = float(shifts[best]) + self.p.margin_s
        # Later at once (arrivals creeping up on the tick would soon miss it); earlier only for a gain.
        if shift > max(w, self.p.margin_s / 2) or (shift < 0 and here > float(cost[best]) + self.p.hysteresis_s):
            self.goal_s += shift
            self.moves += 1


class Scheduler:
    """Run ticks at `rate_hz` on `clock`. A tick is late if it starts more than `late_fraction`·dt
    after its deadline. With `phase_lock`, deadlines follow the state estimates' arrival phase
    (`note_arrivals`; module docstring)."""

    def __init__(self, clock: Clock, rate_hz: float, late_fraction: float = 0.5, phase_lock: PhaseLock | None = None):
        self.clock = clock
        self.dt_s = 1.0 / rate_hz
        self.late_s = late_fraction * self.dt_s
        self.timing = TickTiming()
        self.t0_s = clock.now()
        self.k = 0
        self.phase_lock = phase_lock
        self.timing.phase_lock = phase_lock
        self.offset_s = 0.0

    def deadline(self, k: int | None = None) -> float:
        return self.t0_s + (self.k if k is None else k) * self.dt_s + self.offset_s

    def note_arrivals(self, stamps_s: np.ndarray) -> None:
        """The estimate stamps the current tick read (one per UAV), for the phase lock."""
        if self.phase_lock is not None:
            self.phase_lock.observe(self.t0_s + self.k * self.dt_s, stamps_s)

    def wait_next(self) -> float:
        """Sleep until the next tick's deadline; return that deadline (the tick's nominal time)."""
        due = self.deadline()
        self.clock.sleep_until(due)
        woke = self.clock.now()
        late = woke - due
        self.timing.lateness_s.append(late)
        if late > self.late_s:
            self.timing.late_ticks += 1
        return due

    def done_tick(self) -> None:
        """Mark the tick's work done; advance to the next deadline still ahead."""
        now = self.clock.now()
        self.timing.work_s.append(now - self.deadline())
        self.k += 1
        if self.phase_lock is not None:
            self.offset_s = self.phase_lock.step()
        due = self.deadline()
        behind = int((now - due) // self.dt_s) + 1 if now > due else 0
        if behind > 0:
            self.k += behind
            self.timing.skipped += behind


def arrival_phase_s(stamps_s: np.ndarray, period_s: float) -> float:
    """Where in the period a stream's arrivals fall (seconds in [0, period)): the circular median,
    robust to a few late ones; NaN without a finite stamp."""
    st = np.asarray(stamps_s, float)
    st = st[np.isfinite(st)]
    if not len(st):
        return math.nan
    ph = np.mod(st, period_s)
    ref = ph[0]
    rel = np.mod(ph - ref + period_s / 2, period_s) - period_s / 2  # around the first one, no wrap
    return float(np.mod(ref + np.median(rel), period_s))


def phase_restarts(phases_s: np.ndarray, period_s: float, tol_s: float) -> tuple[float, np.ndarray]:
    """Streams (a log block per UAV, each on its Crazyflie's timer) to restart so that all arrive in
    step: the reference phase is the one most streams share within `tol_s` (ties: the first); the
    streams further than `tol_s` from it are the ones to restart. Returns (reference, their mask)."""
    ph = np.asarray(phases_s, float)
    ok = np.isfinite(ph)
    if not ok.any():
        return math.nan, np.zeros(len(ph), bool)
    d = np.abs(np.mod(ph[:, None] - ph[None, :] + period_s / 2, period_s) - period_s / 2)
    near = np.where(ok[:, None] & ok[None, :], d <= tol_s, False).sum(axis=1)
    ref = float(ph[int(np.argmax(near))])
    off = np.abs(np.mod(ph - ref + period_s / 2, period_s) - period_s / 2)
    return ref, ok & (off > tol_s)
