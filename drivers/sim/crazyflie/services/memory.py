"""The memory port (4): the memories a Crazyflie 2.1 with a Flow deck v2 lists, as cflib's Memory class reads them.

Re-implemented from the firmware's crtp_mem.c and the handlers it dispatches to. Channel 0: command 1
answers `[1, count]`, command 2 `[2, id, type, size (u32), serial (8 bytes, at least)]`. Channel 1
reads `[id, addr (u32), len]` and answers `[id, addr, status, data...]`; channel 2 writes
`[id, addr, data...]` and answers `[id, addr, status]`; status 0, or EIO (5) when the handler refuses.
The memories, one list per UAV:
- trajectory (MEM_TYPE_TRAJ 0x12, 4 KiB): the high-level commander's, where cflib's TrajectoryMemory
  uploads poly4d pieces for define/start trajectory;
- memory tester (0x15, 4 KiB): reads give `addr & 0xff`, writes are accepted (the firmware counts errors);
- deck memory (0x19): version 3 and one info block per deck; the Flow deck v2 has no deck memory of
  its own, so its info block is zero (cflib lists no deck memory) and reads past the info section fail;
- the Flow deck v2's 1-wire memory (0x01, 112 bytes, 8-byte serial): header 0xEB, pins, VID 0xBC, PID 0x0F,
  then the "bcFlow2" name and revision, with cflib's CRCs; cfclient reads it to show the deck.
The firmware also lists its I2C EEPROM (config block) and, with the lighthouse built in, the lighthouse
memory; neither is simulated (cfclient only offers its "configure 2.x" dialog when the EEPROM is there).
"""

from __future__ import annotations

import struct
import zlib

from gs_drivers.sim.crazyflie import crtp
from gs_drivers.sim.crazyflie.services.base import Service
from gs_drivers.sim.crazyflie.state import UavState

MEM_CMD_GET_NUMBER = 1
MEM_CMD_GET_INFO = 2
CH_INFO, CH_READ, CH_WRITE = 0, 1, 2
EIO = 5
MAX_PAYLOAD = 30

MEM_TYPE_OW = 0x01
MEM_TYPE_TRAJ = 0x12
MEM_TYPE_TESTER = 0x15
MEM_TYPE_DECK_MEM = 0x19

DECK_MEM_SECTION = 0x10000000
DECK_MAX_COUNT = 4
DECK_MEM_VERSION = 3
DECK_MEM_INFO_SIZE = 0x20
OW_MAX_SIZE = 112


def _crc8(data: bytes) -> int:
    return zlib.crc32(data) & 0xFF


def ow_image(vid: int, pid: int, name: str, revision: str, pins: int = 0) -> bytes:
    """A deck's 1-wire memory: header (0xEB, pins, vid, pid, crc), elements (version, length, name 1,
    revision 2, crc), the rest erased (0xFF)."""
    header = struct.pack("<BIBB", 0xEB, pins, vid, pid)
    header += bytes((_crc8(header),))
    elems = b""
    for key, text in ((1, name), (2, revision)):
        raw = text.encode("ISO-8859-1")
        elems += bytes((key, len(raw))) + raw
    body = bytes((0x00, len(elems))) + elems
    body += bytes((_crc8(body),))
    return (header + body).ljust(OW_MAX_SIZE, b"\xff")


FLOW2_OW = ow_image(0xBC, 0x0F, "bcFlow2", "C")


class _Memory:
    type: int = 0
    size: int = 0
    serial: bytes = b""

    def read(self, addr: int, n: int) -> bytes | None:
        return None

    def write(self, addr: int, data: bytes) -> bool:
        return False


class _TrajectoryMemory(_Memory):
    type, size = MEM_TYPE_TRAJ, 4096

    def __init__(self, hl):
        self.hl = hl

    def read(self, addr, n):
        return self.hl.mem_read(addr, n)

    def write(self, addr, data):
        return self.hl.mem_write(addr, data)


class _TesterMemory(_Memory):
    type, size = MEM_TYPE_TESTER, 0x1000

    def read(self, addr, n):
        return bytes((addr + i) & 0xFF for i in range(n))

    def write(self, addr, data):
        return True


class _DeckMemory(_Memory):
    """The deck memory's info section for decks without a memory of their own (the Flow deck v2)."""

    type, size = MEM_TYPE_DECK_MEM, DECK_MEM_SECTION * (DECK_MAX_COUNT + 1)

    def read(self, addr, n):
        if addr // DECK_MEM_SECTION != 0:
            return None  # a deck's own memory: the Flow deck has none
        return bytes((DECK_MEM_VERSION,)) + bytes(n - 1) if addr == 0 and n else bytes(n)

    def write(self, addr, data):
        return addr // DECK_MEM_SECTION == 0  # the command section (nothing to command on a Flow deck)


class _OneWireMemory(_Memory):
    type, size = MEM_TYPE_OW, OW_MAX_SIZE

    def __init__(self, image: bytes, serial: bytes):
        self.data = bytearray(image)
        self.serial = serial

    def read(self, addr, n):
        return bytes(self.data[addr : addr + n]) if addr + n <= OW_MAX_SIZE else None

    def write(self, addr, data):
        if addr + len(data) > OW_MAX_SIZE:
            return False
        self.data[addr : addr + len(data)] = data
        return True


class MemoryService(Service):
    port = crtp.PORT_MEM

    def __init__(self, fw):
        super().__init__(fw)
        self._mems: dict[int, list[_Memory]] = {}

    def memories(self, i: int) -> list[_Memory]:
        if i not in self._mems:
            serial = bytes((0x2D, i & 0xFF, 0x00, 0x5A, 0xF1, 0x0B, 0x02, 0x00))  # a 1-wire ROM id
            self._mems[i] = [
                _TrajectoryMemory(self.fleet.hl_commander(i)),
                _TesterMemory(),
                _DeckMemory(),
                _OneWireMemory(FLOW2_OW, serial),
            ]
        return self._mems[i]

    def handle(self, u: UavState, ch: int, p: bytes, now: float) -> None:
        mems = self.memories(u.index)
        if ch == CH_INFO and p[:1] == bytes((MEM_CMD_GET_NUMBER,)):
            self.reply(u, crtp.PORT_MEM, CH_INFO, bytes((MEM_CMD_GET_NUMBER, len(mems))), now)
        elif ch == CH_INFO and len(p) >= 2 and p[0] == MEM_CMD_GET_INFO:
            if p[1] >= len(mems):
                return  # the firmware asserts; a real Crazyflie would reboot
            m = mems[p[1]]
            serial = m.serial[:12].ljust(8, b"\0")
            self.reply(
                u,
                crtp.PORT_MEM,
                CH_INFO,
                bytes((MEM_CMD_GET_INFO, p[1], m.type)) + struct.pack("<I", m.size) + serial,
                now,
            )
        elif ch == CH_READ and len(p) >= 6:
            mem_id, addr, n = struct.unpack_from("<BIB", p)
            data = mems[mem_id].read(addr, n) if mem_id < len(mems) and 6 + n <= MAX_PAYLOAD else None
            status = bytes((0 if data is not None else EIO,))
            self.reply(u, crtp.PORT_MEM, CH_READ, p[:5] + status + (data or b""), now)
        elif ch == CH_WRITE and len(p) >= 5:
            mem_id, addr = struct.unpack_from("<BI", p)
            ok = mem_id < len(mems) and mems[mem_id].write(addr, bytes(p[5:]))
            self.reply(u, crtp.PORT_MEM, CH_WRITE, p[:5] + bytes((0 if ok else EIO,)), now)
