"""Operator commands (`land|hold|resume|kill [UAV]`): checked and queued from any thread (a signal
handler, the console), applied at the start of the next tick through a command -> handler table."""

from __future__ import annotations

import queue
from collections.abc import Callable, Mapping

from groundstation.core.types import SwarmSnapshot

# handler(who, uav, snap, t_s): `who` the indices the command is for (every UAV when `uav` is None)
Handler = Callable[[list[int], str | None, SwarmSnapshot, float], None]


class OperatorQueue:
    """Commands wait here between ticks; `handlers` (command -> handler) is the set of commands."""

    def __init__(self, names: tuple[str, ...], handlers: Mapping[str, Handler], emit):
        self.names = names
        self.handlers = dict(handlers)
        self._emit = emit
        self._queue: queue.Queue = queue.Queue()

    def request(self, command: str, uav: str | None = None) -> None:
        """Queue `command` for one UAV or all (uav None); a bad command or UAV raises ValueError."""
        if command not in self.handlers:
            raise ValueError(f"unknown operator command {command!r} ({', '.join(self.handlers)})")
        if uav is not None and uav not in self.names:
            raise ValueError(f"unknown UAV {uav!r} (one of {list(self.names)})")
        self._queue.put((command, uav))

    def apply(self, snap: SwarmSnapshot, t_s: float) -> None:
        """Run every queued command, in order, each said as an `operator` event first."""
        if self._queue.empty():  # the usual tick: cheaper than get_nowait() raising queue.Empty
            return
        while True:
            try:
                command, uav = self._queue.get_nowait()
            except queue.Empty:
                return
            who = [self.names.index(uav)] if uav else list(range(len(self.names)))
            self._emit(t_s, "operator", uav, f"operator: {command} {uav or 'all'}", "warning")
            self.handlers[command](who, uav, snap, t_s)
