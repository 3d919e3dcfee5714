"""quatcompress / quatdecompress against the firmware's own code (golden data: 200 random + 10 edge cases).

Tolerance: none. The words are integers and the decoded floats come from float32 arithmetic in the
firmware's order, so both are compared bit for bit (the sign of zero included: the decoder returns
-0.0 for the zero elements of a q whose largest element was negative). The README's 1e-5 relative
float tolerance would also pass; exactness is what we get, and a change that loses it should show.
"""

import dataclasses
import json
import random
import struct
from pathlib import Path

import numpy as np
import pytest

from gs_drivers.sim.crazyflie import crtp
from gs_drivers.sim.crazyflie.firmware import quatcompress as qc
from tests.golden import golden_path

GOLDEN = golden_path("quatcompress.json") or Path("/absent") / "quatcompress.json"


def _records() -> list[dict]:
    if not GOLDEN.is_file():
        pytest.skip(f"firmware golden data {GOLDEN} is absent")
    data = json.loads(GOLDEN.read_text())
    assert len(data["records"]) == 200 and len(data["edge_cases"]) == 10
    return data["records"] + data["edge_cases"]


def _f32(values) -> np.ndarray:
    return np.asarray(values, np.float64).astype(np.float32)


def test_quatcompress_gives_the_firmwares_word_for_every_golden_quaternion():
    for r in _records():
        word = qc.quatcompress(_f32(r["q_xyzw"]))
        assert word == r["compressed"], (r.get("label"), hex(word), r["compressed_hex"])
        assert word >> 30 == r["i_largest"]


def test_quatdecompress_gives_the_firmwares_floats_bit_for_bit_with_the_sign_of_zero():
    for r in _records():
        out = np.zeros(4, np.float32)
        qc.quatdecompress(r["compressed"], out)
        ref = _f32(r["decompressed_xyzw"])
        assert out.tobytes() == ref.tobytes(), (r.get("label"), out, ref)


def test_negative_identity_decodes_to_identity_with_negative_zeros():
    out = np.zeros(4, np.float32)
    qc.quatdecompress(qc.quatcompress(_f32([0.0, 0.0, 0.0, -1.0])), out)
    assert out.tolist() == [0.0, 0.0, 0.0, 1.0] and np.signbit(out[:3]).all()


def test_cflibs_compression_sends_the_firmwares_word_for_the_golden_quaternions():
    """cflib 0.1.34 compresses in float64 after normalising; on these records it agrees with the
    firmware's float32 word, or differs by one 9-bit step where a magnitude lands on a rounding boundary."""
    from cflib.utils.encoding import compress_quaternion

    for r in _records():
        ours, theirs = qc.quatcompress(_f32(r["q_xyzw"])), compress_quaternion(r["q_xyzw"])
        assert ours >> 30 == theirs >> 30
        for shift in (0, 10, 20):
            a, b = (ours >> shift) & 0x3FF, (theirs >> shift) & 0x3FF
            assert a >> 9 == b >> 9 and abs((a & 0x1FF) - (b & 0x1FF)) <= 1, r.get("label")


class _CapturingCrazyflie:
    """Stands in for cflib's Crazyflie: keeps the packets its commander sends."""

    def __init__(self):
        self.packets = []

    def send_packet(self, pk):
        self.packets.append(pk)


def test_the_mock_decodes_cflibs_full_state_quaternion_as_the_firmware_does():
    """The packet cflib 0.1.34's send_full_state_setpoint builds, decoded by crtp: the firmware's floats
    exactly (the golden 45 deg yaw record), for q and for -q (one rotation: -q's word only adds the
    sign bits of its zero elements, which come back as -0.0)."""
    from cflib.crazyflie.commander import Commander

    cf = _CapturingCrazyflie()
    for q in ([0.0, 0.0, 0.38268343, 0.9238795], [0.0, 0.0, -0.38268343, -0.9238795]):
        Commander(cf).send_full_state_setpoint([0.1, 0.0, 0.5], [0.0] * 3, [0.0] * 3, q, 0.0, 0.0, 0.0)
    for pk, golden_word in zip(cf.packets, (0xC0000115, 0xE0080115), strict=True):
        assert pk.port == crtp.PORT_GENERIC and pk.channel == 0
        sp = crtp.decode_generic_setpoint(bytes(pk.data))
        word = struct.unpack_from("<I", bytes(pk.data), 1 + 9 * 2)[0]
        out = np.zeros(4, np.float32)
        qc.quatdecompress(word, out)
        assert word == golden_word
        assert sp.quat_xyzw == tuple(float(v) for v in out)
        assert sp.quat_xyzw == (0.0, 0.0, float(np.float32(0.38330445)), float(np.float32(0.9236221)))


def test_the_mocks_commander_hands_the_full_state_quaternions_yaw_to_the_model():
    """gs mock: cflib's full-state packet with a 30 deg yaw quaternion sets the model's setpoint yaw
    (within one 9-bit step of the compression, about 0.1 deg here)."""
    from cflib.crazyflie.commander import Commander

    from groundstation.config import load_config
    from gs_drivers.sim.crazyflie.faults import NO_FAULTS
    from gs_drivers.sim.crazyflie.model import CrazyflieFleet
    from gs_drivers.sim.crazyflie.services import Firmware, GenericCommanderService
    from gs_drivers.sim.crazyflie.state import UavState
    from gs_drivers.sim.crazyflie.transport import Endpoint

    sim_cfg = load_config().sim
    fleet = CrazyflieFleet([[0.0, 0.0, 0.0]], sim_cfg, np.random.default_rng(0))
    fw = Firmware(fleet, sim_cfg, lambda *reply: None, 0.0)
    faults = dataclasses.asdict(NO_FAULTS)
    uav = UavState("cf1", 0, faults, Endpoint("cf1", 0, faults, random.Random(0)))
    fleet.reset_estimator(0, (0.0, 0.0, 0.0))
    cf = _CapturingCrazyflie()
    h = np.radians(30.0) / 2
    Commander(cf).send_full_state_setpoint([0.0, 0.0, 0.5], [0.0] * 3, [0.0] * 3, [0, 0, np.sin(h), np.cos(h)], 0, 0, 0)
    GenericCommanderService(fw).handle(uav, 0, bytes(cf.packets[0].data), 0.0)
    assert fleet.yaw_deg[0] == pytest.approx(30.0, abs=0.2)
