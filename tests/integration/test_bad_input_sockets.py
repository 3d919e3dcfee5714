"""Bad input over real sockets (issue 8 §3): random and truncated CRTP packets to the simulated
Crazyflie, random / wrongly typed / NaN / huge rosbridge frames to the odometry client, and
unreachable URIs. Each ends in a counted drop or one clear error line; the server or client keeps
working. Everything on 127.0.0.1, ephemeral ports, every wait with a deadline."""

from __future__ import annotations

import asyncio
import contextlib
import io
import json
import random
import socket
import threading
import time

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from groundstation.apps.cli import main
from groundstation.config import load_config
from groundstation.core.clock import RealClock
from gs_drivers.rosbridge.client import RosbridgeTarget
from gs_drivers.rosbridge.ros_json import OdomSample, odom_to_ros
from gs_drivers.sim.crazyflie import crtp
from gs_drivers.sim.crazyflie.mock import start_mock
from tests.integration._mock_helpers import mock_config, open_raw_cf, wait_until

pytestmark = pytest.mark.integration
CLOCK = RealClock()


# --- CRTP to the simulated Crazyflie ---------------------------------------------------------------


@pytest.fixture(scope="module")
def cf_mock():
    mock = start_mock(mock_config(1), base_port=0)
    port = int(mock.uris["cf1"].rsplit(":", 1)[1])
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.connect(("127.0.0.1", port))
    sock.settimeout(2.0)
    yield mock, sock
    sock.close()
    mock.stop()


def _echo(sock) -> bool:
    """An echo round trip (drains whatever else the server sent meanwhile)."""
    sock.send(crtp.packet(crtp.PORT_LINK, crtp.CH_LINK_ECHO, b"ping"))
    deadline = time.monotonic() + 2.0
    while time.monotonic() < deadline:
        try:
            data = sock.recv(64)
        except TimeoutError:
            return False
        if data[1:] == b"ping":
            return True
    return False


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(
    packet=st.one_of(
        st.binary(max_size=64),
        st.tuples(st.integers(0, 255), st.binary(max_size=3)).map(lambda t: bytes([t[0]]) + t[1]),
    )
)
def test_random_and_truncated_crtp_packets_never_stop_the_simulated_crazyflie(cf_mock, packet):
    mock, sock = cf_mock
    sock.send(packet)
    assert _echo(sock), packet  # it still answers, after every packet
    assert mock.server._thread.is_alive()


def test_after_a_flood_of_garbage_the_simulated_crazyflie_counts_it_and_still_serves_real_cflib(cf_mock):
    mock, sock = cf_mock
    rng = random.Random(8)
    before = mock.stats("cf1")["rejected"]
    for k in range(2000):  # every header byte, payloads cut at every length up to a full packet
        sock.send(bytes([k % 256]) + bytes(rng.randrange(256) for _ in range(rng.choice([0, 1, 2, 5, 13, 30, 31]))))
        if k % 200 == 0:
            time.sleep(0.005)
    assert _echo(sock)
    assert mock.server._thread.is_alive()
    assert mock.stats("cf1")["rejected"] > before  # counted, not silently swallowed
    cf = open_raw_cf(mock.uris["cf1"])
    try:
        assert float(cf.param.get_value("kalman.resetEstimation")) == 0.0
        # Wrong-size packets trip the firmware's asserts: the UAV rebooted, its read-only params back at boot.
        assert float(cf.param.get_value("deck.bcFlow2")) == 1.0
    finally:
        cf.close_link()


# --- rosbridge frames to the odometry client ------------------------------------------------------


class FakeBridge:
    """A rosbridge-like websocket server on 127.0.0.1 that answers a subscribe with `frames` (text or
    bytes), then valid /odom messages at 20 Hz."""

    def __init__(self, frames):
        self.frames = list(frames)
        self.loop = asyncio.new_event_loop()
        self.port = None
        self._ready = threading.Event()
        self._stop = None
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()
        assert self._ready.wait(5)
        self.url = f"ws://127.0.0.1:{self.port}"

    def _run(self):
        asyncio.set_event_loop(self.loop)
        self.loop.run_until_complete(self._main())

    async def _main(self):
        from websockets.asyncio.server import serve

        self._stop = asyncio.Event()
        async with serve(self._handle, "127.0.0.1", 0, max_size=None, compression=None) as server:
            self.port = server.sockets[0].getsockname()[1]
            self._ready.set()
            await self._stop.wait()

    async def _handle(self, ws):
        async for raw in ws:
            op = json.loads(raw)
            if op.get("op") != "subscribe":
                continue
            for f in self.frames:
                await ws.send(f)
            self.frames = []  # a reconnect gets only good data
            k = 0
            while True:
                t = time.time()
                msg = odom_to_ros(OdomSample(t, 0.01 * k, 0.0, 0.0, 0.2, 0.0, 0.0))
                await ws.send(json.dumps({"op": "publish", "topic": "/odom", "msg": msg}))
                k += 1
                await asyncio.sleep(0.05)

    def stop(self):
        self.loop.call_soon_threadsafe(self._stop.set)
        self.thread.join(5)


def _bad_frames(seed=3):
    rng = random.Random(seed)
    good = odom_to_ros(OdomSample(time.time(), 0.0, 0.0, 0.0, 0.0, 0.0, 0.0))

    def rand_json(depth=0):
        kinds = ["n", "s", "b", "null"] + (["l", "d"] if depth < 3 else [])
        k = rng.choice(kinds)
        return {
            "n": lambda: rng.uniform(-1e300, 1e300),
            "s": lambda: "x" * rng.randrange(5),
            "b": lambda: True,
            "null": lambda: None,
            "l": lambda: [rand_json(depth + 1) for _ in range(rng.randrange(3))],
            "d": lambda: {str(rng.randrange(9)): rand_json(depth + 1) for _ in range(rng.randrange(3))},
        }[k]()

    frames = [json.dumps(rand_json()) for _ in range(30)]  # random JSON
    frames += [json.dumps({"op": "publish", "topic": "/odom", "msg": rand_json()}) for _ in range(30)]
    frames += ["{not json", "", "[]", "null", b"\x00\x01binary", json.dumps({"op": 7})]
    wrong = json.loads(json.dumps(good))
    wrong["pose"]["pose"]["position"]["x"] = "1.0"  # wrong type
    nan = json.dumps({"op": "publish", "topic": "/odom", "msg": good}).replace('"x": 0.0', '"x": NaN', 1)
    big_int = json.dumps({"op": "publish", "topic": "/odom", "msg": good}).replace('"x": 0.0', '"x": 1' + "0" * 400, 1)
    frames += [json.dumps({"op": "publish", "topic": "/odom", "msg": wrong}), nan, big_int]
    frames += ["[" * 100_000 + "]" * 100_000]  # deep nesting
    frames += [json.dumps({"op": "publish", "topic": "/odom", "msg": good, "pad": "x" * 5_000_000})]  # 5 MB
    frames += [json.dumps({"op": "fragment", "id": "f", "num": 0, "total": 10**9, "data": "{"})]
    return frames


def test_random_wrongly_typed_nan_and_huge_rosbridge_frames_are_counted_drops_and_odometry_still_flows():
    frames = _bad_frames()
    bridge = FakeBridge(frames)
    cfg = load_config(overrides=["target.drive=none"])
    client = RosbridgeTarget(bridge.url, cfg.target, CLOCK).open(timeout_s=3.0)
    try:
        assert wait_until(lambda: client.wait_ready(0.05) and client.state(CLOCK.now()).valid, 10.0), client.health()
        h = client.health()
        dropped = sum(h["drops"].values())
        assert dropped >= 40, h["drops"]  # most bad frames are counted by reason
        assert {"bad_json", "bad_msg", "not_finite"} <= set(h["drops"]), h["drops"]
        assert h["connected"]
        assert wait_until(lambda: client.health()["messages"] > h["messages"] + 10, 5.0)  # still flowing
        assert wait_until(lambda: client.health()["accepted"] > h["accepted"] + 10, 5.0)  # as odometry it takes
    finally:
        client.close()
        bridge.stop()


def test_a_frame_beyond_the_clients_size_limit_drops_the_connection_and_the_client_reconnects():
    bridge = FakeBridge([json.dumps({"op": "publish", "topic": "/odom", "pad": "x" * (2**24 + 10)})])
    cfg = load_config(overrides=["target.drive=none"])
    client = RosbridgeTarget(bridge.url, cfg.target, CLOCK).open(timeout_s=3.0)
    try:
        assert wait_until(lambda: client.health()["reconnects"] >= 1 and client.state(CLOCK.now()).valid, 15.0), (
            client.health()
        )
    finally:
        client.close()
        bridge.stop()


# --- unreachable URIs ------------------------------------------------------------------------------


def _free_port(kind=socket.SOCK_DGRAM) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _run_cli(argv):
    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        code = main(argv)
    return code, err.getvalue()


def test_crazyflie_uris_nobody_serves_end_the_flight_before_takeoff_with_exit_1(tmp_path):
    conf = tmp_path / "c.yaml"
    conf.write_text(
        "version: 1\nuavs:\n"
        f"  cf1: {{uri: 'udp://127.0.0.1:{_free_port()}', initial_pos_m: [0, 0, 0]}}\n"
        f"  cf2: {{uri: 'udp://127.0.0.1:{_free_port()}', initial_pos_m: [0.6, 0, 0]}}\n"
        "mission: {connect_timeout_s: 3}\n"
    )
    t0 = time.monotonic()
    code, err = _run_cli(["fly", "--quiet", "--config", str(conf), "--out", str(tmp_path / "o"), "--duration", "2"])
    assert code == 1 and "Traceback" not in err
    s = json.loads((tmp_path / "o" / "summary.json").read_text())
    assert set(s["connect_errors"]) == {"cf1", "cf2"} and s["aborted_reason"] == "no UAV connected"
    assert time.monotonic() - t0 < 60  # today 12.6 s (two 3 s connect timeouts, then the abort); a hang breaks it


@pytest.mark.parametrize(
    "source,needle",
    [
        (lambda: f"ws://127.0.0.1:{_free_port(socket.SOCK_STREAM)}", "127.0.0.1"),
        (lambda: "bogus://robot", "bogus"),
    ],
)
def test_an_unreachable_or_unknown_target_source_is_one_error_line_and_exit_2(tmp_path, source, needle):
    code, err = _run_cli(
        [
            "fly",
            "--quiet",
            "--uavs",
            "2",
            "--out",
            str(tmp_path / "o"),
            "--duration",
            "2",
            "--set",
            "mock.base_port=0",
            "--set",
            f"target.source={source()}",
            "--set",
            "target.connect_timeout_s=1",
        ]
    )
    lines = [ln for ln in err.splitlines() if ln.startswith("gs: error:")]
    assert code == 2 and len(lines) == 1 and needle in lines[0] and "Traceback" not in err, err


@pytest.mark.parametrize("uri", ["bogus://cf1", "radio://0/80/2M/E7E7E7E7", "udp://not a host:x"])
def test_a_malformed_or_unknown_crazyflie_uri_is_refused_without_a_traceback(tmp_path, uri):
    conf = tmp_path / "c.yaml"
    conf.write_text(
        f"version: 1\nuavs:\n  cf1: {{uri: '{uri}', initial_pos_m: [0, 0, 0]}}\nmission: {{connect_timeout_s: 2}}\n"
    )
    code, err = _run_cli(["fly", "--quiet", "--config", str(conf), "--out", str(tmp_path / "o"), "--duration", "1"])
    assert code in (1, 2) and "Traceback" not in err, err
    if code == 2:
        assert len([ln for ln in err.splitlines() if ln.startswith("gs: error:")]) == 1
