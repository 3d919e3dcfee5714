"""The simulated Crazyflie's log and param tables of contents (TOC v2) and their CRCs.

The entries are the ones a Crazyflie 2.1 with a Flow deck v2 offers and `gs` or common cflib
scripts use; names and types follow the firmware. The CRC is a zlib.crc32 chained over each
entry's type, group and name, salted per TOC so the log and param TOCs never share a cache file
(cflib's TOC cache is keyed only by the CRC); it changes whenever an entry changes.
"""

from __future__ import annotations

import struct
import zlib
from dataclasses import dataclass

from gs_drivers.sim.crazyflie.crtp import LOG_TYPES, PARAM_CORE, PARAM_RO, PARAM_TYPES

U8, U16, U32, I8, I16, I32, FLOAT, FP16 = 1, 2, 3, 4, 5, 6, 7, 8
P_U8, P_U16, P_U32, P_I8, P_I16, P_I32, P_FLOAT = 0x08, 0x09, 0x0A, 0x00, 0x01, 0x02, 0x06


@dataclass(frozen=True)
class LogVar:
    group: str
    name: str
    type_id: int

    @property
    def full_name(self) -> str:
        return f"{self.group}.{self.name}"


@dataclass(frozen=True)
class ParamDef:
    group: str
    name: str
    type_byte: int  # type nibble | flags
    default: float

    @property
    def full_name(self) -> str:
        return f"{self.group}.{self.name}"

    @property
    def read_only(self) -> bool:
        return bool(self.type_byte & PARAM_RO)

    @property
    def code(self) -> str:
        return "<" + PARAM_TYPES[self.type_byte & 0x0F]


LOG_VARS: tuple[LogVar, ...] = (
    LogVar("stateEstimate", "x", FLOAT),
    LogVar("stateEstimate", "y", FLOAT),
    LogVar("stateEstimate", "z", FLOAT),
    LogVar("stateEstimate", "vx", FLOAT),
    LogVar("stateEstimate", "vy", FLOAT),
    LogVar("stateEstimate", "vz", FLOAT),
    LogVar("stateEstimate", "yaw", FLOAT),  # degrees
    LogVar("stateEstimate", "roll", FLOAT),
    LogVar("stateEstimate", "pitch", FLOAT),
    LogVar("stateEstimateZ", "x", I16),  # mm
    LogVar("stateEstimateZ", "y", I16),
    LogVar("stateEstimateZ", "z", I16),
    LogVar("stabilizer", "roll", FLOAT),  # degrees
    LogVar("stabilizer", "pitch", FLOAT),
    LogVar("stabilizer", "yaw", FLOAT),
    LogVar("stabilizer", "thrust", FLOAT),  # PWM units 0..65535
    LogVar("pm", "vbat", FLOAT),  # volts
    LogVar("pm", "state", I8),  # 0 battery, 1 charging, 2 charged, 3 low power, 4 shutdown
    LogVar("pm", "batteryLevel", U8),  # percent
    LogVar("ctrltarget", "x", FLOAT),
    LogVar("ctrltarget", "y", FLOAT),
    LogVar("ctrltarget", "z", FLOAT),
    LogVar("ctrltarget", "roll", FLOAT),  # degrees: the attitude setpoint (0 under position control)
    LogVar("ctrltarget", "pitch", FLOAT),
    LogVar("kalman", "varPX", FLOAT),
    LogVar("kalman", "varPY", FLOAT),
    LogVar("kalman", "varPZ", FLOAT),
    LogVar("range", "zrange", U16),  # mm
    LogVar("motion", "squal", U8),
    LogVar("motion", "deltaX", I16),
    LogVar("motion", "deltaY", I16),
    LogVar("supervisor", "info", U16),  # the supervisor bitfield
)

PARAMS: tuple[ParamDef, ...] = (
    ParamDef("commander", "enHighLevel", P_U8 | PARAM_CORE, 1),
    ParamDef("stabilizer", "estimator", P_U8 | PARAM_CORE, 2),  # 2: Kalman
    ParamDef("stabilizer", "controller", P_U8 | PARAM_CORE, 1),  # 1: PID
    ParamDef("stabilizer", "stop", P_U8, 0),
    ParamDef("kalman", "resetEstimation", P_U8, 0),
    ParamDef("kalman", "initialX", P_FLOAT, 0.0),
    ParamDef("kalman", "initialY", P_FLOAT, 0.0),
    ParamDef("kalman", "initialZ", P_FLOAT, 0.0),
    ParamDef("kalman", "initialYaw", P_FLOAT, 0.0),  # radians
    ParamDef("deck", "bcFlow2", P_U8 | PARAM_RO, 1),
    ParamDef("deck", "bcZRanger2", P_U8 | PARAM_RO, 0),
    ParamDef("pm", "lowVoltage", P_FLOAT, 3.2),
    ParamDef("pm", "criticalLowVoltage", P_FLOAT, 3.0),
    ParamDef("hlCommander", "groupmask", P_U8, 0),
    ParamDef("hlCommander", "vtoff", P_FLOAT, 0.5),
    ParamDef("hlCommander", "vland", P_FLOAT, 0.2),
    ParamDef("supervisor", "tmblChckEn", P_U8, 1),
    ParamDef("firmware", "revision0", P_U32 | PARAM_RO | PARAM_CORE, 0x2026_0800),
    ParamDef("firmware", "modified", P_U8 | PARAM_RO | PARAM_CORE, 0),
)


def _crc(salt: bytes, items) -> int:
    crc = zlib.crc32(salt)
    for type_byte, group, name in items:
        crc = zlib.crc32(bytes((type_byte,)) + group.encode() + b"\0" + name.encode(), crc)
    return crc & 0xFFFFFFFF


LOG_TOC_CRC = _crc(b"gs-simcf-log", ((v.type_id, v.group, v.name) for v in LOG_VARS))
PARAM_TOC_CRC = _crc(b"gs-simcf-param", ((p.type_byte, p.group, p.name) for p in PARAMS))
LOG_INDEX = {v.full_name: i for i, v in enumerate(LOG_VARS)}
PARAM_INDEX = {p.full_name: i for i, p in enumerate(PARAMS)}


def toc_item(index: int, type_byte: int, group: str, name: str) -> bytes:
    """TOC v2 item reply payload: [2, idx u16, type, group\\0name\\0], unpadded (cflib parses to the end)."""
    return struct.pack("<BHB", 2, index, type_byte) + group.encode() + b"\0" + name.encode() + b"\0"


def check_tables() -> None:
    """Every entry fits a 30-byte reply and uses a known type (run by the unit tests)."""
    for v in LOG_VARS:
        if v.type_id not in LOG_TYPES or len(toc_item(0, v.type_id, v.group, v.name)) > 30:
            raise ValueError(f"log TOC entry {v.full_name} does not fit")
    for p in PARAMS:
        if p.type_byte & 0x0F not in PARAM_TYPES or len(toc_item(0, p.type_byte, p.group, p.name)) > 30:
            raise ValueError(f"param TOC entry {p.full_name} does not fit")
