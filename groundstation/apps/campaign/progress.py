"""The campaign's progress bar: tqdm, rate-limited harder on a plain stream than on a terminal."""

from __future__ import annotations

from typing import TextIO

from tqdm import tqdm


class TextProgress:
    """A one-line tqdm bar of `total` runs on `stream` (None: no output at all). On a terminal it
    redraws in place at most every `interval_s`; on a plain stream (a log file, a pipe) at most every
    `line_interval_s`, so a long campaign's log stays short. `close` always draws the final count."""

    def __init__(
        self,
        total: int,
        stream: TextIO | None,
        label: str = "runs",
        interval_s: float = 0.25,
        line_interval_s: float = 15.0,
    ):
        self.tty = bool(stream is not None and getattr(stream, "isatty", lambda: False)())
        every_s = interval_s if self.tty else line_interval_s
        # miniters=1: no adaptive skipping, so the time limit alone decides when to redraw (and tqdm's
        # monitor thread, which only acts on an adaptive bar, never forces a redraw in between).
        self.bar = tqdm(
            total=total,
            file=stream,
            desc=label,
            unit="run",
            disable=stream is None,
            mininterval=every_s,
            maxinterval=every_s,
            miniters=1,
            dynamic_ncols=self.tty,
            leave=True,
        )

    def update(self, n: int = 1, note: str = "") -> None:
        if note:
            self.bar.set_postfix_str(note, refresh=False)
        self.bar.update(n)

    def close(self) -> None:
        self.bar.close()
