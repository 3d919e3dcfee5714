"""The simulated Crazyflie's log and param tables are the firmware's (cf2 2026.08 with a Flow deck v2),
its TOC CRC is the firmware's, and the param port answers the misc channel as param_logic.c does."""

import dataclasses
import json
import math
import random
import struct
import sys
from pathlib import Path

import numpy as np
import pytest

from groundstation.config import load_config
from gs_drivers.sim.crazyflie import crtp, toc
from gs_drivers.sim.crazyflie.faults import NO_FAULTS
from gs_drivers.sim.crazyflie.model import CrazyflieFleet
from gs_drivers.sim.crazyflie.services import Firmware, ParamService
from gs_drivers.sim.crazyflie.services.log_values import live_columns, log_values
from gs_drivers.sim.crazyflie.services.param import PARAM_NOT_FOUND
from gs_drivers.sim.crazyflie.state import UavState
from gs_drivers.sim.crazyflie.toc import LOG_INDEX, LOG_VARS, PARAM_INDEX, PARAMS
from gs_drivers.sim.crazyflie.transport import Endpoint
from tests.golden import GOLDEN_DIR, load_golden

ROOT = Path(__file__).resolve().parents[2]
_golden = load_golden


def test_the_log_table_is_the_firmwares_default_cf2_build_by_name_and_type():
    golden = _golden("toc-log.json")
    want = {v["full_name"]: v["toc_type_byte"] for v in golden["variables"]}
    got = {v.full_name: v.type_byte for v in LOG_VARS}
    assert got == want  # names, types and core/by-function flags, all 567
    assert len(LOG_VARS) == golden["counts"]["variables"] == 567
    left_out = {g["group"] for g in golden["not_in_default_cf2_build"] if g["whole_group"]}
    # Not compiled for cf2 (GPS deck, UKF, loadcell deck off in cf2_defconfig): not on a stock CF 2.1, nor here.
    assert {"gps", "ukf", "navFilter", "loadcell"} <= left_out
    assert not {"gps", "ukf", "navFilter", "loadcell"} & {v.group for v in LOG_VARS}


def test_the_param_table_has_the_firmwares_types_flags_and_float32_defaults():
    golden = _golden("toc-param.json")
    assert len(PARAMS) == golden["counts"]["variables"] == 335
    assert sum(p.persistent for p in PARAMS) == golden["counts"]["persistent"] == 136
    for v in golden["variables"]:
        p = PARAMS[PARAM_INDEX[v["full_name"]]]
        assert (p.type_byte, p.extended_type) == (v["toc_type_byte"], v["extended_type_byte"]), p.full_name
        assert (p.persistent, p.read_only, p.core) == (v["persistent"], v["read_only"], v["core"]), p.full_name
        if v["read_only"]:
            assert p.default is None  # the firmware reports no default for a read-only param
        elif "default_float32_bits" in v:  # exact: the default is sent as these 4 bytes
            assert struct.pack("<f", p.default) == struct.pack("<I", int(v["default_float32_bits"], 0)), p.full_name
        else:
            assert p.default == v["default"], p.full_name
    # cfclient throws without it; a deck that is absent reads 0, the Flow deck v2 and its ToF read 1.
    boot = {n: PARAMS[PARAM_INDEX[n]].boot_value for n in ("deck.bcLighthouse4", "deck.bcFlow2", "deck.bcZRanger2")}
    assert boot == {"deck.bcLighthouse4": 0, "deck.bcFlow2": 1, "deck.bcZRanger2": 1}
    assert PARAMS[PARAM_INDEX["hlCommander.vland"]].default == 0.5


def test_the_import_tool_reproduces_the_shipped_data_file():
    _golden("toc-log.json")
    sys.path.insert(0, str(ROOT / "tools"))
    try:
        import import_firmware_tables as tool
    finally:
        sys.path.remove(str(ROOT / "tools"))
    assert tool.dump(tool.build(GOLDEN_DIR)) == toc.TABLES_FILE.read_text()


def _crc32_bitwise(data: bytes) -> int:
    """crc32.c's crcByBit (reflected 0xEDB88320, initial and final xor 0xFFFFFFFF), bit by bit."""
    rem = 0xFFFFFFFF
    for b in data:
        rem ^= b
        for _ in range(8):
            rem = (rem >> 1) ^ 0xEDB88320 if rem & 1 else rem >> 1
    return rem ^ 0xFFFFFFFF


def _firmware_crc_of(entries) -> int:
    """logInit's loop over the section: [crc u32 LE, type, name] for each entry, group markers included."""
    crc = 0
    for type_byte, name in entries:
        crc = _crc32_bitwise(struct.pack("<IB", crc, type_byte) + name.encode())
    return crc


def test_the_toc_crc_is_the_firmwares_chained_crc_over_entries_and_group_markers():
    data = json.loads(toc.TABLES_FILE.read_text())
    entries = []
    for group, rows in data["log"]:
        entries += [(0x81, group), *((tb, name) for name, tb in rows), (0x80, f"stop_{group}")]
    assert _firmware_crc_of(entries) == toc.LOG_TOC_CRC
    assert toc.LOG_TOC_CRC != toc.PARAM_TOC_CRC
    swapped = [(g, rows[::-1]) for g, rows in data["log"]]  # the order is part of the CRC
    assert toc.firmware_crc((g, [(tb, n) for n, tb in rows]) for g, rows in swapped) != toc.LOG_TOC_CRC


class Rig:
    def __init__(self, faults=None):
        self.sim_cfg = load_config().sim
        self.fleet = CrazyflieFleet([[0, 0, 0], [1, 0, 0]], self.sim_cfg, np.random.default_rng(0))
        self.replies = []
        self.fw = Firmware(self.fleet, self.sim_cfg, lambda u, port, ch, p, now: self.replies.append((ch, p)), 0.0)
        fl = dataclasses.asdict(NO_FAULTS) | (faults or {})
        self.uavs = [UavState(f"cf{k + 1}", k, fl, Endpoint(f"cf{k + 1}", k, fl, random.Random(k))) for k in range(2)]
        self.service = ParamService(self.fw)

    def ask(self, ch, payload, k=0):
        self.replies.clear()
        self.service.handle(self.uavs[k], ch, payload, 0.0)
        return self.replies


def _misc(cmd, name):
    return struct.pack("<BH", cmd, PARAM_INDEX[name])


def test_defaults_and_extended_types_answer_v1_and_v2_and_read_only_params_have_no_default():
    rig = Rig()
    lv = PARAM_INDEX["pm.lowVoltage"]
    assert rig.ask(3, _misc(8, "pm.lowVoltage")) == [(3, struct.pack("<BHBf", 8, lv, 0, 3.2))]
    assert rig.ask(3, _misc(6, "pm.lowVoltage")) == [(3, struct.pack("<BHf", 6, lv, 3.2))]
    assert rig.ask(3, _misc(7, "pm.lowVoltage")) == [(3, struct.pack("<BHBB", 7, lv, 0, 1))]  # persistent
    assert rig.ask(3, _misc(2, "pm.lowVoltage")) == [(3, struct.pack("<BHB", 2, lv, 1))]
    flow = PARAM_INDEX["deck.bcFlow2"]
    assert rig.ask(3, _misc(8, "deck.bcFlow2")) == [(3, struct.pack("<BHB", 8, flow, crtp.ENOENT))]
    assert rig.ask(3, _misc(6, "deck.bcFlow2")) == [(3, struct.pack("<BHB", 6, flow, PARAM_NOT_FOUND))]
    assert rig.ask(3, _misc(7, "deck.bcFlow2")) == [(3, struct.pack("<BHB", 7, flow, crtp.ENOENT))]  # not extended
    # The boot value is not the default: the estimator reads 2 (Kalman, for the Flow deck), defaults to 0 (auto).
    est = PARAM_INDEX["stabilizer.estimator"]
    assert rig.ask(1, struct.pack("<H", est)) == [(1, struct.pack("<HBB", est, 0, 2))]
    assert rig.ask(3, _misc(8, "stabilizer.estimator")) == [(3, struct.pack("<BHBB", 8, est, 0, 0))]


def test_a_persistent_param_is_stored_reported_and_cleared_and_a_plain_one_cannot_be_stored():
    rig = Rig()
    lv = PARAM_INDEX["pm.lowVoltage"]
    assert rig.ask(3, _misc(4, "pm.lowVoltage")) == [(3, struct.pack("<BHBf", 4, lv, 0, 3.2))]  # not stored
    rig.ask(2, struct.pack("<Hf", lv, 3.4))
    assert rig.ask(3, _misc(3, "pm.lowVoltage")) == [(3, struct.pack("<BHB", 3, lv, 0))]
    [(_, state)] = rig.ask(3, _misc(4, "pm.lowVoltage"))
    assert state == struct.pack("<BHBff", 4, lv, 1, 3.2, np.float32(3.4))  # stored: default, then stored value
    assert rig.ask(3, _misc(5, "pm.lowVoltage")) == [(3, struct.pack("<BHB", 5, lv, 0))]
    assert rig.ask(3, _misc(5, "pm.lowVoltage")) == [(3, struct.pack("<BHB", 5, lv, crtp.ENOENT))]  # nothing left
    x = PARAM_INDEX["kalman.initialX"]
    assert rig.ask(3, _misc(3, "kalman.initialX")) == [(3, struct.pack("<BHB", 3, x, crtp.ENOENT))]


def test_writes_by_index_and_by_name_answer_as_the_firmware_does():
    rig = Rig()
    assert rig.ask(2, struct.pack("<HB", len(PARAMS), 1)) == [(2, struct.pack("<HB", len(PARAMS), PARAM_NOT_FOUND))]
    assert rig.ask(2, struct.pack("<HB", PARAM_INDEX["deck.bcFlow2"], 0)) == []  # read-only: no answer
    head = b"\x00hlCommander\x00groupmask\x00"
    assert rig.ask(3, head + bytes((0x08, 5))) == [(3, head + b"\x00")]
    assert rig.uavs[0].param("hlCommander.groupmask") == 5
    assert rig.ask(3, head + bytes((0x06, 5))) == [(3, head + bytes((22,)))]  # wrong type: EINVAL
    assert rig.ask(3, b"\x00deck\x00bcFlow2\x00" + bytes((0x08, 0))) == [(3, b"\x00deck\x00bcFlow2\x00" + bytes((13,)))]
    assert rig.ask(3, b"\x00no\x00such\x00" + bytes((0x08, 0))) == [(3, b"\x00no\x00such\x00" + bytes((2,)))]


def test_controller_writes_resolve_auto_keep_unknown_types_and_stop_locks_the_motors():
    rig = Rig()
    u, ctrl = rig.uavs[0], PARAM_INDEX["stabilizer.controller"]
    rig.ask(2, struct.pack("<HB", ctrl, 2))
    assert u.param("stabilizer.controller") == 2  # Mellinger
    rig.ask(2, struct.pack("<HB", ctrl, 9))
    assert u.param("stabilizer.controller") == 2  # no such controller: the one in use stays
    rig.ask(2, struct.pack("<HB", ctrl, 0))
    assert u.param("stabilizer.controller") == 1  # auto: PID
    rig.ask(2, struct.pack("<HB", PARAM_INDEX["stabilizer.stop"], 1))
    assert rig.fleet.locked[0] and not rig.fleet.locked[1]


def test_flow_deck_missing_reads_no_flow_deck_and_no_tof():
    rig = Rig({"flow_deck_missing": True})
    for name in ("deck.bcFlow2", "deck.bcZRanger2"):
        idx = PARAM_INDEX[name]
        assert rig.ask(1, struct.pack("<H", idx)) == [(1, struct.pack("<HBB", idx, 0, 0))]


def test_the_variables_bitcraze_tools_read_are_there_and_the_model_drives_them():
    golden = _golden("used-by-bitcraze-tools.json")
    for r in golden["records"]:
        if r["kind"] in ("log", "param", "log+param") and r["in_cf2_toc"]:
            assert r["name"] in LOG_INDEX or r["name"] in PARAM_INDEX, r["name"]
    rig = Rig()
    f = rig.fleet
    f.hl_takeoff(0, 0.0, 0.5, 1.0)
    f.step_to(0.8)  # the PID's z loop trails the plan: at 0.5 s the UAV has barely left the floor
    cols = live_columns(rig.fw, rig.uavs)
    values = log_values(rig.fw, rig.uavs)
    assert not set(cols) - set(LOG_INDEX)
    for name in ("kalman.stateX", "kalman.stateY", "kalman.stateZ"):
        assert values[0, LOG_INDEX[name]] == values[0, LOG_INDEX["stateEstimate." + name[-1].lower()]]
    # varX/Y/Z are the position variances (x, y never observed: at the cap), varPX/PY/PZ the velocity ones.
    pos_var, vel_var = f.kalman_pos_var_m2(), f.kalman_vel_var()
    for k, axis in enumerate("XYZ"):
        assert values[0, LOG_INDEX[f"kalman.var{axis}"]] == pytest.approx(pos_var[0, k], rel=1e-6)
        assert values[0, LOG_INDEX[f"kalman.varP{axis}"]] == pytest.approx(vel_var[0, k], rel=1e-6)
    assert values[0, LOG_INDEX["kalman.varX"]] > 1.0 > 1e-2 > values[0, LOG_INDEX["kalman.varPX"]]
    # On the ground, motors off: the accelerometer reads 1 g, the motors 0, the flow deck 0 mm.
    assert values[1, LOG_INDEX["acc.z"]] == pytest.approx(1.0)
    assert values[1, LOG_INDEX["motor.m1"]] == 0 and values[1, LOG_INDEX["range.zrange"]] < 10
    assert values[0, LOG_INDEX["motor.m1"]] > 10000 and values[0, LOG_INDEX["range.zrange"]] > 50  # taking off
    assert values[1, LOG_INDEX["sys.canfly"]] == 1
    q = [values[0, LOG_INDEX[f"stateEstimate.q{a}"]] for a in "xyzw"]
    assert math.isclose(float(np.dot(q, q)), 1.0, rel_tol=1e-9)


def test_accelerating_forward_logs_a_nose_down_legacy_pitch():
    rig = Rig()
    rig.fleet.acc[0] = (2.0, 0.0, 0.0)  # +x: nose down, which the legacy CF2 convention logs as negative pitch
    values = log_values(rig.fw, rig.uavs)
    assert values[0, LOG_INDEX["stabilizer.pitch"]] < -5
