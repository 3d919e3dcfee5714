"""The re-implemented Mellinger controller against the firmware's own code (golden data, 9 cases).

Tolerance (the golden data's README): the reference is the firmware's C on x86-64 float32, ours is
numba float32 in the same order, so floats agree to about 1e-5 relative / 1e-6 absolute (libm's
cosf/atan2f and the ARM build may differ in the last bits); int16 outputs may be off by 1 where a
float lands on a truncation boundary.
"""

import json
from pathlib import Path

import numpy as np
import pytest

from gs_drivers.sim.crazyflie.firmware import layout as L
from gs_drivers.sim.crazyflie.firmware import mellinger as mel
from tests.golden import golden_path, load_golden

# The golden data lives in the shared folder beside the checkout (or beside the worktrees' folder).
GOLDEN = golden_path("controller-mellinger.json") or Path("/absent") / "controller-mellinger.json"
RTOL, ATOL = 1e-5, 1e-6
INT16_COLUMNS = ("roll", "pitch", "yaw", "cmd_roll", "cmd_pitch", "cmd_yaw")
# output column -> (row, column) where our controller keeps it
WHERE = {
    "thrust": ("out", L.CT_THRUST),
    "roll": ("out", L.CT_ROLL),
    "pitch": ("out", L.CT_PITCH),
    "yaw": ("out", L.CT_YAW),
    **{f"z_axis_desired_{a}": ("state", mel.MEL_Z_AXIS_DES + k) for k, a in enumerate("xyz")},
    **{f"i_error_{a}": ("state", mel.MEL_I_ERR + k) for k, a in enumerate("xyz")},
    **{f"i_error_m_{a}": ("state", mel.MEL_I_ERR_M + k) for k, a in enumerate("xyz")},
    "cmd_thrust": ("state", mel.MEL_CMD_THRUST),
    "cmd_roll": ("state", mel.MEL_CMD_ROLL),
    "cmd_pitch": ("state", mel.MEL_CMD_PITCH),
    "cmd_yaw": ("state", mel.MEL_CMD_YAW),
}


def _golden() -> dict:
    if not GOLDEN.is_file():
        pytest.skip(f"firmware golden data {GOLDEN} is absent")
    return json.loads(GOLDEN.read_text())


def setpoint_row(sp: dict) -> np.ndarray:
    """A golden `setpoint_t` (JSON) as a layout row."""
    row = np.zeros(L.SP_WIDTH, np.float32)
    for key, col in (("x", L.SP_MODE_X), ("y", L.SP_MODE_Y), ("z", L.SP_MODE_Z), ("roll", L.SP_MODE_ROLL)):
        row[col] = sp["mode"][key]
    row[L.SP_MODE_PITCH], row[L.SP_MODE_YAW], row[L.SP_MODE_QUAT] = (sp["mode"][k] for k in ("pitch", "yaw", "quat"))
    for key, col in (("position", L.SP_POS), ("velocity", L.SP_VEL), ("acceleration", L.SP_ACC), ("jerk", L.SP_JERK)):
        row[col : col + 3] = sp[key]
    row[L.SP_ATT : L.SP_ATT + 3] = [sp["attitude"][k] for k in ("roll", "pitch", "yaw")]
    row[L.SP_ATT_RATE : L.SP_ATT_RATE + 3] = [sp["attitudeRate"][k] for k in ("roll", "pitch", "yaw")]
    row[L.SP_QUAT : L.SP_QUAT + 4] = [sp["attitudeQuaternion"][k] for k in "xyzw"]
    row[L.SP_THRUST] = sp["thrust"]
    row[L.SP_VEL_BODY] = float(sp["velocity_body"])
    return row


def run_case(case: dict) -> tuple[np.ndarray, np.ndarray]:
    """Our controller on a golden case: (out rows, state rows) after each tick, like the firmware run."""
    state = np.zeros(mel.MEL_STATE_WIDTH, np.float32)
    mel.mellinger_reset(state)
    out = np.zeros(L.CT_WIDTH, np.float32)
    segments = sorted(case["setpoint_segments"], key=lambda s: s["from_tick"])
    sps = [(s["from_tick"], setpoint_row(s["setpoint"])) for s in segments]
    st_rows = np.asarray(case["state"], np.float64).astype(np.float32)
    assert st_rows.shape[1] == L.ST_WIDTH  # the golden state columns are layout's ST_* order
    outs, states = [], []
    for tick, st in enumerate(st_rows):
        sp = [row for start, row in sps if start <= tick][-1]
        mel.mellinger_update(state, sp, st, tick, out)
        outs.append(out.copy())
        states.append(state.copy())
    return np.array(outs), np.array(states)


def _case_names() -> list[str]:
    return [c["name"] for c in json.loads(GOLDEN.read_text())["cases"]] if GOLDEN.is_file() else ["absent"]


@pytest.mark.parametrize("name", _case_names())
def test_mellinger_matches_the_firmwares_outputs_and_internals_at_every_tick(name):
    data = _golden()
    case = next(c for c in data["cases"] if c["name"] == name)
    outs, states = run_case(case)
    golden = np.asarray(case["outputs"], np.float64)
    cols = data["output_columns"]
    assert golden[:, cols.index("tick")].tolist() == list(range(len(golden)))
    assert (golden[:, cols.index("controlMode")] == 0).all()  # controlModeLegacy, the only mode we produce
    for name_col, (where, col) in WHERE.items():
        ours = (outs if where == "out" else states)[:, col].astype(np.float64)
        ref = golden[:, cols.index(name_col)]
        if name_col in INT16_COLUMNS:
            np.testing.assert_allclose(ours, ref, rtol=0, atol=1, err_msg=f"{name}: {name_col}")
        else:
            np.testing.assert_allclose(ours, ref, rtol=RTOL, atol=ATOL, err_msg=f"{name}: {name_col}")
    assert len(WHERE) == len(cols) - 2  # every output column but tick and controlMode is compared


@pytest.mark.parametrize("pair", [("fullstate_ff", "fullstate_noff"), ("fullstate_ff_small", "fullstate_noff_small")])
def test_feed_forward_changes_mellingers_output_as_in_the_firmware(pair):
    """Same position error, with and without vel/acc feed-forward: the desired z axis leans further
    forward and the pitch command is stronger (negative: the legacy sign; the large pair saturates
    at -32000), by the golden amount (int16 +-1, floats at the README tolerance)."""
    data = _golden()
    by_name = {c["name"]: c for c in data["cases"]}
    cols = data["output_columns"]
    (ff, ff_st), (noff, noff_st) = run_case(by_name[pair[0]]), run_case(by_name[pair[1]])
    g_ff, g_noff = (np.asarray(by_name[n]["outputs"], np.float64) for n in pair)
    pitch = cols.index("pitch")
    assert (ff[:, L.CT_PITCH] < noff[:, L.CT_PITCH] - 1000).all()
    np.testing.assert_allclose(ff[:, L.CT_PITCH] - noff[:, L.CT_PITCH], g_ff[:, pitch] - g_noff[:, pitch], atol=2)
    zx, g_zx = mel.MEL_Z_AXIS_DES, cols.index("z_axis_desired_x")
    assert (ff_st[:, zx] > noff_st[:, zx] + 0.04).all()
    np.testing.assert_allclose(ff_st[:, zx] - noff_st[:, zx], g_ff[:, g_zx] - g_noff[:, g_zx], rtol=RTOL, atol=2 * ATOL)
    assert (ff[:, L.CT_THRUST] == noff[:, L.CT_THRUST]).all()  # level body: the x feed-forward adds no thrust


def test_odd_ticks_leave_the_control_row_untouched():
    state = np.zeros(mel.MEL_STATE_WIDTH, np.float32)
    mel.mellinger_reset(state)
    sp = np.zeros(L.SP_WIDTH, np.float32)
    sp[[L.SP_MODE_X, L.SP_MODE_Y, L.SP_MODE_Z, L.SP_MODE_YAW]] = L.MODE_ABS
    sp[L.SP_POS + 2] = 0.5
    st = np.zeros(L.ST_WIDTH, np.float32)
    st[L.ST_QUAT + 3] = 1.0
    out = np.full(L.CT_WIDTH, 7.0, np.float32)
    mel.mellinger_update(state, sp, st, 1, out)
    assert (out == 7.0).all() and (state[mel.MEL_I_ERR : mel.MEL_I_ERR + 3] == 0).all()
    mel.mellinger_update(state, sp, st, 2, out)
    # massThrust * (m g + kp_z e_z + ki_z * e_z dt): the z integrator already holds one 2 ms step
    assert out[L.CT_THRUST] == pytest.approx(132000 * (0.029 * 9.81 + 1.25 * 0.5 + 0.05 * 0.5 * 0.002), rel=1e-6)


def test_zero_thrust_zeroes_the_moments_and_resets_the_integrators():
    state = np.zeros(mel.MEL_STATE_WIDTH, np.float32)
    mel.mellinger_reset(state)
    state[mel.MEL_I_ERR : mel.MEL_I_ERR + 3] = 0.1
    sp = np.zeros(L.SP_WIDTH, np.float32)  # mode.z disabled, thrust 0, roll/pitch not abs: fallback
    sp[L.SP_ATT_RATE] = 90.0  # a rate error that would give a roll moment
    st = np.zeros(L.ST_WIDTH, np.float32)
    st[L.ST_QUAT + 3] = 1.0
    out = np.full(L.CT_WIDTH, 7.0, np.float32)
    mel.mellinger_update(state, sp, st, 0, out)
    assert out.tolist() == [0.0, 0.0, 0.0, 0.0]
    assert (state[mel.MEL_I_ERR : mel.MEL_I_ERR + 3] == 0).all()


def test_a_full_state_quaternion_gives_the_same_yaw_control_as_an_absolute_yaw():
    """The full-state packet sets mode.quat and disables mode.yaw: yaw then comes from quat2rpy.
    Same case as the golden yaw_45 (attitude.yaw = 45 deg): float tolerance widened to 1e-4 relative,
    since yaw goes through quaternion -> atan2f (last-bit differences, amplified by kR_z = 60000)."""
    data = _golden()
    case = json.loads(json.dumps(next(c for c in data["cases"] if c["name"] == "yaw_45")))
    sp = case["setpoint_segments"][0]["setpoint"]
    sp["mode"]["yaw"], sp["mode"]["quat"], sp["attitude"]["yaw"] = L.MODE_DISABLE, L.MODE_ABS, 0.0
    sp["attitudeQuaternion"] = {"x": 0.0, "y": 0.0, "z": float(np.sin(np.pi / 8)), "w": float(np.cos(np.pi / 8))}
    outs, _ = run_case(case)
    golden = np.asarray(case["outputs"], np.float64)
    cols = data["output_columns"]
    assert np.abs(golden[:, cols.index("yaw")]).max() > 1000  # the case does command a yaw moment
    for name_col in ("thrust", "roll", "pitch", "yaw"):
        ref = golden[:, cols.index(name_col)]
        np.testing.assert_allclose(outs[:, WHERE[name_col][1]], ref, rtol=1e-4, atol=1, err_msg=name_col)


def test_manual_attitude_mode_flies_the_setpoints_roll_with_the_setpoints_thrust():
    """roll/pitch modeAbs with z disabled: desired axes from the setpoint's roll/pitch, thrust passed
    through; level and at rest, M.x = kR_xy * 2 sin(roll) (the firmware's eR is not halved)."""
    state = np.zeros(mel.MEL_STATE_WIDTH, np.float32)
    mel.mellinger_reset(state)
    sp = np.zeros(L.SP_WIDTH, np.float32)
    sp[[L.SP_MODE_ROLL, L.SP_MODE_PITCH]] = L.MODE_ABS
    sp[L.SP_ATT] = 10.0
    sp[L.SP_THRUST] = 30000.0
    st = np.zeros(L.ST_WIDTH, np.float32)
    st[L.ST_QUAT + 3] = 1.0
    out = np.zeros(L.CT_WIDTH, np.float32)
    mel.mellinger_update(state, sp, st, 0, out)
    roll = np.radians(10.0)
    zd = state[mel.MEL_Z_AXIS_DES : mel.MEL_Z_AXIS_DES + 3]
    np.testing.assert_allclose(zd, [0.0, -np.sin(roll), np.cos(roll)], atol=1e-6)
    assert out[L.CT_THRUST] == 30000.0
    assert abs(out[L.CT_ROLL] - 70000 * 2 * np.sin(roll)) <= 1  # int16 truncation
    assert out[L.CT_PITCH] == 0 and out[L.CT_YAW] == 0


def test_yaw_rate_mode_aims_at_the_current_yaw_plus_one_step():
    """mode.yaw == modeVelocity: desiredYaw = state yaw + rate * dt, so a 90 deg/s rate setpoint asks
    for 0.18 deg beyond the state's yaw and its rate error adds kw_z * rate: yaw output = -M.z."""
    state = np.zeros(mel.MEL_STATE_WIDTH, np.float32)
    mel.mellinger_reset(state)
    sp = np.zeros(L.SP_WIDTH, np.float32)
    sp[[L.SP_MODE_X, L.SP_MODE_Y, L.SP_MODE_Z]] = L.MODE_ABS
    sp[L.SP_MODE_YAW] = L.MODE_VELOCITY
    sp[L.SP_POS + 2] = 0.5
    sp[L.SP_ATT_RATE + 2] = 90.0
    st = np.zeros(L.ST_WIDTH, np.float32)
    st[L.ST_POS + 2] = 0.5
    st[L.ST_QUAT + 3] = 1.0
    out = np.zeros(L.CT_WIDTH, np.float32)
    mel.mellinger_update(state, sp, st, 0, out)
    step = np.radians(90.0 * 0.002)
    m_z = 60000 * 2 * np.sin(step) + 12000 * np.radians(90.0) + 500 * (2 * np.sin(step) * 0.002)
    assert abs(out[L.CT_YAW] - (-m_z)) <= 1


def test_the_ctrlmel_tables_name_every_firmware_parameter_and_log_with_its_default():
    """toc-param.json / toc-log.json (the firmware's tables): the same ctrlMel names, and every
    parameter's default bit for bit (float32) in a freshly reset controller."""
    params = {v["name"]: v for v in load_golden("toc-param.json")["variables"] if v["group"] == "ctrlMel"}
    logs = {v["name"] for v in load_golden("toc-log.json")["variables"] if v["group"] == "ctrlMel"}
    assert set(params) == set(mel.CTRLMEL_PARAMS) and logs == set(mel.CTRLMEL_LOGS)
    state = np.zeros(mel.MEL_STATE_WIDTH, np.float32)
    mel.mellinger_reset(state)
    for name, col in mel.CTRLMEL_PARAMS.items():
        assert f"0x{state[col : col + 1].view(np.uint32)[0]:08x}" == params[name]["default_float32_bits"], name
    assert len(set(mel.CTRLMEL_PARAMS.values()) | set(mel.CTRLMEL_LOGS.values())) == 33  # no column shared
