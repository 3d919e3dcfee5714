"""Security defaults (issue 8 §4): every server gs starts binds to 127.0.0.1 unless configured,
proven from the bound sockets the kernel reports (psutil). The Rerun web viewer's binding is
proven by test_recording_integration.py::test_the_web_viewer_binds_to_loopback_only; config
loading refusing YAML python tags by tests/unit/test_config.py and tests/unit/test_bad_input.py."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import psutil
import pytest

from groundstation.config import load_config
from gs_drivers.sim.crazyflie.mock import start_mock
from gs_drivers.sim.turtlebot.server import start_rosbridge_sim
from tests.integration._mock_helpers import wait_until

pytestmark = pytest.mark.integration
REPO = Path(__file__).resolve().parents[2]


def bound(pid: int) -> list[tuple[str, int, str]]:
    """(ip, port, kind) of every listening TCP socket and every bound UDP socket of a process."""
    out = []
    for c in psutil.Process(pid).net_connections(kind="inet"):
        if c.type == 1 and c.status == psutil.CONN_LISTEN:  # SOCK_STREAM
            out.append((c.laddr.ip, c.laddr.port, "tcp"))
        elif c.type == 2 and c.laddr:  # SOCK_DGRAM
            out.append((c.laddr.ip, c.laddr.port, "udp"))
    return out


def test_the_simulated_crazyflies_and_turtlebot_bind_to_loopback_by_default():
    cfg = load_config(uavs=3, overrides=["target.sim_server.port=0"])
    assert cfg.mock.host == "127.0.0.1" and cfg.target.sim_server.host == "127.0.0.1"
    before = set(bound(os.getpid()))
    mock = start_mock(cfg, base_port=0)
    robot = start_rosbridge_sim(cfg)
    try:
        new = set(bound(os.getpid())) - before
        ports = {int(u.rsplit(":", 1)[1]) for u in mock.uris.values()}
        assert ports <= {p for _, p, k in new if k == "udp"}
        assert any(k == "tcp" and str(p) in robot.url for _, p, k in new)
        assert new and all(ip == "127.0.0.1" for ip, _, _ in new), new
    finally:
        robot.stop()
        mock.stop()


def test_gs_mock_serves_only_on_loopback():
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "groundstation.apps.cli",
            "mock",
            "--uavs",
            "2",
            "--set",
            "mock.base_port=0",
            "--set",
            "target.sim_server.port=0",
        ],
        cwd=REPO,
        stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL,
        stdin=subprocess.DEVNULL,
        text=True,
        env=env,
    )
    try:
        lines = []
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline:
            line = proc.stdout.readline()
            lines.append(line)
            if "Ctrl-C" in line or not line:
                break
        assert any("Ctrl-C" in ln for ln in lines), lines
        assert wait_until(lambda: len(bound(proc.pid)) >= 3, 5.0)
        socks = bound(proc.pid)
        assert {k for _, _, k in socks} == {"udp", "tcp"}
        assert all(ip == "127.0.0.1" for ip, _, _ in socks), socks
    finally:
        proc.terminate()
        proc.wait(timeout=10)


def test_a_configured_host_is_honoured_so_loopback_is_a_default_not_a_hardwired_limit():
    cfg = load_config(uavs=1, overrides=["mock.host=0.0.0.0"])
    before = set(bound(os.getpid()))
    mock = start_mock(cfg, base_port=0)
    try:
        new = set(bound(os.getpid())) - before
        assert any(ip == "0.0.0.0" for ip, _, _ in new), new
    finally:
        mock.stop()


def test_the_foxglove_live_view_binds_to_loopback_by_default_and_honours_a_configured_host():
    from groundstation.apps.foxglove_live import FoxgloveLiveView

    fc = load_config(uavs=1).viz.foxglove
    assert (fc.host, fc.port) == ("127.0.0.1", 8765)  # Foxglove's default port, this machine only
    for host, want in ((fc.host, "127.0.0.1"), ("0.0.0.0", "0.0.0.0")):
        before = set(bound(os.getpid()))
        view = FoxgloveLiveView(["cf1"], host=host, port=0)  # 0: a free port, so tests never collide
        try:
            new = set(bound(os.getpid())) - before
            assert (want, view.server.port, "tcp") in new and all(ip == want for ip, _, _ in new), new
        finally:
            view.close()
        # closed with the view (the SDK's runtime closes it asynchronously: promptly, not at once)
        assert wait_until(lambda: view.server.port not in {p for _, p, _ in bound(os.getpid())}, 5.0)
