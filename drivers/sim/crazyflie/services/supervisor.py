"""The supervisor port (9), and the localization port (6) for its legacy emergency stop.

From protocol 12 (firmware 2026.04) the supervisor port's channel 0 answers queries: command 0x0C
-> `[0x8C, state bitfield u16]`, commands 1..11 -> `[0x80 | command, that bit]`; channel 1 takes
commands: arm `[1, do_arm]` -> `[0x81, success, is_armed]`, crash recovery -> `[0x82, success,
not crashed]`, emergency stop (latched: ExceptFreeFall, then Locked), and the emergency-stop
watchdog notification (from then on not renewed within 1 s: emergency stop). Firmware before
2026.04 has no supervisor port and ignores it. The localization port's channel 1 types 3 and 4
(what cflib sends below protocol 12) are the same emergency stop and watchdog in every release.
The bitfield is the firmware supervisor's (`firmware.supervisor`), refreshed at 25 Hz.
"""

from __future__ import annotations

import struct

import numpy as np

from gs_drivers.sim.crazyflie import crtp
from gs_drivers.sim.crazyflie.model import CrazyflieFleet
from gs_drivers.sim.crazyflie.services.base import Service
from gs_drivers.sim.crazyflie.state import UavState

_LAST_BIT_QUERY = 0x0B
_LOC_EMERGENCY_STOP, _LOC_EMERGENCY_STOP_WATCHDOG = 3, 4


def supervisor_bits(f: CrazyflieFleet, sim_cfg, idx: np.ndarray) -> np.ndarray:
    """The supervisor.info bitfield of UAVs `idx` (as logged and as the supervisor port answers)."""
    return f.supervisor.info[idx]


class SupervisorService(Service):
    port = crtp.PORT_SUPERVISOR

    def handle(self, u: UavState, ch: int, p: bytes, now: float) -> None:
        if not p or not self.fleet.firmware.has_supervisor_port:
            return
        if ch == 0:
            self._query(u, p[0], now)
        elif ch == 1:
            self.command(u, p, now)

    def _query(self, u: UavState, q: int, now: float) -> None:
        bits = int(self.fleet.supervisor.info[u.index])
        if q == crtp.SUP_GET_STATE_BITFIELD:
            self.reply(u, crtp.PORT_SUPERVISOR, 0, struct.pack("<BH", crtp.SUP_RESPONSE | q, bits), now)
        elif 1 <= q <= _LAST_BIT_QUERY:
            self.reply(u, crtp.PORT_SUPERVISOR, 0, bytes((crtp.SUP_RESPONSE | q, (bits >> (q - 1)) & 1)), now)

    def command(self, u: UavState, p: bytes, now: float) -> None:
        """A supervisor command (channel 1): arm, crash recovery, emergency stop, its watchdog."""
        f, i = self.fleet, u.index
        sup = f.supervisor
        cmd = p[0]
        if cmd == crtp.SUP_CMD_ARM:
            ok = sup.request_arming(i, bool(p[1]) if len(p) > 1 else False)
            self.reply(u, crtp.PORT_SUPERVISOR, 1, bytes((crtp.SUP_RESPONSE | cmd, int(ok), int(sup.armed[i]))), now)
        elif cmd == crtp.SUP_CMD_CRASH_RECOVERY:
            ok = sup.request_crash_recovery(i)
            self.reply(
                u, crtp.PORT_SUPERVISOR, 1, bytes((crtp.SUP_RESPONSE | cmd, int(ok), int(not sup.crashed[i]))), now
            )
        elif cmd == crtp.SUP_CMD_EMERGENCY_STOP:
            emergency_stop(f, u, now)
        elif cmd == crtp.SUP_CMD_EMERGENCY_STOP_WATCHDOG:
            f.estop_watchdog(i, now)


def emergency_stop(f: CrazyflieFleet, u: UavState, now: float) -> None:
    f.emergency_stop(u.index, now)
    u.last_setpoint = "emergency_stop"


class LocalizationService(Service):
    """Port 6: only the emergency stop and its watchdog (generic channel 1, types 3 and 4)."""

    port = crtp.PORT_LOCALIZATION

    def handle(self, u: UavState, ch: int, p: bytes, now: float) -> None:
        if ch != 1 or not p:
            return
        if p[0] == _LOC_EMERGENCY_STOP:
            emergency_stop(self.fleet, u, now)
        elif p[0] == _LOC_EMERGENCY_STOP_WATCHDOG:
            self.fleet.estop_watchdog(u.index, now)
