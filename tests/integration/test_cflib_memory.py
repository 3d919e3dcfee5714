"""cflib 0.1.34's Memory class against `gs mock`: the memories it lists and a trajectory uploaded, defined and flown.

Real cflib over loopback UDP. The figure-8 of cflib's examples (autonomous_sequence_high_level.py; its 10
pieces are in the golden planner.json) is uploaded with cflib's TrajectoryMemory, defined and started
relative to where the UAV is; the mock's high-level commander must then hold exactly the uploaded
float32 pieces and follow the golden reference shifted to that start. Tolerance: 1e-5 m (m/s, m/s²)
absolute + 1e-5 relative, because the trajectory's t_begin is a float32 uptime of a few seconds here (ulp
~5e-7 s) instead of the golden 1.0 s, moving samples by up to ~1e-6 at the figure-8's speeds.
"""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest

from gs_drivers.sim.crazyflie.firmware.planner import PlanState
from gs_drivers.sim.crazyflie.mock import start_mock
from tests.golden import load_golden
from tests.integration._mock_helpers import mock_config, open_raw_cf, wait_until

pytestmark = pytest.mark.integration

F = np.float32


def _figure8():
    return next(c for c in load_golden("planner.json")["cases"] if c["name"] == "figure8_relative")


def test_cflib_uploads_defines_and_flies_the_figure8_and_sees_a_flow_deck_v2():
    from cflib.crazyflie.mem import MemoryElement, Poly4D

    case = _figure8()
    pieces = case["trajectory_pieces"]["pieces"]
    cfg = mock_config(1)
    mock = start_mock(cfg, base_port=0)
    cf = None
    try:
        cf = open_raw_cf(mock.uris["cf1"])
        # what cflib listed at connect (and read from the 1-wire memory before "fully connected")
        [traj_mem] = cf.mem.get_mems(MemoryElement.TYPE_TRAJ)
        assert traj_mem.size == 4096
        [ow] = cf.mem.get_mems(MemoryElement.TYPE_1W)
        assert ow.valid and (ow.vid, ow.pid) == (0xBC, 0x0F) and ow.elements["Board name"] == "bcFlow2"
        [deck_mem] = cf.mem.get_mems(MemoryElement.TYPE_DECK_MEMORY)
        decks, done = [], threading.Event()
        deck_mem.query_decks(lambda d: (decks.append(d), done.set()))
        assert done.wait(5.0) and decks == [{}]  # the Flow deck v2 has no deck memory of its own

        traj_mem.trajectory = [
            Poly4D(r[0], Poly4D.Poly(r[1:9]), Poly4D.Poly(r[9:17]), Poly4D.Poly(r[17:25]), Poly4D.Poly(r[25:33]))
            for r in pieces
        ]
        assert traj_mem.write_data_sync()
        cf.high_level_commander.define_trajectory(1, 0, len(pieces))
        cf.high_level_commander.start_trajectory(1, 1.0, relative_position=True)
        fleet = mock.server.fleet
        assert wait_until(lambda: fleet.hl_state[0] == int(PlanState.FLYING), 2.0)
        time.sleep(0.3)
        with mock.server.lock:
            hl = fleet.hl_commander(0)
            traj = hl.planner.trajectory
            expect = np.array(pieces, F)
            np.testing.assert_array_equal(traj.durations, expect[:, 0])
            np.testing.assert_array_equal(traj.coeffs.reshape(len(pieces), -1), expect[:, 1:])
            start = traj.shift + expect[0, [1, 9, 17]]  # where it started: the shift plus the first piece at 0
            got = []
            for row in case["rows"]:
                ev = hl.peek(float(F(traj.t_begin + F(F(row[0]) - F(1.0)))))
                got.append([*(ev.pos - start), *ev.vel, *ev.acc])
            tick = fleet.hl_tick / 100
            live = fleet.hl_sp_pos[0].copy(), hl.peek(tick).pos, int(fleet.source[0])
        ref = np.array([r[4:13] for r in case["rows"]], float)
        ref[:, :3] -= (0.5, 0.5, 1.0)  # the golden run started at (0.5, 0.5, 1.0)
        np.testing.assert_allclose(np.array(got), ref, rtol=1e-5, atol=1e-5)
        np.testing.assert_allclose(live[0], live[1], atol=1e-6)  # the setpoint flown is the plan's
        assert live[2] == 1  # the high-level commander has the UAV
        cf.high_level_commander.stop()
    finally:
        if cf is not None:
            cf.close_link()
        mock.stop()
