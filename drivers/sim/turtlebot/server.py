"""A simulated Turtlebot3 behind a rosbridge-v2-compatible websocket (default ws://127.0.0.1:9090).

One daemon thread runs an asyncio loop with the websocket server and a physics task that steps
`SimOdometry` on `time.monotonic()` and publishes `target.topic` (/odom) and `/sim/ground_truth`,
stamped on a "robot clock" (wall clock + `clock_offset_s` + injected jumps). It serves the subset
of the protocol a stock rosbridge client uses, drives the robot by /cmd_vel, by `target.profile`
(restart it with `start_profile`) or not at all, and injects faults from config or `set_fault`
(stall, disconnect, clock_jump, reorder, malformed). The protocol subset and the faults in detail:
docs/design.md ("Simulated hardware").
"""

from __future__ import annotations

import asyncio
import collections
import http
import json
import logging
import math
import threading
import time
from typing import Any

import numpy as np
import websockets
from websockets.asyncio.server import serve

from groundstation.core.errors import TargetError
from groundstation.core.profiles import resolve_profile
from groundstation.core.types import TargetState
from gs_drivers.rosbridge.ros_json import (
    MessageError,
    OdomSample,
    normalise_type,
    odom_to_ros,
    publish_op,
    status_op,
    twist_from_ros,
)
from gs_drivers.sim.turtlebot.model import Turtlebot3
from gs_drivers.sim.turtlebot.odometry import NetworkModel, SimOdometry, sensor_params

log = logging.getLogger(__name__)

ODOM_TYPE = "nav_msgs/Odometry"
TRUTH_TOPIC = "/sim/ground_truth"
FAULTS = ("stall", "disconnect", "clock_jump", "reorder", "malformed")
LEVELS = {"info": 0, "warning": 1, "error": 2, "none": 3}


class _Client:
    """Per-connection rosbridge state (rosbridge forgets it all when the socket closes)."""

    def __init__(self, ws):
        self.ws = ws
        self.subs: dict[Any, dict] = {}  # sub id -> {"topic", "throttle_s", "last_s"}
        self.advertised: set[str] = set()
        self.level = "error"

    def wants(self, topic: str, now_s: float) -> bool:
        hit = False
        for sub in self.subs.values():
            if sub["topic"] == topic and now_s - sub["last_s"] >= sub["throttle_s"]:
                sub["last_s"] = now_s
                hit = True
        return hit


class RosbridgeSimServer:
    """See the module docstring. Build it with `start_rosbridge_sim`."""

    def __init__(self, config, host: str | None = None, port: int | None = None, drive: str | None = None):
        tc, sc = config.target, config.target.sim_server
        self.host = host if host is not None else sc.host
        self.requested_port = port if port is not None else sc.port
        self.drive = drive if drive is not None else sc.drive
        if self.drive not in ("cmd_vel", "profile", "idle"):
            raise TargetError(f"drive: {self.drive!r} is not one of ['cmd_vel', 'profile', 'idle']")
        self.flavor = sc.flavor
        self.odom_topic = tc.topic
        self.cmd_vel_topic = tc.cmd_vel_topic
        self.cmd_vel_type = normalise_type(tc.cmd_vel_type)
        self.cmd_vel_timeout_s = sc.cmd_vel_timeout_s
        self.topics = {self.odom_topic: ODOM_TYPE, TRUTH_TOPIC: ODOM_TYPE, self.cmd_vel_topic: self.cmd_vel_type}
        self.params = sensor_params(sc.noise, sc.odom_rate_hz, sc.extra_latency_ms / 1000.0)
        rng = np.random.default_rng(config.sim.seed)
        t0 = time.monotonic()
        self.t0_s = t0
        robot = Turtlebot3(tc.start_pos_m, math.radians(tc.start_yaw_deg), resolve_profile(tc), loop=tc.loop, t0_s=t0)
        robot.profile_running = self.drive == "profile"
        self.sim = SimOdometry(robot, self.params, rng, t0)
        self.net = NetworkModel(self.params, rng)
        self.wall_minus_mono_s = time.time() - t0
        self.clock_offset_s = sc.clock_offset_s
        self._events = sorted(sc.events, key=lambda e: e.t_s)
        self.drive_started_s: float | None = t0 if self.drive == "profile" else None
        self._lock = threading.Lock()  # guards sim, robot, _pending
        self._pending: list[OdomSample] = []
        self._outbox: collections.deque = collections.deque()  # (t_deliver_s, topic, frame)
        self._clients: set[_Client] = set()
        self._stall_until_s = -math.inf
        self._refuse_until_s = -math.inf
        self._jump_s = 0.0
        self._reorder_left = 0
        self._held: OdomSample | None = None
        self._seq = 0
        self._last_cmd_s: float | None = None
        self.counts: collections.Counter = collections.Counter()
        self.last_cmd: tuple[float, float] | None = None
        self._thread: threading.Thread | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._started = threading.Event()
        self._stop_event: asyncio.Event | None = None
        self._error: BaseException | None = None
        self.port: int | None = None

    # --- lifecycle -----------------------------------------------------------------------------

    @property
    def url(self) -> str:
        return f"ws://{self.host}:{self.port}"

    def start(self, timeout_s: float = 5.0) -> RosbridgeSimServer:
        self._thread = threading.Thread(target=self._run, name="tb3-rosbridge-sim", daemon=True)
        self._thread.start()
        if not self._started.wait(timeout_s) or self._error is not None:
            raise TargetError(
                f"simulated rosbridge server on {self.host}:{self.requested_port} did not start: {self._error}"
            )
        log.info(
            "simulated Turtlebot3 rosbridge server at %s (drive %s, noise %s)",
            self.url,
            self.drive,
            "ideal" if self.params.exact else "tb3",
        )
        return self

    def stop(self, timeout_s: float = 3.0) -> None:
        loop = self._loop
        if loop is not None and not loop.is_closed() and self._stop_event is not None:
            loop.call_soon_threadsafe(self._stop_event.set)
        if self._thread is not None:
            self._thread.join(timeout_s)
            self._thread = None

    def __enter__(self) -> RosbridgeSimServer:
        return self

    def __exit__(self, *exc) -> None:
        self.stop()

    # --- runtime API ---------------------------------------------------------------------------

    def true_state(self, t_s: float | None = None) -> TargetState:
        """Ground truth (world frame) at monotonic time t_s (default: now)."""
        now = time.monotonic()
        t_s = now if t_s is None else t_s
        with self._lock:
            self._advance_locked(min(t_s, now))
            return self.sim.true_state(t_s)

    def start_profile(self, t_s: float | None = None) -> None:
        """(Re)start the scripted profile at monotonic time t_s (default: now)."""
        t_s = time.monotonic() if t_s is None else t_s
        with self._lock:
            self._advance_locked(min(t_s, time.monotonic()))
            self.sim.robot.start_profile(t_s)
            if self.drive_started_s is None:
                self.drive_started_s = t_s

    def set_fault(self, fault: str, value: float = 1.0) -> None:
        """Inject a fault now (thread-safe): stall/disconnect s, clock_jump s, reorder/malformed count."""
        if fault not in FAULTS:
            raise TargetError(f"fault {fault!r} is not one of {list(FAULTS)}")
        if self._loop is None:
            raise TargetError("the simulated rosbridge server is not running")
        fut = asyncio.run_coroutine_threadsafe(self._apply_fault(fault, float(value)), self._loop)
        fut.result(2.0)

    def stats(self) -> dict:
        return {"clients": len(self._clients), **self.counts}

    # --- loop ----------------------------------------------------------------------------------

    def _run(self) -> None:
        loop = asyncio.new_event_loop()
        self._loop = loop
        try:
            loop.run_until_complete(self._main())
        except OSError as exc:
            self._error = exc
            self._started.set()
        finally:
            loop.close()

    async def _main(self) -> None:
        self._stop_event = asyncio.Event()
        async with serve(
            self._handle,
            self.host,
            self.requested_port,
            process_request=self._process_request,
            compression=None,
            ping_interval=None,
            close_timeout=1,
        ) as server:
            self.port = server.sockets[0].getsockname()[1]
            self._started.set()
            physics = asyncio.get_running_loop().create_task(self._physics())
            await self._stop_event.wait()
            physics.cancel()
            for c in list(self._clients):
                await c.ws.close(1001, "server stopping")

    def _process_request(self, connection, request):
        if time.monotonic() < self._refuse_until_s:
            return connection.respond(http.HTTPStatus.SERVICE_UNAVAILABLE, "simulated outage\n")
        return None

    def _advance_locked(self, t_s: float) -> None:
        if t_s > self.sim.t_s:
            self._pending.extend(self.sim.advance_to(t_s))

    async def _physics(self) -> None:
        while True:
            now = time.monotonic()
            with self._lock:
                self._advance_locked(now)
                samples, self._pending = self._pending, []
                if (
                    self.cmd_vel_timeout_s > 0
                    and self._last_cmd_s is not None
                    and now - self._last_cmd_s > self.cmd_vel_timeout_s
                ):
                    self.sim.robot.command(0.0, 0.0)
                    self._last_cmd_s = None
                for s in samples:
                    self._emit(s)
                next_read = self.sim.next_read_s
            await self._run_events(now)
            await self._deliver(time.monotonic())
            wake = min(next_read, self._outbox[0][0] if self._outbox else math.inf, now + 0.02)
            await asyncio.sleep(max(0.0, wake - time.monotonic()))

    async def _run_events(self, now: float) -> None:
        while self._events and self.drive_started_s is not None and now >= self.drive_started_s + self._events[0].t_s:
            ev = self._events.pop(0)
            log.info("simulated rosbridge: scheduled fault %s (%g) at t=%.2f s", ev.fault, ev.value, ev.t_s)
            await self._apply_fault(ev.fault, ev.value)

    async def _apply_fault(self, fault: str, value: float) -> None:
        now = time.monotonic()
        self.counts[f"fault_{fault}"] += 1
        if fault == "stall":
            self._stall_until_s = now + value
        elif fault == "clock_jump":
            self._jump_s += value
        elif fault == "reorder":
            self._reorder_left += int(value)
        elif fault == "malformed":
            for k in range(int(value)):
                frame = _malformed_frame(k, self.odom_topic)
                for c in list(self._clients):
                    await _send(c, frame)
        elif fault == "disconnect":
            self._refuse_until_s = now + value
            for c in list(self._clients):
                await c.ws.close(1011, "simulated disconnect")

    def _emit(self, s: OdomSample) -> None:
        """One odometry read: apply stall / reorder, stamp it on the robot clock, queue it (locked)."""
        if s.stamp_s < self._stall_until_s:
            self.counts["odom_lost"] += 1
            return
        batch = [s]
        if self._reorder_left > 0:
            if self._held is None:
                self._held = s
                return
            batch = [s, self._held]
            self._held = None
            self._reorder_left -= 1
        for item in batch:
            self._seq += 1
            stamp = item.stamp_s + self.wall_minus_mono_s + self.clock_offset_s + self._jump_s
            out = OdomSample(stamp, item.x_m, item.y_m, item.yaw_rad, item.vx_m_s, item.vy_m_s, item.omega_rad_s)
            t_deliver = self.net.deliver_at(item.stamp_s)
            frame = json.dumps(publish_op(self.odom_topic, odom_to_ros(out, self.flavor, self._seq)))
            self._outbox.append((t_deliver, self.odom_topic, frame))
            x, y, yaw, v, w, _ = self.sim.true_unicycle(item.stamp_s)
            truth = OdomSample(stamp, x, y, yaw, v, 0.0, w, frame_id="world")
            self._outbox.append(
                (
                    t_deliver,
                    TRUTH_TOPIC,
                    json.dumps(publish_op(TRUTH_TOPIC, odom_to_ros(truth, self.flavor, self._seq))),
                )
            )

    async def _deliver(self, now: float) -> None:
        while self._outbox and self._outbox[0][0] <= now:
            _, topic, frame = self._outbox.popleft()
            targets = [c for c in self._clients if c.wants(topic, now)]
            if not targets:
                continue
            if topic == self.odom_topic:
                self.counts["odom_published"] += 1
            for c in targets:
                await _send(c, frame)

    # --- one connection ------------------------------------------------------------------------

    async def _handle(self, ws) -> None:
        client = _Client(ws)
        self._clients.add(client)
        self.counts["connections"] += 1
        try:
            async for frame in ws:
                await self._on_frame(client, frame)
        except websockets.exceptions.ConnectionClosed:
            pass
        finally:
            self._clients.discard(client)

    async def _status(self, c: _Client, level: str, text: str, op_id=None) -> None:
        self.counts[f"status_{level}"] += 1
        if LEVELS[level] >= LEVELS[c.level]:
            await _send(c, json.dumps(status_op(level, text, op_id)))

    async def _on_frame(self, c: _Client, frame) -> None:
        if isinstance(frame, bytes):
            await self._status(c, "error", "binary frames (BSON/CBOR) are not supported by this server")
            return
        try:
            op = json.loads(frame)
        except ValueError as exc:
            await self._status(c, "error", f"unable to parse JSON: {exc}")
            return
        if not isinstance(op, dict) or not isinstance(op.get("op"), str):
            await self._status(c, "error", "a message must be a JSON object with a string 'op'")
            return
        handler = getattr(self, f"_op_{op['op']}", None)
        if handler is None:
            await self._status(c, "error", f"unknown operation {op['op']!r}", op.get("id"))
            return
        await handler(c, op)

    async def _op_subscribe(self, c: _Client, op: dict) -> None:
        topic, oid = op.get("topic"), op.get("id")
        if not isinstance(topic, str):
            await self._status(c, "error", "subscribe: 'topic' must be a string", oid)
            return
        for key in ("throttle_rate", "queue_length", "fragment_size"):
            v = op.get(key)
            if v is not None and (isinstance(v, bool) or not isinstance(v, int)):
                await self._status(c, "error", f"subscribe: expected an int for {key!r}, got {v!r}", oid)
                return
        if op.get("compression", "none") not in ("none", None):
            await self._status(
                c, "error", f"subscribe: compression {op.get('compression')!r} is not supported by the simulator", oid
            )
            return
        known = self.topics.get(topic)
        typ = op.get("type")
        if typ is not None and (not isinstance(typ, str) or (known and normalise_type(typ) != known)):
            await self._status(c, "error", f"subscribe: {topic} has type {known}, not {typ!r}", oid)
            return
        if known is None and typ is None:
            await self._status(c, "error", f"subscribe: cannot infer the type of {topic}: it does not exist", oid)
            return
        c.subs[oid if oid is not None else f"_{topic}_{len(c.subs)}"] = {
            "topic": topic,
            "throttle_s": (op.get("throttle_rate") or 0) / 1000.0,
            "last_s": -math.inf,
        }
        await self._status(c, "info", f"subscribed to {topic}", oid)

    async def _op_unsubscribe(self, c: _Client, op: dict) -> None:
        oid, topic = op.get("id"), op.get("topic")
        if oid is not None and oid in c.subs:
            del c.subs[oid]
        else:
            for k in [k for k, s in c.subs.items() if s["topic"] == topic]:
                del c.subs[k]

    async def _op_advertise(self, c: _Client, op: dict) -> None:
        topic, typ, oid = op.get("topic"), op.get("type"), op.get("id")
        if not isinstance(topic, str) or not isinstance(typ, str):
            await self._status(c, "error", "advertise: 'topic' and 'type' must be strings", oid)
            return
        known = self.topics.get(topic)
        if known is not None and normalise_type(typ) != known:
            await self._status(c, "error", f"advertise: {topic} already exists with type {known}, not {typ}", oid)
            return
        c.advertised.add(topic)
        await self._status(c, "info", f"advertised {topic}", oid)

    async def _op_unadvertise(self, c: _Client, op: dict) -> None:
        topic = op.get("topic")
        if topic not in c.advertised:
            await self._status(c, "warning", f"unadvertise: {topic!r} is not advertised by this client", op.get("id"))
            return
        c.advertised.discard(topic)

    async def _op_publish(self, c: _Client, op: dict) -> None:
        topic, oid = op.get("topic"), op.get("id")
        if topic != self.cmd_vel_topic:
            if topic not in self.topics:
                await self._status(c, "error", f"publish: {topic!r} does not exist and was not advertised", oid)
            return
        try:
            v, w = twist_from_ros(op.get("msg"), self.cmd_vel_type)
        except MessageError as exc:
            await self._status(
                c, "error", f"publish: {topic} message does not conform to {self.cmd_vel_type}: {exc}", oid
            )
            return
        self.counts["cmd_vel"] += 1
        self.last_cmd = (v, w)
        now = time.monotonic()
        with self._lock:
            self._advance_locked(now)  # the command acts from now on, not retroactively
            if self.drive_started_s is None:
                self.drive_started_s = now
            if self.drive != "idle":
                self.sim.robot.command(int(v * 100) / 100.0, int(w * 100) / 100.0)  # turtlebot3_node: int32(v*100)
                self._last_cmd_s = now

    async def _op_set_level(self, c: _Client, op: dict) -> None:
        if op.get("level") in LEVELS:
            c.level = op["level"]

    async def _op_call_service(self, c: _Client, op: dict) -> None:
        service = op.get("service")
        resp = {"op": "service_response", "service": service, "result": False}
        if op.get("id") is not None:
            resp["id"] = op["id"]
        if service == "/rosapi/topics":
            resp.update(result=True, values={"topics": list(self.topics), "types": list(self.topics.values())})
        await _send(c, json.dumps(resp))


async def _send(c: _Client, frame) -> None:
    try:
        await c.ws.send(frame)
    except websockets.exceptions.ConnectionClosed:
        pass


def _malformed_frame(k: int, topic: str):
    """The k-th of a cycle of bad frames a client must survive."""
    good = odom_to_ros(OdomSample(time.time(), 0.0, 0.0, 0.0, 0.0, 0.0, 0.0))
    kinds = [
        lambda: "{this is not json",
        lambda: "[1, 2, 3]",
        lambda: json.dumps(
            publish_op(
                topic,
                {
                    **good,
                    "pose": {
                        "pose": {
                            "position": {"x": None, "y": 0.0, "z": 0.0},
                            "orientation": good["pose"]["pose"]["orientation"],
                        }
                    },
                },
            )
        ),
        lambda: json.dumps(
            publish_op(topic, {**good, "twist": {"twist": {"linear": {"x": "fast"}, "angular": {"z": 0.0}}}})
        ),
        lambda: json.dumps({"op": "frobnicate", "topic": topic}),
        lambda: b"\x00\x01\x02",
        lambda: json.dumps(publish_op(topic, {"header": good["header"]})),
    ]
    return kinds[k % len(kinds)]()


MALFORMED_REASONS = ("bad_json", "bad_json", "not_finite", "bad_msg", "unknown_op", "binary", "bad_msg")


def start_rosbridge_sim(
    config, host: str | None = None, port: int | None = None, drive: str | None = None
) -> RosbridgeSimServer:
    """Start the simulated TB3 rosbridge server (config: `target.sim_server`); returns it running.

    `drive`: "cmd_vel" (stand still until /cmd_vel), "profile" (play target.profile now),
    "idle"; default `target.sim_server.drive`. Use `port=0` for an ephemeral port; `.url` has it.
    """
    return RosbridgeSimServer(config, host, port, drive).start()
