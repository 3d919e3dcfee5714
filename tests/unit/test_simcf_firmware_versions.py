"""The port services answer as the emulated firmware release does (sim.firmware, sim.platform), and
packets of the wrong size do what they do on the firmware (issue 13 items 3, 4, 8).

Expected bytes come from crazyflie-firmware 2026.08 and 2025.12 (crtp_supervisor.c, platformservice.c,
crtp_commander_generic.c, crtp_commander.c)."""

import dataclasses
import random
import struct

import numpy as np
import pytest

from groundstation.config import load_config
from gs_drivers.sim.crazyflie import crtp
from gs_drivers.sim.crazyflie.faults import NO_FAULTS
from gs_drivers.sim.crazyflie.model import CrazyflieFleet
from gs_drivers.sim.crazyflie.services import (
    Firmware,
    GenericCommanderService,
    LocalizationService,
    PlatformService,
    SupervisorService,
)
from gs_drivers.sim.crazyflie.services.base import FirmwareAssert
from gs_drivers.sim.crazyflie.state import UavState
from gs_drivers.sim.crazyflie.transport import Endpoint


def rig(firmware="2026.08", platform="cf2"):
    cfg = dataclasses.replace(load_config().sim, firmware=firmware, platform=platform)
    fleet = CrazyflieFleet([[0, 0, 0]], cfg, np.random.default_rng(0))
    replies = []
    fw = Firmware(fleet, cfg, lambda u, port, ch, p, now: replies.append((port, ch, p)), 0.0)
    fl = dataclasses.asdict(NO_FAULTS)
    u = UavState("cf1", 0, fl, Endpoint("cf1", 0, fl, random.Random(0)))

    def ask(cls, ch, payload, now=0.0):
        replies.clear()
        cls(fw).handle(u, ch, payload, now)
        return list(replies)

    return fleet, ask


@pytest.mark.parametrize(("firmware", "protocol"), [("2026.08", 12), ("2025.12", 10), ("2024.10", 8)])
def test_the_platform_reports_the_release_protocol(firmware, protocol):
    _, ask = rig(firmware)
    [(port, ch, p)] = ask(PlatformService, 1, b"\x00")
    assert (port, ch) == (crtp.PORT_PLATFORM, 1) and struct.unpack("<Bi", p) == (0, protocol)


def test_a_brushless_is_armed_on_the_supervisor_port_at_12_and_cf2_auto_arms():
    fleet, ask = rig("2026.08", "cf21bl")
    assert not fleet.can_fly[0] and fleet.motors_blocked[0]
    [(_, _, p)] = ask(SupervisorService, 0, bytes((crtp.SUP_GET_STATE_BITFIELD,)))
    bits = struct.unpack("<BH", p)[1]
    assert bits & 1 and not bits & 0b1110  # can be armed; not armed, no auto-arm, cannot fly
    assert ask(SupervisorService, 1, b"\x01\x01") == [(crtp.PORT_SUPERVISOR, 1, b"\x81\x01\x01")]
    fleet.step_to(0.2)
    assert fleet.can_fly[0]
    cf2, _ = rig("2026.08", "cf2")
    assert cf2.can_fly[0] and cf2.supervisor.info[0] & 0b1110 == 0b1110


def test_before_protocol_12_the_supervisor_port_is_silent_and_arming_answers_two_bytes():
    fleet, ask = rig("2025.12", "cf21bl")
    assert ask(SupervisorService, 0, bytes((crtp.SUP_GET_STATE_BITFIELD,))) == []
    assert ask(SupervisorService, 1, b"\x01\x01") == [] and not fleet.supervisor.armed[0]
    assert ask(PlatformService, 0, b"\x01\x01") == [(crtp.PORT_PLATFORM, 0, b"\x01\x01")]
    fleet.step_to(0.2)
    assert fleet.can_fly[0]
    _, ask12 = rig("2026.08", "cf21bl")
    assert ask12(PlatformService, 0, b"\x01") == [(crtp.PORT_PLATFORM, 0, b"\x01\x00\x00")]  # no do-arm byte


@pytest.mark.parametrize("firmware", ["2026.08", "2025.12"])
def test_the_legacy_emergency_stop_on_the_localization_port_locks_in_every_release(firmware):
    fleet, ask = rig(firmware)
    ask(LocalizationService, 1, b"\x03")
    fleet.step_to(0.1)
    assert fleet.locked[0] and fleet.supervisor.locked[0] and not fleet.can_fly[0]


def test_wrong_sizes_assert_and_an_unknown_setpoint_type_stops_the_motors():
    fleet, ask = rig()
    with pytest.raises(FirmwareAssert):
        ask(GenericCommanderService, 0, b"")
    with pytest.raises(FirmwareAssert):
        ask(GenericCommanderService, 0, bytes((crtp.SP_HOVER,)) + bytes(12))  # 12 of 16 bytes
    with pytest.raises(FirmwareAssert):
        ask(GenericCommanderService, 1, bytes((crtp.META_NOTIFY_SETPOINT_STOP,)))  # no uint32
    ask(
        GenericCommanderService, 0, bytes((crtp.SP_POSITION,)) + struct.pack("<fff", 0.0, 0.0, 0.5)
    )  # short: not checked
    assert fleet.motors_on[0]
    ask(GenericCommanderService, 0, b"\x2a" + bytes(4))  # no decoder: the zeroed setpoint
    assert not fleet.motors_on[0]


def test_the_server_reboots_a_uav_whose_firmware_asserts():
    import time

    from gs_drivers.sim.crazyflie.server import CrtpServer

    server = CrtpServer(["cf1"], [[0.0, 0.0, 0.0]], load_config().sim, base_port=0)
    try:
        u = server.uavs[0]
        u.set_param("hlCommander.groupmask", 3.0)
        now = time.monotonic()
        server._on_packet(u.link, bytes((crtp.header(crtp.PORT_GENERIC, 0),)), now)  # empty setpoint: ASSERT
        assert server.fleet.supervisor_state_name(0) == "NOT_INITIALIZED" and not server.fleet.motors_on[0]
        assert u.param("hlCommander.groupmask") == 0.0  # parameters back to their defaults
    finally:
        server.stop()
