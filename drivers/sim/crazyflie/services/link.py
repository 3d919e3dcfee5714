"""The link-control port (15) and the platform port (13): what cflib asks before anything else.

Link control: echo (channel 0) returns the payload, the link source request (channel 1) returns
the Crazyflie's magic string padded to a full payload, and an empty null packet (channel 3, the
scan probe) gets an empty answer. Platform: channel 1 command 0 answers the protocol version of
the emulated release (`sim.firmware`: `[0, int32 version]`); channel 0 command 1 is the platform
arming request (cflib's path below protocol 12) and command 2 crash recovery. The firmware answers
with the request packet rewritten: `[cmd, success, is_armed]` (2026.04 on; a request without the
do-arm byte is refused), `[cmd, success]` before (its 2-byte size cut the is-armed byte off).
"""

from __future__ import annotations

import struct

from gs_drivers.sim.crazyflie import crtp
from gs_drivers.sim.crazyflie.services.base import Service
from gs_drivers.sim.crazyflie.state import UavState

LINK_SOURCE_REPLY = crtp.LINK_SOURCE_MAGIC.ljust(crtp.MAX_PAYLOAD, b"\0")
_PLATFORM_ARM, _PLATFORM_RECOVER = 1, 2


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
        rel = self.fleet.firmware
        if ch == 1 and p[:1] == b"\x00":
            self.reply(u, crtp.PORT_PLATFORM, 1, struct.pack("<Bi", 0, rel.protocol), now)
        elif ch == 0 and p[:1] in (bytes((_PLATFORM_ARM,)), bytes((_PLATFORM_RECOVER,))):
            self._command(u, p, now)

    def _command(self, u: UavState, p: bytes, now: float) -> None:
        sup, i = self.fleet.supervisor, u.index
        new_reply = self.fleet.firmware.arming_reply_has_is_armed
        if p[0] == _PLATFORM_ARM:
            if new_reply and len(p) < 2:
                ok = False
            else:
                ok = sup.request_arming(i, bool(p[1]) if len(p) > 1 else False)
            state = int(sup.armed[i])
        else:
            ok = sup.request_crash_recovery(i)
            state = int(not sup.crashed[i])
        reply = bytes((p[0], int(ok), state)) if new_reply else bytes((p[0], int(ok)))
        self.reply(u, crtp.PORT_PLATFORM, 0, reply, now)
