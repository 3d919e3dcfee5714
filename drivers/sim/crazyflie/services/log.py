"""The log port (5): the log TOC, log blocks and their periodic data packets.

Channel 0 (TOC v2): info `[3]` -> `[3, count u16, crc u32, max blocks, max operations]`; item
`[2, index u16]` -> the entry (`toc.toc_item`, its type without the core flag), `[2]` past the end.
Channel 1 (control) `[command, block id, ...]`: create/append v2 with (fetch type, var index u16)
triplets, delete, start (period in 10 ms units) and start v2 (period in ms, at least 10), stop,
reset; each answered `[command, block id, errno]` (unknown commands get no answer). Channel 2
(data), sent by `emit` when the firmware timers find a block due: `[block id, 24-bit ms timestamp,
values in their fetch types]`.
"""

from __future__ import annotations

import struct

from gs_drivers.sim.crazyflie import crtp
from gs_drivers.sim.crazyflie.crtp import (
    E2BIG,
    EEXIST,
    ENOENT,
    ENOMEM,
    LOG_MAX_BLOCK_BYTES,
    LOG_MAX_BLOCKS,
    LOG_TYPE_SIZE,
    LOG_TYPES,
)
from gs_drivers.sim.crazyflie.services.base import Service
from gs_drivers.sim.crazyflie.services.log_values import log_values
from gs_drivers.sim.crazyflie.state import LogBlock, UavState
from gs_drivers.sim.crazyflie.toc import LOG_TOC_CRC, LOG_VARS, toc_item

LOG_MAX_OPERATIONS = 128  # announced in the TOC info; cflib does not use it


class LogService(Service):
    port = crtp.PORT_LOG

    def handle(self, u: UavState, ch: int, p: bytes, now: float) -> None:
        if not p:
            return
        if ch == crtp.CH_TOC:
            self._on_toc(u, p, now)
        elif ch == crtp.CH_LOG_CONTROL:
            self._on_control(u, p, now)

    def _on_toc(self, u: UavState, p: bytes, now: float) -> None:
        if p[0] == crtp.TOC_GET_INFO_V2:
            info = struct.pack("<BHIBB", 3, len(LOG_VARS), LOG_TOC_CRC, LOG_MAX_BLOCKS, LOG_MAX_OPERATIONS)
            self.reply(u, crtp.PORT_LOG, 0, info, now)
        elif p[0] == crtp.TOC_GET_ITEM_V2 and len(p) >= 3:
            idx = p[1] | (p[2] << 8)
            if idx < len(LOG_VARS):
                v = LOG_VARS[idx]
                self.reply(u, crtp.PORT_LOG, 0, toc_item(idx, v.type_id, v.group, v.name), now)
            else:
                self.reply(u, crtp.PORT_LOG, 0, bytes((crtp.TOC_GET_ITEM_V2,)), now)  # log.c: past the end

    def _on_control(self, u: UavState, p: bytes, now: float) -> None:
        cmd = p[0]
        bid = p[1] if len(p) > 1 else 0
        err = 0
        if cmd == crtp.LOG_RESET:
            u.blocks.clear()
        elif cmd in (crtp.LOG_CREATE_BLOCK_V2, crtp.LOG_APPEND_BLOCK_V2):
            err = self._block_vars(u, cmd, bid, p[2:])
        elif cmd == crtp.LOG_DELETE_BLOCK:
            err = 0 if u.blocks.pop(bid, None) is not None else ENOENT
        elif cmd in (crtp.LOG_START, crtp.LOG_START_V2):
            err = self._start(u, cmd, bid, p, now)
        elif cmd == crtp.LOG_STOP:
            b = u.blocks.get(bid)
            if b is None:
                err = ENOENT
            else:
                b.running = False
        else:
            return
        self.reply(u, crtp.PORT_LOG, 1, bytes((cmd, bid, err)), now)

    def _start(self, u: UavState, cmd: int, bid: int, p: bytes, now: float) -> int:
        b = u.blocks.get(bid)
        if b is None:
            return ENOENT
        if cmd == crtp.LOG_START:
            period_s = max(1, p[2] if len(p) > 2 else 10) * 0.01
        else:
            period_s = max(10, struct.unpack_from("<H", p, 2)[0] if len(p) > 3 else 100) * 1e-3
        b.period_s = period_s
        b.running = True
        b.next_s = now + period_s
        return 0

    def _block_vars(self, u: UavState, cmd: int, bid: int, triplets: bytes) -> int:
        if cmd == crtp.LOG_CREATE_BLOCK_V2:
            if bid in u.blocks:
                return EEXIST
            if len(u.blocks) >= LOG_MAX_BLOCKS:
                return ENOMEM
            block = LogBlock()
        else:
            block = u.blocks.get(bid)
            if block is None:
                return ENOENT
        new = []
        for j in range(0, len(triplets) - 2, 3):
            tb, vid = triplets[j], triplets[j + 1] | (triplets[j + 2] << 8)
            fetch = tb & 0x0F
            if vid >= len(LOG_VARS) or fetch not in LOG_TYPES:
                return ENOENT
            new.append((fetch, vid))
        if block.size + sum(LOG_TYPE_SIZE[t] for t, _ in new) > LOG_MAX_BLOCK_BYTES:
            return E2BIG
        block.vars.extend(new)
        block.compile()
        u.blocks[bid] = block
        return 0

    def emit(self, due: list[tuple[UavState, int, LogBlock]], uavs: list[UavState], now: float) -> None:
        """Send the data packet of every due (UAV, block id, block), from one sample of every log variable."""
        values = log_values(self.fw, uavs)
        ts = crtp.timestamp_24(int((now - self.fw.boot_s) * 1000))
        for u, bid, b in due:
            row = values[u.index, b.cols].tolist()
            args = [int(v) if isint else v for v, isint in zip(row, b.is_int)]
            self.reply(u, crtp.PORT_LOG, crtp.CH_LOG_DATA, b.fmt.pack(bid, ts, *args), now)
