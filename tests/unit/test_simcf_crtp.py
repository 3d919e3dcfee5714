"""Packet codecs and TOC tables of the simulated Crazyflie, checked against what cflib packs."""

import math
import struct

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from gs_drivers.sim.crazyflie import crtp, toc


@settings(max_examples=200, deadline=None)
@given(st.lists(st.floats(-1, 1), min_size=4, max_size=4).filter(lambda q: np.linalg.norm(q) > 0.1))
def test_quaternion_decompression_inverts_cflibs_compression_to_a_few_thousandths(q):
    from cflib.utils.encoding import compress_quaternion

    qn = np.asarray(q) / np.linalg.norm(q)
    out = np.asarray(crtp.decompress_quaternion(compress_quaternion(qn)))
    assert min(np.abs(out - qn).max(), np.abs(out + qn).max()) < 4e-3  # q and -q are one rotation


def test_the_notes_example_quaternion_decodes_to_the_documented_values():
    q = crtp.decompress_quaternion(0xC0000115)
    assert np.allclose(q, (0, 0, 0.3833, 0.9236), atol=1e-4)


def test_full_state_payload_decodes_mm_and_firmware_mrad_per_s_rates():
    body = struct.pack("<BhhhhhhhhhIhhh", 6, 1000, -2000, 500, 100, 0, -50, 0, 0, 9810, 0xC0000115, 0, 0, 500)
    sp = crtp.decode_generic_setpoint(body)
    assert sp.pos_m == (1.0, -2.0, 0.5)
    assert sp.vel_m_s == (0.1, 0.0, -0.05)
    assert sp.acc_m_s2[2] == 9.81
    assert sp.rates_rad_s == (0.0, 0.0, 0.5)
    assert math.isclose(crtp.yaw_deg_from_quat(sp.quat_xyzw), 45.06, abs_tol=0.1)


def test_every_toc_entry_fits_a_crtp_reply_and_the_two_tocs_have_different_crcs():
    toc.check_tables()
    assert toc.LOG_TOC_CRC != toc.PARAM_TOC_CRC
    assert len({v.full_name for v in toc.LOG_VARS}) == len(toc.LOG_VARS)


def test_toc_items_are_unpadded_so_cflib_reads_the_exact_name():
    item = toc.toc_item(3, 7, "stateEstimate", "x")
    assert item == b"\x02\x03\x00\x07stateEstimate\x00x\x00"
