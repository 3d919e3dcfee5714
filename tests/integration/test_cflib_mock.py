"""The simulated Crazyflie over real cflib on loopback UDP, and the cflib driver on top of it.

Everything talks to 127.0.0.1 on free ports; every wait has a deadline.
"""

from __future__ import annotations

import dataclasses
import json
import socket
import time
from pathlib import Path

import numpy as np
import pytest

from groundstation.core.clock import RealClock
from groundstation.core.errors import NotSupportedError
from groundstation.core.interfaces import RunContext
from groundstation.core.types import FailMode, SetpointBatch, SetpointKind
from gs_drivers.cflib.factory import open_cflib_swarm
from gs_drivers.sim.crazyflie import crtp
from gs_drivers.sim.crazyflie.mock import start_mock
from gs_drivers.sim.crazyflie.toc import LOG_TOC_CRC, PARAM_TOC_CRC
from tests.golden import golden_path
from tests.integration._mock_helpers import CONNECT_TIMEOUT_S, mock_config, mock_shared, open_raw_cf, wait_until

pytestmark = pytest.mark.integration


@pytest.fixture
def make_mock():
    started = []

    def make(n_uavs=3, overrides=()):
        cfg = mock_config(n_uavs, overrides)
        mock = start_mock(cfg, base_port=0)
        started.append(mock)
        return cfg, mock

    yield make
    for m in started:
        m.stop()


@pytest.fixture
def raw_cfs():
    opened = []

    def open_(uri, **kw):
        cf = open_raw_cf(uri, **kw)
        opened.append(cf)
        return cf

    yield open_
    for cf in opened:
        cf.close_link()


@pytest.fixture(
    params=[
        pytest.param((True, "spawn"), id="link_process-spawn"),
        pytest.param((True, "fork"), id="link_process-fork", marks=pytest.mark.slow),  # Linux's default: -m slow
        pytest.param((False, None), id="in_process"),
    ],
)
def make_link(request):
    """The cflib driver both ways: in a child process (radio.link_process, the default), started with
    either start method (radio.start_method), and in this one."""
    links = []
    link_process, start_method = request.param

    def make(cfg, mock, shared_mock=True):
        radio = dataclasses.replace(cfg.radio, link_process=link_process, start_method=start_method)
        cfg = dataclasses.replace(cfg, radio=radio)
        ctx = RunContext(cfg, RealClock(), mock_shared(mock) if shared_mock else {})
        link = open_cflib_swarm(mock.uris, ctx)
        links.append(link)
        return link, ctx

    yield make
    for link in links:
        link.close()


def _last(mock, name, kind):
    def check():
        sp = mock.stats(name)["last_setpoint"]
        matches = sp == kind if isinstance(kind, str) else isinstance(sp, kind)
        return sp if matches else None

    return check


def _hover(link, cfg, names, height_m=0.5, n_ticks=10) -> float:
    """Stream position setpoints at 20 Hz; return the monotonic time of the last one."""
    pos = np.array([cfg.uavs[n].initial_pos_m for n in names], float)
    pos[:, 2] = height_m
    z = np.zeros_like(pos)
    for k in range(n_ticks):
        if k:
            time.sleep(0.05)
        link.send(SetpointBatch(tuple(names), SetpointKind.POSITION, pos, z, z))
        t_last = time.monotonic()
    return t_last


def _take_off(link, cfg, height_m=0.5):
    link.takeoff(link.names, height_m, 1.0)
    ok = wait_until(lambda: np.all(link.read(time.monotonic()).pos_m[:, 2] > height_m - 0.08), 4.0)
    assert ok, link.read(time.monotonic()).pos_m


def test_a_null_packet_probe_gets_an_answer_like_cflibs_udp_scan(make_mock):
    _, mock = make_mock(1)
    port = int(mock.uris["cf1"].rsplit(":", 1)[1])
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.settimeout(2.0)
        s.connect(("127.0.0.1", port))
        s.send(b"\xff")
        reply = s.recv(64)
        assert crtp.split_header(reply[0]) == (crtp.PORT_LINK, crtp.CH_LINK_NULL)


def test_cflib_connects_and_streams_a_log_block_at_the_requested_period(make_mock, raw_cfs):
    from cflib.crazyflie.log import LogConfig

    _, mock = make_mock(1)
    cf = raw_cfs(mock.uris["cf1"])
    got = []
    lc = LogConfig("t", period_in_ms=50)
    for v in ("stateEstimate.x", "stateEstimate.z", "pm.vbat", "range.zrange", "motion.squal", "kalman.varPX"):
        lc.add_variable(v)
    lc.data_received_cb.add_callback(lambda ts, data, conf: got.append((ts, data)))
    cf.log.add_config(lc)
    lc.start()
    assert wait_until(lambda: len(got) >= 21, 3.0)
    periods_ms = np.diff([ts for ts, _ in got[:21]])
    assert np.median(periods_ms) == pytest.approx(50, abs=10)  # today 49-50 ms; a wrong period is 25 or 100
    _, last = got[-1]
    assert 3.9 < last["pm.vbat"] < 4.2  # a charged battery, on the ground
    assert abs(last["stateEstimate.z"]) < 0.05 and last["range.zrange"] < 20
    lc.stop()
    assert wait_until(lambda: mock.stats("cf1")["log_blocks_running"] == 0, 2.0)


def test_the_toc_cache_is_written_per_crc_and_a_second_connect_skips_the_download(make_mock, raw_cfs, tmp_path):
    _, mock = make_mock(1)
    raw_cfs(mock.uris["cf1"], rw_cache=str(tmp_path))
    assert (tmp_path / f"{LOG_TOC_CRC:08X}.json").is_file()
    assert (tmp_path / f"{PARAM_TOC_CRC:08X}.json").is_file()
    rx_first = mock.stats("cf1")["rx"]
    raw_cfs(mock.uris["cf1"], rw_cache=str(tmp_path))
    rx_second = mock.stats("cf1")["rx"] - rx_first
    assert rx_second < rx_first - 30  # no TOC item requests the second time


def test_param_writes_are_echoed_and_reset_estimation_uses_the_initial_position(make_mock, raw_cfs):
    _, mock = make_mock(1)
    cf = raw_cfs(mock.uris["cf1"])
    echoes = []
    cf.param.add_update_callback(group="kalman", name="resetEstimation", cb=lambda n, v: echoes.append(v))
    cf.param.set_value("stabilizer.estimator", "2")
    cf.param.set_value("kalman.initialX", "1.5")
    cf.param.set_value("kalman.initialY", "-0.25")
    cf.param.set_value("kalman.initialZ", "0.0")
    cf.param.set_value("kalman.resetEstimation", "1")
    cf.param.set_value("kalman.resetEstimation", "0")
    assert wait_until(lambda: len(echoes) == 2, 2.0)
    assert cf.param.get_value("kalman.initialX") == "1.5"
    start = np.asarray(mock.true_positions()[0])
    assert np.allclose(mock.stats("cf1")["est_origin_m"], start - (1.5, -0.25, 0.0), atol=1e-6)
    with pytest.raises(AttributeError):
        cf.param.set_value("deck.bcFlow2", "0")  # read-only in the TOC, as on a real Crazyflie


# Firmware golden data (see its README), in the shared folder beside the checkout; absent in a
# user's clone, where the test that needs it skips.
QUATCOMPRESS = golden_path("quatcompress.json") or Path("/absent/quatcompress.json")


def _quatcompress_bound(data: dict) -> float:
    """The largest error (any element, q or -q) of the firmware's own quatcompress -> quatdecompress
    over its golden records: 1.37e-3 (the all-equal edge case), one 9-bit step is 1.38e-3."""
    worst = 0.0
    for r in data["records"] + data["edge_cases"]:
        q, d = np.array(r["q_xyzw"], float), np.array(r["decompressed_xyzw"], float)
        worst = max(worst, min(np.abs(d - q).max(), np.abs(d + q).max()))
    return worst


def test_a_full_state_quaternion_arrives_within_the_firmwares_quatcompress_bound(make_mock, raw_cfs):
    if not QUATCOMPRESS.is_file():
        pytest.skip(f"firmware golden data {QUATCOMPRESS} is absent: no quatcompress bound to check against")
    data = json.loads(QUATCOMPRESS.read_text())
    bound = _quatcompress_bound(data)
    _, mock = make_mock(1)
    cf = raw_cfs(mock.uris["cf1"])
    sent_xyzw = [(0.0, 0.0, 0.3827, 0.9239)] + [tuple(r["q_xyzw"]) for r in data["records"][:5]]
    for k, q in enumerate(sent_xyzw):
        x_m = 0.01 * (k + 1)  # tells this setpoint from the previous one
        cf.commander.send_full_state_setpoint([x_m, 0.0, 0.5], [0.0] * 3, [0.0] * 3, list(q), 0.0, 0.0, 0.0)
        got = lambda: (sp := _last(mock, "cf1", crtp.FullStateSetpoint)()) and sp.pos_m[0] == pytest.approx(x_m) and sp
        assert wait_until(got, 2.0)
        sent = np.array(q) / np.linalg.norm(q)  # cflib normalises before compressing
        rx = np.array(got().quat_xyzw)
        assert min(np.abs(rx - sent).max(), np.abs(rx + sent).max()) <= bound, (q, rx)  # q or -q: one rotation


def test_every_setpoint_type_is_decoded_as_the_firmware_would(make_mock, raw_cfs):
    _, mock = make_mock(1)
    cf = raw_cfs(mock.uris["cf1"])
    c, hl = cf.commander, cf.high_level_commander

    c.send_position_setpoint(1.0, -2.0, 0.5, 90.0)
    sp = wait_until(_last(mock, "cf1", crtp.PositionSetpoint), 2.0) and _last(mock, "cf1", crtp.PositionSetpoint)()
    assert sp.pos_m == pytest.approx((1.0, -2.0, 0.5)) and sp.yaw_deg == 90.0

    c.send_full_state_setpoint(
        [0.1234, -0.5, 0.75], [0.2, -0.1, 0.05], [0.5, 0.0, -0.25], [0.0, 0.0, 0.3827, 0.9239], 0.0, 0.0, 0.5
    )
    assert wait_until(_last(mock, "cf1", crtp.FullStateSetpoint), 2.0)
    sp = _last(mock, "cf1", crtp.FullStateSetpoint)()
    assert sp.pos_m == pytest.approx((0.123, -0.5, 0.75))  # cflib truncates to mm
    assert sp.vel_m_s == pytest.approx((0.2, -0.1, 0.05), abs=1e-3)
    assert sp.acc_m_s2 == pytest.approx((0.5, 0.0, -0.25))
    assert sp.quat_xyzw == pytest.approx((0.0, 0.0, 0.3827, 0.9239), abs=np.sqrt(0.5) / 511)  # one 9-bit step
    assert sp.rates_rad_s == pytest.approx((0.0, 0.0, 0.5))  # "0.5 deg/s" arrives as 0.5 rad/s

    c.send_velocity_world_setpoint(0.1, 0.2, -0.1, 10.0)
    assert wait_until(_last(mock, "cf1", crtp.VelocityWorldSetpoint), 2.0)
    assert _last(mock, "cf1", crtp.VelocityWorldSetpoint)().vel_m_s == pytest.approx((0.1, 0.2, -0.1))

    c.send_hover_setpoint(0.1, 0.0, 5.0, 0.4)
    assert wait_until(_last(mock, "cf1", crtp.HoverSetpoint), 2.0)
    assert _last(mock, "cf1", crtp.HoverSetpoint)().z_m == pytest.approx(0.4)

    c.send_stop_setpoint()
    assert wait_until(_last(mock, "cf1", crtp.StopSetpoint), 2.0)
    c.send_notify_setpoint_stop()
    assert wait_until(_last(mock, "cf1", "notify_setpoint_stop"), 2.0)

    def hl_cmd(cmd):
        return lambda: isinstance(s := mock.stats("cf1")["last_setpoint"], crtp.HlCommand) and s.cmd == cmd and s

    hl.takeoff(0.5, 2.0, yaw=1.0)
    assert wait_until(hl_cmd(crtp.HL_TAKEOFF_2), 2.0)
    s = hl_cmd(crtp.HL_TAKEOFF_2)()
    assert (s.height_m, s.duration_s) == pytest.approx((0.5, 2.0)) and s.yaw_rad == pytest.approx(1.0)
    hl.go_to(1.0, 1.0, 0.5, 0.5, 3.0, linear=True)
    assert wait_until(hl_cmd(crtp.HL_GO_TO_2), 2.0)
    s = hl_cmd(crtp.HL_GO_TO_2)()
    assert s.pos_m == pytest.approx((1.0, 1.0, 0.5)) and s.linear and s.yaw_rad == pytest.approx(0.5)
    hl.land(0.0, 2.0)
    assert wait_until(hl_cmd(crtp.HL_LAND_2), 2.0)
    hl.stop()
    assert wait_until(hl_cmd(crtp.HL_STOP), 2.0)

    assert not cf.supervisor.is_locked
    cf.supervisor.send_emergency_stop()
    assert wait_until(lambda: mock.stats("cf1")["locked"], 2.0)
    assert wait_until(lambda: cf.supervisor.read_bitfield() & (1 << crtp.SB_IS_LOCKED), 2.0)


def _quiet_log_client(raw_cfs, mock, period_ms=100):
    """A cflib program that starts one log block and then only listens (no ping, no setpoints)."""
    from cflib.crazyflie.log import LogConfig

    cf = raw_cfs(mock.uris["cf1"])
    cf.link_statistics.stop()  # no 10 Hz ping: the host sends nothing once the block runs
    got = []
    lc = LogConfig("t", period_in_ms=period_ms)
    lc.add_variable("stateEstimate.x")
    lc.data_received_cb.add_callback(lambda ts, data, conf: got.append(time.monotonic()))
    cf.log.add_config(lc)
    lc.start()
    assert wait_until(lambda: len(got) >= 2, 3.0)
    return cf, got


@pytest.mark.parametrize("listen_s", [2.5, pytest.param(6.0, marks=pytest.mark.slow)])
def test_a_program_that_only_listens_keeps_getting_log_data_and_a_silent_link_still_resets_it(
    make_mock, raw_cfs, listen_s
):
    # On a radio the Crazyradio polls while the link is open, so the firmware never sees a quiet
    # host; cflib's udp driver does not poll, and the mock polls in its place (timers.py). Before,
    # the blocks were reset 1 s after the last packet from the host. 2.5 s is over twice that.
    _, mock = make_mock(1)
    _, got = _quiet_log_client(raw_cfs, mock)
    t0 = got[-1]
    rx0 = mock.stats("cf1")["rx"]  # after the connect (about 1,400 packets with the firmware's tables)
    time.sleep(listen_s)
    recent = [t for t in got if t > t0]
    assert mock.stats("cf1")["log_blocks_running"] == 1
    assert len(recent) >= 0.8 * listen_s * 10  # 10 Hz, less 20 % for a slow machine
    assert recent[-1] > time.monotonic() - 0.5
    assert mock.stats("cf1")["rx"] - rx0 < 20  # the host really is quiet while it listens
    mock.set_fault("cf1", "silent", True)  # the radio link breaks: the firmware hears nothing
    t_silent = time.monotonic()
    assert wait_until(lambda: mock.stats("cf1")["log_blocks_running"] == 0, 3.0)
    assert time.monotonic() - t_silent > 0.8  # the firmware's 1 s, less the tick and thread timing


def test_log_blocks_stop_one_second_after_the_host_closes_its_socket(make_mock):
    # A program that ended (killed, or its link closed) leaves a closed port: the mock's next log
    # packet to it bounces (ICMP port unreachable) and from then on the host is silent.
    _, mock = make_mock(1)
    port = int(mock.uris["cf1"].rsplit(":", 1)[1])
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.settimeout(2.0)
    s.connect(("127.0.0.1", port))
    create = (crtp.LOG_CREATE_BLOCK_V2, 1, 7, 0, 0)  # block 1: TOC variable 0 fetched as float
    s.send(bytes((crtp.header(crtp.PORT_LOG, crtp.CH_LOG_CONTROL), *create)))
    s.send(bytes((crtp.header(crtp.PORT_LOG, crtp.CH_LOG_CONTROL), crtp.LOG_START, 1, 5)))  # 5 x 10 ms
    assert wait_until(lambda: mock.stats("cf1")["log_blocks_running"] == 1, 2.0)
    s.close()
    t_closed = time.monotonic()
    assert wait_until(lambda: mock.stats("cf1")["log_blocks_running"] == 0, 3.0)
    assert 0.8 < time.monotonic() - t_closed < 2.0  # the firmware's 1 s after the host's last sign of life


def test_the_driver_connects_every_uav_in_the_world_frame_from_different_starts(make_mock, make_link):
    cfg, mock = make_mock(3)
    link, ctx = make_link(cfg, mock)
    assert link.connect(CONNECT_TIMEOUT_S) == {n: None for n in link.names}
    starts = np.array([cfg.uavs[n].initial_pos_m for n in link.names])
    assert len({tuple(s) for s in starts}) == 3
    snap = link.read(ctx.clock.now())
    assert np.allclose(snap.pos_m, starts, atol=0.03)  # world frame, not each UAV's local frame
    assert np.all(snap.age_s < 0.5)
    for n in link.names:
        assert mock.stats(n)["params"]["kalman.initialX"] == pytest.approx(cfg.uavs[n].initial_pos_m[0])


def test_a_uav_whose_link_is_refused_is_reported_while_the_others_connect(make_mock, make_link):
    cfg, mock = make_mock(3, ["mock.uavs={cf2: {faults: {refuse: true}}}"])
    link, ctx = make_link(cfg, mock)
    t0 = time.monotonic()
    result = link.connect(CONNECT_TIMEOUT_S)
    assert time.monotonic() - t0 < 0.8 * CONNECT_TIMEOUT_S  # not waiting it out: today 0.3-2.9 s
    assert result["cf1"] is None and result["cf3"] is None
    assert "refused" in result["cf2"]
    snap = link.read(ctx.clock.now())
    assert np.isinf(snap.stamp_s[1]) and np.all(np.isfinite(snap.stamp_s[[0, 2]]))


def test_the_watchdog_levels_at_half_a_second_and_locks_at_two_when_setpoints_stop(make_mock, make_link):
    cfg, mock = make_mock(1)
    link, ctx = make_link(cfg, mock)
    assert link.connect(CONNECT_TIMEOUT_S) == {"cf1": None}
    _take_off(link, cfg)
    t_last = _hover(link, cfg, ("cf1",), n_ticks=6)
    assert wait_until(lambda: mock.stats("cf1")["leveled"], 1.5)
    t_level = time.monotonic() - t_last
    assert 0.5 <= t_level < 1.5  # today 0.51 s; the bound keeps levelling well before the lock at 2 s
    assert not mock.stats("cf1")["locked"] and mock.true_positions()[0, 2] > 0.3  # levelled, height kept
    assert wait_until(lambda: mock.stats("cf1")["locked"], 2.5)
    t_lock = time.monotonic() - t_last
    assert 2.0 <= t_lock < 3.5  # today 2.006 s
    assert not mock.stats("cf1")["motors_on"]
    assert wait_until(lambda: link.read(ctx.clock.now()).is_locked[0], 1.0)  # seen via supervisor.info


def test_a_silent_link_shows_up_as_a_stale_estimate_while_the_others_stay_fresh(make_mock, make_link):
    cfg, mock = make_mock(3)
    link, ctx = make_link(cfg, mock)
    assert all(v is None for v in link.connect(CONNECT_TIMEOUT_S).values())
    link.inject_fault("cf3", FailMode.LINK)
    t0 = ctx.clock.now()
    assert wait_until(lambda: link.read(ctx.clock.now()).age_s[2] > cfg.detection.stale_s, 2.0)
    snap = link.read(ctx.clock.now())
    assert np.all(snap.age_s[:2] < cfg.detection.stale_s)  # fresh as the mission judges it (today < 0.05 s)
    assert snap.stamp_s[2] < t0 + 0.1  # the stamp is when the last estimate arrived, not now
    assert link.health()["cf3"]["estimate_age_s"] > cfg.detection.stale_s


def test_injected_packet_loss_drops_about_that_share_of_streamed_packets(make_mock, make_link):
    cfg, mock = make_mock(2, ["mock.uavs={cf1: {faults: {loss: 0.3}}}"])
    link, ctx = make_link(cfg, mock)
    assert link.connect(CONNECT_TIMEOUT_S) == {"cf1": None, "cf2": None}  # requests are never lost
    h0 = link.health()
    sp0 = {n: mock.stats(n)["setpoints"] for n in link.names}
    _hover(link, cfg, link.names, height_m=0.0, n_ticks=40)
    assert wait_until(lambda: mock.stats("cf2")["setpoints"] - sp0["cf2"] == 40, 1.0)  # all arrived
    h1 = link.health()
    got = {n: h1[n]["state_packets"] - h0[n]["state_packets"] for n in link.names}
    heard = {n: mock.stats(n)["setpoints"] - sp0[n] for n in link.names}
    assert 0.45 < got["cf1"] / got["cf2"] < 0.9
    assert heard["cf2"] == 40 and 16 < heard["cf1"] < 36
    assert mock.stats("cf1")["dropped"] > 0 and mock.stats("cf2")["dropped"] == 0


def test_a_timed_mock_event_sets_its_fault_at_its_time(make_mock):
    _, mock = make_mock(2, ["mock.events=[{t_s: 0.3, uav: cf2, fault: battery_drain_v_per_min, value: 60.0}]"])
    t0 = time.monotonic()
    assert wait_until(lambda: mock.faults("cf2")["battery_drain_v_per_min"] == 60.0, 3.0)
    assert time.monotonic() - t0 > 0.1  # not at once: today 0.30 s (the mock's clock starts before t0)
    assert mock.faults("cf1")["battery_drain_v_per_min"] == 0.0


def test_motor_and_link_faults_need_the_mock_and_land_is_a_driver_takeover(make_mock, make_link):
    cfg, mock = make_mock(2)
    link, ctx = make_link(cfg, mock, shared_mock=False)
    assert all(v is None for v in link.connect(CONNECT_TIMEOUT_S).values())
    with pytest.raises(NotSupportedError):
        link.inject_fault("cf1", FailMode.MOTORS)
    with pytest.raises(NotSupportedError):
        link.inject_fault("cf1", FailMode.LINK)
    _take_off(link, cfg)
    link.inject_fault("cf1", FailMode.LAND)
    sent_before = mock.stats("cf1")["setpoints"]
    _hover(link, cfg, link.names, n_ticks=10)
    assert mock.stats("cf1")["setpoints"] == sent_before  # the mission's setpoints are dropped for it
    assert wait_until(lambda: link.read(ctx.clock.now()).pos_m[0, 2] < cfg.detection.landed_z_m, 4.0)
    assert link.health()["cf1"]["taken_over"] == 1.0
