"""The parameter port (2), answered as the firmware's param_task.c / param_logic.c answer it.

Channel 0 (TOC v2): info `[3]` -> `[3, count u16, crc u32]`; item `[2, index u16]` -> the entry, or
`[2]` past the end. Channel 1 (read) `[index u16]` -> `[index u16, 0, value]` in the param's type,
or `[index u16, ENOENT]`. Channel 2 (write) `[index u16, value]` is echoed (cflib's
acknowledgement); a write to an unknown index is answered `[index u16, PARAM_NOT_FOUND]`, a write
to a read-only param gets no answer. Channel 3 (misc) `[command, ...]`: set by name, extended type
(v1 and the unambiguous v2 of protocol 11+), default value (v1 and v2; read-only params have none),
persistent store / get state / clear. Persistent values are kept per UAV in `UavState.stored` for
as long as the mock runs (a reconnect finds them; the firmware's storage is its EEPROM).

Writes that change the model: `kalman.resetEstimation 1` resets the estimate to kalman.initialX/Y/Z
where the UAV is (then reads 0); `stabilizer.controller` / `stabilizer.estimator` resolve 0 (auto)
and ignore unknown types as the stabilizer loop does, and reach the fleet's `set_controller` /
`set_estimator` where it has them; `stabilizer.stop` non-zero is the supervisor's emergency stop.
A `flow_deck_missing` fault makes deck.bcFlow2 and deck.bcZRanger2 read 0.
"""

from __future__ import annotations

import logging
import struct

from gs_drivers.sim.crazyflie import crtp
from gs_drivers.sim.crazyflie.crtp import ENOENT
from gs_drivers.sim.crazyflie.services.base import Service
from gs_drivers.sim.crazyflie.state import UavState
from gs_drivers.sim.crazyflie.toc import (
    PARAM_CORE,
    PARAM_EXTENDED,
    PARAM_INDEX,
    PARAM_RO,
    PARAM_TOC_CRC,
    PARAMS,
    toc_item,
)
from gs_drivers.sim.crazyflie.toc import ParamDef as _ParamDef

log = logging.getLogger(__name__)

PARAM_NOT_FOUND = 2  # param.h; == ENOENT
PERSISTENT_NOT_STORED, PERSISTENT_STORED = 0, 1
EINVAL, EACCES = 22, 13
MISC_SETBYNAME = 0
MISC_GET_EXTENDED_TYPE = 2
MISC_PERSISTENT_STORE = 3
MISC_PERSISTENT_GET_STATE = 4
MISC_PERSISTENT_CLEAR = 5
MISC_GET_DEFAULT_VALUE = 6
MISC_GET_EXTENDED_TYPE_V2 = 7
MISC_GET_DEFAULT_VALUE_V2 = 8

CONTROLLER_TYPES = 6  # ControllerType_COUNT: auto, PID, Mellinger, INDI, Brescianini, Lee
ESTIMATOR_TYPES = 3  # StateEstimatorType_COUNT in the cf2 build: auto, complementary, Kalman
CONTROLLER_AUTO, ESTIMATOR_AUTO = 1, 1  # what 0 resolves to: PID, complementary (DEFAULT_ESTIMATOR)
_NO_DECK_WHEN_FLOW_MISSING = frozenset((PARAM_INDEX["deck.bcFlow2"], PARAM_INDEX["deck.bcZRanger2"]))


def _pack(d: _ParamDef, value: float) -> bytes:
    return struct.pack(d.code, value if d.is_float else int(value))


def _default(d: _ParamDef) -> float:
    return float(d.default) if d.default is not None else 0.0


class ParamService(Service):
    port = crtp.PORT_PARAM

    def handle(self, u: UavState, ch: int, p: bytes, now: float) -> None:
        if ch == crtp.CH_TOC and p:
            self._on_toc(u, p, now)
        elif ch == crtp.CH_READ and len(p) >= 2:
            self._on_read(u, p, now)
        elif ch == crtp.CH_WRITE and len(p) >= 2:
            self._on_write(u, p, now)
        elif ch == crtp.CH_MISC and p:
            self._on_misc(u, p, now)

    def _on_toc(self, u: UavState, p: bytes, now: float) -> None:
        if p[0] == crtp.TOC_GET_INFO_V2:
            self.reply(u, crtp.PORT_PARAM, 0, struct.pack("<BHI", 3, len(PARAMS), PARAM_TOC_CRC), now)
        elif p[0] == crtp.TOC_GET_ITEM_V2 and len(p) >= 3:
            idx = p[1] | (p[2] << 8)
            if idx < len(PARAMS):
                d = PARAMS[idx]
                self.reply(u, crtp.PORT_PARAM, 0, toc_item(idx, d.type_byte, d.group, d.name), now)
            else:
                self.reply(u, crtp.PORT_PARAM, 0, bytes((crtp.TOC_GET_ITEM_V2,)), now)

    def value(self, u: UavState, idx: int) -> float:
        """What a read of param `idx` returns now."""
        if idx in _NO_DECK_WHEN_FLOW_MISSING and u.faults["flow_deck_missing"]:
            return 0.0  # the deck driver found no Flow deck at boot
        return u.params[idx]

    def _on_read(self, u: UavState, p: bytes, now: float) -> None:
        idx = p[0] | (p[1] << 8)
        if idx >= len(PARAMS):
            self.reply(u, crtp.PORT_PARAM, 1, p[:2] + bytes((ENOENT,)), now)
            return
        self.reply(u, crtp.PORT_PARAM, 1, p[:2] + b"\x00" + _pack(PARAMS[idx], self.value(u, idx)), now)

    def _on_write(self, u: UavState, p: bytes, now: float) -> None:
        idx = p[0] | (p[1] << 8)
        if idx >= len(PARAMS):
            self.reply(u, crtp.PORT_PARAM, 2, p[:2] + bytes((PARAM_NOT_FOUND,)), now)
            return
        d = PARAMS[idx]
        if d.read_only:
            return  # firmware: no reply to a write it refuses
        try:
            (value,) = struct.unpack_from(d.code, p, 2)
        except struct.error:
            return
        self.reply(u, crtp.PORT_PARAM, 2, p, now)  # the echo is cflib's acknowledgement
        self.set(u, idx, float(value), now)

    def set(self, u: UavState, idx: int, value: float, now: float) -> None:
        """Set param `idx` and apply what the firmware does on a change (its callback or the loop that reads it)."""
        old = u.params[idx]
        u.params[idx] = value
        self._written(u, PARAMS[idx].full_name, value, old, now)

    # --- misc channel -------------------------------------------------------------------------

    def _on_misc(self, u: UavState, p: bytes, now: float) -> None:
        cmd = p[0]
        if cmd == MISC_SETBYNAME:
            self._set_by_name(u, p, now)
            return
        if len(p) < 3:
            return
        idx = p[1] | (p[2] << 8)
        d = PARAMS[idx] if idx < len(PARAMS) else None
        handler = _MISC.get(cmd)
        if handler is not None:
            self.reply(u, crtp.PORT_PARAM, crtp.CH_MISC, p[:3] + handler(u, idx, d), now)

    def _set_by_name(self, u: UavState, p: bytes, now: float) -> None:
        """[0, group\\0, name\\0, type, value] -> [0, group\\0, name\\0, errno]."""
        body = p[1:]
        if body.count(0) < 2:
            return  # the firmware needs two terminators before it decodes
        group, name, rest = body.split(b"\0", 2)
        head = p[: 1 + len(group) + 1 + len(name) + 1]
        idx = PARAM_INDEX.get(f"{group.decode(errors='replace')}.{name.decode(errors='replace')}")
        err = 0
        if idx is None:
            err = ENOENT
        elif not rest or rest[0] != PARAMS[idx].type_byte & ~(PARAM_CORE | PARAM_RO | PARAM_EXTENDED):
            err = EINVAL
        elif PARAMS[idx].read_only:
            err = EACCES
        else:
            try:
                (value,) = struct.unpack_from(PARAMS[idx].code, rest, 1)
            except struct.error:
                return
            self.set(u, idx, float(value), now)
        self.reply(u, crtp.PORT_PARAM, crtp.CH_MISC, head + bytes((err,)), now)

    # --- side effects of a write --------------------------------------------------------------

    def _written(self, u: UavState, full_name: str, value: float, old: float, now: float) -> None:
        i = u.index
        if full_name == "kalman.resetEstimation" and value:
            initial = (u.param("kalman.initialX"), u.param("kalman.initialY"), u.param("kalman.initialZ"))
            self.fleet.reset_estimator(i, initial)
            u.reset_s = now
            u.set_param("kalman.resetEstimation", 0.0)  # firmware clears it after the reset
            log.debug("mock %s: estimator reset to %s", u.name, initial)
        elif full_name == "stabilizer.controller":
            kind = _resolve(u, full_name, value, old, CONTROLLER_TYPES, CONTROLLER_AUTO)
            try:
                self.fleet.set_controller(i, kind)
            except ValueError:  # INDI, Brescianini, Lee: the firmware has them, the model does not
                log.warning("mock %s: controller %d not simulated, the UAV keeps its controller", u.name, kind)
        elif full_name == "stabilizer.estimator":
            kind = _resolve(u, full_name, value, old, ESTIMATOR_TYPES, ESTIMATOR_AUTO)
            if hasattr(self.fleet, "set_estimator"):
                self.fleet.set_estimator(i, kind)
        elif full_name == "stabilizer.stop" and value:
            self.fleet.emergency_stop(i, now)  # supervisor: SUPERVISOR_CB_EMERGENCY_STOP, motors locked


def _resolve(u: UavState, full_name: str, value: float, old: float, count: int, auto: int) -> int:
    """stabilizer.c: the loop switches to the written type (0: the build's default), keeps the one in
    use for a type it does not know, and writes back the type in use."""
    kind = int(value)
    current = (kind or auto) if 0 <= kind < count else int(old)
    u.set_param(full_name, float(current))
    return current


def _extended_type(u: UavState, idx: int, d: _ParamDef | None) -> bytes:
    if d is None or not d.type_byte & PARAM_EXTENDED:
        return bytes((PARAM_NOT_FOUND,))
    return bytes((d.extended_type,))


def _extended_type_v2(u: UavState, idx: int, d: _ParamDef | None) -> bytes:
    if d is None or not d.type_byte & PARAM_EXTENDED:
        return bytes((ENOENT,))
    return bytes((0, d.extended_type))


def _default_value(u: UavState, idx: int, d: _ParamDef | None) -> bytes:
    if d is None or d.read_only:
        return bytes((PARAM_NOT_FOUND,))  # read-only params have no default
    return _pack(d, _default(d))


def _default_value_v2(u: UavState, idx: int, d: _ParamDef | None) -> bytes:
    if d is None or d.read_only:
        return bytes((ENOENT,))
    return b"\x00" + _pack(d, _default(d))


def _persistent_store(u: UavState, idx: int, d: _ParamDef | None) -> bytes:
    if d is None or not d.persistent:
        return bytes((ENOENT,))
    u.stored[idx] = u.params[idx]
    return b"\x00"


def _persistent_get_state(u: UavState, idx: int, d: _ParamDef | None) -> bytes:
    if d is None:
        return bytes((PARAM_NOT_FOUND,))
    default = _pack(d, _default(d))
    if idx in u.stored:
        return bytes((PERSISTENT_STORED,)) + default + _pack(d, u.stored[idx])
    return bytes((PERSISTENT_NOT_STORED,)) + default


def _persistent_clear(u: UavState, idx: int, d: _ParamDef | None) -> bytes:
    if d is None or u.stored.pop(idx, None) is None:
        return bytes((ENOENT,))  # storageDelete: false when nothing is stored under the key
    return b"\x00"


_MISC = {
    MISC_GET_EXTENDED_TYPE: _extended_type,
    MISC_GET_EXTENDED_TYPE_V2: _extended_type_v2,
    MISC_GET_DEFAULT_VALUE: _default_value,
    MISC_GET_DEFAULT_VALUE_V2: _default_value_v2,
    MISC_PERSISTENT_STORE: _persistent_store,
    MISC_PERSISTENT_GET_STATE: _persistent_get_state,
    MISC_PERSISTENT_CLEAR: _persistent_clear,
}
