"""cflib's links in a child process (drivers/cflib/linkproc.py): what the tick relies on, on the mock.

The same SwarmLink behaviour is checked in test_cflib_mock.py for both drivers; here what only the
process split can get wrong: command order, Ctrl-C, a dead child, a dead parent. Loopback only,
every wait has a deadline.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time

import numpy as np
import pytest

from groundstation.core.clock import RealClock
from groundstation.core.interfaces import RunContext
from groundstation.core.types import SetpointBatch, SetpointKind
from gs_drivers.cflib.factory import open_cflib_swarm
from gs_drivers.cflib.linkproc import LinkProcess
from gs_drivers.sim.crazyflie import crtp
from gs_drivers.sim.crazyflie.mock import start_mock
from tests.integration._mock_helpers import CONNECT_TIMEOUT_S, mock_config, mock_shared, wait_until

pytestmark = pytest.mark.integration


# spawn (the default start method, and the only one on macOS and Windows) runs by default; fork
# (Linux's default) with `pytest -m slow`, to keep the default run under 10 minutes.
START_METHODS = ["spawn", pytest.param("fork", marks=pytest.mark.slow)]


@pytest.fixture(params=START_METHODS)
def flying(request):
    """A mock with 2 simulated Crazyflies and a connected LinkProcess (started with each start
    method), both closed afterwards."""
    made = []

    def make(n_uavs=2):
        cfg = mock_config(n_uavs, [f"radio.start_method={request.param}"])
        mock = start_mock(cfg, base_port=0)
        made.append(mock)
        ctx = RunContext(cfg, RealClock(), mock_shared(mock))
        link = open_cflib_swarm({n: mock.uris[n] for n in cfg.uav_names}, ctx)
        made.append(link)
        assert isinstance(link, LinkProcess)  # radio.link_process is the default
        assert link.connect(CONNECT_TIMEOUT_S) == {n: None for n in cfg.uav_names}
        return cfg, mock, link, ctx

    yield make
    for thing in reversed(made):
        (thing.close if hasattr(thing, "close") else thing.stop)()


def _batch(cfg, names, z_m=0.4):
    pos = np.array([cfg.uavs[n].initial_pos_m for n in names], float)
    pos[:, 2] = z_m
    zero = np.zeros_like(pos)
    return SetpointBatch(tuple(names), SetpointKind.POSITION, pos, zero, zero)


def test_a_land_command_reaches_the_crazyflie_after_the_setpoint_sent_before_it(flying):
    cfg, mock, link, ctx = flying(2)
    for _ in range(20):  # no sleep between the two: the order must come from the link, not timing
        link.read(ctx.clock.now())
        link.send(_batch(cfg, link.names))
        link.land(["cf1"], 2.0)
        # the handover in the firmware's order: the HL land, then notify-setpoint-stop (drivers/cflib/
        # highlevel.py), both after the setpoint sent before them: the last packet is the notify
        assert wait_until(lambda: mock.stats("cf1")["last_setpoint"] == "notify_setpoint_stop", 2.0), mock.stats("cf1")[
            "last_setpoint"
        ]
        assert isinstance(mock.stats("cf2")["last_setpoint"], crtp.PositionSetpoint)


def test_setpoints_arrive_with_their_values_and_the_latency_is_measured_in_the_child(flying):
    cfg, mock, link, ctx = flying(2)
    link.reset_latency_stats()
    batch = _batch(cfg, ("cf2",), z_m=0.25)
    for _ in range(10):
        link.read(ctx.clock.now())
        link.send(batch)
        time.sleep(0.05)
    assert wait_until(lambda: isinstance(mock.stats("cf2")["last_setpoint"], crtp.PositionSetpoint), 1.0)
    sp = mock.stats("cf2")["last_setpoint"]
    assert sp.pos_m == pytest.approx(tuple(batch.pos_m[0]))
    assert not isinstance(mock.stats("cf1")["last_setpoint"], crtp.PositionSetpoint)  # not in the batch
    lat = link.latency_stats()
    assert lat["samples"] == 10 and 0 < lat["p50_ms"] < 200  # estimate age (<= 50 ms period) + the hop; today 21 ms


def test_the_child_ignores_ctrl_c_so_the_ground_station_can_land_the_swarm(flying):
    cfg, mock, link, ctx = flying(1)
    os.kill(link.pid, signal.SIGINT)  # what the terminal sends the whole process group
    time.sleep(0.3)
    assert wait_until(lambda: link.read(ctx.clock.now()).age_s[0] < 0.2, 1.0)
    link.land(["cf1"], 2.0)  # the land, then notify-setpoint-stop (the firmware's order): the last is the notify
    assert wait_until(lambda: mock.stats("cf1")["last_setpoint"] == "notify_setpoint_stop", 2.0)


def test_emergency_stop_needs_no_lock_and_no_pipe_and_locks_the_crazyflie(flying):
    cfg, mock, link, ctx = flying(2)
    link._cmd_lock.acquire()  # as if the signal handler interrupted the tick inside send()
    try:
        link.emergency_stop(["cf2"])
        assert wait_until(lambda: mock.stats("cf2")["locked"], 2.0)
    finally:
        link._cmd_lock.release()
    assert not mock.stats("cf1")["locked"]


def test_a_dead_link_process_never_blocks_the_tick_and_every_estimate_goes_stale(flying, caplog):
    cfg, mock, link, ctx = flying(2)
    os.kill(link.pid, signal.SIGKILL)
    assert wait_until(lambda: link._proc.exitcode is not None, 3.0)
    t0 = time.monotonic()
    for _ in range(200):  # ten seconds of ticks: a full pipe or a lock would hang here
        link.read(ctx.clock.now())
        link.send(_batch(cfg, link.names))
    link.land(list(link.names), 2.0)
    link.emergency_stop(list(link.names))
    health = link.health()
    assert time.monotonic() - t0 < 3.0  # today 0.35 s; a blocking pipe or lock takes seconds per tick
    time.sleep(cfg.detection.stale_s)
    assert np.all(link.read(ctx.clock.now()).age_s > cfg.detection.stale_s)
    assert all(h["connected"] == 0.0 for h in health.values())
    assert "link process died" in caplog.text
    t0 = time.monotonic()
    link.close()
    assert time.monotonic() - t0 < 3.0  # today 0.04 s


CHILD_OF_A_DYING_PARENT = textwrap.dedent("""
    import os, sys, time
    sys.path.insert(0, {root!r})
    from gs_drivers.cflib.factory import open_cflib_swarm
    from groundstation.core.interfaces import RunContext
    from groundstation.core.clock import RealClock
    from tests.integration._mock_helpers import mock_config

    if __name__ == "__main__":
        cfg = mock_config(2, ["radio.start_method=" + sys.argv[3]])
        link = open_cflib_swarm({{"cf1": sys.argv[1], "cf2": sys.argv[2]}}, RunContext(cfg, RealClock()))
        assert link.connect(10.0) == {{"cf1": None, "cf2": None}}
        link.takeoff(["cf1"], 0.5, 1.0)  # cf2 stays on the ground
        deadline = time.monotonic() + 5.0
        while link.read(time.monotonic()).pos_m[0, 2] < 0.4 and time.monotonic() < deadline:
            time.sleep(0.02)
        print(link.pid, flush=True)
        os._exit(0)  # no land, no close: as if the ground station crashed mid-flight
""")


def _alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split(") ", 1)[1][0] != "Z"
    except FileNotFoundError:
        return False


@pytest.mark.parametrize("start_method", START_METHODS)
def test_when_the_ground_station_dies_the_link_process_lands_what_flies_then_exits(tmp_path, start_method):
    cfg = mock_config(2)
    with start_mock(cfg, base_port=0) as mock:
        script = tmp_path / "dying_parent.py"
        root = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
        script.write_text(CHILD_OF_A_DYING_PARENT.format(root=root))
        proc = subprocess.Popen(
            [sys.executable, str(script), mock.uris["cf1"], mock.uris["cf2"], start_method],
            stdout=subprocess.PIPE,
            stderr=subprocess.DEVNULL,
            text=True,
            cwd=root,
        )
        try:
            pid = int(proc.stdout.readline().split()[0])  # the link process; its parent is gone now
            assert proc.wait(10) == 0
            assert mock.true_positions()[0, 2] > 0.3  # cf1 was flying when its ground station died
            # the land, then notify-setpoint-stop (the firmware's order): the notify is the last packet
            assert wait_until(lambda: mock.stats("cf1")["last_setpoint"] == "notify_setpoint_stop", 3.0), mock.stats(
                "cf1"
            )["last_setpoint"]
            assert _alive(pid)  # still there, keeping the link while cf1 lands
            assert wait_until(
                lambda: mock.true_positions()[0, 2] < cfg.detection.landed_z_m, 3 * cfg.mission.land_duration_s
            )
            assert wait_until(lambda: not _alive(pid), 8.0), f"link process {pid} outlived its parent"
            assert not isinstance(mock.stats("cf2")["last_setpoint"], crtp.HlCommand)  # on the ground: left alone
            assert not mock.stats("cf1")["motors_on"]
        finally:
            proc.kill()
            proc.stdout.close()
