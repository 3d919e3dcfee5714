"""The rosbridge v2 client and the `ws://` target source built on it.

`RosbridgeClient`: a thin client on `websockets` (not roslibpy, which brings Twisted and a
process-wide reactor) on its own asyncio daemon thread. It reconnects with a 0.25 → 2 s backoff and
re-sends its subscription and advertisement each time (rosbridge keeps no per-client state), stamps
every frame with the station clock on arrival, and counts and drops bad frames by reason without
ending the connection. `RosbridgeTarget`, the `TargetSource`: odometry → world frame →
`TargetEstimator` (locked: fed on the client thread, read on the tick thread); with
`target.drive: cmd_vel` it streams the scripted (v, ω) profile on /cmd_vel and sends a zero command
on close.
"""

from __future__ import annotations

import asyncio
import collections
import json
import logging
import math
import threading
import time
from collections.abc import Callable
from typing import Any

import websockets
from websockets.asyncio.client import connect

from groundstation.core.errors import TargetError
from groundstation.core.profiles import command_at, resolve_profile
from groundstation.core.target_estimator import ACCEPTED, EstimatorParams, TargetEstimator
from groundstation.core.types import TargetState
from gs_drivers.rosbridge.ros_json import (
    MessageError,
    advertise_op,
    odom_sample_from_ros,
    publish_op,
    sample_world_from_odom,
    subscribe_op,
    twist_to_ros,
    unadvertise_op,
)

log = logging.getLogger(__name__)

BACKOFF_FIRST_S = 0.25
BACKOFF_MAX_S = 2.0
FRAGMENT_TIMEOUT_S = 5.0
WARN_EVERY_S = 5.0


class _RateLimitedWarning:
    """At most one warning per key every `every_s`, saying how many were suppressed."""

    def __init__(self, every_s: float = WARN_EVERY_S):
        self.every_s = every_s
        self._last: dict[str, float] = {}
        self._suppressed: collections.Counter = collections.Counter()

    def __call__(self, key: str, text: str, *args) -> None:
        now = time.monotonic()
        if now - self._last.get(key, -math.inf) >= self.every_s:
            extra = self._suppressed.pop(key, 0)
            log.warning(
                text + (" (%d more since the last warning)" if extra else ""), *args, *((extra,) if extra else ())
            )
            self._last[key] = now
        else:
            self._suppressed[key] += 1


class RosbridgeClient:
    """One subscription (with a message handler) and optionally one advertised topic.

    `on_message(msg, t_recv_s)` runs on the client thread for every `publish` on `topic`; it may
    raise `MessageError(reason)` to have the message counted as dropped.
    """

    def __init__(
        self,
        url: str,
        topic: str,
        msg_type: str,
        on_message: Callable[[Any, float], None],
        now: Callable[[], float],
        advertise: tuple[str, str] | None = None,
        open_timeout_s: float = 2.0,
        name: str = "rosbridge",
    ):
        self.url = url
        self.topic = topic
        self.msg_type = msg_type
        self.on_message = on_message
        self.now = now
        self.advertise = advertise
        self.open_timeout_s = open_timeout_s
        self.name = name
        self._lock = threading.Lock()
        self._counts: collections.Counter = collections.Counter()
        self._drops: collections.Counter = collections.Counter()
        self._status: collections.Counter = collections.Counter()
        self._warn = _RateLimitedWarning()
        self._connected = threading.Event()
        self._ever_connected = threading.Event()
        self._thread: threading.Thread | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._loop_ready = threading.Event()
        self._stop: asyncio.Event | None = None
        self._ws = None
        self._fragments: dict[Any, dict] = {}
        self._sub_id = f"gs_{topic.strip('/').replace('/', '_')}_sub"
        self._adv_id = f"gs_{advertise[0].strip('/').replace('/', '_')}_adv" if advertise else None
        self.last_error: str = ""

    # --- thread-side API -----------------------------------------------------------------------

    def start(self) -> None:
        if self._thread is not None:
            return
        self._thread = threading.Thread(target=self._run, name=f"{self.name}-client", daemon=True)
        self._thread.start()
        self._loop_ready.wait(5.0)

    def wait_connected(self, timeout_s: float) -> bool:
        return self._ever_connected.wait(timeout_s)

    @property
    def connected(self) -> bool:
        return self._connected.is_set()

    def call(self, coro_fn: Callable, *args, timeout_s: float | None = None):
        """Run `coro_fn(*args)` on the client loop; wait for it if timeout_s is given."""
        if self._loop is None or self._loop.is_closed():
            return None
        fut = asyncio.run_coroutine_threadsafe(coro_fn(*args), self._loop)
        if timeout_s is None:
            return fut
        try:
            return fut.result(timeout_s)
        except TimeoutError:
            fut.cancel()
            return None

    def publish(self, topic: str, msg: dict) -> None:
        """Thread-safe, non-blocking publish (dropped and counted while disconnected)."""
        self.call(self.send, publish_op(topic, msg))

    def close(self, timeout_s: float = 3.0, before: Callable | None = None) -> None:
        """Stop the loop; `before` (a coroutine function) runs first while still connected."""
        if self._thread is None:
            return
        if self._loop is not None and not self._loop.is_closed():
            self.call(self._shutdown, before, timeout_s=timeout_s)
        self._thread.join(timeout_s)
        if self._thread.is_alive():
            log.warning("%s: client thread did not stop within %.1f s", self.name, timeout_s)
        self._thread = None

    def health(self) -> dict:
        with self._lock:
            return {
                "connected": self.connected,
                "connects": self._counts["connects"],
                "reconnects": max(self._counts["connects"] - 1, 0),
                "messages": self._counts["messages"],
                "frames": self._counts["frames"],
                "sent": self._counts["sent"],
                "send_dropped": self._counts["send_dropped"],
                "drops": dict(self._drops),
                "status": dict(self._status),
            }

    def count_drop(self, reason: str, detail: str) -> None:
        with self._lock:
            self._drops[reason] += 1
        self._warn(reason, "%s: dropped a message (%s): %s", self.name, reason, detail)

    # --- loop side -----------------------------------------------------------------------------

    def _run(self) -> None:
        loop = asyncio.new_event_loop()
        self._loop = loop
        try:
            loop.run_until_complete(self._main())
        finally:
            loop.close()

    async def _main(self) -> None:
        self._stop = asyncio.Event()
        self._loop_ready.set()
        backoff = BACKOFF_FIRST_S
        while not self._stop.is_set():
            try:
                async with connect(
                    self.url,
                    open_timeout=self.open_timeout_s,
                    ping_interval=5,
                    ping_timeout=5,
                    compression=None,
                    max_size=2**24,
                    close_timeout=1,
                ) as ws:
                    self._ws = ws
                    with self._lock:
                        self._counts["connects"] += 1
                    await self._on_connect(ws)
                    backoff = BACKOFF_FIRST_S
                    self._connected.set()
                    self._ever_connected.set()
                    log.info("%s: connected to %s", self.name, self.url)
                    async for frame in ws:
                        self._on_frame(frame, self.now())
            except (OSError, TimeoutError, websockets.exceptions.WebSocketException) as exc:
                self.last_error = f"{type(exc).__name__}: {exc}"
                if not self._stop.is_set():
                    self._warn("connection", "%s: %s: %s", self.name, self.url, self.last_error)
            finally:
                was = self._connected.is_set()
                self._connected.clear()
                self._ws = None
                if was and not self._stop.is_set():
                    log.warning("%s: connection to %s lost; reconnecting", self.name, self.url)
            if self._stop.is_set():
                break
            try:
                await asyncio.wait_for(self._stop.wait(), backoff)
            except TimeoutError:
                pass
            backoff = min(2 * backoff, BACKOFF_MAX_S)

    async def _on_connect(self, ws) -> None:
        await ws.send(json.dumps(subscribe_op(self.topic, self.msg_type, self._sub_id)))
        if self.advertise:
            await ws.send(json.dumps(advertise_op(self.advertise[0], self.advertise[1], self._adv_id)))

    async def send(self, op: dict) -> bool:
        ws = self._ws
        if ws is None or not self._connected.is_set():
            with self._lock:
                self._counts["send_dropped"] += 1
            return False
        try:
            await ws.send(json.dumps(op))
        except websockets.exceptions.ConnectionClosed:
            with self._lock:
                self._counts["send_dropped"] += 1
            return False
        with self._lock:
            self._counts["sent"] += 1
        return True

    async def _shutdown(self, before: Callable | None) -> None:
        if before is not None:
            await before()
        if self.advertise and self._ws is not None:
            await self.send(unadvertise_op(self.advertise[0], self._adv_id))
        self._stop.set()
        ws = self._ws
        if ws is not None:
            # Not awaited here: the receive loop ends with the close and `_main` returns.
            self._closing = asyncio.get_running_loop().create_task(ws.close())

    def _on_frame(self, frame, t_recv_s: float) -> None:
        with self._lock:
            self._counts["frames"] += 1
        if isinstance(frame, (bytes, bytearray)):
            self.count_drop("binary", f"{len(frame)}-byte binary frame (CBOR/BSON is not supported)")
            return
        try:
            obj = json.loads(frame)
        except (ValueError, RecursionError) as exc:  # RecursionError: nesting too deep for the parser
            self.count_drop("bad_json", f"{type(exc).__name__}: {str(exc)[:80]}: {frame[:80]!r}")
            return
        if not isinstance(obj, dict):
            self.count_drop("bad_json", f"a JSON {type(obj).__name__}, not an object: {frame[:80]!r}")
            return
        op = obj.get("op")
        if op == "publish":
            if obj.get("topic") != self.topic:
                self.count_drop("other_topic", f"publish on {obj.get('topic')!r}")
                return
            with self._lock:
                self._counts["messages"] += 1
            try:
                self.on_message(obj.get("msg"), t_recv_s)
            except MessageError as exc:
                self.count_drop(exc.reason, str(exc))
        elif op == "status":
            level = obj.get("level") if isinstance(obj.get("level"), str) else "unknown"
            with self._lock:
                self._status[level] += 1
            self._warn(
                f"status_{level}", "%s: rosbridge %s (id %s): %s", self.name, level, obj.get("id"), obj.get("msg")
            )
        elif op == "fragment":
            self._on_fragment(obj, t_recv_s)
        else:
            self.count_drop("unknown_op", f"op {op!r}")

    def _on_fragment(self, obj: dict, t_recv_s: float) -> None:
        fid, data, num, total = obj.get("id"), obj.get("data"), obj.get("num"), obj.get("total")
        if (
            not isinstance(data, str)
            or isinstance(num, bool)
            or isinstance(total, bool)
            or not isinstance(num, int)
            or not isinstance(total, int)
            or not 0 <= num < total
            or not isinstance(fid, (str, int))
        ):
            self.count_drop("bad_fragment", f"fragment {str(obj)[:80]}")
            return
        now = time.monotonic()
        for k in [k for k, v in self._fragments.items() if now - v["t"] > FRAGMENT_TIMEOUT_S]:
            del self._fragments[k]
            self.count_drop("bad_fragment", f"fragment set {k!r} incomplete after {FRAGMENT_TIMEOUT_S} s")
        entry = self._fragments.setdefault(fid, {"t": now, "total": total, "parts": {}})
        entry["parts"][num] = data
        if len(entry["parts"]) == entry["total"]:
            del self._fragments[fid]
            self._on_frame("".join(entry["parts"][i] for i in range(entry["total"])), t_recv_s)


class RosbridgeTarget:
    """`TargetSource` over rosbridge (`ws://`, `wss://`); see the module docstring."""

    def __init__(self, url: str, target_cfg, clock):
        self.url = url
        self.cfg = target_cfg
        self.clock = clock
        origin = target_cfg.odom_origin_in_world or (*target_cfg.start_pos_m, target_cfg.start_yaw_deg)
        self.world_from_odom = (float(origin[0]), float(origin[1]), math.radians(origin[2]))
        self.estimator = TargetEstimator(EstimatorParams.from_config(target_cfg))
        self.profile = resolve_profile(target_cfg)
        self._lock = threading.Lock()
        self._ready = threading.Event()
        self._drive_task: asyncio.Task | None = None
        self._drive_cmd = (0.0, 0.0)
        self._driving = target_cfg.drive == "cmd_vel"
        adv = (target_cfg.cmd_vel_topic, target_cfg.cmd_vel_type) if self._driving else None
        self.client = RosbridgeClient(
            url,
            target_cfg.topic,
            target_cfg.odom_type,
            self._on_odom,
            clock.now,
            advertise=adv,
            open_timeout_s=min(2.0, target_cfg.connect_timeout_s),
            name="target",
        )

    # --- TargetSource --------------------------------------------------------------------------

    def open(self, timeout_s: float | None = None) -> RosbridgeTarget:
        """Connect (and subscribe); raise TargetError if the bridge does not answer in time."""
        timeout_s = self.cfg.connect_timeout_s if timeout_s is None else timeout_s
        self.client.start()
        if not self.client.wait_connected(timeout_s):
            why = self.client.last_error or "no answer"
            self.client.close()
            raise TargetError(f"target.source: {self.url!r}: no rosbridge connection within {timeout_s} s ({why})")
        return self

    def wait_ready(self, timeout_s: float) -> bool:
        """True once the first odometry sample has been accepted."""
        return self._ready.wait(timeout_s)

    def start(self, t_s: float) -> None:
        """Begin the robot's scripted profile at station time t_s (target.drive: cmd_vel)."""
        if self._driving:
            self.client.call(self._start_drive, t_s, timeout_s=2.0)

    def state(self, t_s: float) -> TargetState:
        with self._lock:
            return self.estimator.state(t_s)

    def command(self, v_m_s: float, omega_rad_s: float) -> None:
        """Hold one (v, ω) command on /cmd_vel instead of the profile (re-sent at cmd_vel_rate_hz)."""
        if not self._driving:
            raise TargetError("target.drive is 'none': this source does not publish /cmd_vel")
        self.client.call(self._hold_command, float(v_m_s), float(omega_rad_s), timeout_s=2.0)

    def health(self) -> dict:
        h = self.client.health()
        with self._lock:
            counts = dict(self.estimator.counts)
            age = self.estimator.state(self.clock.now()).age_s
        h["accepted"] = sum(n for k, n in counts.items() if k in ACCEPTED)
        for k, n in counts.items():
            if k not in ACCEPTED:
                h["drops"][k] = h["drops"].get(k, 0) + n
        h["resets"] = {k: counts.get(k, 0) for k in ("gap_reset", "clock_jump")}
        h["age_s"] = age
        return h

    def close(self) -> None:
        self.client.close(before=self._stop_drive if self._driving else None)

    # --- client thread -------------------------------------------------------------------------

    def _on_odom(self, msg, t_recv_s: float) -> None:
        odom = odom_sample_from_ros(msg)
        sample = sample_world_from_odom(odom, self.world_from_odom, self.cfg.twist_frame)
        with self._lock:
            outcome = self.estimator.update(sample, t_recv_s)
        if outcome in ACCEPTED:
            self._ready.set()
            if outcome != "ok":
                log.info("target: estimator %s at stamp %.3f", outcome, odom.stamp_s)

    async def _publish_cmd(self, v: float, w: float) -> None:
        msg = twist_to_ros(v, w, self.cfg.cmd_vel_type, stamp_s=time.time())  # header stamp: wall clock
        await self.client.send(publish_op(self.cfg.cmd_vel_topic, msg))

    async def _drive_loop(self, cmd: Callable[[float], tuple[float, float]]) -> None:
        period = 1.0 / self.cfg.cmd_vel_rate_hz
        while True:
            v, w = cmd(self.clock.now())
            await self._publish_cmd(v, w)
            await asyncio.sleep(period)

    def _replace_drive(self, cmd: Callable[[float], tuple[float, float]]) -> None:
        if self._drive_task is not None:
            self._drive_task.cancel()
        self._drive_task = asyncio.get_running_loop().create_task(self._drive_loop(cmd))

    async def _start_drive(self, t0_s: float) -> None:
        profile, loop = self.profile, self.cfg.loop
        self._replace_drive(lambda t: command_at(profile, t - t0_s, loop))

    async def _hold_command(self, v: float, w: float) -> None:
        self._replace_drive(lambda t: (v, w))

    async def _stop_drive(self) -> None:
        if self._drive_task is not None:
            self._drive_task.cancel()
            self._drive_task = None
        await self._publish_cmd(0.0, 0.0)


def open_rosbridge_target(uri: str, ctx) -> RosbridgeTarget:
    """Connect to the rosbridge at `uri` for the run in `ctx` (its config and clock)."""
    return RosbridgeTarget(uri, ctx.config.target, ctx.clock).open()
