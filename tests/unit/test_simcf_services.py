"""Each CRTP port service of the simulated Crazyflie answers its packets as the firmware does;
the firmware timers and the UDP transport apply their rules (fed directly, no cflib)."""

import dataclasses
import math
import random
import select
import socket
import struct

import numpy as np
import pytest

from groundstation.config import load_config
from gs_drivers.sim.crazyflie import crtp
from gs_drivers.sim.crazyflie.faults import NO_FAULTS, FaultInjector
from gs_drivers.sim.crazyflie.model import CrazyflieFleet
from gs_drivers.sim.crazyflie.services import (
    ALL_SERVICES,
    Firmware,
    HighLevelCommanderService,
    LegacyCommanderService,
    LinkService,
    LocalizationService,
    LogService,
    MemoryService,
    ParamService,
    PlatformService,
    SupervisorService,
)
from gs_drivers.sim.crazyflie.services.log_values import log_values
from gs_drivers.sim.crazyflie.state import UavState
from gs_drivers.sim.crazyflie.timers import HOST_TIMEOUT_S, FirmwareTimers
from gs_drivers.sim.crazyflie.toc import LOG_INDEX, LOG_TOC_CRC, LOG_VARS, PARAM_INDEX, PARAMS
from gs_drivers.sim.crazyflie.transport import Endpoint, UdpTransport


class Rig:
    """Two simulated UAVs' firmware state and a reply function that records (uav, port, ch, payload)."""

    def __init__(self, faults=None):
        self.sim_cfg = load_config().sim
        self.fleet = CrazyflieFleet([[0, 0, 0], [1, 0, 0]], self.sim_cfg, np.random.default_rng(0))
        self.replies = []
        self.fw = Firmware(
            self.fleet, self.sim_cfg, lambda u, port, ch, p, now: self.replies.append((u.name, port, ch, p)), 0.0
        )
        self.uavs = []
        for k in range(2):
            fl = dataclasses.asdict(NO_FAULTS) | ((faults or {}) if k == 0 else {})
            self.uavs.append(UavState(f"cf{k + 1}", k, fl, Endpoint(f"cf{k + 1}", k, fl, random.Random(k))))
            self.fleet.reset_estimator(k, (0.0, 0.0, 0.0))

    def ask(self, service_cls, ch, payload, now=0.0, k=0):
        self.replies.clear()
        service_cls(self.fw).handle(self.uavs[k], ch, payload, now)
        return [(port, c, p) for _, port, c, p in self.replies]


@pytest.fixture
def rig():
    return Rig()


def test_every_port_has_exactly_one_service():
    ports = [cls.port for cls in ALL_SERVICES]
    assert sorted(ports) == sorted(set(ports))
    assert crtp.PORT_MEM in ports and crtp.PORT_LOG in ports and crtp.PORT_PARAM in ports


def test_link_control_echoes_names_itself_and_answers_the_scan_probe(rig):
    assert rig.ask(LinkService, crtp.CH_LINK_ECHO, b"abc") == [(crtp.PORT_LINK, 0, b"abc")]
    [(_, _, source)] = rig.ask(LinkService, crtp.CH_LINK_SOURCE, b"")
    assert source.startswith(crtp.LINK_SOURCE_MAGIC) and len(source) == crtp.MAX_PAYLOAD
    assert rig.ask(LinkService, crtp.CH_LINK_NULL, b"") == [(crtp.PORT_LINK, crtp.CH_LINK_NULL, b"")]
    assert rig.ask(LinkService, crtp.CH_LINK_NULL, b"x") == []


def test_the_platform_reports_protocol_12_and_memory_lists_trajectory_tester_deck_and_one_wire(rig):
    [(_, _, p)] = rig.ask(PlatformService, 1, b"\x00")
    assert struct.unpack("<Bi", p) == (0, 12)
    assert rig.ask(MemoryService, 0, b"\x01") == [(crtp.PORT_MEM, 0, b"\x01\x04")]
    [(_, _, p)] = rig.ask(MemoryService, 0, b"\x02\x00")
    assert p[:7] == bytes((2, 0, 0x12)) + struct.pack("<I", 4096) and len(p) == 15  # 8 serial bytes at least
    assert rig.ask(MemoryService, 1, b"\x01") == []


def test_the_log_toc_info_gives_the_count_and_crc(rig):
    [(_, _, p)] = rig.ask(LogService, crtp.CH_TOC, bytes((crtp.TOC_GET_INFO_V2,)))
    assert struct.unpack("<BHIBB", p)[:3] == (3, len(LOG_VARS), LOG_TOC_CRC)


def _triplet(fetch, var):
    return bytes((fetch, var & 0xFF, var >> 8))


def test_a_log_block_is_created_started_with_its_period_and_refused_when_too_big(rig):
    u = rig.uavs[0]
    create = bytes((crtp.LOG_CREATE_BLOCK_V2, 1)) + _triplet(7, 0) + _triplet(7, 1)
    assert rig.ask(LogService, crtp.CH_LOG_CONTROL, create) == [(crtp.PORT_LOG, 1, bytes((6, 1, 0)))]
    start = bytes((crtp.LOG_START_V2, 1)) + struct.pack("<H", 50)
    assert rig.ask(LogService, crtp.CH_LOG_CONTROL, start, now=2.0) == [(crtp.PORT_LOG, 1, bytes((8, 1, 0)))]
    assert (
        u.blocks[1].running
        and u.blocks[1].period_s == pytest.approx(0.05)
        and u.blocks[1].next_s == pytest.approx(2.05)
    )
    big = bytes((crtp.LOG_CREATE_BLOCK_V2, 2)) + b"".join(_triplet(7, v) for v in range(7))
    assert rig.ask(LogService, crtp.CH_LOG_CONTROL, big)[0][2] == bytes((6, 2, crtp.E2BIG))
    assert 2 not in u.blocks
    assert rig.ask(LogService, crtp.CH_LOG_CONTROL, bytes((crtp.LOG_START, 9, 10)))[0][2] == bytes((3, 9, crtp.ENOENT))
    assert rig.ask(LogService, crtp.CH_LOG_CONTROL, bytes((0x7F, 1))) == []  # unknown command: no answer


def test_log_data_carries_the_block_id_the_ms_timestamp_and_the_values(rig):
    u = rig.uavs[0]
    rig.ask(LogService, crtp.CH_LOG_CONTROL, bytes((crtp.LOG_CREATE_BLOCK_V2, 4)) + _triplet(7, LOG_INDEX["pm.vbat"]))
    rig.replies.clear()
    LogService(rig.fw).emit([(u, 4, u.blocks[4])], rig.uavs, now=1.234)
    [(_, port, ch, p)] = rig.replies
    bid, ts, vbat = struct.unpack("<B3sf", p)
    assert (port, ch, bid, int.from_bytes(ts, "little")) == (crtp.PORT_LOG, crtp.CH_LOG_DATA, 4, 1234)
    assert vbat == pytest.approx(rig.fleet.battery_v[0], abs=0.05)


def test_log_values_are_in_toc_order_with_integers_clipped_and_nan_integers_zero(rig):
    rig.fleet.est_nan[1] = True
    values = log_values(rig.fw, rig.uavs)
    assert values.shape == (2, len(LOG_VARS))
    z, z_mm = LOG_INDEX["stateEstimate.z"], LOG_INDEX["stateEstimateZ.z"]
    assert values[0, z_mm] == np.round(values[0, z] * 1000)
    assert math.isnan(values[1, z]) and values[1, z_mm] == 0
    assert 0 <= values[0, LOG_INDEX["pm.batteryLevel"]] <= 100
    assert int(values[0, LOG_INDEX["supervisor.info"]]) >> crtp.SB_CAN_FLY & 1


def test_a_param_read_honours_the_missing_flow_deck_and_a_refused_write_gets_no_answer():
    rig = Rig({"flow_deck_missing": True})
    idx = PARAM_INDEX["deck.bcFlow2"]
    [(_, _, p)] = rig.ask(ParamService, crtp.CH_READ, struct.pack("<H", idx))
    assert p == struct.pack("<HBB", idx, 0, 0)
    [(_, _, p)] = rig.ask(ParamService, crtp.CH_READ, struct.pack("<H", idx), k=1)
    assert p == struct.pack("<HBB", idx, 0, 1)
    assert rig.ask(ParamService, crtp.CH_WRITE, struct.pack("<HB", idx, 1)) == []
    [(_, _, p)] = rig.ask(ParamService, crtp.CH_READ, struct.pack("<H", len(PARAMS)))
    assert p == struct.pack("<HB", len(PARAMS), crtp.ENOENT)


def test_reset_estimation_moves_the_estimate_to_the_initial_position_and_reads_back_zero(rig):
    u = rig.uavs[1]  # truly at (1, 0, 0)
    write = struct.pack("<Hf", PARAM_INDEX["kalman.initialX"], 3.0)
    assert rig.ask(ParamService, crtp.CH_WRITE, write, k=1) == [(crtp.PORT_PARAM, 2, write)]
    rig.ask(ParamService, crtp.CH_WRITE, struct.pack("<HB", PARAM_INDEX["kalman.resetEstimation"], 1), k=1)
    np.testing.assert_allclose(rig.fleet.pos[1] - rig.fleet.est_origin[1], [3.0, 0.0, 0.0])
    assert u.param("kalman.resetEstimation") == 0.0


def test_writing_stabilizer_controller_switches_the_simulated_controller(rig):
    """The firmware defaults to the PID; a write of 2 selects Mellinger, 0 (auto) the PID again."""
    assert rig.fleet.controller[1] == 1
    rig.ask(ParamService, crtp.CH_WRITE, struct.pack("<HB", PARAM_INDEX["stabilizer.controller"], 2), k=1)
    assert rig.fleet.controller[1] == 2 and rig.fleet.controller[0] == 1
    rig.ask(ParamService, crtp.CH_WRITE, struct.pack("<HB", PARAM_INDEX["stabilizer.controller"], 0), k=1)
    assert rig.fleet.controller[1] == 1


def test_a_high_level_go_to_of_no_duration_is_accepted_as_the_firmware_does_and_other_groups_are_ignored(rig):
    # crtp_commander_high_level.c has no duration check (the planner's T <= 0 branch jumps to the goal)
    go_to = struct.pack("<BBBBfffff", crtp.HL_GO_TO_2, 0, 0, 0, 1.0, 0.0, 0.5, 0.0, 0.0)
    assert rig.ask(HighLevelCommanderService, 0, go_to) == [(crtp.PORT_HL, 0, go_to[:3] + b"\0")]
    rig.ask(HighLevelCommanderService, 0, struct.pack("<BB", crtp.HL_STOP, 0))
    rig.ask(HighLevelCommanderService, 0, struct.pack("<BB", crtp.HL_SET_GROUP_MASK, 0b01))
    assert rig.uavs[0].param("hlCommander.groupmask") == 1
    takeoff_group_2 = struct.pack("<BBff?f", crtp.HL_TAKEOFF_2, 0b10, 0.5, 0.0, True, 1.0)
    assert rig.ask(HighLevelCommanderService, 0, takeoff_group_2) == [(crtp.PORT_HL, 0, takeoff_group_2[:3] + b"\0")]
    assert rig.uavs[0].last_setpoint.cmd == crtp.HL_STOP  # the takeoff was answered, not flown
    rig.fleet.step_to(1.0)
    assert rig.fleet.pos[0, 2] == 0.0


def test_a_zero_thrust_legacy_setpoint_stops_the_motors_and_keeps_its_attitude(rig):
    rig.fleet.hl_takeoff(0, 0.0, 0.5, 1.0)
    rig.fleet.step_to(0.5)
    rig.ask(LegacyCommanderService, 0, struct.pack("<fffH", 2.0, -3.0, 0.0, 0))
    assert not rig.fleet.motors_on[0] and rig.uavs[0].ctrl_rp_deg == (2.0, -3.0)


def test_the_supervisor_reports_its_bitfield_and_the_watchdog_stops_an_unrenewed_uav(rig):
    [(_, _, p)] = rig.ask(SupervisorService, 0, bytes((crtp.SUP_GET_STATE_BITFIELD,)))
    head, bits = struct.unpack("<BH", p)
    assert head == 0x8C and bits >> crtp.SB_CAN_FLY & 1 and not bits >> crtp.SB_IS_LOCKED & 1
    # The supervisor checks the emergency-stop watchdog at its 25 Hz ticks: not renewed within 1 s of
    # the notification -> emergency stop (ExceptFreeFall, then Locked). Issue 13 moved the watchdog
    # from the mock's timers into the firmware supervisor; ticks 40 ms apart set the tolerance.
    rig.ask(LocalizationService, 1, bytes((crtp.SUP_CMD_EMERGENCY_STOP_WATCHDOG,)), now=1.0)
    transport = UdpTransport("127.0.0.1", [u.link for u in rig.uavs], lambda *a: None, lambda ep: None)
    faults = FaultInjector(rig.uavs, rig.fleet, transport, (), 0.0)
    timers = FirmwareTimers(rig.uavs, rig.fleet, faults, LogService(rig.fw), 0.0)
    timers.tick(1.95)
    assert not rig.fleet.locked[0]
    timers.tick(2.05)
    assert rig.fleet.locked[0] and not rig.fleet.locked[1]
    assert rig.fleet.supervisor.info[0] >> crtp.SB_IS_LOCKED & 1 and not rig.fleet.motors_on[0]
    transport.close()


def test_the_timers_send_due_blocks_once_per_period_and_drop_them_after_the_host_timeout(rig):
    u = rig.uavs[0]
    rig.ask(LogService, crtp.CH_LOG_CONTROL, bytes((crtp.LOG_CREATE_BLOCK_V2, 1)) + _triplet(7, 0))
    rig.ask(LogService, crtp.CH_LOG_CONTROL, bytes((crtp.LOG_START_V2, 1)) + struct.pack("<H", 100), now=0.0)
    u.last_rx_s = 0.0
    transport = UdpTransport("127.0.0.1", [x.link for x in rig.uavs], lambda *a: None, lambda ep: None)
    timers = FirmwareTimers(
        rig.uavs, rig.fleet, FaultInjector(rig.uavs, rig.fleet, transport, (), 0.0), LogService(rig.fw), 0.0
    )
    rig.replies.clear()
    for k in range(1, 51):  # 0.5 s of 10 ms ticks
        timers.tick(k * 0.01)
    assert len(rig.replies) == 5
    timers.tick(HOST_TIMEOUT_S + 0.02)
    assert u.blocks == {}


def test_the_transport_loses_only_streamed_packets_both_ways_and_silent_drops_everything():
    fl = dataclasses.asdict(NO_FAULTS) | {"loss": 1.0}
    ep = Endpoint("cf1", 0, fl, random.Random(0))
    got = []
    transport = UdpTransport("127.0.0.1", [ep], lambda e, data, now: got.append(data), lambda e: None)
    transport.bind_all(0)
    client = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    client.settimeout(2.0)
    param_read = bytes((crtp.header(crtp.PORT_PARAM, 1),)) + b"\x00\x00"
    try:
        client.sendto(bytes((crtp.header(crtp.PORT_GENERIC, 0),)) + b"\x00", ("127.0.0.1", ep.port))
        client.sendto(param_read, ("127.0.0.1", ep.port))
        while ep.rx + ep.dropped < 2:
            select.select([ep.sock], [], [], 2.0)
            transport._drain(ep, 0.0)
        assert got == [param_read] and ep.dropped == 1  # the setpoint was lost on its way in
        transport.send(ep, crtp.PORT_LOG, crtp.CH_LOG_DATA, b"\x01", 0.0)  # streamed: lost
        transport.send(ep, crtp.PORT_PARAM, 1, b"\x02", 0.0)  # request/response: never lost
        assert client.recv(64) == bytes((crtp.header(crtp.PORT_PARAM, 1),)) + b"\x02"
        assert ep.dropped == 2 and ep.tx == 1
        fl["silent"] = True
        transport.send(ep, crtp.PORT_PARAM, 1, b"\x03", 0.0)
        assert ep.tx == 1
    finally:
        client.close()
        transport.close_all()
        transport.close()


def test_the_transport_sees_a_closed_host_socket_by_the_bounce_and_a_quiet_open_one_keeps_its_blocks(rig):
    ep = Endpoint("cf1", 0, dataclasses.asdict(NO_FAULTS), random.Random(0))
    transport = UdpTransport("127.0.0.1", [ep], lambda e, data, now: None, lambda e: None)
    transport.bind_all(0)
    if not transport.detects_closed_host:
        transport.close_all()
        transport.close()
        pytest.skip("no IP_RECVERR on this platform: a quiet host counts as gone")
    client = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        client.sendto(b"\xff", ("127.0.0.1", ep.port))
        select.select([ep.sock], [], [], 2.0)
        transport._drain(ep, 0.0)
        assert ep.host_open
        client.close()
        for _ in range(3):  # loopback reports the port unreachable at once; the 2nd send sees it
            transport.send(ep, crtp.PORT_LOG, crtp.CH_LOG_DATA, b"\x01", 0.0)
        assert not ep.host_open
    finally:
        client.close()
        transport.close_all()
        transport.close()
    # The timers: an open host is polled (its blocks survive silence), a `silent` one is not.
    u = rig.uavs[0]
    rig.ask(LogService, crtp.CH_LOG_CONTROL, bytes((crtp.LOG_CREATE_BLOCK_V2, 1)) + _triplet(7, 0))
    rig.ask(LogService, crtp.CH_LOG_CONTROL, bytes((crtp.LOG_START_V2, 1)) + struct.pack("<H", 100), now=0.0)
    u.last_rx_s, u.link.host_open = 0.0, True
    timers = FirmwareTimers(
        rig.uavs, rig.fleet, FaultInjector(rig.uavs, rig.fleet, transport, (), 0.0), LogService(rig.fw), 0.0
    )
    timers.tick(3 * HOST_TIMEOUT_S)
    assert 1 in u.blocks
    u.faults["silent"] = True
    timers.tick(4.0 * HOST_TIMEOUT_S + 0.02)
    assert u.blocks == {}
