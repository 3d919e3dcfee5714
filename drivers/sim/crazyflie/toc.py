"""The simulated Crazyflie's log and param tables of contents (TOC v2) and their CRCs.

The tables are the firmware's own for a Crazyflie 2.1 with a Flow deck v2 (the cf2 build of
crazyflie-firmware 2026.08, every group of the default build including the drivers of decks that
are not attached): `tables/cf2-2026.08.json`, written by tools/import_firmware_tables.py from the
firmware's tables. Names, TOC type bytes and flags (core, read-only, persistent), the firmware's
default of every param and the value it holds after boot.

Indices count entries in table order, as the firmware's TOC does. The CRC is the firmware's
(log.c logInit, param_logic.c paramLogicInit): a CRC-32 chained over every table entry, group
markers included, each step over [previous CRC u32 LE, type byte, name] (a group start is named
after the group with type 0x81, its end `stop_<group>` with 0x80). cflib keys its TOC cache by it.
"""

from __future__ import annotations

import json
import struct
import zlib
from dataclasses import dataclass
from pathlib import Path

from gs_drivers.sim.crazyflie.crtp import LOG_TYPES, PARAM_CORE, PARAM_RO, PARAM_TYPES

TABLES_FILE = Path(__file__).resolve().parent / "tables" / "cf2-2026.08.json"

U8, U16, U32, I8, I16, I32, FLOAT, FP16 = 1, 2, 3, 4, 5, 6, 7, 8
P_U8, P_U16, P_U32, P_I8, P_I16, P_I32, P_FLOAT = 0x08, 0x09, 0x0A, 0x00, 0x01, 0x02, 0x06
LOG_TYPE_MASK = 0x0F  # log.c: the TOC item carries the type without the core/by-function flags
LOG_CORE = 0x20
PARAM_EXTENDED = 0x10  # the param has an extended type (bit 0: persistent)
EXTENDED_PERSISTENT = 0x01
GROUP_START, GROUP_STOP = 0x81, 0x80  # LOG_GROUP / PARAM_GROUP | START, | STOP


@dataclass(frozen=True)
class LogVar:
    group: str
    name: str
    type_id: int  # LOG_UINT8 .. LOG_FP16 (what the TOC item and a log block carry)
    flags: int = 0  # LOG_CORE 0x20, LOG_BY_FUNCTION 0x40 (part of the CRC, not of the TOC item)

    @property
    def full_name(self) -> str:
        return f"{self.group}.{self.name}"

    @property
    def type_byte(self) -> int:
        return self.type_id | self.flags


@dataclass(frozen=True)
class ParamDef:
    group: str
    name: str
    type_byte: int  # type nibble | PARAM_EXTENDED | PARAM_CORE | PARAM_RO, as the TOC item carries it
    default: float | None  # what MISC_GET_DEFAULT_VALUE reports; None for read-only params (ENOENT)
    extended_type: int = 0
    value: float | None = None  # the value after boot (None: the default)

    @property
    def full_name(self) -> str:
        return f"{self.group}.{self.name}"

    @property
    def read_only(self) -> bool:
        return bool(self.type_byte & PARAM_RO)

    @property
    def core(self) -> bool:
        return bool(self.type_byte & PARAM_CORE)

    @property
    def persistent(self) -> bool:
        return bool(self.type_byte & PARAM_EXTENDED) and bool(self.extended_type & EXTENDED_PERSISTENT)

    @property
    def code(self) -> str:
        return "<" + PARAM_TYPES[self.type_byte & 0x0F]

    @property
    def is_float(self) -> bool:
        return self.code[1] in "fed"

    @property
    def boot_value(self) -> float:
        v = self.value if self.value is not None else self.default
        return float(v if v is not None else 0)


def firmware_crc(blocks) -> int:
    """The firmware's TOC CRC over [(group, [(name, type byte), ...]), ...] in table order."""
    crc = 0
    for group, entries in blocks:
        rows = [(GROUP_START, group), *entries, (GROUP_STOP, f"stop_{group}")]
        for type_byte, name in rows:
            crc = zlib.crc32(struct.pack("<IB", crc, type_byte) + name.encode())
    return crc & 0xFFFFFFFF


def _load(path: Path = TABLES_FILE):
    data = json.loads(path.read_text())
    log_vars = tuple(
        LogVar(g, name, tb & LOG_TYPE_MASK, tb & ~LOG_TYPE_MASK) for g, rows in data["log"] for name, tb in rows
    )
    params = tuple(
        ParamDef(g, name, tb, default, ext, value)
        for g, rows in data["param"]
        for name, tb, ext, default, value in rows
    )
    log_crc = firmware_crc((g, [(tb, name) for name, tb in rows]) for g, rows in data["log"])
    param_crc = firmware_crc((g, [(r[1], r[0]) for r in rows]) for g, rows in data["param"])
    return data["source"], log_vars, params, log_crc, param_crc


TABLES_SOURCE, LOG_VARS, PARAMS, LOG_TOC_CRC, PARAM_TOC_CRC = _load()
LOG_INDEX = {v.full_name: i for i, v in enumerate(LOG_VARS)}
PARAM_INDEX = {p.full_name: i for i, p in enumerate(PARAMS)}


def toc_item(index: int, type_byte: int, group: str, name: str) -> bytes:
    """TOC v2 item reply payload: [2, idx u16, type, group\\0name\\0], unpadded (cflib parses to the end)."""
    return struct.pack("<BHB", 2, index, type_byte) + group.encode() + b"\0" + name.encode() + b"\0"


def check_tables() -> None:
    """Every entry fits a 30-byte reply and uses a known type, every full name is unique (run by the unit tests)."""
    for v in LOG_VARS:
        if v.type_id not in LOG_TYPES or len(toc_item(0, v.type_id, v.group, v.name)) > 30:
            raise ValueError(f"log TOC entry {v.full_name} does not fit")
    for p in PARAMS:
        if p.type_byte & 0x0F not in PARAM_TYPES or len(toc_item(0, p.type_byte, p.group, p.name)) > 30:
            raise ValueError(f"param TOC entry {p.full_name} does not fit")
    if len(LOG_INDEX) != len(LOG_VARS) or len(PARAM_INDEX) != len(PARAMS):
        raise ValueError("a full name appears twice in a TOC")
