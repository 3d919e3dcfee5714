"""The link-control port (15) and the platform port (13): what cflib asks before anything else.

Link control: echo (channel 0) returns the payload, the link source request (channel 1) returns
the Crazyflie's magic string padded to a full payload, and an empty null packet (channel 3, the
scan probe) gets an empty answer. Platform: channel 1 command 0 answers the protocol version
(`[0, int32 version]`); channel 0 command 1 is the legacy arming request (`[1, 1, armed]`).
"""

from __future__ import annotations

import struct

from gs_drivers.sim.crazyflie import crtp
from gs_drivers.sim.crazyflie.services.base import Service
from gs_drivers.sim.crazyflie.state import UavState

LINK_SOURCE_REPLY = crtp.LINK_SOURCE_MAGIC.ljust(crtp.MAX_PAYLOAD, b"\0")


class LinkService(Service):
    port = crtp.PORT_LINK

    def handle(self, u: UavState, ch: int, p: bytes, now: float) -> None:
        if ch == crtp.CH_LINK_ECHO:
            self.reply(u, crtp.PORT_LINK, ch, p, now)
        elif ch == crtp.CH_LINK_SOURCE:
            self.reply(u, crtp.PORT_LINK, ch, LINK_SOURCE_REPLY, now)
        elif ch == crtp.CH_LINK_NULL and not p:
            self.reply(u, crtp.PORT_LINK, ch, b"", now)  # scan probe: any reply means "present"


class PlatformService(Service):
    port = crtp.PORT_PLATFORM

    def handle(self, u: UavState, ch: int, p: bytes, now: float) -> None:
        if ch == 1 and p[:1] == b"\x00":
            self.reply(u, crtp.PORT_PLATFORM, 1, struct.pack("<Bi", 0, crtp.PROTOCOL_VERSION), now)
        elif ch == 0 and p[:1] == b"\x01" and len(p) >= 2:  # legacy arming request
            self.reply(u, crtp.PORT_PLATFORM, 0, bytes((1, 1, int(not self.fleet.locked[u.index]))), now)
