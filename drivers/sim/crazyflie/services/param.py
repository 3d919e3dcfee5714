"""The parameter port (2): the param TOC, reads, and writes acknowledged by their echo.

Channel 0 (TOC v2): info `[3]` -> `[3, count u16, crc u32]`; item `[2, index u16]` -> the entry.
Channel 1 (read) `[index u16]` -> `[index u16, 0, value]` in the param's type, or
`[index u16, ENOENT]` for an unknown index. Channel 2 (write) `[index u16, value]` is echoed as
cflib's acknowledgement; a write to a read-only or unknown param gets no answer, as in the firmware.
Side effects: `kalman.resetEstimation 1` resets the estimate to (kalman.initialX/Y/Z) where the UAV
is, then reads back 0; a `flow_deck_missing` fault makes deck.bcFlow2 read 0.
"""

from __future__ import annotations

import logging
import struct

from gs_drivers.sim.crazyflie import crtp
from gs_drivers.sim.crazyflie.crtp import ENOENT
from gs_drivers.sim.crazyflie.services.base import Service
from gs_drivers.sim.crazyflie.state import UavState
from gs_drivers.sim.crazyflie.toc import PARAM_INDEX, PARAM_TOC_CRC, PARAMS, toc_item

log = logging.getLogger(__name__)

_BC_FLOW2 = PARAM_INDEX["deck.bcFlow2"]


class ParamService(Service):
    port = crtp.PORT_PARAM

    def handle(self, u: UavState, ch: int, p: bytes, now: float) -> None:
        if ch == crtp.CH_TOC and p:
            self._on_toc(u, p, now)
        elif ch == crtp.CH_READ and len(p) >= 2:
            self._on_read(u, p, now)
        elif ch == crtp.CH_WRITE and len(p) >= 3:
            self._on_write(u, p, now)

    def _on_toc(self, u: UavState, p: bytes, now: float) -> None:
        if p[0] == crtp.TOC_GET_INFO_V2:
            self.reply(u, crtp.PORT_PARAM, 0, struct.pack("<BHI", 3, len(PARAMS), PARAM_TOC_CRC), now)
        elif p[0] == crtp.TOC_GET_ITEM_V2 and len(p) >= 3:
            idx = p[1] | (p[2] << 8)
            if idx < len(PARAMS):
                d = PARAMS[idx]
                self.reply(u, crtp.PORT_PARAM, 0, toc_item(idx, d.type_byte, d.group, d.name), now)

    def _on_read(self, u: UavState, p: bytes, now: float) -> None:
        idx = p[0] | (p[1] << 8)
        if idx >= len(PARAMS):
            self.reply(u, crtp.PORT_PARAM, 1, p[:2] + bytes((ENOENT,)), now)
            return
        d = PARAMS[idx]
        value = u.params[idx]
        if idx == _BC_FLOW2 and u.faults["flow_deck_missing"]:
            value = 0  # the deck driver found no Flow deck at boot
        raw = struct.pack(d.code, value if d.code[1] in "fed" else int(value))
        self.reply(u, crtp.PORT_PARAM, 1, p[:2] + b"\x00" + raw, now)

    def _on_write(self, u: UavState, p: bytes, now: float) -> None:
        idx = p[0] | (p[1] << 8)
        if idx >= len(PARAMS) or PARAMS[idx].read_only:
            return  # firmware: no reply to a write it refuses
        d = PARAMS[idx]
        try:
            (value,) = struct.unpack_from(d.code, p, 2)
        except struct.error:
            return
        u.params[idx] = float(value)
        self._written(u, d.full_name, float(value), now)
        self.reply(u, crtp.PORT_PARAM, 2, p, now)  # the echo is cflib's acknowledgement

    def _written(self, u: UavState, full_name: str, value: float, now: float) -> None:
        if full_name == "stabilizer.controller":  # the firmware switches (and initialises) its controller
            try:
                self.fleet.set_controller(u.index, int(value))
            except ValueError:
                log.warning("mock %s: controller %d not simulated, keeping the current one", u.name, int(value))
        if full_name == "kalman.resetEstimation" and value:
            initial = (u.param("kalman.initialX"), u.param("kalman.initialY"), u.param("kalman.initialZ"))
            self.fleet.reset_estimator(u.index, initial)
            u.reset_s = now
            u.set_param("kalman.resetEstimation", 0.0)  # firmware clears it after the reset
            log.debug("mock %s: estimator reset to %s", u.name, initial)
