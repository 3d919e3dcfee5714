"""Time as a dependency: a real monotonic clock and an instant virtual one.

The scheduler only calls `now()`, `sleep_until(t)` and `wait_until(t, wakeup)`. `RealClock` sleeps
against absolute deadlines on `time.monotonic()`; `VirtualClock` jumps, and tells its listeners
(the simulated world) to advance to the new time first, so a 60 s mission runs in milliseconds.

`wait_until(t, wakeup)` waits for a condition (`Wakeup.ready()`, e.g. every live UAV's new state
estimate is in) but never past the deadline `t`: the real clock sleeps on the wakeup's signal
(`Wakeup.wait`, e.g. a pipe the link process writes a byte to on each arrival) and checks the
condition each time it is woken; the virtual clock jumps to the next time the condition may change
(`Wakeup.next_s`), so a test of it runs instantly.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from typing import Protocol


class Wakeup(Protocol):
    """What a clock can wait for besides its deadline (module docstring)."""

    def ready(self) -> bool: ...  # the condition waited for

    def wait(self, timeout_s: float) -> None: ...  # real time: return on a signal that it may hold, or after timeout_s

    def next_s(self) -> float: ...  # virtual time: when it may next change (inf: never by itself)


class Clock(Protocol):
    def now(self) -> float: ...

    def sleep_until(self, t_s: float) -> None: ...

    def wait_until(self, t_s: float, wakeup: Wakeup) -> bool: ...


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

    def wait_until(self, t_s: float, wakeup: Wakeup) -> bool:
        """Return as soon as `wakeup.ready()` (True), checked whenever its signal wakes us, or at the
        deadline `t_s` (False; spun the last SPIN_S as `sleep_until`)."""
        while True:
            if wakeup.ready():
                return True
            left = t_s - time.monotonic()
            if left <= 0 or (self._stop is not None and self._stop.is_set()):
                return False
            if left > SPIN_S:
                wakeup.wait(min(left - SPIN_S, 0.05) if self._stop is not None else left - SPIN_S)
            else:
                while time.monotonic() < t_s:
                    pass
                return wakeup.ready()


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

    def wait_until(self, t_s: float, wakeup: Wakeup) -> bool:
        """Jump from one possible change of `wakeup` (`next_s`) to the next until it is ready (True)
        or the deadline `t_s` is reached (False)."""
        while not wakeup.ready():
            nxt = wakeup.next_s()
            if not nxt < t_s or nxt <= self._t:
                self.sleep_until(t_s)
                return wakeup.ready()
            self.sleep_until(nxt)
        return True

    def advance(self, dt_s: float) -> None:
        self.sleep_until(self._t + dt_s)
