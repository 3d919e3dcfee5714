"""The memory port (4): the simulated Crazyflie has no memories (no EEPROM, decks' or trajectory).

cflib asks for the number of memories at connect (channel 0, command 1) and reads nothing more when
the answer is 0. The place for trajectory or deck memories, should the simulator ever need them.
"""

from __future__ import annotations

from gs_drivers.sim.crazyflie import crtp
from gs_drivers.sim.crazyflie.services.base import Service
from gs_drivers.sim.crazyflie.state import UavState

MEM_CMD_GET_NUMBER = 1


class MemoryService(Service):
    port = crtp.PORT_MEM

    def handle(self, u: UavState, ch: int, p: bytes, now: float) -> None:
        if ch == 0 and p[:1] == bytes((MEM_CMD_GET_NUMBER,)):
            self.reply(u, crtp.PORT_MEM, 0, bytes((MEM_CMD_GET_NUMBER, 0)), now)  # no memories
