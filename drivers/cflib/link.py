"""The cflib driver: the only module that imports cflib. `radio://`, `usb://`, `udp://` URIs.

`open_cflib_swarm(uris, ctx)` returns a `SwarmLink` over one `cflib.crazyflie.Crazyflie` per UAV,
run in a child process by drivers/cflib/linkproc.py when `radio.link_process` is on (the default).

Connect (all UAVs at once, no thread per UAV: cflib's `open_link` only starts the exchange):
TOC download through a TOC cache (`~/.cache/gs/cflib-toc`, else a temp dir) → all param values
read ("fully connected") → estimator in the WORLD frame: `kalman.initialX/Y/Z` = the configured
`uavs.<name>.initial_pos_m`, `kalman.initialYaw` = `initial_yaw_deg` in radians, then
`kalman.resetEstimation` 1 → 0, and we wait for the echo of the last write → two log blocks
(`stateEstimate.x/y/z/vx/vy/vz`, 6 floats = 24 of the 26 bytes a block may carry, every 50 ms;
`pm.vbat`, `pm.state`, `supervisor.info`, `kalman.varPX/PY/PZ`, 19 bytes, every 200 ms, so the
20 Hz path stays one 24-byte packet) → the first state sample. A UAV that fails any
step or misses the deadline is reported (name → reason) and closed in the background; it never
blocks the others. Because the estimate is put in the world frame at reset, nothing downstream
converts frames; a UAV must stand still at its configured start when `connect` runs.

Per tick, callbacks from cflib's threads only write each UAV's latest-value mailbox, stamped with
`ctx.clock.now()` on arrival; `read` freezes them into one `SwarmSnapshot`; `send` hands one setpoint
per UAV to cflib from the caller's thread. Units are converted here only: position setpoints
carry yaw in degrees; the high-level commander takes radians; full-state body rates are sent as
rad/s because cflib packs `int(rate*1000)` and the firmware decodes milliradians/s (we send 0).

Link health: cflib's 10 Hz latency ping thread per link is stopped after connecting (half of
cflib's CPU per link); one keepalive thread for the whole swarm sends every UAV an echo at 4 Hz
instead, which keeps the firmware's 1 s "host connected" timer alive between streaming phases and
still measures the latency: our own echo header and callback (cflib's is removed, it ran
np.percentile on every answer), the p95 of the last round trips computed when `health()` asks.
cflib does not notice a silent UDP peer, so `gs` itself watches the age of
each estimate (`SwarmSnapshot.stamp_s`, and `health()["estimate_age_s"]`).

Pre-flight facts (`preflight_info`) come from what connecting already read and the status
mailbox, so the mission may ask every tick: protocol version (cflib's platform query at connect),
Flow deck (the param `deck.bcFlow2`, read once at connect, as the firmware sets it at boot),
battery, Kalman variances, the supervisor's can-fly bit, the estimate's age.

Bench measurements (`bench_probe`, for `gs bench`) run on the caller's thread with the motors
off: echo packets (15/0, header 0xB5, so cflib's own latency callback ignores them), zero-thrust
legacy RPYT setpoints whose roll angle encodes a sequence number, read back through a temporary
100 Hz log block (`ctrltarget.roll`, `stabilizer.thrust`). Thrust 0 is what cflib's `close_link`
sends and what the firmware's PID turns into zero output (it zeroes the attitude terms when the
thrust setpoint is 0), yet the roll setpoint still reaches `ctrltarget`. A position setpoint
would not do: the position controller never commands less than its minimum thrust, so the
propellers would spin. If the UAV nevertheless reports thrust or flying, the probe stops at once
and sends the stop setpoint.

Takeover for `inject_fault(name, LAND)` (works on real hardware): the driver drops the mission's
setpoints for that UAV from then on and lands it (notify-setpoint-stop, then HL land). `MOTORS`
and `LINK` need the simulated Crazyflie: they work when `ctx.shared["mock"]` is the MockServer
serving that URI, and raise NotSupportedError otherwise. `close()` closes every link; cflib then
sends a zero-thrust setpoint, which stops the motors: land first.
"""

from __future__ import annotations

import logging
import math
import os
import struct
import tempfile
import threading
import time
from collections import deque
from collections.abc import Iterable, Mapping
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from groundstation.core.errors import LinkError, NotSupportedError
from groundstation.core.types import FailMode, SetpointBatch, SetpointKind, SwarmSnapshot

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
KEEPALIVE_RTT_SAMPLES = 100  # round trips kept per UAV for health()["latency_p95_ms"] (cflib keeps 100)
BENCH_ROLL0_DEG, BENCH_ROLL_STEP_DEG, BENCH_ROLL_CODES = 0.5, 0.01, 400  # 0.50 .. 4.49 deg, thrust 0
KEEPALIVE_PERIOD_S = 0.25
KEEPALIVE_SLICE_S = 0.01  # the keepalive wakes this often and pings the next UAVs in turn
LATENCY_RING_TICKS = 1200  # state-to-setpoint latencies kept for latency_stats(): 60 s at 20 Hz, fixed memory
ESTIMATOR_RESET_TIMEOUT_S = 3.0
EMERGENCY_STOP_REPEATS = 3  # unacknowledged: repeat against packet loss
# supervisor.info bits (firmware supervisor.h)
SB_IS_FLYING, SB_IS_TUMBLED, SB_IS_LOCKED, SB_CAN_FLY = 4, 5, 6, 3
LINKCTRL_PORT, ECHO_CHANNEL = 15, 0

_NAN_STATE = (math.nan,) * 6 + (-math.inf,)
_NAN_STATUS = (math.nan, -1, 0, math.nan, math.nan, math.nan, -math.inf)  # vbat, pm.state, info, var xyz, stamp
_cflib_lock = threading.Lock()
_cflib_ready = False


def _init_cflib() -> None:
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


# --- unit conversions at the cflib boundary (the one place) -----------------------------------


def hl_yaw_rad_from_deg(yaw_deg: float) -> float:
    """The high-level commander takes radians."""
    return math.radians(yaw_deg)


def quat_xyzw_from_yaw_deg(yaw_deg: float) -> tuple[float, float, float, float]:
    """Full-state orientation: a level attitude with this yaw."""
    half = math.radians(yaw_deg) / 2.0
    return (0.0, 0.0, math.sin(half), math.cos(half))


def full_state_rates_arg_from_rad_s(rate_rad_s: float) -> float:
    """cflib documents deg/s but sends int(v*1000) and the firmware decodes mrad/s: pass rad/s."""
    return rate_rad_s


@dataclass
class _Uav:
    name: str
    uri: str
    initial_pos_m: tuple[float, float, float]
    initial_yaw_deg: float
    cf: object = None
    state: tuple = _NAN_STATE  # mailbox: x, y, z, vx, vy, vz, stamp_s
    status: tuple = _NAN_STATUS  # mailbox: vbat, pm.state, supervisor.info, kalman var x/y/z, stamp_s
    fully_connected: threading.Event = field(default_factory=threading.Event)
    first_state: threading.Event = field(default_factory=threading.Event)
    reset_acked: threading.Event = field(default_factory=threading.Event)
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
    probe: object = None  # the running bench probe's _ProbeState, written by cflib callbacks
    echo_cb: object = None
    echo_rtt_s: deque = field(default_factory=lambda: deque(maxlen=KEEPALIVE_RTT_SAMPLES))


class CflibSwarmLink:
    """`SwarmLink` over cflib (see the module docstring for the connect sequence and frames)."""

    def __init__(self, uris: Mapping[str, str], ctx, mirror=None):
        """`mirror`: an object whose `state(i, row)` and `status(i, row)` are called from cflib's threads
        with each new mailbox value of UAV i (the link process copies them to shared memory)."""
        self.names = tuple(uris)
        self._mirror = mirror
        self._ctx = ctx
        self._clock = ctx.clock
        cfg = ctx.config
        self._uavs: list[_Uav] = []
        for name, uri in uris.items():
            if name not in cfg.uavs:
                raise LinkError(f"uavs.{name}: {uri!r} has no entry in the config (initial position needed)")
            u = cfg.uavs[name]
            self._uavs.append(_Uav(name, uri, tuple(u.initial_pos_m), u.initial_yaw_deg))
        self._by_name = {u.name: u for u in self._uavs}
        self._keepalive_stop = threading.Event()
        self._keepalive: threading.Thread | None = None
        self._closed = False
        self._index = {u.name: i for i, u in enumerate(self._uavs)}
        self._read_stamps: np.ndarray | None = None  # state stamps of the last read(), for latency_stats
        self._latency_ring = np.full((LATENCY_RING_TICKS, len(self._uavs)), np.nan)
        self._latency_ticks = 0

    # --- connect --------------------------------------------------------------------------------

    def connect(self, timeout_s: float) -> dict[str, str | None]:
        _init_cflib()
        from cflib.crazyflie import Crazyflie

        deadline = time.monotonic() + timeout_s
        cache = toc_cache_dir()
        for u in self._uavs:
            u.cf = Crazyflie(rw_cache=cache)
            self._attach_link_callbacks(u)
            u.cf.open_link(u.uri)
        self._bring_up(deadline)
        result = {}
        failed = []
        for u in self._uavs:
            if u.error is None:
                u.ready = True
                result[u.name] = None
            else:
                result[u.name] = u.error
                failed.append(u)
                log.warning("%s (%s): not connected: %s", u.name, u.uri, u.error)
        if failed:
            threading.Thread(
                target=_close_links, args=([u.cf for u in failed],), name="gs-cflib-close-failed", daemon=True
            ).start()
        if any(u.ready for u in self._uavs) and self._keepalive is None:
            self._keepalive = threading.Thread(target=self._keepalive_loop, name="gs-cflib-keepalive", daemon=True)
            self._keepalive.start()
        return result

    def _live(self) -> list[_Uav]:
        return [u for u in self._uavs if u.error is None]

    def _bring_up(self, deadline: float) -> None:
        """Move every UAV through TOC/param download → estimator reset → logging on its own: a UAV
        that never answers holds up nobody but itself, and fails at the deadline."""
        stage = {u.name: "TOC and param download" for u in self._uavs}
        pending = list(self._uavs)
        while pending:
            for u in list(pending):
                if u.error is None and u.lost is not None:
                    u.error = u.lost
                if u.error is not None:
                    pending.remove(u)
                    continue
                if stage[u.name] == "TOC and param download" and u.fully_connected.is_set():
                    self._start_estimator_reset(u)
                    stage[u.name] = "estimator reset (kalman.resetEstimation echo)"
                if stage[u.name].startswith("estimator reset") and u.reset_acked.is_set():
                    self._start_logging(u)
                    stage[u.name] = "first state estimate"
                if stage[u.name] == "first state estimate" and u.first_state.is_set():
                    pending.remove(u)
            if not pending:
                break
            left = deadline - time.monotonic()
            if left <= 0:
                for u in pending:
                    if u.error is None:
                        u.error = f"no answer during {stage[u.name]} before the connect timeout"
                break
            time.sleep(min(0.01, left))  # connect only; callbacks set the events

    def _attach_link_callbacks(self, u: _Uav) -> None:
        cf = u.cf

        def failed(uri, msg, u=u):
            u.error = u.error or f"connection failed: {_first_line(msg)}"
            u.fully_connected.set()
            u.reset_acked.set()
            u.first_state.set()

        def lost(uri, msg, u=u):
            u.lost = f"connection lost: {_first_line(msg)}"
            log.warning("%s: %s", u.name, u.lost)

        cf.connection_failed.add_callback(failed)
        cf.connection_lost.add_callback(lost)
        cf.fully_connected.add_callback(lambda uri, u=u: u.fully_connected.set())

    def _start_estimator_reset(self, u: _Uav) -> None:
        """World frame: kalman.initialX/Y/Z/Yaw = the configured start, then resetEstimation 1 → 0."""

        def echoed(name, value, u=u):
            u.reset_echoes += 1
            if u.reset_echoes >= 2:
                u.reset_acked.set()

        p = u.cf.param
        x, y, z = u.initial_pos_m
        try:
            p.add_update_callback(group="kalman", name="resetEstimation", cb=echoed)
            p.set_value("kalman.initialX", repr(float(x)))
            p.set_value("kalman.initialY", repr(float(y)))
            p.set_value("kalman.initialZ", repr(float(z)))
            p.set_value("kalman.initialYaw", repr(hl_yaw_rad_from_deg(u.initial_yaw_deg)))
            p.set_value("kalman.resetEstimation", "1")
            p.set_value("kalman.resetEstimation", "0")
        except (KeyError, AttributeError) as exc:
            u.error = f"estimator setup: {exc}"
            u.reset_acked.set()

    def _start_logging(self, u: _Uav) -> None:
        from cflib.crazyflie.log import LogConfig

        cf = u.cf
        clock_now = self._clock.now
        mirror, i = self._mirror, self._index[u.name]

        def on_state(ts, data, conf, u=u):
            u.state = (
                data["stateEstimate.x"],
                data["stateEstimate.y"],
                data["stateEstimate.z"],
                data["stateEstimate.vx"],
                data["stateEstimate.vy"],
                data["stateEstimate.vz"],
                clock_now(),
            )
            u.state_rx += 1
            if mirror is not None:
                mirror.state(i, u.state)
            u.first_state.set()

        def on_status(ts, data, conf, u=u):
            g = data.get
            u.status = (
                g("pm.vbat", math.nan),
                g("pm.state", -1),
                g("supervisor.info", 0),
                g("kalman.varPX", math.nan),
                g("kalman.varPY", math.nan),
                g("kalman.varPZ", math.nan),
                clock_now(),
            )
            u.status_rx += 1
            if mirror is not None:
                mirror.status(i, u.status)

        def on_error(conf, msg, u=u):
            u.error = u.error or f"log block {conf.name}: {msg}"
            u.first_state.set()

        try:
            state = LogConfig(name="gs_state", period_in_ms=STATE_LOG_PERIOD_MS)
            for v, fetch_as in STATE_VARS:
                state.add_variable(v, fetch_as)
            status = LogConfig(name="gs_status", period_in_ms=STATUS_LOG_PERIOD_MS)
            for v, fetch_as in STATUS_VARS:
                if cf.log.toc.get_element_by_complete_name(v) is not None:
                    status.add_variable(v, fetch_as)
                else:
                    log.info("%s: log variable %s not offered; skipped", u.name, v)
            for conf, cb in ((state, on_state), (status, on_status)):
                if not conf.variables:
                    continue
                cf.log.add_config(conf)
                conf.data_received_cb.add_callback(cb)
                conf.error_cb.add_callback(on_error)
                conf.start()
                u.log_configs.append(conf)
        except (KeyError, AttributeError) as exc:
            u.error = f"logging setup: {exc}"
            u.first_state.set()

    # --- keepalive --------------------------------------------------------------------------------

    def _keepalive_loop(self) -> None:
        # Take over cflib's per-link ping threads: stop() joins each (up to its 0.1 s sleep), so stop
        # them side by side once, at start; each link keeps cflib's ping until its own stop returns.
        ready = [u for u in self._uavs if u.ready]
        from cflib.crtp.crtpstack import CRTPPacket, CRTPPort

        with ThreadPoolExecutor(max_workers=min(16, max(1, len(ready))), thread_name_prefix="gs-ping-stop") as ex:
            for u, _ in zip(ready, ex.map(lambda u: u.cf.link_statistics.stop(), ready)):
                self._own_echo(u, CRTPPort)
                u.ping_owned = True
        # Round robin in small slices: a few echoes every KEEPALIVE_SLICE_S rather than a burst for every
        # UAV, so the thread never holds the GIL long when the tick wakes.
        uavs = self._uavs
        per_slice = max(1, math.ceil(len(uavs) * KEEPALIVE_SLICE_S / KEEPALIVE_PERIOD_S))
        k = 0
        while not self._keepalive_stop.wait(KEEPALIVE_SLICE_S):
            now = time.monotonic()
            for _ in range(per_slice):
                u = uavs[k]
                k = (k + 1) % len(uavs)
                if (
                    u.ready
                    and u.ping_owned
                    and now - u.last_ping_s >= KEEPALIVE_PERIOD_S - KEEPALIVE_SLICE_S
                    and u.cf.link is not None
                ):
                    pk = CRTPPacket()
                    pk.set_header(LINKCTRL_PORT, ECHO_CHANNEL)
                    pk.data = struct.pack("<Bd", KEEPALIVE_ECHO_HEADER, now)
                    u.cf.send_packet(pk)
                    u.last_ping_s = now

    def _own_echo(self, u: _Uav, CRTPPort) -> None:
        """Answer the keepalive's echoes ourselves: cflib's Latency callback runs np.percentile over its
        last 100 pings on every answer (400 answers/s at 100 UAVs); we keep the round trips and compute
        the p95 only when health() asks."""
        lat = u.cf.link_statistics.latency
        u.cf.remove_header_callback(lat._ping_response, CRTPPort.LINKCTRL, ECHO_CHANNEL)

        def on_echo(pk, u=u):
            data = pk.data
            if len(data) == 9 and data[0] == KEEPALIVE_ECHO_HEADER:
                u.echo_rtt_s.append(time.monotonic() - struct.unpack_from("<d", data, 1)[0])

        u.cf.add_header_callback(on_echo, CRTPPort.LINKCTRL, ECHO_CHANNEL)

    # --- the tick path ------------------------------------------------------------------------------

    def read(self, t_s: float) -> SwarmSnapshot:
        uavs = self._uavs
        st = np.array([u.state for u in uavs], float).reshape(-1, 7)
        ss = np.array([u.status for u in uavs], float).reshape(-1, 7)
        snap = snapshot_from_mailboxes(t_s, self.names, st, ss)
        self._read_stamps = snap.stamp_s
        return snap

    def note_state_stamps(self, stamps_s: np.ndarray) -> None:
        """The estimate stamps the next `send` was computed from, when `read` ran elsewhere (the link
        process: drivers/cflib/linkproc.py); what latency_stats measures from."""
        self._read_stamps = stamps_s

    def send(self, batch: SetpointBatch) -> None:
        pos = batch.pos_m.tolist()
        yaw = batch.yaw_deg.tolist()
        by_name = self._by_name
        sent: list[int] = []
        try:
            if batch.kind is SetpointKind.FULL_STATE:
                vel = batch.vel_m_s.tolist()
                acc = batch.acc_m_s2.tolist()
                for j, name in enumerate(batch.names):
                    u = by_name[name]
                    if u.ready and not u.taken_over:
                        u.cf.commander.send_full_state_setpoint(
                            pos[j],
                            vel[j],
                            acc[j],
                            quat_xyzw_from_yaw_deg(yaw[j]),
                            0.0,
                            0.0,
                            full_state_rates_arg_from_rad_s(0.0),
                        )
                        u.setpoints_sent += 1
                        sent.append(j)
            else:
                for j, name in enumerate(batch.names):
                    u = by_name[name]
                    if u.ready and not u.taken_over:
                        x, y, z = pos[j]
                        u.cf.commander.send_position_setpoint(x, y, z, yaw[j])  # yaw in degrees
                        u.setpoints_sent += 1
                        sent.append(j)
        except struct.error as exc:
            raise LinkError(f"setpoint for {name} does not fit cflib's packet ({exc}): pos {pos[j]} m") from None
        if sent and self._read_stamps is not None:
            # state received (stamp of the snapshot's estimate) -> every setpoint of this tick handed to cflib
            idx = [self._index[batch.names[j]] for j in sent]
            row = self._latency_ring[self._latency_ticks % LATENCY_RING_TICKS]
            row.fill(np.nan)
            row[idx] = self._clock.now() - self._read_stamps[idx]
            self._latency_ticks += 1

    def latency_stats(self) -> dict[str, float]:
        """State-to-setpoint latency inside gs over the last LATENCY_RING_TICKS sends: the age of the
        estimate each setpoint was computed from when the tick's last setpoint was handed to cflib."""
        ring = self._latency_ring[: min(self._latency_ticks, LATENCY_RING_TICKS)]
        lat = ring[np.isfinite(ring)]
        if not len(lat):
            return {"samples": 0, "p50_ms": math.nan, "p99_ms": math.nan, "max_ms": math.nan}
        p50, p99 = np.percentile(lat, [50, 99]) * 1e3
        return {"samples": int(len(lat)), "p50_ms": float(p50), "p99_ms": float(p99), "max_ms": float(lat.max() * 1e3)}

    def reset_latency_stats(self) -> None:
        self._latency_ring.fill(np.nan)
        self._latency_ticks = 0

    # --- high-level commands ----------------------------------------------------------------------

    def _ready(self, names: Iterable[str]) -> list[_Uav]:
        return [self._by_name[n] for n in names if self._by_name[n].ready]

    def takeoff(self, names: Iterable[str], height_m: float, duration_s: float) -> None:
        for u in self._ready(names):
            if u.taken_over:
                continue
            u.cf.commander.send_notify_setpoint_stop()  # harmless if it never streamed
            u.cf.high_level_commander.takeoff(height_m, duration_s, yaw=hl_yaw_rad_from_deg(u.initial_yaw_deg))

    def _land(self, u: _Uav, duration_s: float) -> None:
        # Streaming → HL: notify-setpoint-stop, then an HL command at once (else the HL outputs motors-off).
        u.cf.commander.send_notify_setpoint_stop()
        u.cf.high_level_commander.land(u.initial_pos_m[2], duration_s, yaw=None)

    def land(self, names: Iterable[str], duration_s: float) -> None:
        for u in self._ready(names):
            if not u.taken_over:
                self._land(u, duration_s)

    def stop(self, names: Iterable[str]) -> None:
        for u in self._ready(names):
            u.cf.commander.send_notify_setpoint_stop()
            u.cf.high_level_commander.stop()

    def emergency_stop(self, names: Iterable[str]) -> None:
        for _ in range(EMERGENCY_STOP_REPEATS):
            for u in self._ready(names):
                u.cf.supervisor.send_emergency_stop()

    def inject_fault(self, name: str, mode: FailMode) -> None:
        u = self._by_name[name]
        if mode is FailMode.LAND:
            u.taken_over = True
            if u.ready:
                land_s = getattr(getattr(self._ctx.config, "mission", None), "land_duration_s", 2.5)
                self._land(u, land_s)
            log.info("%s: fault 'land': the driver took it over and lands it", name)
            return
        inject_mock_fault(self._ctx, name, u.uri, mode)

    # --- pre-flight facts and bench measurements ------------------------------------------------

    def preflight_info(self, names: Iterable[str]) -> dict[str, dict]:
        """Facts for `groundstation.core.safety.preflight_checks`, per UAV; never blocks (see module doc)."""
        now = self._clock.now()
        out: dict[str, dict] = {}
        for name in names:
            u = self._by_name[name]
            if not u.ready or u.lost is not None:
                out[name] = {"connected": False, "reason": u.lost or u.error or "not connected"}
                continue
            vbat, _, info, vx, vy, vz, status_stamp = u.status
            have_status = math.isfinite(status_stamp)
            out[name] = {
                "connected": True,
                "protocol_version": u.cf.platform.get_protocol_version(),
                "flow_deck": _flow_deck_present(u.cf),
                "battery_v": float(vbat) if have_status else None,
                "kalman_var_m2": [float(vx), float(vy), float(vz)] if have_status else None,
                "can_fly": bool((int(info) >> SB_CAN_FLY) & 1) if have_status else None,
                "estimate_age_s": now - u.state[6],
            }
        return out

    def bench_probe(
        self,
        names: Iterable[str],
        duration_s: float,
        echo_hz: float = 50.0,
        setpoint_hz: float = 20.0,
        answer_timeout_s: float = 0.5,
        start_timeout_s: float = 2.0,
    ) -> dict[str, dict]:
        """Measure each UAV's link for `duration_s`, motors off (module docstring): raw numbers per UAV.

        Keys: window_s; echo_sent, echo_rtt_s (one per answered echo); setpoints_sent,
        setpoints_seen, roundtrip_s (send → first ctrltarget.roll sample with that value),
        ctrl_samples, ctrl_mismatches (samples after the first match with a value never sent);
        log_received / log_expected (every log block of this UAV during the window: the state
        and status blocks and the probe's own); state_rate_hz; max_thrust, flying_seen;
        aborted (None, or why the probe stopped early); error (a UAV that could not be probed).
        """
        _init_cflib()
        from cflib.crazyflie.log import LogConfig
        from cflib.crtp.crtpstack import CRTPPacket

        uavs = self._ready(names)
        out: dict[str, dict] = {n: {"error": "not connected"} for n in names if not self._by_name[n].ready}
        states: list[_ProbeState] = []
        for u in uavs:
            st = _ProbeState(u)
            if self._start_probe_block(u, st, LogConfig):
                states.append(st)
            else:
                out[u.name] = {"error": st.error}
        deadline = time.monotonic() + start_timeout_s
        for st in states:
            if not st.started.wait(max(0.0, deadline - time.monotonic())):
                st.error = st.error or "the bench log block did not start"
        for st in [s for s in states if s.error]:
            out[st.u.name] = {"error": st.error}
        states = [s for s in states if not s.error]
        clock = self._clock
        t0 = clock.now()
        for st in states:
            st.begin(t0)
        echo_dt, sp_dt = 1.0 / echo_hz, 1.0 / setpoint_hz
        k_echo = k_sp = 0
        aborted = None
        t_end = t0 + duration_s
        while True:
            t_echo, t_sp = t0 + k_echo * echo_dt, t0 + k_sp * sp_dt
            t_next = min(t_echo, t_sp)
            if t_next >= t_end:
                break
            clock.sleep_until(t_next)
            unsafe = [s for s in states if s.unsafe]
            if unsafe:
                aborted = "motors reported running: " + ", ".join(
                    f"{s.u.name} (thrust {s.max_thrust:g}{', flying' if s.flying_seen else ''})" for s in unsafe
                )
                log.error("bench: %s; stopping every UAV", aborted)
                for s in states:
                    s.u.cf.commander.send_stop_setpoint()
                break
            if t_echo <= t_sp:
                for st in states:
                    pk = CRTPPacket()
                    pk.set_header(LINKCTRL_PORT, ECHO_CHANNEL)
                    pk.data = struct.pack("<Bd", BENCH_ECHO_HEADER, float(k_echo))
                    st.echo_sent_s[k_echo] = clock.now()
                    st.u.cf.send_packet(pk)
                k_echo += 1
            else:
                roll = _bench_roll_deg(k_sp)
                for st in states:
                    st.roll_sent_s[roll] = clock.now()
                    st.sent_values.add(roll)
                    st.seen_values.discard(roll)  # the codes wrap after BENCH_ROLL_CODES setpoints
                    st.u.cf.commander.send_setpoint(roll, 0.0, 0.0, 0)  # thrust 0: motors off
                    st.setpoints_sent += 1
                k_sp += 1
        t_stop = clock.now()
        for st in states:
            st.close(t_stop)
        # Late answers to requests sent in the window still count, up to the answer timeout.
        if aborted is None:
            clock.sleep_until(t_stop + answer_timeout_s)
        window_s = t_stop - t0
        for st in states:
            u = st.u
            self._stop_probe_block(u, st)
            expected = window_s * (
                1000.0 / STATE_LOG_PERIOD_MS
                + 1000.0 / STATUS_LOG_PERIOD_MS
                + (1000.0 / BENCH_LOG_PERIOD_MS if st.has_ctrl else 0.0)
            )
            rtts = [
                st.echo_rx_s[k] - st.echo_sent_s[k]
                for k in st.echo_rx_s
                if k in st.echo_sent_s and st.echo_rx_s[k] - st.echo_sent_s[k] <= answer_timeout_s
            ]
            out[u.name] = {
                "window_s": window_s,
                "echo_sent": len(st.echo_sent_s),
                "echo_rtt_s": sorted(rtts),
                "setpoints_sent": st.setpoints_sent,
                "setpoints_seen": len(st.roundtrip_s),
                "roundtrip_s": sorted(st.roundtrip_s),
                "ctrl_samples": st.ctrl_samples,
                "ctrl_mismatches": st.ctrl_mismatches,
                "has_ctrltarget": st.has_ctrl,
                "log_received": (st.state_rx_end - st.state_rx0)
                + (st.status_rx_end - st.status_rx0)
                + st.ctrl_in_window,
                "log_expected": expected,
                "state_rate_hz": (st.state_rx_end - st.state_rx0) / window_s if window_s > 0 else math.nan,
                "max_thrust": st.max_thrust,
                "flying_seen": st.flying_seen,
                "aborted": aborted,
                "error": None,
            }
        return out

    def _start_probe_block(self, u: _Uav, st: _ProbeState, LogConfig) -> bool:
        from cflib.crtp.crtpstack import CRTPPort

        if u.echo_cb is None:

            def on_echo(pk, u=u):
                p = u.probe
                if p is None or len(pk.data) != 9:
                    return
                header, seq = struct.unpack("<Bd", pk.data)
                if header == BENCH_ECHO_HEADER:
                    p.echo_rx_s.setdefault(int(seq), self._clock.now())

            u.echo_cb = on_echo
            u.cf.add_header_callback(on_echo, CRTPPort.LINKCTRL, ECHO_CHANNEL)
        toc = u.cf.log.toc
        conf = LogConfig(name="gs_bench", period_in_ms=BENCH_LOG_PERIOD_MS)
        for v, fetch_as in BENCH_VARS:
            if toc.get_element_by_complete_name(v) is not None:
                conf.add_variable(v, fetch_as)
        st.has_ctrl = any(v.name == "ctrltarget.roll" for v in conf.variables)
        if not conf.variables:
            st.started.set()
            return True
        clock_now = self._clock.now

        def on_data(ts, data, conf, st=st):
            st.on_ctrl(clock_now(), data.get("ctrltarget.roll"), data.get("stabilizer.thrust", 0.0))

        def on_started(conf, started, st=st):
            if started:
                st.started.set()

        def on_error(conf, msg, st=st):
            st.error = f"bench log block: {msg}"
            st.started.set()

        try:
            u.cf.log.add_config(conf)
            conf.data_received_cb.add_callback(on_data)
            conf.started_cb.add_callback(on_started)
            conf.error_cb.add_callback(on_error)
            u.probe = st
            conf.start()
        except (KeyError, AttributeError) as exc:
            st.error = f"bench log block: {exc}"
            u.probe = None
            return False
        st.conf = conf
        return True

    def _stop_probe_block(self, u: _Uav, st: _ProbeState) -> None:
        u.probe = None
        if st.conf is not None and u.cf.link is not None:
            try:
                st.conf.delete()
            except (KeyError, AttributeError) as exc:
                log.debug("%s: bench log block delete: %s", u.name, exc)

    def health(self) -> dict[str, dict[str, float]]:
        now = self._clock.now()
        out = {}
        for u in self._uavs:
            rtts = list(u.echo_rtt_s)
            latency = float(np.percentile(rtts, 95)) * 1e3 if rtts else math.nan
            out[u.name] = {
                "connected": float(u.ready and u.lost is None),
                "estimate_age_s": now - u.state[6],
                "status_age_s": now - u.status[6],
                "setpoints_sent": float(u.setpoints_sent),
                "state_packets": float(u.state_rx),
                "status_packets": float(u.status_rx),
                "latency_p95_ms": float(latency),
                "taken_over": float(u.taken_over),
                "battery_v": float(u.status[0]),
            }
        return out

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        self._keepalive_stop.set()
        if self._keepalive is not None:
            self._keepalive.join(timeout=2.0)
        cfs = [u.cf for u in self._uavs if u.ready]
        for u in self._uavs:
            u.ready = False
        _close_links(cfs)


def _close_links(cfs: list) -> None:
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


def _flow_deck_present(cf) -> bool | None:
    """deck.bcFlow2 == 1, from the values cflib read at connect; False if the firmware has no such param."""
    try:
        return int(float(cf.param.get_value("deck.bcFlow2", timeout=0.1))) == 1
    except KeyError:
        return False
    except (ValueError, TypeError) as exc:
        log.warning("deck.bcFlow2: unreadable value (%s)", exc)
        return None


def _bench_roll_deg(k: int) -> float:
    """The roll angle coding bench setpoint k, as the float32 the Crazyflie logs back."""
    v = BENCH_ROLL0_DEG + (k % BENCH_ROLL_CODES) * BENCH_ROLL_STEP_DEG
    return struct.unpack("<f", struct.pack("<f", v))[0]


class _ProbeState:
    """One UAV's bench probe; `on_ctrl` and the echo callback run on cflib's threads (append only)."""

    def __init__(self, u: _Uav):
        self.u = u
        self.started = threading.Event()
        self.error: str | None = None
        self.conf = None
        self.has_ctrl = False
        self.t0 = math.inf
        self.t_stop = math.inf
        self.echo_sent_s: dict[int, float] = {}
        self.echo_rx_s: dict[int, float] = {}
        self.roll_sent_s: dict[float, float] = {}
        self.sent_values: set[float] = set()
        self.seen_values: set[float] = set()
        self.roundtrip_s: list[float] = []
        self.setpoints_sent = 0
        self.ctrl_samples = 0
        self.ctrl_in_window = 0
        self.ctrl_mismatches = 0
        self.matched_once = False
        self.max_thrust = 0.0
        self.flying_seen = False
        self.state_rx0 = self.status_rx0 = self.state_rx_end = self.status_rx_end = 0

    @property
    def unsafe(self) -> bool:
        return self.max_thrust > 0.0 or self.flying_seen

    def begin(self, t0: float) -> None:
        self.t0 = t0
        self.state_rx0, self.status_rx0 = self.u.state_rx, self.u.status_rx

    def close(self, t_stop: float) -> None:
        self.t_stop = t_stop
        self.state_rx_end, self.status_rx_end = self.u.state_rx, self.u.status_rx
        info = int(self.u.status[2])
        self.flying_seen |= bool((info >> SB_IS_FLYING) & 1)

    def on_ctrl(self, t: float, roll, thrust) -> None:
        if t < self.t0:
            return
        if t <= self.t_stop:
            self.ctrl_in_window += 1
        if thrust is not None and math.isfinite(thrust):
            self.max_thrust = max(self.max_thrust, float(thrust))
        if (int(self.u.status[2]) >> SB_IS_FLYING) & 1:
            self.flying_seen = True
        if roll is None:
            return
        self.ctrl_samples += 1
        sent = self.roll_sent_s.get(roll)
        if sent is not None:
            self.matched_once = True
            if roll not in self.seen_values:
                self.seen_values.add(roll)
                self.roundtrip_s.append(t - sent)
        elif self.matched_once and roll not in self.sent_values:
            self.ctrl_mismatches += 1


def inject_mock_fault(ctx, name: str, uri: str, mode: FailMode) -> None:
    """`motors` and `link` faults, through the simulated Crazyflie serving `uri` (ctx.shared["mock"])."""
    mock = ctx.shared.get("mock")
    if mock is None or mock.uris.get(name) != uri:
        raise NotSupportedError(
            f"fault {mode.value!r} on {name} ({uri}) needs the simulated Crazyflie "
            f"(gs fly without radio URIs); a real one can only be made to land"
        )
    if mode is FailMode.MOTORS:
        mock.set_fault(name, "motor_failure", True)
    elif mode is FailMode.LINK:
        mock.set_fault(name, "silent", True)
    else:  # pragma: no cover - the enum is closed
        raise NotSupportedError(f"fault {mode.value!r}")


def snapshot_from_mailboxes(t_s: float, names: tuple[str, ...], st: np.ndarray, ss: np.ndarray) -> SwarmSnapshot:
    """One SwarmSnapshot from the (N, 7) state and status mailbox rows (the layouts of `_Uav`)."""
    info = ss[:, 2].astype(np.int64)
    have_status = np.isfinite(ss[:, 6])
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


def _first_line(msg: str) -> str:
    lines = [ln for ln in str(msg).splitlines() if ln.strip()]
    return " ".join(lines[:2]) if lines else str(msg)


def _ro(a: np.ndarray) -> np.ndarray:
    a.setflags(write=False)
    return a


def resolve_uris(uris: dict[str, str], ctx) -> dict[str, str]:
    """`mock://` (or `mock://NAME`) means the MockServer in `ctx.shared["mock"]`: its udp:// URI for
    that UAV; every other URI is cflib's."""
    resolved = {}
    for name, uri in uris.items():
        if uri.startswith("mock://"):
            mock = ctx.shared.get("mock")
            target = uri[len("mock://") :] or name
            if mock is None or target not in mock.uris:
                raise LinkError(
                    f"uavs.{name}.uri: {uri!r} needs a running mock serving {target!r} "
                    f"(gs fly starts one when no radio URIs are configured)"
                )
            uri = mock.uris[target]
        resolved[name] = uri
    return resolved
