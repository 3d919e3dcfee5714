"""Each UAV's latest-value mailboxes and what a tick makes of them.

cflib's threads only ever write a UAV's `state` and `status` rows (a whole tuple, replaced at once)
and its counters; `snapshot_from_mailboxes` freezes the rows of every UAV into one SwarmSnapshot.
The row layouts here are also the link process's shared rows (drivers/cflib/shm.py).
"""

from __future__ import annotations

import math
import threading
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from groundstation.core.types import SwarmSnapshot
from gs_drivers.cflib.wire import SB_IS_FLYING, SB_IS_LOCKED, SB_IS_TUMBLED

KEEPALIVE_RTT_SAMPLES = 100  # round trips kept per UAV for health()["latency_p95_ms"] (cflib keeps 100)
STATE_STAMPS_KEPT = 16  # latest state arrivals per UAV (drivers/cflib/link.py aligns the log blocks' phases)
ROW_LEN = 7
NAN_STATE = (math.nan,) * 6 + (-math.inf,)  # x, y, z, vx, vy, vz, stamp_s
NAN_STATUS = (math.nan, -1, 0, math.nan, math.nan, math.nan, -math.inf)  # vbat, pm.state, info, var xyz, stamp


@dataclass
class Uav:
    """One UAV's link: its cflib Crazyflie, its mailboxes, the connect events and the counters."""

    name: str
    uri: str
    initial_pos_m: tuple[float, float, float]
    initial_yaw_deg: float
    cf: object = None
    state: tuple = NAN_STATE  # mailbox: x, y, z, vx, vy, vz, stamp_s
    status: tuple = NAN_STATUS  # mailbox: vbat, pm.state, supervisor.info bits, kalman varX/Y/Z, stamp_s
    fully_connected: threading.Event = field(default_factory=threading.Event)
    first_state: threading.Event = field(default_factory=threading.Event)
    reset_acked: threading.Event = field(default_factory=threading.Event)
    controller_acked: threading.Event = field(default_factory=threading.Event)
    onboard_controller: str | None = None  # controller.onboard, written to stabilizer.controller at connect
    variance_kind: str | None = "position"  # status row's variances: kalman.varX/Y/Z, or "velocity" (varPX..)
    supervisor_source: str | None = "supervisor"  # status row's info bits: supervisor.info, "sys" (legacy), None
    reset_echoes: int = 0
    error: str | None = None
    lost: str | None = None
    ready: bool = False
    taken_over: bool = False
    ping_owned: bool = False
    last_ping_s: float = -math.inf
    setpoints_sent: int = 0
    state_rx: int = 0
    status_rx: int = 0
    log_configs: list = field(default_factory=list)
    probe: object = None  # the running bench probe's ProbeState, written by cflib callbacks
    echo_cb: object = None
    sender: object = None  # gs_drivers.cflib.sender: LinkSender (radio) or InlineSender (udp)
    hl_pending: dict = field(default_factory=dict)  # high-level command code -> HlCommand awaiting its answer
    hl_last_answer: dict = field(default_factory=dict)  # high-level command code -> the firmware's last answer
    armed_by_gs: bool = False  # gs sent the arming request (disarmed by stop)
    link_quality: float = float("nan")  # cflib's radio link quality, percent (radio links only)
    uplink_rssi: float = float("nan")  # dBm (radio links only)
    echo_rtt_s: deque = field(default_factory=lambda: deque(maxlen=KEEPALIVE_RTT_SAMPLES))
    state_stamps: deque = field(default_factory=lambda: deque(maxlen=STATE_STAMPS_KEPT))  # arrivals, for the log phase


def empty_rows(n: int) -> tuple[np.ndarray, np.ndarray]:
    """(state, status) rows of `n` UAVs that never reported: NaN values, -inf stamps."""
    return np.tile(np.array(NAN_STATE, float), (n, 1)), np.tile(np.array(NAN_STATUS, float), (n, 1))


def snapshot_from_mailboxes(t_s: float, names: tuple[str, ...], st: np.ndarray, ss: np.ndarray) -> SwarmSnapshot:
    """One SwarmSnapshot from the (N, 7) state and status mailbox rows (the layouts of `Uav`)."""
    info = ss[:, 2].astype(np.int64)
    have_status = np.isfinite(ss[:, 6]) & (info >= 0)  # info -1: the firmware reports no supervisor bits
    flying = _ro(have_status & ((info >> SB_IS_FLYING) & 1).astype(bool))
    locked = _ro(have_status & ((info >> SB_IS_LOCKED) & 1).astype(bool))
    tumbled = _ro(have_status & ((info >> SB_IS_TUMBLED) & 1).astype(bool))
    return SwarmSnapshot(
        t_s,
        names,
        _ro(st[:, 0:3].copy()),
        _ro(st[:, 3:6].copy()),
        _ro(st[:, 6].copy()),
        _ro(ss[:, 0].copy()),
        flying,
        locked,
        tumbled,
    )


def _ro(a: np.ndarray) -> np.ndarray:
    a.setflags(write=False)
    return a
