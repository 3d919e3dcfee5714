"""A simulated Crazyflie fleet served over CRTP on UDP, for the unchanged cflib `udp://` driver.

One `CrtpServer` serves N simulated Crazyflies, each on its own UDP port (19850 upwards, as
Crazyflie simulators do), from ONE thread: it waits on all sockets with a selector, answers
packets as they arrive and, every 10 ms, steps the shared `CrazyflieFleet` to the monotonic time,
emits the log blocks that are due, applies timed fault events and the firmware's timers. The
fleet is only touched under `lock`, so `set_fault` and `true_positions` are safe from any thread.

Firmware behaviour kept (crtp-sim-notes.md is the reference for every byte):
* link: link source (`Bitcraze Crazyflie`), platform protocol version 12, echo, null/scan probe;
* log TOC v2 with CRC (cflib's TOC cache), blocks create/append/start/stop/delete/reset, periodic
  data at the requested period with a 24-bit ms timestamp; all blocks are dropped after 1 s
  without host traffic (the radio's isConnected timeout, then logReset);
* param TOC v2, read, write acknowledged by an echo (none for read-only params);
  `kalman.resetEstimation 1` resets the estimate to (kalman.initialX, initialY, initialZ) where
  the UAV is (firmware frame rule); at boot the estimate is in the local frame (origin = start);
* commander setpoints (position, full state with firmware units, velocity world, hover, stop,
  legacy RPYT with thrust 0 = motors off, as cflib's close_link sends), notify-setpoint-stop,
  high-level takeoff/land/go_to/stop with group masks, supervisor arm/state/emergency stop and
  its 1 s watchdog. Setpoints are in the estimator frame and converted to the true frame here,
  so estimator drift moves the real UAV like it would.

Faults (FaultsConfig keys), per UAV, at start from config or any time with `set_fault`:
`loss` drops streamed traffic (setpoints, echo, log data) with that probability each way; the
request/response traffic (TOC, params, commands) is acknowledged and retried on a real radio and is
never lost here. `latency_ms` delays both ways. `silent` drops everything. `refuse` closes the
port (cflib gets ECONNREFUSED). `battery_drain_v_per_min`, `motor_failure`, `drift_m_s` (xy, fixed
random direction per UAV), `land` (the UAV lands by itself) and `estimate_nan` (stateEstimate.*
turn NaN) act on the model; `flow_deck_missing` makes the read-only param deck.bcFlow2 read 0
(cflib reads every param once at connect, so set it before connecting).

Logged status follows the model: `kalman.varPX/PY/PZ` are `CrazyflieFleet.kalman_var_m2()` (large
after kalman.resetEstimation, settled within about a second); `ctrltarget.x/y/z` is the position
the simulated controller is following, in the estimator frame; `ctrltarget.roll/pitch` the
attitude setpoint of the last legacy RPYT packet (0 under position control), which a zero-thrust
RPYT setpoint still sets while the motors stay off (what `gs bench` uses for its round trip);
`pm.state` 0 / 3 (below pm.lowVoltage) / 4 (below pm.criticalLowVoltage); `supervisor.info` can
fly unless locked, tumbled, with failed motors or an empty battery.
"""

from __future__ import annotations

import dataclasses
import heapq
import logging
import math
import random
import selectors
import socket
import struct
import threading
import time
import typing
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from groundstation.config import FaultsConfig
from groundstation.core.errors import ConfigError, LinkError
from gs_drivers.sim.crazyflie import crtp
from gs_drivers.sim.crazyflie.crtp import (
    E2BIG,
    EEXIST,
    ENOENT,
    ENOMEM,
    LOG_MAX_BLOCK_BYTES,
    LOG_MAX_BLOCKS,
    LOG_TYPE_SIZE,
    LOG_TYPES,
)
from gs_drivers.sim.crazyflie.model import CrazyflieFleet, Source
from gs_drivers.sim.crazyflie.toc import (
    LOG_TOC_CRC,
    LOG_VARS,
    PARAM_INDEX,
    PARAM_TOC_CRC,
    PARAMS,
    toc_item,
)

log = logging.getLogger(__name__)

TICK_S = 0.01  # physics + log emission period (the log period granularity is 10 ms)
HOST_TIMEOUT_S = 1.0  # firmware: no packet from the host for this long -> logReset
ESTOP_WATCHDOG_S = 1.0
HOVER_THRUST_PWM = 38000.0
BATTERY_SAG_V = 0.15  # loaded-voltage sag while the motors run
VBAT_NOISE_V = 0.004
STREAMED_IN = {(crtp.PORT_GENERIC, 0), (crtp.PORT_COMMANDER, 0), (crtp.PORT_LINK, crtp.CH_LINK_ECHO)}
STREAMED_OUT = {(crtp.PORT_LOG, crtp.CH_LOG_DATA), (crtp.PORT_LINK, crtp.CH_LINK_ECHO)}
FAULT_KEYS = tuple(f.name for f in dataclasses.fields(FaultsConfig))
BOOL_FAULTS = frozenset(k for k, tp in typing.get_type_hints(FaultsConfig).items() if tp is bool)
NO_FAULTS = FaultsConfig(**{k: (False if k in BOOL_FAULTS else 0.0) for k in FAULT_KEYS})
LINK_SOURCE_REPLY = crtp.LINK_SOURCE_MAGIC.ljust(crtp.MAX_PAYLOAD, b"\0")

_BC_FLOW2 = PARAM_INDEX["deck.bcFlow2"]
_INT_LIMITS = {
    1: (0, 255),
    2: (0, 65535),
    3: (0, 2**32 - 1),
    4: (-128, 127),
    5: (-32768, 32767),
    6: (-(2**31), 2**31 - 1),
}


@dataclass
class _Block:
    vars: list[tuple[int, int]] = field(default_factory=list)  # (fetch type, log var index)
    period_s: float = 0.1
    next_s: float = math.inf
    running: bool = False
    fmt: struct.Struct | None = None

    @property
    def size(self) -> int:
        return sum(LOG_TYPE_SIZE[t] for t, _ in self.vars)

    def compile(self) -> None:
        self.fmt = crtp.log_data_format([t for t, _ in self.vars])
        self.cols = np.array([v for _, v in self.vars], int)
        self.is_int = [t != 7 and t != 8 for t, _ in self.vars]


@dataclass
class _Uav:
    name: str
    index: int
    port: int
    faults: dict[str, Any]
    rng: random.Random
    sock: socket.socket | None = None
    client: tuple | None = None
    last_rx_s: float = -math.inf
    blocks: dict[int, _Block] = field(default_factory=dict)
    params: list[float] = field(default_factory=lambda: [p.default for p in PARAMS])
    reset_s: float = 0.0
    estop_deadline_s: float = math.inf
    drift_dir: tuple[float, float] = (1.0, 0.0)
    rx: int = 0
    tx: int = 0
    dropped: int = 0
    rejected: int = 0  # packets for no known port, or that a handler could not decode
    setpoints: int = 0
    last_setpoint: Any = None
    ctrl_rp_deg: tuple[float, float] = (0.0, 0.0)  # attitude setpoint (ctrltarget.roll/pitch)

    def param(self, full_name: str) -> float:
        return self.params[PARAM_INDEX[full_name]]


class CrtpServer:
    """N simulated Crazyflies on UDP ports `base_port + k` of `host` (base_port 0: free ports)."""

    def __init__(
        self,
        names: Sequence[str],
        initial_pos_m,
        sim_cfg,
        faults: Sequence[FaultsConfig] | None = None,
        events: Sequence = (),
        host: str = "127.0.0.1",
        base_port: int = 19850,
        seed: int = 1,
    ):
        self.names = tuple(names)
        self.host = host
        self.sim_cfg = sim_cfg
        self.lock = threading.Lock()
        self._k = {n: k for k, n in enumerate(self.names)}
        t0 = time.monotonic()
        self.t0_s = t0
        self.fleet = CrazyflieFleet(np.asarray(initial_pos_m, float), sim_cfg, np.random.default_rng(seed), t0_s=t0)
        faults = list(faults) if faults is not None else [None] * len(self.names)
        dir_rng = random.Random(seed)
        self.uavs: list[_Uav] = []
        for k, name in enumerate(self.names):
            f = faults[k] or NO_FAULTS
            ang = dir_rng.uniform(0.0, 2 * math.pi)
            u = _Uav(
                name,
                k,
                0,
                dataclasses.asdict(f),
                random.Random(seed * 1000 + k),
                drift_dir=(math.cos(ang), math.sin(ang)),
            )
            self.uavs.append(u)
            self.fleet.reset_estimator(k, (0.0, 0.0, 0.0))  # like a real CF at boot: local frame
            u.reset_s = t0
        for u in self.uavs:
            if u.faults["estimate_nan"]:
                self.fleet.est_nan[u.index] = True
        self._events = sorted(((float(e.t_s), i, e) for i, e in enumerate(events)), key=lambda x: x[:2])
        self._events_t0_s = t0
        self._delayed: list = []
        self._seq = 0
        self._pending_socket_ops: list[tuple[_Uav, bool]] = []
        self._sel = selectors.DefaultSelector()
        self._thread: threading.Thread | None = None
        self._stopping = threading.Event()
        self._bind_all(base_port)
        self._last_tick_s = t0

    # --- lifecycle ----------------------------------------------------------------------------

    def _bind_all(self, base_port: int) -> None:
        for u in self.uavs:
            sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            try:
                sock.bind((self.host, base_port + u.index if base_port else 0))
            except OSError as exc:
                sock.close()
                self._close_all()
                raise LinkError(
                    f"mock: cannot bind udp://{self.host}:{base_port + u.index} for {u.name}: "
                    f"{exc.strerror} (is another gs mock running? set mock.base_port)"
                ) from None
            u.port = sock.getsockname()[1]
            if u.faults["refuse"]:
                sock.close()  # nothing listens: the client gets ICMP port unreachable
            else:
                self._open(u, sock)

    def _open(self, u: _Uav, sock: socket.socket | None = None) -> None:
        if sock is None:
            sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            sock.bind((self.host, u.port))
        sock.setblocking(False)
        u.sock = sock
        u.client = None
        self._sel.register(sock, selectors.EVENT_READ, u)

    def _close(self, u: _Uav) -> None:
        if u.sock is not None:
            self._sel.unregister(u.sock)
            u.sock.close()
            u.sock = None
            u.blocks.clear()

    def _close_all(self) -> None:
        for u in self.uavs:
            if u.sock is not None:
                self._close(u)

    @property
    def uris(self) -> dict[str, str]:
        return {u.name: f"udp://{self.host}:{u.port}" for u in self.uavs}

    def start(self) -> CrtpServer:
        self._thread = threading.Thread(target=self._run, name="simcf-crtp-server", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stopping.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None
        with self.lock:
            self._close_all()
        self._sel.close()

    def arm_events(self, t0_s: float | None = None) -> None:
        """Count timed events' `t_s` from `t0_s` (monotonic; default now), e.g. when tracking starts."""
        with self.lock:
            self._events_t0_s = time.monotonic() if t0_s is None else t0_s

    # --- public API for the ground station, tests and metrics --------------------------------

    def set_fault(self, name: str, key: str, value) -> None:
        """Set fault `key` (a FaultsConfig field) of UAV `name` to `value`, effective at once."""
        if name not in self._k:
            raise ConfigError(f"mock: set_fault: UAV {name!r} is not one of {list(self.names)}")
        if key not in FAULT_KEYS:
            raise ConfigError(f"mock: set_fault: fault {key!r} is not one of {list(FAULT_KEYS)}")
        value = _coerce_fault(key, value)
        with self.lock:
            self._apply_fault(self.uavs[self._k[name]], key, value, time.monotonic())

    def faults(self, name: str) -> dict[str, Any]:
        with self.lock:
            return dict(self.uavs[self._k[name]].faults)

    def true_positions(self) -> np.ndarray:
        """(N, 3) true world positions in `names` order (for metrics, never for control)."""
        with self.lock:
            return self.fleet.pos.copy()

    def stats(self, name: str) -> dict[str, Any]:
        with self.lock:
            u = self.uavs[self._k[name]]
            i = u.index
            f = self.fleet
            return {
                "rx": u.rx,
                "tx": u.tx,
                "dropped": u.dropped,
                "rejected": u.rejected,
                "setpoints": u.setpoints,
                "log_blocks_running": sum(b.running for b in u.blocks.values()),
                "last_setpoint": u.last_setpoint,
                "motors_on": bool(f.motors_on[i]),
                "locked": bool(f.locked[i]),
                "leveled": bool(f.leveled[i]),
                "source": Source(int(f.source[i])).name,
                "est_origin_m": f.est_origin[i].copy(),
                "params": {p.full_name: u.params[j] for j, p in enumerate(PARAMS)},
            }

    # --- faults ---------------------------------------------------------------------------------

    def _apply_fault(self, u: _Uav, key: str, value, now: float) -> None:
        old = u.faults[key]
        u.faults[key] = value
        log.info("mock %s: fault %s = %r", u.name, key, value)
        i = u.index
        if key == "refuse" and value != old:
            self._pending_socket_ops.append((u, bool(value)))
        elif key == "motor_failure" and value:
            self.fleet.fail_motors(i)
        elif key == "land" and value and not old:
            self.fleet.fail_land(i, now)
        elif key == "estimate_nan":
            self.fleet.est_nan[i] = bool(value)

    def _run_events(self, now: float) -> None:
        while self._events and self._events_t0_s + self._events[0][0] <= now:
            _, _, ev = self._events.pop(0)
            targets = self.uavs if ev.uav is None else [self.uavs[self._k[ev.uav]]] if ev.uav in self._k else []
            for u in targets:
                self._apply_fault(u, ev.fault, _coerce_fault(ev.fault, ev.value), now)

    # --- the serving thread ---------------------------------------------------------------------

    def _run(self) -> None:
        next_tick = time.monotonic() + TICK_S
        while not self._stopping.is_set():
            now = time.monotonic()
            due = next_tick
            if self._delayed:
                due = min(due, self._delayed[0][0])
            try:
                events = self._sel.select(max(0.0, due - now))
            except OSError:  # a socket closed under us by stop()
                continue
            with self.lock:
                for u, refuse in self._pending_socket_ops:
                    if refuse:
                        self._close(u)
                    elif u.sock is None:
                        self._open(u)
                self._pending_socket_ops.clear()
                now = time.monotonic()
                for key, _ in events:
                    if key.data.sock is not None and key.fileobj is key.data.sock:
                        self._drain(key.data, now)
                while self._delayed and self._delayed[0][0] <= now:
                    _, _, kind, u, data = heapq.heappop(self._delayed)
                    if kind == "in":
                        self._handle(u, data, now)
                    else:
                        self._sendto(u, data)
                if now >= next_tick:
                    self._tick(now)
                    next_tick += TICK_S
                    if next_tick <= now:  # fell behind: never burst to catch up
                        next_tick = now + TICK_S

    def _drain(self, u: _Uav, now: float) -> None:
        while u.sock is not None:
            try:
                data, addr = u.sock.recvfrom(64)
            except (BlockingIOError, InterruptedError):
                return
            except OSError as exc:  # ICMP errors from a vanished client surface here
                log.debug("mock %s: recv: %s", u.name, exc)
                return
            if not data:
                continue
            f = u.faults
            if f["silent"]:
                u.dropped += 1
                continue
            port, ch = crtp.split_header(data[0])
            if f["loss"] and (port, ch) in STREAMED_IN and u.rng.random() < f["loss"]:
                u.dropped += 1  # never heard: it does not count as host traffic either
                continue
            u.client = addr  # always answer the newest source: every reconnect has a new port
            u.rx += 1
            if f["latency_ms"] > 0:
                self._delay(now + f["latency_ms"] * 1e-3, "in", u, data)
            else:
                self._handle(u, data, now)

    def _delay(self, at: float, kind: str, u: _Uav, data: bytes) -> None:
        self._seq += 1
        heapq.heappush(self._delayed, (at, self._seq, kind, u, data))

    def _reply(self, u: _Uav, port: int, ch: int, payload: bytes, now: float | None = None) -> None:
        data = crtp.packet(port, ch, payload)
        f = u.faults
        if f["silent"] or u.client is None:
            return
        if f["loss"] and (port, ch) in STREAMED_OUT and u.rng.random() < f["loss"]:
            u.dropped += 1
            return
        if f["latency_ms"] > 0:
            self._delay((now or time.monotonic()) + f["latency_ms"] * 1e-3, "out", u, data)
        else:
            self._sendto(u, data)

    def _sendto(self, u: _Uav, data: bytes) -> None:
        if u.sock is None or u.client is None:
            return
        try:
            u.sock.sendto(data, u.client)
            u.tx += 1
        except OSError as exc:
            log.debug("mock %s: send: %s", u.name, exc)

    # --- packet dispatch ---------------------------------------------------------------------------

    def _handle(self, u: _Uav, data: bytes, now: float) -> None:
        u.last_rx_s = now
        port, ch = crtp.split_header(data[0])
        p = data[1:]
        handler = _HANDLERS.get(port)
        if handler is None:
            u.rejected += 1
            log.debug("mock %s: ignoring port %d ch %d", u.name, port, ch)
            return
        try:
            handler(self, u, ch, p, now)
        except (struct.error, IndexError, ValueError, KeyError) as exc:  # a malformed packet never stops the server
            u.rejected += 1
            log.debug("mock %s: malformed packet port %d ch %d (%s): %s", u.name, port, ch, exc, bytes(data[:32]).hex())

    def _on_link(self, u, ch, p, now):
        if ch == crtp.CH_LINK_ECHO:
            self._reply(u, crtp.PORT_LINK, ch, p, now)
        elif ch == crtp.CH_LINK_SOURCE:
            self._reply(u, crtp.PORT_LINK, ch, LINK_SOURCE_REPLY, now)
        elif ch == crtp.CH_LINK_NULL and not p:
            self._reply(u, crtp.PORT_LINK, ch, b"", now)  # scan probe: any reply means "present"

    def _on_platform(self, u, ch, p, now):
        if ch == 1 and p[:1] == b"\x00":
            self._reply(u, crtp.PORT_PLATFORM, 1, struct.pack("<Bi", 0, crtp.PROTOCOL_VERSION), now)
        elif ch == 0 and p[:1] == b"\x01" and len(p) >= 2:  # legacy arming request
            self._reply(u, crtp.PORT_PLATFORM, 0, bytes((1, 1, int(not self.fleet.locked[u.index]))), now)

    def _on_mem(self, u, ch, p, now):
        if ch == 0 and p[:1] == b"\x01":
            self._reply(u, crtp.PORT_MEM, 0, b"\x01\x00", now)  # no memories

    def _on_log(self, u, ch, p, now):
        if not p:
            return
        if ch == crtp.CH_TOC:
            if p[0] == crtp.TOC_GET_INFO_V2:
                self._reply(
                    u, crtp.PORT_LOG, 0, struct.pack("<BHIBB", 3, len(LOG_VARS), LOG_TOC_CRC, LOG_MAX_BLOCKS, 128), now
                )
            elif p[0] == crtp.TOC_GET_ITEM_V2 and len(p) >= 3:
                idx = p[1] | (p[2] << 8)
                if idx < len(LOG_VARS):
                    v = LOG_VARS[idx]
                    self._reply(u, crtp.PORT_LOG, 0, toc_item(idx, v.type_id, v.group, v.name), now)
        elif ch == crtp.CH_LOG_CONTROL:
            cmd = p[0]
            bid = p[1] if len(p) > 1 else 0
            err = 0
            if cmd == crtp.LOG_RESET:
                u.blocks.clear()
            elif cmd in (crtp.LOG_CREATE_BLOCK_V2, crtp.LOG_APPEND_BLOCK_V2):
                err = self._log_block_vars(u, cmd, bid, p[2:])
            elif cmd == crtp.LOG_DELETE_BLOCK:
                err = 0 if u.blocks.pop(bid, None) is not None else ENOENT
            elif cmd in (crtp.LOG_START, crtp.LOG_START_V2):
                b = u.blocks.get(bid)
                if b is None:
                    err = ENOENT
                else:
                    if cmd == crtp.LOG_START:
                        period_s = max(1, p[2] if len(p) > 2 else 10) * 0.01
                    else:
                        period_s = max(10, struct.unpack_from("<H", p, 2)[0] if len(p) > 3 else 100) * 1e-3
                    b.period_s = period_s
                    b.running = True
                    b.next_s = now + period_s
            elif cmd == crtp.LOG_STOP:
                b = u.blocks.get(bid)
                if b is None:
                    err = ENOENT
                else:
                    b.running = False
            else:
                return
            self._reply(u, crtp.PORT_LOG, 1, bytes((cmd, bid, err)), now)

    def _log_block_vars(self, u: _Uav, cmd: int, bid: int, triplets: bytes) -> int:
        if cmd == crtp.LOG_CREATE_BLOCK_V2:
            if bid in u.blocks:
                return EEXIST
            if len(u.blocks) >= LOG_MAX_BLOCKS:
                return ENOMEM
            block = _Block()
        else:
            block = u.blocks.get(bid)
            if block is None:
                return ENOENT
        new = []
        for j in range(0, len(triplets) - 2, 3):
            tb, vid = triplets[j], triplets[j + 1] | (triplets[j + 2] << 8)
            fetch = tb & 0x0F
            if vid >= len(LOG_VARS) or fetch not in LOG_TYPES:
                return ENOENT
            new.append((fetch, vid))
        if block.size + sum(LOG_TYPE_SIZE[t] for t, _ in new) > LOG_MAX_BLOCK_BYTES:
            return E2BIG
        block.vars.extend(new)
        block.compile()
        u.blocks[bid] = block
        return 0

    def _on_param(self, u, ch, p, now):
        if ch == crtp.CH_TOC and p:
            if p[0] == crtp.TOC_GET_INFO_V2:
                self._reply(u, crtp.PORT_PARAM, 0, struct.pack("<BHI", 3, len(PARAMS), PARAM_TOC_CRC), now)
            elif p[0] == crtp.TOC_GET_ITEM_V2 and len(p) >= 3:
                idx = p[1] | (p[2] << 8)
                if idx < len(PARAMS):
                    d = PARAMS[idx]
                    self._reply(u, crtp.PORT_PARAM, 0, toc_item(idx, d.type_byte, d.group, d.name), now)
        elif ch == crtp.CH_READ and len(p) >= 2:
            idx = p[0] | (p[1] << 8)
            if idx < len(PARAMS):
                d = PARAMS[idx]
                value = u.params[idx]
                if idx == _BC_FLOW2 and u.faults["flow_deck_missing"]:
                    value = 0  # the deck driver found no Flow deck at boot
                raw = struct.pack(d.code, value if d.code[1] in "fed" else int(value))
                self._reply(u, crtp.PORT_PARAM, 1, p[:2] + b"\x00" + raw, now)
            else:
                self._reply(u, crtp.PORT_PARAM, 1, p[:2] + bytes((ENOENT,)), now)
        elif ch == crtp.CH_WRITE and len(p) >= 3:
            idx = p[0] | (p[1] << 8)
            if idx >= len(PARAMS) or PARAMS[idx].read_only:
                return  # firmware: no reply to a write it refuses
            d = PARAMS[idx]
            try:
                (value,) = struct.unpack_from(d.code, p, 2)
            except struct.error:
                return
            u.params[idx] = float(value)
            self._param_written(u, d.full_name, float(value), now)
            self._reply(u, crtp.PORT_PARAM, 2, p, now)  # the echo is cflib's acknowledgement

    def _param_written(self, u: _Uav, full_name: str, value: float, now: float) -> None:
        if full_name == "kalman.resetEstimation" and value:
            initial = (u.param("kalman.initialX"), u.param("kalman.initialY"), u.param("kalman.initialZ"))
            self.fleet.reset_estimator(u.index, initial)
            u.reset_s = now
            u.params[PARAM_INDEX["kalman.resetEstimation"]] = 0.0  # firmware clears it after the reset
            log.debug("mock %s: estimator reset to %s", u.name, initial)

    # Setpoints arrive in the estimator frame; the model flies the true frame.
    def _true_from_est(self, i: int, p) -> np.ndarray:
        return np.asarray(p, float) + self.fleet.est_origin[i] - self.fleet.drift[i]

    def _est_from_true(self, i: int, p) -> np.ndarray:
        return np.asarray(p, float) - self.fleet.est_origin[i] + self.fleet.drift[i]

    def _on_generic(self, u, ch, p, now):
        f, i = self.fleet, u.index
        if ch == 1:
            if p[:1] == bytes((crtp.META_NOTIFY_SETPOINT_STOP,)):
                f.notify_setpoint_stop(i, now)
                u.last_setpoint = "notify_setpoint_stop"
            return
        sp = crtp.decode_generic_setpoint(p)
        if sp is None:
            log.debug("mock %s: setpoint type %s not simulated", u.name, p[:1].hex())
            return
        u.setpoints += 1
        u.last_setpoint = sp
        u.ctrl_rp_deg = (0.0, 0.0)  # position/velocity control: no attitude setpoint
        if isinstance(sp, crtp.PositionSetpoint):
            f.set_position(i, now, self._true_from_est(i, sp.pos_m), sp.yaw_deg)
        elif isinstance(sp, crtp.FullStateSetpoint):
            f.set_full_state(i, now, self._true_from_est(i, sp.pos_m), sp.vel_m_s, sp.acc_m_s2)
        elif isinstance(sp, crtp.VelocityWorldSetpoint):
            f.set_velocity_world(i, now, sp.vel_m_s)
        elif isinstance(sp, crtp.HoverSetpoint):
            yaw = math.radians(f.yaw_deg[i])
            vx, vy = sp.vel_body_m_s
            z_true = self._true_from_est(i, (0.0, 0.0, sp.z_m))[2]
            vz = self.sim_cfg.pos_gain_z_1_s * (z_true - f.pos[i, 2])
            f.set_velocity_world(
                i, now, (vx * math.cos(yaw) - vy * math.sin(yaw), vx * math.sin(yaw) + vy * math.cos(yaw), vz)
            )
        elif isinstance(sp, crtp.StopSetpoint):
            f.stop_setpoint(i, now)

    def _on_legacy_commander(self, u, ch, p, now):
        if len(p) >= 14:
            roll, pitch, _, thrust = struct.unpack_from("<fffH", p)
            if thrust == 0:  # e.g. cflib's close_link: a zero-thrust setpoint stops the motors
                self.fleet.stop_setpoint(u.index, now)
                u.last_setpoint = "rpyt_zero_thrust"
                u.setpoints += 1
                # The firmware still hands roll/pitch to the controller (ctrltarget.roll/pitch);
                # thrust 0 makes the PID output nothing. cflib sends pitch negated.
                u.ctrl_rp_deg = (roll, pitch)

    def _on_hl(self, u, ch, p, now):
        cmd = crtp.decode_hl(p)
        if cmd is None:
            return
        f, i = self.fleet, u.index
        mask = int(u.param("hlCommander.groupmask"))
        ret = 0
        if cmd.cmd == crtp.HL_SET_GROUP_MASK:
            u.params[PARAM_INDEX["hlCommander.groupmask"]] = float(cmd.group_mask)
        elif cmd.group_mask == 0 or cmd.group_mask & mask:
            u.last_setpoint = cmd
            if cmd.cmd == crtp.HL_TAKEOFF_2:
                f.hl_takeoff(i, now, self._true_from_est(i, (0, 0, cmd.height_m))[2], cmd.duration_s)
            elif cmd.cmd == crtp.HL_LAND_2:
                f.hl_land(i, now, self._true_from_est(i, (0, 0, cmd.height_m))[2], cmd.duration_s)
            elif cmd.cmd == crtp.HL_GO_TO_2:
                if not cmd.duration_s > 0:
                    ret = 22  # EINVAL: the firmware's planner would divide by zero
                else:
                    goal_est = np.asarray(cmd.pos_m, float)
                    if cmd.relative:
                        goal_est = goal_est + self._est_from_true(i, f.pos[i])
                    f.hl_go_to(i, now, self._true_from_est(i, goal_est), cmd.duration_s)
            elif cmd.cmd == crtp.HL_STOP:
                f.hl_stop(i, now)
        self._reply(u, crtp.PORT_HL, 0, (p[:3].ljust(3, b"\0")) + bytes((ret,)), now)

    def _on_supervisor(self, u, ch, p, now):
        if not p:
            return
        if ch == 0:
            bits = int(self._supervisor_bits(np.array([u.index]))[0])
            if p[0] == crtp.SUP_GET_STATE_BITFIELD:
                self._reply(u, crtp.PORT_SUPERVISOR, 0, struct.pack("<BH", crtp.SUP_RESPONSE | p[0], bits), now)
            elif 1 <= p[0] <= 0x0B:
                self._reply(
                    u, crtp.PORT_SUPERVISOR, 0, bytes((crtp.SUP_RESPONSE | p[0], (bits >> (p[0] - 1)) & 1)), now
                )
        elif ch == 1:
            self._supervisor_command(u, crtp.PORT_SUPERVISOR, p, now)

    def _supervisor_command(self, u, port, p, now):
        f, i = self.fleet, u.index
        cmd = p[0]
        if cmd == crtp.SUP_CMD_ARM:
            self._reply(u, port, 1, bytes((crtp.SUP_RESPONSE | cmd, 1, int(not f.locked[i]))), now)
        elif cmd == crtp.SUP_CMD_CRASH_RECOVERY:
            self._reply(u, port, 1, bytes((crtp.SUP_RESPONSE | cmd, int(not f.locked[i]), int(not f.locked[i]))), now)
        elif cmd == crtp.SUP_CMD_EMERGENCY_STOP:
            f.emergency_stop(i, now)
            u.last_setpoint = "emergency_stop"
        elif cmd == crtp.SUP_CMD_EMERGENCY_STOP_WATCHDOG:
            u.estop_deadline_s = now + ESTOP_WATCHDOG_S

    def _on_localization(self, u, ch, p, now):
        if ch == 1 and p[:1] in (b"\x03", b"\x04"):  # protocol < 12 emergency stop (watchdog)
            self._supervisor_command(u, crtp.PORT_LOCALIZATION, p, now)

    # --- periodic work --------------------------------------------------------------------------------

    def _tick(self, now: float) -> None:
        f = self.fleet
        dt = now - self._last_tick_s
        self._last_tick_s = now
        self._run_events(now)
        for u in self.uavs:
            fl = u.faults
            if fl["battery_drain_v_per_min"]:
                f.drain_battery(u.index, fl["battery_drain_v_per_min"] * dt / 60.0)
            if fl["drift_m_s"] and f.motors_on[u.index]:
                d = fl["drift_m_s"] * dt
                f.add_drift(u.index, (d * u.drift_dir[0], d * u.drift_dir[1], 0.0))
            if now > u.estop_deadline_s:
                f.emergency_stop(u.index, now)
                u.estop_deadline_s = math.inf
        f.step_to(now)
        due: list[tuple[_Uav, int, _Block]] = []
        for u in self.uavs:
            if not u.blocks:
                continue
            if now - u.last_rx_s > HOST_TIMEOUT_S:
                log.info("mock %s: no host traffic for %.1f s: log blocks reset", u.name, HOST_TIMEOUT_S)
                u.blocks.clear()
                continue
            for bid, b in u.blocks.items():
                if b.running and now >= b.next_s:
                    due.append((u, bid, b))
                    b.next_s += b.period_s
                    if b.next_s <= now:
                        b.next_s = now + b.period_s
        if not due:
            return
        values = self._log_values(now)
        ts = crtp.timestamp_24(int((now - self.t0_s) * 1000))
        for u, bid, b in due:
            row = values[u.index, b.cols].tolist()
            args = [int(v) if isint else v for v, isint in zip(row, b.is_int)]
            self._reply(u, crtp.PORT_LOG, crtp.CH_LOG_DATA, b.fmt.pack(bid, ts, *args), now)

    def _supervisor_bits(self, idx: np.ndarray) -> np.ndarray:
        f = self.fleet
        locked = f.locked[idx]
        bits = np.zeros(len(idx), int)
        bits |= (~locked).astype(int) << crtp.SB_CAN_BE_ARMED
        bits |= (~locked).astype(int) << crtp.SB_IS_ARMED  # auto-arming platform (CF 2.1)
        bits |= 1 << crtp.SB_AUTO_ARM
        powered = f.battery_v[idx] > self.sim_cfg.battery_empty_v
        bits |= (~locked & ~f.tumbled[idx] & ~f.motor_failed[idx] & powered).astype(int) << crtp.SB_CAN_FLY
        bits |= f.is_flying[idx].astype(int) << crtp.SB_IS_FLYING
        bits |= f.tumbled[idx].astype(int) << crtp.SB_IS_TUMBLED
        bits |= locked.astype(int) << crtp.SB_IS_LOCKED
        bits |= (f.tumbled[idx] & f.motor_failed[idx]).astype(int) << crtp.SB_IS_CRASHED
        bits |= (f.source[idx] == Source.HIGH_LEVEL).astype(int) << crtp.SB_HL_CONTROL_ACTIVE
        return bits

    def _log_values(self, now: float) -> np.ndarray:
        """Every log variable of every UAV, (N, len(LOG_VARS)), in TOC order, clipped to its type."""
        f = self.fleet
        n = f.n
        rng = f.rng
        pos, vel = f.estimate()
        acc = f.acc
        z_true = f.pos[:, 2]
        on = f.motors_on
        tilt_noise = rng.normal(0.0, 0.3, (n, 2))
        pitch = np.degrees(np.arctan2(acc[:, 0], 9.81 + acc[:, 2])) + tilt_noise[:, 0]
        roll = -np.degrees(np.arctan2(acc[:, 1], 9.81 + acc[:, 2])) + tilt_noise[:, 1]
        thrust = np.where(on, HOVER_THRUST_PWM * (9.81 + acc[:, 2]) / 9.81 + rng.normal(0, 300, n), 0.0)
        vbat = f.battery_v - np.where(on, BATTERY_SAG_V, 0.0) + rng.normal(0.0, VBAT_NOISE_V, n)
        low_v = np.array([u.param("pm.lowVoltage") for u in self.uavs])
        crit_v = np.array([u.param("pm.criticalLowVoltage") for u in self.uavs])
        pm_state = np.where(vbat < crit_v, 4, np.where(vbat < low_v, 3, 0))  # 4 shutdown, 3 low power, 0 battery
        level = np.clip((vbat - 3.0) / 1.2 * 100.0, 0, 100)
        ctrl = f.ctrl_target - f.est_origin + f.drift
        var = f.kalman_var_m2()  # large right after kalman.resetEstimation, settled within ~1 s
        rp = np.array([u.ctrl_rp_deg for u in self.uavs], float).reshape(n, 2)
        zrange = np.maximum(z_true + rng.normal(0.0, 0.002, n), 0.0) * 1000.0
        squal = np.where(z_true > 0.08, 110 + rng.normal(0, 8, n), rng.uniform(0, 20, n))
        hz = np.maximum(z_true, 0.1)
        flow = vel[:, :2] / hz[:, None] * 4.0 + rng.normal(0, 0.5, (n, 2))
        yaw = f.yaw_deg + rng.normal(0.0, 0.2, n)
        cols = [
            pos[:, 0],
            pos[:, 1],
            pos[:, 2],
            vel[:, 0],
            vel[:, 1],
            vel[:, 2],
            yaw,
            roll,
            pitch,
            pos[:, 0] * 1000,
            pos[:, 1] * 1000,
            pos[:, 2] * 1000,
            roll,
            pitch,
            yaw,
            thrust,
            vbat,
            pm_state,
            level,
            ctrl[:, 0],
            ctrl[:, 1],
            ctrl[:, 2],
            rp[:, 0],
            rp[:, 1],
            var[:, 0],
            var[:, 1],
            var[:, 2],
            zrange,
            squal,
            flow[:, 0],
            flow[:, 1],
            self._supervisor_bits(np.arange(n)),
        ]
        values = np.column_stack(cols).astype(float)
        for j, v in enumerate(LOG_VARS):
            lim = _INT_LIMITS.get(v.type_id)
            if lim is not None:  # an integer of a NaN estimate: 0 (firmware: undefined)
                values[:, j] = np.clip(np.round(np.nan_to_num(values[:, j], nan=0.0)), *lim)
        return values


def _coerce_fault(key: str, value):
    if key in BOOL_FAULTS:
        if not isinstance(value, (bool, np.bool_)):
            raise ConfigError(f"mock: fault {key}: {value!r} must be true or false")
        return bool(value)
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) or value < 0:
        raise ConfigError(f"mock: fault {key}: {value!r} must be a number >= 0")
    if key == "loss" and value > 1:
        raise ConfigError(f"mock: fault loss: {value!r} must be between 0 and 1")
    return float(value)


_HANDLERS = {
    crtp.PORT_LINK: CrtpServer._on_link,
    crtp.PORT_PLATFORM: CrtpServer._on_platform,
    crtp.PORT_MEM: CrtpServer._on_mem,
    crtp.PORT_LOG: CrtpServer._on_log,
    crtp.PORT_PARAM: CrtpServer._on_param,
    crtp.PORT_GENERIC: CrtpServer._on_generic,
    crtp.PORT_COMMANDER: CrtpServer._on_legacy_commander,
    crtp.PORT_HL: CrtpServer._on_hl,
    crtp.PORT_SUPERVISOR: CrtpServer._on_supervisor,
    crtp.PORT_LOCALIZATION: CrtpServer._on_localization,
}
