"""The memory port (crtp_mem.c and its handlers) and the high-level port's estimator-to-true frame move.

Byte-exact answers as the firmware builds them: the info reply (type, u32 size, at least 8 serial bytes),
reads `[id, addr, status, data]`, writes `[id, addr, status]` with EIO (5) when the handler refuses, the
tester's `addr & 0xff` pattern, the deck memory's version-3 info section, the Flow deck v2's 1-wire
image with the CRCs cflib checks.
"""

import struct
import zlib
from types import SimpleNamespace

import numpy as np
import pytest

from groundstation.config import load_config
from gs_drivers.sim.crazyflie.firmware.hl_commander import HlCommander
from gs_drivers.sim.crazyflie.model import CrazyflieFleet
from gs_drivers.sim.crazyflie.services.base import Firmware
from gs_drivers.sim.crazyflie.services.high_level import to_true_frame
from gs_drivers.sim.crazyflie.services.memory import FLOW2_OW, MemoryService


@pytest.fixture
def mem():
    fleet = CrazyflieFleet([[0, 0, 0]], load_config().sim, np.random.default_rng(0))
    out = []
    fw = Firmware(fleet, None, lambda u, port, ch, p, now: out.append((ch, bytes(p))), 0.0)
    svc = MemoryService(fw)
    u = SimpleNamespace(index=0)

    def ask(ch, payload):
        out.clear()
        svc.handle(u, ch, payload, 0.0)
        return out[0] if out else None

    ask.fleet = fleet
    return ask


def test_the_info_replies_list_four_memories_with_types_sizes_and_serials(mem):
    assert mem(0, b"\x01") == (0, b"\x01\x04")
    types = []
    for k in range(4):
        ch, p = mem(0, bytes((2, k)))
        assert p[:2] == bytes((2, k)) and len(p) >= 15
        types.append((p[2], struct.unpack_from("<I", p, 3)[0]))
    assert types == [(0x12, 4096), (0x15, 0x1000), (0x19, 0x50000000), (0x01, 112)]
    assert mem(0, b"\x02\x09") is None  # no such memory: the firmware asserts, no answer


def test_reads_and_writes_answer_status_and_the_trajectory_memory_is_the_hl_commanders(mem):
    assert mem(2, struct.pack("<BI", 0, 4090) + b"abcdef") == (2, struct.pack("<BIB", 0, 4090, 0))
    assert mem(2, struct.pack("<BI", 0, 4091) + b"abcdef") == (2, struct.pack("<BIB", 0, 4091, 5))  # past 4 KiB
    assert mem.fleet.hl_commander(0).memory[4090:4096] == b"abcdef"
    assert mem(1, struct.pack("<BIB", 0, 4090, 6)) == (1, struct.pack("<BIB", 0, 4090, 0) + b"abcdef")
    assert mem(1, struct.pack("<BIB", 1, 250, 10)) == (
        1,
        struct.pack("<BIB", 1, 250, 0) + bytes(range(250, 256)) + bytes(range(4)),
    )
    ch, p = mem(1, struct.pack("<BIB", 2, 0, 24))
    assert p[5] == 0 and p[6] == 3 and not any(p[7:])  # deck memory version 3, no deck with a memory of its own
    assert mem(1, struct.pack("<BIB", 2, 0x10000000, 8))[1][5] == 5  # the Flow deck's own memory: none


def test_the_flow_deck_v2_one_wire_image_passes_cflibs_checks(mem):
    header = FLOW2_OW[:8]
    assert header[0] == 0xEB and header[6:7] == b"\x0f" and zlib.crc32(header[:7]) & 0xFF == header[7]
    n = FLOW2_OW[9]
    elems = FLOW2_OW[8 : 8 + 2 + n + 1]
    assert zlib.crc32(elems[:-1]) & 0xFF == elems[-1] and b"bcFlow2" in elems
    assert mem(1, struct.pack("<BIB", 3, 0, 11))[1][6:] == FLOW2_OW[:11]


def test_absolute_heights_and_goals_move_to_the_true_frame_relative_ones_do_not():
    off = np.array([1.0, -2.0, 0.25])
    t = to_true_frame(HlCommander.takeoff_packet(0.5, 2.0), off)
    assert struct.unpack_from("<f", t, 2)[0] == pytest.approx(0.75)
    g = to_true_frame(HlCommander.go_to_packet((1, 1, 1), 0.0, 2.0), off)
    assert struct.unpack_from("<fff", g, 4) == pytest.approx((2.0, -1.0, 1.25))
    rel = HlCommander.go_to_packet((1, 1, 1), 0.0, 2.0, relative=True)
    assert to_true_frame(rel, off) == rel
