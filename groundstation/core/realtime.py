"""Process settings for a real-time run: the tick thread must never wait on the interpreter.

`settle_heap()`, called once the links are up and before the first tick, collects once and freezes
every object alive (`gc.freeze`), so a later generation-2 collection never walks cflib's long-lived
objects with the GIL held (a late tick at 100 UAVs). The link process and the simulated fleet's
child process do the same. Why: docs/design.md ("Threads and the link process").
"""

from __future__ import annotations

import gc
import logging
import time

log = logging.getLogger(__name__)


def settle_heap() -> float:
    """Collect, then move everything alive into the GC's permanent generation. Call between
    connecting and the first tick (it takes tens of ms). Returns its duration in seconds."""
    t0 = time.perf_counter()
    gc.collect()
    gc.freeze()
    dt = time.perf_counter() - t0
    log.info("heap settled before the first tick: %d objects frozen in %.0f ms", gc.get_freeze_count(), dt * 1e3)
    return dt
