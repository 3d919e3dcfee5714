"""A fixed-rate scheduler: tick k is due at t0 + k·dt; late ticks are counted, never burst.

If a tick runs past the next deadline, the scheduler skips the deadlines already missed and waits
for the next one ahead (counted in `skipped`), so a slow moment never becomes a burst of setpoints.
"""

from __future__ import annotations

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
        }


class Scheduler:
    """Run ticks at `rate_hz` on `clock`. A tick is late if it starts more than `late_fraction`·dt
    after its deadline."""

    def __init__(self, clock: Clock, rate_hz: float, late_fraction: float = 0.5):
        self.clock = clock
        self.dt_s = 1.0 / rate_hz
        self.late_s = late_fraction * self.dt_s
        self.timing = TickTiming()
        self.t0_s = clock.now()
        self.k = 0

    def deadline(self, k: int | None = None) -> float:
        return self.t0_s + (self.k if k is None else k) * self.dt_s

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
        due = self.deadline()
        behind = int((now - due) // self.dt_s) + 1 if now > due else 0
        if behind > 0:
            self.k += behind
            self.timing.skipped += behind
