"""Process settings for a real-time run: the tick thread must never wait on the interpreter.

At 100 UAVs, cflib holds a few hundred thousand long-lived objects (one `Crazyflie` per link with
its TOCs, params and log configs). CPython's cyclic garbage collector then and again walks all of
them in a generation-2 collection, with the GIL held: 55-86 ms each in `tools/bench_radio.py`
(N=100 over udp://), which is one or more late ticks. `settle_heap()`, called once the links are
up and before the first tick, collects once and then freezes every object alive at that point
(`gc.freeze`): later collections only walk what the flight itself allocates. The link process
(drivers/cflib/linkproc.py) does the same after connecting, so such a pause never delays the setpoints it
hands to cflib, and the simulated fleet's child process after starting.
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
