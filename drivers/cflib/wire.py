"""What the cflib driver puts on the air, and the few calls that set cflib up.

The log blocks and their periods, the echo headers of the keepalive and the bench probe, the
supervisor bits we read; `init_cflib` (cflib's drivers, once per process), `toc_cache_dir`,
`close_links`. Used by the link, the keepalive, the bench probe and the radio budget.
"""

from __future__ import annotations

import logging
import os
import tempfile
import threading
from pathlib import Path

log = logging.getLogger(__name__)

STATE_LOG_PERIOD_MS = 50  # 20 Hz state estimate
STATUS_LOG_PERIOD_MS = 200  # 5 Hz battery and supervisor state
STATE_VARS = (
    ("stateEstimate.x", "float"),
    ("stateEstimate.y", "float"),
    ("stateEstimate.z", "float"),
    ("stateEstimate.vx", "float"),
    ("stateEstimate.vy", "float"),
    ("stateEstimate.vz", "float"),
)
STATUS_VARS = (
    ("pm.vbat", "float"),
    ("pm.state", "int8_t"),
    ("supervisor.info", "uint16_t"),
    ("kalman.varPX", "float"),
    ("kalman.varPY", "float"),
    ("kalman.varPZ", "float"),
)  # 19 of 26 bytes
BENCH_VARS = (("ctrltarget.roll", "float"), ("stabilizer.thrust", "float"))
BENCH_LOG_PERIOD_MS = 10  # the round trip's resolution
BENCH_ECHO_HEADER = 0xB5  # cflib's latency ping uses 0x00 with the same '<Bd' layout
KEEPALIVE_ECHO_HEADER = 0xB4  # the keepalive's echo (monotonic send time), answered by our callback
KEEPALIVE_PERIOD_S = 0.25
EMERGENCY_STOP_REPEATS = 3  # unacknowledged: repeat against packet loss
# supervisor.info bits (firmware supervisor.h)
SB_IS_FLYING, SB_IS_TUMBLED, SB_IS_LOCKED, SB_CAN_FLY = 4, 5, 6, 3
LINKCTRL_PORT, ECHO_CHANNEL = 15, 0

_cflib_lock = threading.Lock()
_cflib_ready = False


def init_cflib() -> None:
    """cflib.crtp.init_drivers() once per process (it appends duplicates on every call)."""
    global _cflib_ready
    with _cflib_lock:
        if not _cflib_ready:
            import cflib.crtp

            cflib.crtp.init_drivers()
            _cflib_ready = True


def toc_cache_dir() -> str:
    """Where cflib keeps TOC caches (keyed by CRC): ~/.cache/gs/cflib-toc, else a temp dir."""
    base = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "gs" / "cflib-toc"
    try:
        base.mkdir(parents=True, exist_ok=True)
        if os.access(base, os.W_OK):
            return str(base)
    except OSError:
        pass
    tmp = Path(tempfile.gettempdir()) / "gs-cflib-toc"
    tmp.mkdir(parents=True, exist_ok=True)
    return str(tmp)


def close_links(cfs: list) -> None:
    """Close links concurrently: each cflib close_link waits up to ~1 s for its threads."""
    threads = [threading.Thread(target=_close_one, args=(cf,), name="gs-cflib-close", daemon=True) for cf in cfs]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=3.0)


def _close_one(cf) -> None:
    try:
        cf.link_statistics.stop()
        cf.close_link()
    except (OSError, RuntimeError, AttributeError) as exc:  # a link already torn down by cflib
        log.debug("close_link: %s", exc)


def first_line(msg: str) -> str:
    """cflib's failure messages carry a traceback: the first two non-empty lines."""
    lines = [ln for ln in str(msg).splitlines() if ln.strip()]
    return " ".join(lines[:2]) if lines else str(msg)
