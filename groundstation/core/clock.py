"""Time as a dependency: a real monotonic clock and an instant virtual one.

The scheduler only calls `now()` and `sleep_until(t)`. `RealClock` sleeps against absolute
deadlines on `time.monotonic()`; `VirtualClock` jumps, and tells its listeners (the simulated
world) to advance to the new time first, so a 60 s mission runs in milliseconds.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from typing import Protocol


class Clock(Protocol):
    def now(self) -> float: ...

    def sleep_until(self, t_s: float) -> None: ...


SPIN_S = 0.0005  # RealClock spins the last 0.5 ms before a deadline


class RealClock:
    """Monotonic seconds; `sleep_until` wakes at an absolute deadline (never sleeps if past)."""

    def __init__(self, stop_event: threading.Event | None = None):
        self._stop = stop_event

    def now(self) -> float:
        return time.monotonic()

    def sleep_until(self, t_s: float) -> None:
        while True:
            left = t_s - time.monotonic()
            if left <= 0:
                return
            if self._stop is not None:
                if self._stop.wait(min(left, 0.05)):
                    return
            elif left > SPIN_S:
                time.sleep(left - SPIN_S)  # most of the way: a coarse sleep overshoots
            else:
                # Spin the rest holding the interpreter: time.sleep(0) would hand the GIL to
                # cflib's threads, and getting it back can take CPython's 5 ms switch interval.
                while time.monotonic() < t_s:
                    pass
                return


class VirtualClock:
    """Simulated seconds starting at `t0_s`; sleeping advances time and the listeners with it."""

    def __init__(self, t0_s: float = 0.0):
        self._t = float(t0_s)
        self._listeners: list[Callable[[float], None]] = []

    def add_listener(self, advance_to: Callable[[float], None]) -> None:
        """`advance_to(t)` is called before the clock reads `t` (the simulated world steps there)."""
        self._listeners.append(advance_to)

    def now(self) -> float:
        return self._t

    def sleep_until(self, t_s: float) -> None:
        if t_s <= self._t:
            return
        for advance in self._listeners:
            advance(t_s)
        self._t = float(t_s)

    def advance(self, dt_s: float) -> None:
        self.sleep_until(self._t + dt_s)
