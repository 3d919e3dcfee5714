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
# The status block: battery, the supervisor's bitfield and the Kalman filter's POSITION variances
# (kalman.varX/Y/Z = P[X][X].. in kalman_core.c; varPX/PY/PZ are body-frame velocity variances).
# 19 of 26 bytes. A firmware without supervisor.info (before 2023.06) offers sys.canfly/isFlying/
# isTumbled instead (LEGACY_SUPERVISOR_VARS, 3 bytes more).
STATUS_VARS = (
    ("pm.vbat", "float"),
    ("pm.state", "int8_t"),
    ("supervisor.info", "uint16_t"),
    ("kalman.varX", "float"),
    ("kalman.varY", "float"),
    ("kalman.varZ", "float"),
)
POSITION_VAR_VARS = ("kalman.varX", "kalman.varY", "kalman.varZ")
VELOCITY_VAR_VARS = ("kalman.varPX", "kalman.varPY", "kalman.varPZ")  # only when varX/Y/Z are missing
LEGACY_SUPERVISOR_VARS = (("sys.canfly", "uint8_t"), ("sys.isFlying", "uint8_t"), ("sys.isTumbled", "uint8_t"))
BENCH_VARS = (("ctrltarget.roll", "float"), ("stabilizer.thrust", "float"))
BENCH_LOG_PERIOD_MS = 20  # the round trip's resolution; 50 packets/s down per probed UAV (radio budget)
BENCH_ECHO_HEADER = 0xB5  # cflib's latency ping uses 0x00 with the same '<Bd' layout
KEEPALIVE_ECHO_HEADER = 0xB4  # the keepalive's echo (monotonic send time), answered by our callback
KEEPALIVE_PERIOD_S = 0.25
EMERGENCY_STOP_REPEATS = 3  # unacknowledged: repeat against packet loss
# supervisor.info bits (firmware supervisor.c updateLogData; cflib.crazyflie.supervisor BIT_*)
SB_CAN_BE_ARMED, SB_IS_ARMED, SB_AUTO_ARMED, SB_CAN_FLY = 0, 1, 2, 3
SB_IS_FLYING, SB_IS_TUMBLED, SB_IS_LOCKED = 4, 5, 6
ONBOARD_CONTROLLER_CODE = {"pid": 1, "mellinger": 2}  # stabilizer.controller (firmware controller.h ControllerType)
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


def stop_latency_pings(cf) -> None:
    """Stop cflib's per-link latency ping thread only. `link_statistics.stop()` would also clear its
    active flag, after which cflib drops the radio driver's link-quality, RSSI, rate and congestion
    callbacks (cflib/crazyflie/link_statistics.py radio_link_statistics_callback)."""
    cf.link_statistics.latency.stop()


def _close_one(cf) -> None:
    try:
        stop_latency_pings(cf)
        cf.close_link()
    except (OSError, RuntimeError, AttributeError) as exc:  # a link already torn down by cflib
        log.debug("close_link: %s", exc)


def first_line(msg: str) -> str:
    """cflib's failure messages carry a traceback: the first two non-empty lines."""
    lines = [ln for ln in str(msg).splitlines() if ln.strip()]
    return " ".join(lines[:2]) if lines else str(msg)
