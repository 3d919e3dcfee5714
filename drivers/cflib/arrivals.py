"""The link process's state-arrival signal: the tick wakes on an estimate's arrival (WakeOnState).

The child's cflib callback writes the state row into shared memory, then one byte on a
non-blocking pipe (`ArrivalBell.ring`: a full pipe just means a wake-up is pending, so the callback
never blocks on a tick that does not listen). The ground station's `PipeArrivals` is the
scheduler's `StateArrivals` (groundstation/core/scheduler.py): `wait` sleeps on the pipe with a
timeout and drains it; `stamps` reads the state rows' stamps from shared memory. The row is written
before the byte, so a wake-up never comes before the estimate it announces.
"""

from __future__ import annotations

import os
import select
import time
from collections.abc import Callable

import numpy as np

from groundstation.core.scheduler import StateArrivals


class ArrivalBell:
    """The child's end: `ring()` after each state row written (never blocks, never raises)."""

    def __init__(self, conn):
        self._conn = conn
        self._fd = conn.fileno()
        os.set_blocking(self._fd, False)

    def ring(self) -> None:
        try:
            os.write(self._fd, b"\0")
        except (BlockingIOError, OSError):
            pass  # a wake-up is already pending, or nobody listens any more


class PipeArrivals(StateArrivals):
    """The ground station's end (module docstring); `stamps_fn()` the current arrival stamps."""

    def __init__(self, conn, stamps_fn: Callable[[], np.ndarray]):
        self._conn = conn
        self._fd = conn.fileno()
        os.set_blocking(self._fd, False)
        self._stamps = stamps_fn
        self._closed = False

    def stamps(self) -> np.ndarray:
        return self._stamps()

    def wait(self, timeout_s: float) -> None:
        if timeout_s <= 0:
            return
        if self._closed:  # the child's end closed: a dead link never wakes us, the deadline does
            time.sleep(timeout_s)
            return
        try:
            ready, _, _ = select.select([self._fd], [], [], timeout_s)
            if ready and not os.read(self._fd, 4096):  # drain: every arrival so far is in the stamps
                self._closed = True
        except (BlockingIOError, InterruptedError):
            pass
        except (OSError, ValueError):
            self._closed = True
