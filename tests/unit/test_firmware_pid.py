"""The re-implemented PID controller and lpf2p against golden data from the firmware's own C code.

Tolerance (the golden data's README): floats 1e-5 relative / 1e-6 absolute (host vs our float32
arithmetic can differ in the last bits, e.g. cosf/tanf), int16 outputs +-1 (a float landing on a
truncation boundary). Every output column is checked, the internals included.
"""

from __future__ import annotations

import functools
import json

import numpy as np
import pytest

from gs_drivers.sim.crazyflie.firmware import layout as L
from gs_drivers.sim.crazyflie.firmware.lpf2p import LPF2P_WIDTH, lpf2p_apply, lpf2p_init
from gs_drivers.sim.crazyflie.firmware.pid import (
    PID_ACT_THRUST,
    PID_ATT_DES,
    PID_BODY,
    PID_OBJ_WIDTH,
    PID_RATE_DES,
    PID_STATE_WIDTH,
    PID_VX,
    PID_X,
    pid_reset,
    pid_update,
)
from tests.golden import GOLDEN_DIR

GOLDEN = GOLDEN_DIR
MODES = ("x", "y", "z", "roll", "pitch", "yaw", "quat")
INT16_COLS = {"roll", "pitch", "yaw"}


def setpoint_row(s: dict) -> np.ndarray:
    """A golden setpoint_t (JSON) as a layout.py row."""
    sp = np.zeros(L.SP_WIDTH, np.float32)
    for j, m in enumerate(MODES):
        sp[L.SP_MODE_X + j] = s["mode"][m]
    sp[L.SP_POS : L.SP_POS + 3] = s["position"]
    sp[L.SP_VEL : L.SP_VEL + 3] = s["velocity"]
    sp[L.SP_ACC : L.SP_ACC + 3] = s["acceleration"]
    sp[L.SP_JERK : L.SP_JERK + 3] = s["jerk"]
    sp[L.SP_ATT : L.SP_ATT + 3] = [s["attitude"][k] for k in ("roll", "pitch", "yaw")]
    sp[L.SP_ATT_RATE : L.SP_ATT_RATE + 3] = [s["attitudeRate"][k] for k in ("roll", "pitch", "yaw")]
    sp[L.SP_QUAT : L.SP_QUAT + 4] = [s["attitudeQuaternion"][k] for k in ("x", "y", "z", "w")]
    sp[L.SP_THRUST] = s["thrust"]
    sp[L.SP_VEL_BODY] = 1.0 if s["velocity_body"] else 0.0
    return sp


def _internals(state: np.ndarray, ctl: np.ndarray) -> dict:
    d = {"thrust": ctl[L.CT_THRUST], "roll": ctl[L.CT_ROLL], "pitch": ctl[L.CT_PITCH], "yaw": ctl[L.CT_YAW]}
    d["controlMode"] = 0.0
    for j, k in enumerate(("roll", "pitch", "yaw")):
        d[f"attitudeDesired_{k}"] = state[PID_ATT_DES + j]
        d[f"rateDesired_{k}"] = state[PID_RATE_DES + j]
    d["actuatorThrust"] = state[PID_ACT_THRUST]
    for j, k in enumerate("XYZ"):
        d[f"posCtl_target{k}"] = state[(PID_X + j) * PID_OBJ_WIDTH]
        d[f"posCtl_targetV{k}"] = state[(PID_VX + j) * PID_OBJ_WIDTH]
    for j, k in enumerate(("X", "Y", "VX", "VY")):
        d[f"posCtl_body{k}"] = state[PID_BODY + j]
    return d


@functools.cache
def _load(name):
    if GOLDEN is None or not (GOLDEN / name).is_file():
        pytest.skip(f"golden data {name} absent")
    return json.loads((GOLDEN / name).read_text())


def _pid_cases():
    if GOLDEN is None or not (GOLDEN / "controller-pid.json").is_file():
        return ["absent"]
    return [c["name"] for c in json.loads((GOLDEN / "controller-pid.json").read_text())["cases"]]


@pytest.mark.parametrize("case_name", _pid_cases())
def test_pid_matches_firmware(case_name):
    data = _load("controller-pid.json")
    case = next(c for c in data["cases"] if c["name"] == case_name)
    cols = data["output_columns"]
    state = np.zeros(PID_STATE_WIDTH, np.float32)
    pid_reset(state)
    ctl = np.zeros(L.CT_WIDTH, np.float32)
    segs = sorted(case["setpoint_segments"], key=lambda s: s["from_tick"])
    bad = []
    for row_st, row_out in zip(case["state"], case["outputs"], strict=True):
        tick = int(row_out[0])
        seg = [s for s in segs if s["from_tick"] <= tick][-1]
        st = np.array(row_st, np.float32)
        pid_update(state, setpoint_row(seg["setpoint"]), st, tick, ctl)
        got = _internals(state, ctl)
        for col, want in zip(cols[1:], row_out[1:], strict=True):
            g = float(got[col])
            w = np.nan if want is None else float(np.float32(want))
            if col in INT16_COLS:
                ok = abs(g - w) <= 1.0
            else:
                ok = abs(g - w) <= 1e-6 + 1e-5 * abs(w)
            if not ok:
                bad.append((tick, col, g, w))
    assert not bad, f"{len(bad)} mismatches, first: {bad[:5]}"


def test_lpf2p_is_the_firmware_butterworth():
    """Unity DC gain, and the 1 kHz / 80 Hz gyro filter's coefficients (b0 = ohm^2 / c)."""
    buf = np.zeros(LPF2P_WIDTH, np.float32)
    lpf2p_init(buf, 0, 1000.0, 80.0)
    ohm = np.tan(np.pi / (1000.0 / 80.0))
    c = 1 + 2 * np.cos(np.pi / 4) * ohm + ohm * ohm
    assert buf[0] == pytest.approx(ohm * ohm / c, rel=1e-6)
    assert buf[3] == pytest.approx(2 * (ohm * ohm - 1) / c, rel=1e-6)
    y = 0.0
    for _ in range(200):
        y = lpf2p_apply(buf, 0, 1.0)
    assert y == pytest.approx(1.0, abs=1e-5)
