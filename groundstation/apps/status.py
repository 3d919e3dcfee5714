"""A live terminal status (a `Recorder`): per-UAV state, battery, link age, tracking error.

Two styles: `table` (gs fly: a head line and a table of one row per UAV) and `progress` (gs sim: one
line). On an interactive terminal rich redraws it in place (a `rich.live.Live`); on anything else
(a log file, a pipe, TERM=dumb) each refresh is printed as plain lines. Output is rate-limited by
wall time (`refresh_hz`, a few times a second), so the cost per tick is one clock read unless a
refresh is due; events are printed as they come, with level and UAV, above the live display. The
CLI decides whether to use it at all (`--quiet` turns it off) and which stream it writes to.
"""

from __future__ import annotations

import math
import sys
import time
from collections.abc import Callable
from typing import TextIO

import numpy as np
from rich.console import Console, Group, RenderableType
from rich.live import Live
from rich.table import Table
from rich.text import Text

from groundstation.core.records import Event, TickRecord

_COLUMNS = (("uav", "left"), ("state", "left"), ("batt V", "right"), ("link ms", "right"), ("err m", "right"))


def _fmt(v: float, spec: str = ".2f", width: int = 6) -> str:
    return f"{v:{width}{spec}}" if v is not None and math.isfinite(v) else f"{'-':>{width}}"


def _cell(v: float, spec: str) -> str:
    return f"{v:{spec}}" if v is not None and math.isfinite(v) else "-"


class _Console(Console):
    """A rich Console that leaves the cursor alone (Live hides it while drawing): a run killed
    mid-flight leaves the terminal as it found it, as the status always has."""

    def show_cursor(self, show: bool = True) -> bool:
        return True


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
        self.console = _Console(file=self.stream, force_terminal=self.tty, highlight=False, markup=False)
        self.live = self.console.is_interactive  # False on TERM=dumb: plain lines there too
        self._live: Live | None = None
        self._next = -math.inf
        self._last: TickRecord | None = None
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
        who = f" {e.uav}" if e.uav else ""
        line = Text(f"[{e.level.upper():7s}] t={e.t_s:8.2f}{who} {e.kind}: {e.message}")
        # While the live display runs, rich prints above it and redraws it (wrapped to the terminal,
        # like the display itself); plain lines are never wrapped.
        self.console.print(line, soft_wrap=not self.live)

    def close(self) -> None:
        if self._last is not None:
            self._draw(self._last)
        if self._live is not None:
            self._live.stop()  # leaves the last drawing on screen and ends its line
            self._live = None
        self.stream.flush()

    # what is drawn
    def head(self, r: TickRecord) -> str:
        """The table's head line: phase, time, active UAVs, centre error, target age, H, late ticks."""
        s = r.snapshot
        active = np.asarray(r.active, bool)
        tg = r.target
        pts = s.pos_m[active]
        pts = pts[np.all(np.isfinite(pts), axis=1)]
        cerr = float(np.linalg.norm(pts.mean(axis=0)[:2] - np.asarray(tg.pos_m)[:2])) if len(pts) else float("nan")
        h = r.terms.lyapunov if r.terms is not None else float("nan")
        return (
            f"{r.phase:9s} t_track {_fmt(r.t_track_s, '.1f', 7)} s  active {int(active.sum())}/{len(self.names)}"
            f"  centre err {_fmt(cerr, '.3f')} m  target age {_fmt(tg.age_s, '.2f', 5)} s"
            f"{'' if tg.valid else ' (INVALID)'}  H {_fmt(h, '.2f', 7)}  late ticks {self._late}"
        )

    def rows(self, r: TickRecord) -> list[tuple[str, str, str, str, str]]:
        """One row per UAV: name, state, battery [V], link age [ms], tracking error [m]."""
        s = r.snapshot
        active = np.asarray(r.active, bool)
        out = []
        for i, n in enumerate(self.names):
            age_ms = (s.t_s - s.stamp_s[i]) * 1e3
            err = float(np.linalg.norm(r.terms.e_m[i])) if r.terms is not None and active[i] else float("nan")
            out.append(
                (n, r.modes[i].value, _cell(float(s.battery_v[i]), ".2f"), _cell(age_ms, ".0f"), _cell(err, ".3f"))
            )
        return out

    def table(self, r: TickRecord) -> RenderableType:
        """What the `table` style draws: the head line over the UAV table."""
        t = Table(box=None, pad_edge=False, padding=(0, 1), header_style="bold")
        for name, justify in _COLUMNS:
            t.add_column(name, justify=justify, no_wrap=True)
        for row in self.rows(r):
            t.add_row(*row)
        return Group(Text(self.head(r)), t)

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
        what = Text(self.progress_line(r)) if self.style == "progress" else self.table(r)
        if not self.live:
            self.console.print(what, soft_wrap=True)
            return
        if self._live is None:
            self._live = Live(
                what, console=self.console, auto_refresh=False, redirect_stdout=False, redirect_stderr=False
            )
            self._live.start(refresh=True)
        else:
            self._live.update(what, refresh=True)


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
