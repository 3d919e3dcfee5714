"""The re-implemented high-level commander (firmware/hl_commander.py), against crtp_commander_high_level.c.

Behaviour read from the firmware's source (the golden commit and 2025.12 are identical there): the
reply to every packet, the refusals, the group mask, the null setpoint of a stopped planner, a landing
cut when its time is up, the with-velocity forms' default speeds, and an uploaded figure-8 flown from
trajectory memory, compared with the golden planner.json at the tolerance of test_fw_planner.py.
"""

from __future__ import annotations

import struct

import numpy as np
import pytest

from gs_drivers.sim.crazyflie.firmware import layout as L
from gs_drivers.sim.crazyflie.firmware.hl_commander import EBUSY, ENOEXEC, HlCommander, HlOutput
from gs_drivers.sim.crazyflie.firmware.planner import PlanState
from tests.golden import load_golden

F = np.float32


def takeoff2(height, duration, group=0, yaw=0.0, use_current=True):
    return struct.pack("<BBff?f", 7, group, height, yaw, use_current, duration)


def land2(height, duration, group=0):
    return struct.pack("<BBff?f", 8, group, height, 0.0, True, duration)


def go_to2(x, y, z, duration, relative=False, group=0, yaw=0.0):
    return struct.pack("<BBBBfffff", 12, group, relative, 0, x, y, z, yaw, duration)


STOP = bytes((3, 0))


def _fly(hl: HlCommander, t0: float, t1: float, pos=(0, 0, 0)):
    """The 100 Hz setpoints from t0 to t1 (inclusive) with a fixed state estimate."""
    out = []
    for k in range(round((t1 - t0) * 100) + 1):
        out.append(hl.setpoint(t0 + k / 100, pos, (0, 0, 0), 0.0))
    return out


def test_every_packet_is_answered_with_its_first_three_bytes_and_the_errno():
    hl = HlCommander()
    p = takeoff2(1.0, 2.0)
    assert hl.handle(p, 1.0) == 0
    assert hl.reply(0) == p[:3] + b"\x00"
    assert hl.handle_packet(takeoff2(0.5, 2.0), 1.5) == p[:3] + b"\x01"  # the planner refuses: not IDLE
    assert hl.handle_packet(bytes((42, 0)), 1.6) == bytes((42, 0, p[2], ENOEXEC))  # byte 2: the previous packet's
    assert hl.handle_packet(STOP, 1.7) == bytes((3, 0, p[2], 0))


def test_flying_commands_are_refused_while_the_supervisor_blocks_but_stop_is_not():
    hl = HlCommander()
    hl.handle(takeoff2(1.0, 2.0), 1.0)
    hl.block(True)  # not allowed to fly: the flying plan is stopped
    assert hl.state == PlanState.IDLE
    for p in (takeoff2(1.0, 2.0), land2(0.0, 2.0), go_to2(1, 0, 1, 2.0)):
        assert hl.handle(p, 2.0) == EBUSY
    assert hl.handle(STOP, 2.0) == 0
    hl.block(False)
    assert hl.handle(takeoff2(1.0, 2.0), 3.0) == 0


def test_a_command_for_another_group_is_ignored_and_answered_zero():
    hl = HlCommander(group_mask=0b01)
    assert hl.handle(takeoff2(1.0, 2.0, group=0b10), 1.0) == 0
    assert hl.state == PlanState.IDLE
    assert hl.handle(takeoff2(1.0, 2.0, group=0b11), 1.0) == 0
    assert hl.state == PlanState.FLYING
    assert hl.handle(bytes((0, 0b10)), 1.0) == 0 and hl.group_mask == 0b10  # set group mask


def test_a_stopped_planner_outputs_the_null_setpoint_and_keeps_the_state_as_its_start():
    hl = HlCommander()
    kind, _ = hl.setpoint(1.0, (0.3, -0.2, 0.4), (0.1, 0, 0), 90.0)
    assert kind == HlOutput.NULL
    row = np.full(L.SP_WIDTH, 7.0, np.float32)
    HlCommander.write_setpoint_row(kind, None, row)
    assert not row.any()  # modes disabled, thrust 0: motors off
    assert hl.handle(go_to2(0, 0, 0.1, 1.0, relative=True), 1.0) == 0  # go_to_from the state
    kind, ev = hl.setpoint(1.0, (0.3, -0.2, 0.4), (0.1, 0, 0), 90.0)
    assert kind == HlOutput.FLY
    np.testing.assert_allclose(ev.pos, (0.3, -0.2, 0.4), atol=1e-6)
    np.testing.assert_allclose(ev.vel, (0.1, 0, 0), atol=1e-6)  # starts with the state's velocity
    HlCommander.write_setpoint_row(kind, ev, row)
    assert row[L.SP_MODE_X] == L.MODE_ABS and row[L.SP_ATT + 2] == pytest.approx(90.0, abs=1e-4)  # degrees
    end = _fly(hl, 2.0, 2.0)[-1][1]
    np.testing.assert_allclose(end.pos, (0.3, -0.2, 0.5), rtol=1e-5, atol=1e-6)


def test_a_landing_cuts_the_motors_on_the_tick_its_time_is_up_whatever_the_height():
    hl = HlCommander()
    hl.tell_state((0, 0, 1.0), (0, 0, 0), 0.0)
    assert hl.handle(land2(0.5, 1.0), 1.0) == 0  # "land" to 0.5 m
    assert hl.handle(land2(0.0, 1.0), 1.5) == 1  # refused while landing
    out = _fly(hl, 1.0, 2.05, pos=(0, 0, 0.5))
    kinds = [k for k, _ in out]
    # t = 2.0 ends it: the planner turns IDLE in that call, so its final sample is never output
    assert kinds[:100] == [HlOutput.FLY] * 100 and set(kinds[100:]) == {HlOutput.NULL}
    assert out[99][1].pos[2] == pytest.approx(0.5, abs=1e-5)


def test_takeoff_with_velocity_takes_its_time_from_hlcommander_vtoff_when_the_velocity_is_zero():
    hl = HlCommander(vtoff_m_s=0.25)
    p = struct.pack("<BBf?f?f", 9, 0, 1.0, False, 0.0, True, 0.0)
    assert hl.handle(p, 0.0) == 0
    assert hl.planner.trajectory.durations[0] == pytest.approx(4.0)
    assert not hl.is_finished(3.9) and hl.is_finished(4.0)


def test_the_figure8_uploaded_to_trajectory_memory_flies_as_the_golden_planner():
    case = next(c for c in load_golden("planner.json")["cases"] if c["name"] == "figure8_relative")
    pieces = np.array(case["trajectory_pieces"]["pieces"], "<f4")
    blob = np.concatenate([pieces[:, 1:], pieces[:, :1]], axis=1).tobytes()  # struct poly4d: p[4][8], duration
    hl = HlCommander()
    for off in range(0, len(blob), 24):  # as cflib writes it, in packets
        assert hl.mem_write(off, blob[off : off + 24])
    assert hl.mem_read(0, len(blob)) == blob
    assert hl.handle(struct.pack("<BBBBIB", 6, 1, 1, 0, 0, len(pieces)), 0.5) == 0  # define id 1
    hl.tell_state((0.5, 0.5, 1.0), (0, 0, 0), 0.0)
    assert hl.handle(bytes((0, 0)), 0.5) == 0
    hl.planner.state = PlanState.FLYING  # as after a takeoff; start_trajectory works in any state
    assert hl.handle(struct.pack("<BBBBBBf", 13, 0, 1, 0, 0, 1, 1.0), 1.0) == 0
    got = []
    for row in case["rows"]:
        kind, ev = hl.setpoint(float(F(row[0])), (0, 0, 0), (0, 0, 0), 0.0)
        assert kind == HlOutput.FLY
        got.append([*ev.pos, *ev.vel, *ev.acc])
    ref = np.array([r[4:13] for r in case["rows"]], float)
    np.testing.assert_allclose(np.array(got), ref, rtol=1e-5, atol=1e-6)


def test_a_full_spiral_of_constant_radius_ends_where_it_started_with_the_yaw_turned_once():
    hl = HlCommander()
    hl.tell_state((0.3, -0.2, 1.0), (0, 0, 0), 0.0)
    hl.planner.state = PlanState.FLYING  # hovering
    hl.pos = np.array([0.3, -0.2, 1.0], np.float32)
    p = struct.pack("<BBBBfffff", 11, 0, 0, 0, 2 * np.pi, 0.5, 0.5, 0.0, 4.0)  # ccw, not sideways
    assert hl.handle(p, 1.0) == 0
    mid = hl.peek(3.0)
    # one 7th-order segment between the start and end states, so only roughly a circle (2 r across)
    assert 0.85 < np.linalg.norm(mid.pos[:2] - (0.3, -0.2)) < 1.05
    end = hl.peek(5.0)
    np.testing.assert_allclose(end.pos, (0.3, -0.2, 1.0), atol=1e-4)  # float32 polynomial at t = 4 s
    assert end.yaw == pytest.approx(2 * np.pi, abs=1e-5)  # counter-clockwise: yaw grows by the angle
