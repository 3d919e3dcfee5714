"""A live terminal status (a `Recorder`): per-UAV state, battery, link age, tracking error.

Two styles: `table` (gs fly: a block of one line per UAV, redrawn in place on a terminal, printed
as a new block otherwise) and `progress` (gs sim: one line, rewritten with `\\r` on a terminal).
Output is rate-limited by wall time (`refresh_hz`, a few times a second), so the cost per tick is
one clock read unless a refresh is due; events are printed as they come, with level and UAV. The
CLI decides whether to use it at all (`--quiet` turns it off) and which stream it writes to.
"""

from __future__ import annotations

import math
import sys
import time
from collections.abc import Callable
from typing import TextIO

import numpy as np

from groundstation.core.records import Event, TickRecord


def _fmt(v: float, spec: str = ".2f", width: int = 6) -> str:
    return f"{v:{width}{spec}}" if v is not None and math.isfinite(v) else f"{'-':>{width}}"


class TerminalStatus:
    def __init__(
        self,
        names,
        stream: TextIO | None = None,
        *,
        style: str = "table",
        refresh_hz: float = 4.0,
        duration_s: float | None = None,
        wall_clock: Callable[[], float] = time.monotonic,
        tty: bool | None = None,
    ):
        if style not in ("table", "progress"):
            raise ValueError(f"style {style!r} is not table or progress")
        self.names = tuple(names)
        self.stream = stream if stream is not None else sys.stderr
        self.style = style
        self.period_s = 1.0 / refresh_hz
        self.duration_s = duration_s
        self._now = wall_clock
        self.tty = self.stream.isatty() if tty is None else tty
        self._next = -math.inf
        self._last: TickRecord | None = None
        self._drawn_lines = 0
        self._late = 0
        self.refreshes = 0

    # Recorder protocol
    def put(self, record: TickRecord) -> None:
        self._last = record
        if record.lateness_s > 0.5 / 20:  # more than half a 20 Hz period late
            self._late += 1
        now = self._now()
        if now < self._next:
            return
        self._next = now + self.period_s
        self._draw(record)

    def event(self, e: Event) -> None:
        self._clear()
        who = f" {e.uav}" if e.uav else ""
        self.stream.write(f"[{e.level.upper():7s}] t={e.t_s:8.2f}{who} {e.kind}: {e.message}\n")
        self.stream.flush()
        self._drawn_lines = 0

    def close(self) -> None:
        if self._last is not None:
            self._draw(self._last)
        if self.style == "progress" and self.tty and self._drawn_lines:
            self.stream.write("\n")
        self._drawn_lines = 0
        self.stream.flush()

    # drawing
    def _clear(self) -> None:
        if not self.tty or not self._drawn_lines:
            return
        if self.style == "progress":
            self.stream.write("\r\x1b[2K")
        else:
            self.stream.write(f"\x1b[{self._drawn_lines}F\x1b[J")

    def lines(self, r: TickRecord) -> list[str]:
        """The status text for one record (what `table` draws)."""
        s = r.snapshot
        active = np.asarray(r.active, bool)
        tg = r.target
        pts = s.pos_m[active]
        pts = pts[np.all(np.isfinite(pts), axis=1)]
        cerr = float(np.linalg.norm(pts.mean(axis=0)[:2] - np.asarray(tg.pos_m)[:2])) if len(pts) else float("nan")
        h = r.terms.lyapunov if r.terms is not None else float("nan")
        head = (
            f"{r.phase:9s} t_track {_fmt(r.t_track_s, '.1f', 7)} s  active {int(active.sum())}/{len(self.names)}"
            f"  centre err {_fmt(cerr, '.3f')} m  target age {_fmt(tg.age_s, '.2f', 5)} s"
            f"{'' if tg.valid else ' (INVALID)'}  H {_fmt(h, '.2f', 7)}  late ticks {self._late}"
        )
        rows = [head, f"{'uav':6s} {'state':11s} {'batt V':>6s} {'link ms':>7s} {'err m':>6s}"]
        for i, n in enumerate(self.names):
            age_ms = (s.t_s - s.stamp_s[i]) * 1e3
            err = float(np.linalg.norm(r.terms.e_m[i])) if r.terms is not None and active[i] else float("nan")
            rows.append(
                f"{n:6s} {r.modes[i].value:11s} {_fmt(float(s.battery_v[i]))} "
                f"{_fmt(age_ms, '.0f', 7)} {_fmt(err, '.3f')}"
            )
        return rows

    def progress_line(self, r: TickRecord) -> str:
        active = int(np.asarray(r.active, bool).sum())
        total = f"/{self.duration_s:g}" if self.duration_s else ""
        h = r.terms.lyapunov if r.terms is not None else float("nan")
        return (
            f"{r.phase:9s} {_fmt(r.t_track_s, '.1f', 6)}{total} s  active {active}/{len(self.names)}"
            f"  H {_fmt(h, '.2f', 7)}  tick {r.tick}"
        )

    def _draw(self, r: TickRecord) -> None:
        self.refreshes += 1
        self._clear()
        if self.style == "progress":
            line = self.progress_line(r)
            self.stream.write(line if self.tty else line + "\n")
            self._drawn_lines = 1
        else:
            rows = self.lines(r)
            self.stream.write("\n".join(rows) + "\n")
            self._drawn_lines = len(rows)
        self.stream.flush()


def open_status(
    names,
    *,
    style: str = "table",
    stream: TextIO | None = None,
    duration_s: float | None = None,
    refresh_hz: float = 4.0,
) -> TerminalStatus:
    """The live status the CLI adds unless --quiet: `table` for gs fly, `progress` for gs sim."""
    return TerminalStatus(names, stream, style=style, refresh_hz=refresh_hz, duration_s=duration_s)
