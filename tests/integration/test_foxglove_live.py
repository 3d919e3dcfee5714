"""The Foxglove live view (`--viz foxglove`, `gs replay --foxglove`) seen by a Foxglove-protocol
client on loopback (tests/integration/_foxglove_client.py): the log's channels and schemas are
advertised, subscriptions deliver decodable messages, every UAV's pose arrives at >= 10 Hz during
`gs fly`, and clients that stall or vanish change nothing for the mission."""

from __future__ import annotations

import json
import os
import re
import signal
import socket
import subprocess
import sys
import threading
import time
from collections import defaultdict
from pathlib import Path

import numpy as np
import pytest

from groundstation.apps.cli import main
from groundstation.record.live_topics import live_channels, log_messages
from groundstation.record.reader import read_log
from tests.integration._foxglove_client import FoxgloveClient, connect_when_listening
from tests.integration._mock_helpers import group_gone
from tests.integration.test_security_defaults import bound

pytestmark = pytest.mark.integration
REPO = Path(__file__).resolve().parents[2]
WALL_FIELDS = ("wall", "elapsed", "realtime", "timing", "late")  # as tools/paper_fingerprint.py
MACHINE_ARRAYS = ("lateness_s", "work_s")


def gs(*argv, new_session=False):
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    return subprocess.Popen(
        [sys.executable, "-m", "groundstation.apps.cli", *argv],
        cwd=REPO,
        stdin=subprocess.DEVNULL,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
        start_new_session=new_session,
    )


def read_url(proc, timeout_s=60.0) -> str:
    """The ws:// URL gs prints when its Foxglove server listens (stdout is drained on after it)."""
    found: list[str] = []
    got = threading.Event()

    def pump():
        for line in proc.stdout:
            m = re.search(r"Foxglove live view on (ws://\S+)", line)
            if m and not found:
                found.append(m.group(1))
                got.set()
        got.set()

    threading.Thread(target=pump, daemon=True).start()
    assert got.wait(timeout_s) and found, "gs printed no Foxglove URL"
    return found[0]


def drain(stream, into: list, needle: str | None = None) -> threading.Event:
    seen = threading.Event()

    def pump():
        for line in stream:
            into.append(line)
            if needle and needle in line:
                seen.set()

    threading.Thread(target=pump, daemon=True).start()
    return seen


def port_free(port: int) -> bool:
    """Nothing listens on the port and a new server can bind it (SO_REUSEADDR, as servers do:
    connections that were open when gs ended linger in TIME_WAIT/FIN_WAIT on its side)."""
    with socket.socket() as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind(("127.0.0.1", port))
        except OSError:
            return False
    with socket.socket() as s:
        return s.connect_ex(("127.0.0.1", port)) != 0


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def schemas_of(channels: dict) -> dict[str, tuple[str, str, bytes]]:
    import base64

    return {t: (c["schemaName"], c["encoding"], base64.b64decode(c["schema"])) for t, c in channels.items()}


def log_schemas(path) -> dict[str, tuple[str, str, bytes]]:
    chans, _ = log_messages(path)
    return {t: (name, menc, data) for t, name, _enc, data, menc in chans}


def test_gs_fly_serves_every_uavs_pose_live_and_stalled_or_vanished_clients_change_nothing(tmp_path):
    names = ["cf1", "cf2", "cf3", "cf4"]
    proc = gs(
        "fly", "--uavs", "4", "--duration", "4", "--out", str(tmp_path), "--set", "mock.base_port=0",
        "--viz", "foxglove:127.0.0.1:0",
    )  # fmt: skip
    err: list[str] = []
    drain(proc.stderr, err)
    try:
        url = read_url(proc)
        reader = FoxgloveClient(url)
        channels = reader.wait_advertised([f"/{n}/pose" for n in names])
        want = {t: (name, "protobuf", data) for t, name, _, data in live_channels(names)}
        assert schemas_of(channels) == want  # every topic of the log, with the log's schema bytes
        assert reader.subprotocol in ("foxglove.sdk.v1", "foxglove.websocket.v1")
        reader.subscribe(list(channels))
        # a client that subscribes to everything and never reads (a tiny receive buffer, websockets
        # stops reading after one frame), and one that vanishes without a goodbye mid-flight
        stalled = FoxgloveClient(url, rcvbuf=4096, max_queue=1)
        stalled.subscribe(list(stalled.wait_advertised(list(channels))))
        vanishing = FoxgloveClient(url)
        vanishing.subscribe(list(vanishing.wait_advertised(list(channels))))
        poses = defaultdict(list)  # topic -> [(log_ns, position)]
        phases = []
        got_vanishing = 0
        deadline = time.monotonic() + 120
        while not reader.closed and time.monotonic() < deadline:
            m = reader.recv(0.5)
            if vanishing is not None:
                got_vanishing += vanishing.recv(0.0) is not None
                if got_vanishing >= 50:  # mid-flight: it has data, then drops off the network
                    vanishing.drop()
                    vanishing = None
            if m is None:
                if proc.poll() is not None:
                    break
                continue
            topic, log_ns, payload = m
            if topic.endswith("/pose") and topic.startswith("/cf"):
                p = reader.decode(topic, payload).pose.position
                poses[topic].append((log_ns, (p.x, p.y, p.z)))
            elif topic == "/swarm/status":
                phases.append(reader.decode(topic, payload).phase)
        assert proc.wait(timeout=60) == 0, "".join(err[-20:])
        assert vanishing is None and got_vanishing >= 50
    finally:
        if proc.poll() is None:
            proc.kill()
    s = json.loads((tmp_path / "summary.json").read_text())
    assert s["completed"] and all(m == "landed" for m in s["final_modes"].values())
    assert s["collisions"] == []
    # As tests/integration/test_fly_mock.py bounds it without a viewer (today 0 late ticks here too):
    assert s["ticks"] > 4 * 20 and s["late_ticks"] <= 0.05 * s["ticks"]
    assert {"track", "land"} <= set(phases)
    for n in names:  # every UAV's pose, at >= 10 Hz of the run's own time (published at 20 Hz)
        t_ns = np.array([t for t, _ in poses[f"/{n}/pose"]], np.float64)
        assert len(t_ns) > 4 * 10
        rate_hz = (len(t_ns) - 1) / ((t_ns[-1] - t_ns[0]) * 1e-9)
        assert rate_hz >= 10.0, (n, rate_hz)
    # the same channels and schemas as the log the run wrote, and the same poses as its viewer topics
    log_path = tmp_path / "log.mcap"
    assert {t: v for t, v in log_schemas(log_path).items()} == want
    arrays, _, _ = read_log(log_path)  # every live pose is the estimate of one logged tick, exactly
    for i, n in enumerate(names):
        logged = {tuple(p) for p in arrays.est_pos_m[:, i].tolist()}
        live = {p for _, p in poses[f"/{n}/pose"]}
        assert live <= logged, n


def _strip(d):
    if isinstance(d, dict):
        return {k: _strip(v) for k, v in d.items() if not any(w in k for w in WALL_FIELDS) and k != "log"}
    if isinstance(d, list):
        return [_strip(v) for v in d]
    return d


def _sim(out: Path, *extra) -> dict:
    code = main(["sim", "--uavs", "3", "--duration", "3", "--seed", "3", "--quiet", "--out", str(out), *extra])
    assert code == 0
    return json.loads((out / "summary.json").read_text())


@pytest.fixture(scope="module")
def plain_run(tmp_path_factory) -> Path:
    """One short gs sim without a viewer: the baseline, and a log to replay."""
    out = tmp_path_factory.mktemp("plain")
    _sim(out)
    return out


def test_gs_sim_with_a_foxglove_client_flies_the_same_mission_bit_for_bit_and_streams_it(tmp_path, plain_run):
    plain = json.loads((plain_run / "summary.json").read_text())
    port = free_port()
    got = defaultdict(list)
    ready = threading.Event()

    def client():
        c = connect_when_listening(f"ws://127.0.0.1:{port}")
        chans = c.wait_advertised(["/cf1/pose"])
        c.subscribe([t for t in chans if t in ("/cf1/pose", "/cf3/pose", "/events", "/gs/tick", "/tf")])
        ready.set()
        while not c.closed:
            m = c.recv(0.5)
            if m is not None:
                got[m[0]].append(c.decode(m[0], m[2]))

    t = threading.Thread(target=client, daemon=True)
    t.start()
    viewed = _sim(
        tmp_path / "viewed",
        "--viz",
        f"foxglove:127.0.0.1:{port}",
        "--set",
        "viz.foxglove.speed=0",
        "--set",
        "viz.foxglove.backlog=100000",
    )
    t.join(30)
    assert ready.is_set() and not t.is_alive()
    assert _strip(viewed) == _strip(plain)
    a, _, _ = read_log(plain_run / "log.mcap")
    b, _, _ = read_log(tmp_path / "viewed" / "log.mcap")
    for k in a.__dataclass_fields__:
        if k not in MACHINE_ARRAYS + ("names", "events"):
            x, y = getattr(a, k), getattr(b, k)
            assert np.array_equal(x, y, equal_nan=x.dtype.kind == "f"), k
    assert a.events == b.events
    # the whole run was streamed once the client subscribed: every tick (20 Hz), every event
    k = len(a.t_s)
    assert len(got["/cf1/pose"]) == len(got["/cf3/pose"]) == k
    assert [p.pose.position.x for p in got["/cf3/pose"]] == a.est_pos_m[:, 2, 0].tolist()
    assert sum(m.n_ticks for m in got["/gs/tick"]) == k
    assert [m.message for m in got["/events"]] == [f"{e.kind}: {e.message}" for e in a.events]
    assert {tf.child_frame_id for m in got["/tf"] for tf in m.transforms} == {"cf1", "cf2", "cf3", "target"}


def test_gs_replay_foxglove_streams_the_log_with_its_schemas_and_ends_by_itself(tmp_path, plain_run):
    log_path = plain_run / "log.mcap"
    port = free_port()
    proc = gs("replay", str(log_path), "--out", str(tmp_path / "r"), "--quiet", "--foxglove", f"127.0.0.1:{port}",
              "--speed", "0")  # fmt: skip
    try:
        c = connect_when_listening(f"ws://127.0.0.1:{port}", alive=lambda: proc.poll() is None)
        chans = c.wait_advertised(["/cf1/pose"])
        assert schemas_of(chans) == log_schemas(log_path)
        c.subscribe(["/cf2/pose", "/events"])
        got = defaultdict(list)
        while not c.closed:
            m = c.recv(1.0)
            if m is not None:
                got[m[0]].append((m[1], c.decode(m[0], m[2])))
        assert proc.wait(timeout=30) == 0  # the stream ended, so did gs
    finally:
        if proc.poll() is None:
            proc.kill()
    _, msgs = log_messages(log_path)
    want = defaultdict(list)
    for topic, log_ns, _ in msgs:
        want[topic].append(log_ns)
    assert [t for t, _ in got["/cf2/pose"]] == want["/cf2/pose"]  # every one, at its recorded log time
    assert [t for t, _ in got["/events"]] == want["/events"]
    assert port_free(port)


@pytest.mark.parametrize(
    "sig,code",
    [
        pytest.param(signal.SIGINT, 130, marks=pytest.mark.slow),
        (signal.SIGTERM, 143),
        pytest.param(signal.SIGHUP, 129, marks=pytest.mark.slow),
    ],
    ids=["SIGINT", "SIGTERM", "SIGHUP"],
)
def test_a_stop_signal_to_gs_fly_with_foxglove_lands_frees_the_port_and_leaves_nothing(tmp_path, sig, code):
    group = sig == signal.SIGHUP  # a closed terminal signals the whole group
    extra = ["--set", "mock.process_min_uavs=0"] if group else []
    proc = gs(
        "fly", "--uavs", "2", "--duration", "30", "--out", str(tmp_path), "--set", "mock.base_port=0",
        "--viz", "foxglove:127.0.0.1:0", *extra, new_session=True,
    )  # fmt: skip
    err: list[str] = []
    tracking = drain(proc.stderr, err, "phase: track")
    try:
        url = read_url(proc)
        port = int(url.rsplit(":", 1)[1])
        stalled = FoxgloveClient(url, rcvbuf=4096, max_queue=1)  # it must not hold gs up on its way out
        stalled.subscribe(list(stalled.wait_advertised(["/cf1/pose"])))
        assert tracking.wait(60), "".join(err[-20:])
        listening = [(ip, p) for ip, p, kind in bound(proc.pid) if kind == "tcp"]
        assert ("127.0.0.1", port) in listening and all(ip == "127.0.0.1" for ip, _ in listening), listening
        (os.killpg if group else os.kill)(proc.pid, sig)
        assert proc.wait(timeout=40) == code, "".join(err[-20:])
    finally:
        if proc.poll() is None:
            proc.kill()
    assert port_free(port)
    assert group_gone(proc.pid, 10.0)
    s = json.loads((tmp_path / "summary.json").read_text())
    assert s["signals"] == [signal.Signals(sig).name]
    assert all(m == "landed" for m in s["final_modes"].values())


@pytest.mark.slow
@pytest.mark.parametrize("sig,code", [(signal.SIGINT, 0), (signal.SIGTERM, 143), (signal.SIGHUP, 129)])
def test_a_stop_signal_to_gs_replay_foxglove_frees_the_port(tmp_path, plain_run, sig, code):
    port = free_port()
    proc = gs("replay", str(plain_run / "log.mcap"), "--out", str(tmp_path / "r"), "--foxglove", f"127.0.0.1:{port}",
              new_session=True)  # fmt: skip
    err: list[str] = []
    streaming = drain(proc.stderr, err, "streaming")
    try:
        assert streaming.wait(60), "".join(err)
        c = FoxgloveClient(f"ws://127.0.0.1:{port}")
        c.subscribe(list(c.wait_advertised(["/cf1/pose"])))
        assert any(c.recv(1.0) is not None for _ in range(20))  # streaming at 1x
        os.killpg(proc.pid, sig)
        assert proc.wait(timeout=20) == code, "".join(err)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert port_free(port)
    assert group_gone(proc.pid, 10.0)
