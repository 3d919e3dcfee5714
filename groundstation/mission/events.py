"""The mission's events: each one goes to the log (the logger "groundstation.mission"), to every
recorder, and into a bounded memory of the latest ones for the run's result."""

from __future__ import annotations

import collections
import logging

from groundstation.core.records import Event, Recorder

log = logging.getLogger("groundstation.mission")

EVENTS_KEPT = 10_000  # events held in memory for MissionResult (the log keeps all of them)


class EventLog:
    """Where the mission says what happened. `latest` is bounded, so a long flight with a noisy
    alarm (100 UAVs near the separation threshold) stays flat in memory."""

    def __init__(self, recorders: list[Recorder]):
        self.recorders = recorders
        self.latest: collections.deque[Event] = collections.deque(maxlen=EVENTS_KEPT)

    def emit(self, t_s: float, kind: str, uav: str | None, message: str, level: str = "info") -> None:
        ev = Event(t_s, kind, uav, message, level)
        self.latest.append(ev)
        getattr(log, "warning" if level != "info" else "info")("%s %s", kind, message)
        for r in self.recorders:
            r.event(ev)
