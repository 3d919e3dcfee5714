"""Commands become setpoint_t rows the way the firmware's commander decodes each packet type,
and the PID, as on hardware, ignores the full-state feed-forward in modeAbs (issue 13, item 1)."""

from __future__ import annotations

import numpy as np
import pytest

from groundstation.config import load_config
from gs_drivers.sim.crazyflie.firmware import layout as L
from gs_drivers.sim.crazyflie.firmware.setpoints import SRC_HL, SRC_LOW, SRC_NONE, fill_setpoints
from gs_drivers.sim.crazyflie.model import CrazyflieFleet


def _rows(source, kind, level=(False,) * 5, on=(True,) * 5):
    n = len(source)
    S = np.zeros((n, L.SP_WIDTH), np.float32)
    p = np.tile([1.0, 2.0, 0.5], (n, 1))
    v = np.tile([0.5, 0.0, 0.1], (n, 1))
    a = np.tile([1.0, 0.0, 0.0], (n, 1))
    fill_setpoints(S, p, v, a, np.array(level), np.array(on), np.array(source), np.array(kind), np.full(n, 90.0))
    return S


def test_each_packet_type_fills_the_fields_its_decoder_fills():
    pos, full, vel, hl, off = _rows([SRC_LOW, SRC_LOW, SRC_LOW, SRC_HL, SRC_NONE], [0, 1, 2, 0, 0])
    modes = slice(L.SP_MODE_X, L.SP_MODE_QUAT + 1)
    assert list(pos[modes]) == [1, 1, 1, 0, 0, 1, 0] and pos[L.SP_ATT + 2] == 90.0
    assert not pos[L.SP_VEL : L.SP_ACC + 3].any()  # a position packet carries no velocity
    assert list(full[modes]) == [1, 1, 1, 0, 0, 0, 1]
    assert full[L.SP_VEL] == 0.5 and full[L.SP_ACC] == 1.0
    assert full[L.SP_QUAT + 2] == pytest.approx(np.sin(np.pi / 4)) and full[L.SP_QUAT + 3] == pytest.approx(
        np.cos(np.pi / 4)
    )
    assert list(vel[modes]) == [2, 2, 2, 0, 0, 2, 0] and vel[L.SP_VEL + 2] == pytest.approx(0.1)
    assert list(hl[modes]) == [1, 1, 1, 0, 0, 1, 0] and hl[L.SP_VEL] == 0.5 and hl[L.SP_ACC] == 1.0
    assert not off[modes].any() and off[L.SP_THRUST] == 0.0  # the null setpoint


def test_the_watchdog_levels_roll_and_pitch_and_keeps_z():
    (row,) = _rows([SRC_LOW], [1], level=(True,), on=(True,))
    assert list(row[L.SP_MODE_X : L.SP_MODE_QUAT + 1]) == [0, 0, 1, 1, 1, 2, 0]
    assert row[L.SP_ATT] == 0.0 and row[L.SP_ATT + 1] == 0.0 and row[L.SP_ATT_RATE + 2] == 0.0


def _fly_full_state(controller: str, vel_ff: float) -> np.ndarray:
    cfg = load_config().sim
    f = CrazyflieFleet([[0, 0, 0]], cfg, np.random.default_rng(0))
    f.set_controller(0, controller)
    f.hl_takeoff(0, 0.0, 0.5, 2.0)
    f.step_to(3.0)
    for k in range(20):
        t = 3.0 + 0.05 * k
        f.set_full_state(0, t, [0.1, 0.0, 0.5], [vel_ff, 0.0, 0.0], [0.0, 0.0, 0.0])
        f.step_to(t + 0.05)
    return f.pos[0].copy()


def test_the_pid_ignores_the_full_state_velocity_as_the_firmware_does():
    np.testing.assert_array_equal(_fly_full_state("pid", 0.0), _fly_full_state("pid", 0.5))


def test_mellinger_uses_the_full_state_velocity():
    assert np.abs(_fly_full_state("mellinger", 0.0) - _fly_full_state("mellinger", 0.5)).max() > 1e-3
