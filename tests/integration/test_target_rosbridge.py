"""The rosbridge client against the simulated Turtlebot3 rosbridge server, over a real websocket on
127.0.0.1 (ephemeral ports): subscribe, both ROS dialects, /cmd_vel driving, reconnect, malformed
input, frame transforms, stale data and the other timing faults."""

import collections
import logging
import math
import socket
import time

import numpy as np
import pytest

from groundstation.apps.backends import RunContext, open_target
from groundstation.config import load_config
from groundstation.core.clock import RealClock
from groundstation.core.errors import TargetError
from groundstation.core.interfaces import TargetSource
from gs_drivers.rosbridge.client import RosbridgeTarget
from gs_drivers.sim.turtlebot.server import MALFORMED_REASONS, start_rosbridge_sim

pytestmark = pytest.mark.integration

CLOCK = RealClock()


def config(**target):
    """The default config with `target.` / `target.sim_server.` overrides (server keys prefixed sim_)."""
    sets = ["target.sim_server.port=0"]
    for key, value in target.items():
        path = f"target.sim_server.{key[4:]}" if key.startswith("sim_") else f"target.{key}"
        sets.append(f"{path}={value}")
    return load_config(overrides=sets)


def wait_for(predicate, timeout_s=3.0, what="condition"):
    """Poll `predicate` until true; fail the test (never hang) after timeout_s."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return
        time.sleep(0.01)
    pytest.fail(f"timed out after {timeout_s} s waiting for {what}")


@pytest.fixture
def rig(request):
    """(server, client) for a config; both closed afterwards."""
    made = []

    def make(cfg, drive=None, client_cfg=None):
        server = start_rosbridge_sim(cfg, drive=drive)
        made.append(server)
        client = RosbridgeTarget(server.url, (client_cfg or cfg).target, CLOCK).open(timeout_s=3.0)
        made.append(client)
        assert client.wait_ready(3.0)
        return server, client

    yield make
    for obj in reversed(made):
        obj.close() if isinstance(obj, RosbridgeTarget) else obj.stop()


def drops(client):
    return client.health()["drops"]


@pytest.mark.parametrize("flavor", ["ros2", "ros1"])
def test_client_subscribes_and_parses_odometry_at_20_hz_in_either_ros_dialect(rig, flavor):
    server, client = rig(config(sim_flavor=flavor, sim_noise="ideal"))
    n0, t0 = client.health()["messages"], time.monotonic()
    wait_for(lambda: client.health()["messages"] >= n0 + 20, what="20 messages")
    rate_hz = 20 / (time.monotonic() - t0)
    assert 5 < rate_hz < 80  # a factor 4 either way: only a wrong period breaks it (today 19.8-20.0 Hz)
    h = client.health()
    assert h["drops"] == {} and h["accepted"] == h["messages"] and h["connected"]
    st = client.state(CLOCK.now())
    assert st.valid and st.age_s < 0.5  # younger than target.stale_hold_s (today <= 0.05 s)
    assert np.allclose(st.pos_m, [0, 0, 0], atol=1e-6) and np.allclose(st.vel_m_s, 0, atol=1e-6)


def test_robot_stands_still_until_cmd_vel_then_follows_the_profile_and_stops_on_close(rig):
    server, client = rig(config(profile="line"))  # tb3 noise
    time.sleep(0.3)  # the robot must not move by itself
    assert np.linalg.norm(server.true_state().pos_m) < 1e-9
    t_start = CLOCK.now()
    client.start(t_start)
    wait_for(lambda: np.linalg.norm(server.true_state().vel_m_s) > 0.09, what="the robot to move")
    wait_for(lambda: CLOCK.now() > t_start + 1.5, what="1.5 s of driving")
    now = CLOCK.now()
    st, truth = client.state(now), server.true_state(now)
    assert st.valid
    assert np.linalg.norm(st.vel_m_s - truth.vel_m_s) < 0.03
    assert np.linalg.norm(st.pos_m - truth.pos_m) < 0.03
    assert server.last_cmd == pytest.approx((0.1, 0.0))
    client.close()
    wait_for(lambda: server.last_cmd == (0.0, 0.0), what="the zero command")


def test_client_reconnects_and_resubscribes_after_the_server_drops_it(rig):
    server, client = rig(config(sim_noise="ideal"))
    server.set_fault("disconnect", 0.3)  # drop, then refuse connections for 0.3 s
    wait_for(lambda: client.health()["reconnects"] >= 1, timeout_s=4.0, what="a reconnect")
    n = client.health()["messages"]
    wait_for(lambda: client.health()["messages"] > n + 5, what="odometry after the reconnect")
    assert client.state(CLOCK.now()).valid
    assert server.stats()["connections"] >= 2


def test_malformed_frames_are_counted_by_reason_and_the_stream_survives(rig, caplog):
    server, client = rig(config(sim_noise="ideal"))
    caplog.set_level(logging.WARNING, logger="gs_drivers.rosbridge.client")
    server.set_fault("malformed", 3 * len(MALFORMED_REASONS))
    expected = collections.Counter(MALFORMED_REASONS * 3)
    wait_for(lambda: all(drops(client).get(k, 0) >= n for k, n in expected.items()), what="every bad frame counted")
    n = client.health()["messages"]
    wait_for(lambda: client.health()["messages"] > n + 3, what="odometry after the bad frames")
    assert client.state(CLOCK.now()).valid
    warnings = [r for r in caplog.records if "dropped a message" in r.getMessage()]
    assert len(warnings) <= len(set(MALFORMED_REASONS))  # rate-limited: one per reason


def test_a_rotated_odom_frame_gives_world_position_and_velocity(rig):
    server, client = rig(
        config(sim_noise="ideal", profile="line", start_pos_m="[1.0, 2.0]", start_yaw_deg=90.0), drive="profile"
    )
    wait_for(lambda: server.true_state().pos_m[1] > 2.1, what="the robot to drive 0.1 m")
    now = CLOCK.now()
    st, truth = client.state(now), server.true_state(now)
    assert st.vel_m_s == pytest.approx([0.0, 0.1, 0.0], abs=0.005)  # heading +y in the world
    assert np.linalg.norm(st.pos_m - truth.pos_m) < 0.01
    assert abs(st.pos_m[0] - 1.0) < 1e-3


def test_on_a_circle_the_acceleration_over_the_socket_is_v_omega_pointing_at_the_centre(rig):
    cfg = config(
        sim_noise="ideal",
        profile="circle",
        start_pos_m="[0.5, -0.5]",
        start_yaw_deg=-30.0,
        odom_origin_in_world="[0.5, -0.5, -30.0]",
    )
    server, client = rig(cfg, drive="profile")
    # The alpha-beta speed filter (beta 0.05) needs ~1.5 s to forget the start-up ramp's v_dot.
    wait_for(lambda: CLOCK.now() > server.t0_s + 2.0, what="the speed filter to settle")
    st = client.state(CLOCK.now())
    v, w = 0.15, 0.3
    assert np.linalg.norm(st.acc_m_s2) == pytest.approx(v * w, rel=0.05)
    yaw0 = math.radians(-30.0)  # the circle's centre is v/ω to the left of the start pose
    centre = np.array([0.5 - v / w * math.sin(yaw0), -0.5 + v / w * math.cos(yaw0), 0.0])
    to_centre = centre - st.pos_m
    assert np.linalg.norm(to_centre) == pytest.approx(v / w, abs=0.01)
    assert np.dot(to_centre, st.acc_m_s2) / np.linalg.norm(to_centre) / np.linalg.norm(st.acc_m_s2) > 0.99


def test_a_stall_makes_the_target_stale_and_it_recovers_when_odometry_returns(rig):
    cfg = config(sim_noise="ideal")
    server, client = rig(cfg)
    server.set_fault("stall", 1.0)
    wait_for(lambda: not client.state(CLOCK.now()).valid, what="stale")
    st = client.state(CLOCK.now())
    assert st.reason == "stale" and st.age_s > cfg.target.stale_hold_s
    wait_for(lambda: client.state(CLOCK.now()).valid, what="fresh odometry")


def test_a_robot_clock_jump_resets_the_estimator_and_ages_stay_true(rig):
    server, client = rig(config(sim_noise="ideal", sim_clock_offset_s=-3600.0))
    assert client.state(CLOCK.now()).age_s < 0.5  # a robot clock an hour behind is fine (today <= 0.05 s)
    server.set_fault("clock_jump", 10.0)
    wait_for(lambda: client.health()["resets"]["clock_jump"] >= 1, what="a clock-jump reset")
    n = client.health()["accepted"]
    wait_for(lambda: client.health()["accepted"] > n + 2, what="samples after the jump")
    st = client.state(CLOCK.now())
    assert st.valid and st.age_s < 0.5  # not the 10 s jump (today <= 0.05 s)


def test_reordered_messages_are_dropped_as_out_of_order(rig):
    server, client = rig(config(sim_noise="ideal"))
    server.set_fault("reorder", 3)
    wait_for(lambda: drops(client).get("out_of_order", 0) >= 3, what="three out-of-order drops")
    assert client.state(CLOCK.now()).valid


def test_a_cmd_vel_type_mismatch_is_reported_by_the_server_as_an_error_status(rig):
    server_cfg = config(sim_noise="ideal")
    client_cfg = config(cmd_vel_type="geometry_msgs/TwistStamped")
    server, client = rig(server_cfg, client_cfg=client_cfg)
    wait_for(lambda: client.health()["status"].get("error", 0) >= 1, what="an error status")
    assert client.health()["drops"] == {}


def test_twist_stamped_commands_drive_a_jazzy_robot(rig):
    cfg = config(cmd_vel_type="geometry_msgs/TwistStamped", sim_noise="ideal", profile="circle")
    server, client = rig(cfg)
    client.start(CLOCK.now())
    wait_for(lambda: server.last_cmd == pytest.approx((0.15, 0.3)), what="a TwistStamped command")
    assert client.health()["status"].get("error", 0) == 0


def test_opening_a_ws_source_with_nothing_listening_fails_fast_with_target_error():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    cfg = config(connect_timeout_s=0.5)
    t0 = time.monotonic()
    with pytest.raises(TargetError, match="no rosbridge connection"):
        open_target(f"ws://127.0.0.1:{port}", RunContext(cfg, CLOCK))
    assert time.monotonic() - t0 < 5.0  # connect_timeout_s 0.5 s: today 0.52 s; a hang or retry loop breaks it


def test_the_ws_backend_opens_through_the_registry_and_is_a_target_source():
    cfg = config(sim_noise="ideal")
    with start_rosbridge_sim(cfg) as server:
        source = open_target(server.url, RunContext(cfg, CLOCK))
        try:
            assert isinstance(source, TargetSource)
            assert source.wait_ready(3.0)
            assert source.state(CLOCK.now()).valid
        finally:
            source.close()


def test_a_configured_stall_event_fires_relative_to_the_first_cmd_vel(rig):
    cfg = config(sim_noise="ideal", sim_events="[{t_s: 0.3, fault: stall, value: 1.0}]")
    server, client = rig(cfg)
    time.sleep(0.5)  # no /cmd_vel yet: the event must not fire
    assert client.state(CLOCK.now()).valid
    client.start(CLOCK.now())
    wait_for(lambda: not client.state(CLOCK.now()).valid, what="the scheduled stall")
    assert server.stats()["fault_stall"] == 1
    wait_for(lambda: client.state(CLOCK.now()).valid, what="odometry after the stall")
