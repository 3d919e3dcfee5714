"""The supervisor port (9), and the localization port (6) for its legacy emergency stop.

Supervisor channel 0 answers queries: command 0x0C -> `[0x8C, state bitfield u16]`, commands
1..11 -> `[0x80 | command, that bit]`. Channel 1 takes commands: arm -> `[0x81, 1, armed]`,
crash recovery -> `[0x82, ok, ok]`, emergency stop (locks the UAV), and the emergency-stop
watchdog, which arms `UavState.estop_deadline_s` (the firmware timers stop the UAV if it is not
renewed in time). Before protocol 12 cflib sent the two emergency stops on localization channel 1.
"""

from __future__ import annotations

import struct

import numpy as np

from gs_drivers.sim.crazyflie import crtp
from gs_drivers.sim.crazyflie.model import CrazyflieFleet, Source
from gs_drivers.sim.crazyflie.services.base import Service
from gs_drivers.sim.crazyflie.state import UavState

ESTOP_WATCHDOG_S = 1.0
_LAST_BIT_QUERY = 0x0B


def supervisor_bits(f: CrazyflieFleet, sim_cfg, idx: np.ndarray) -> np.ndarray:
    """The supervisor state bitfield of UAVs `idx` (also logged as supervisor.info)."""
    locked = f.locked[idx]
    bits = np.zeros(len(idx), int)
    bits |= (~locked).astype(int) << crtp.SB_CAN_BE_ARMED
    bits |= (~locked).astype(int) << crtp.SB_IS_ARMED  # auto-arming platform (CF 2.1)
    bits |= 1 << crtp.SB_AUTO_ARM
    powered = f.battery_v[idx] > sim_cfg.battery_empty_v
    bits |= (~locked & ~f.tumbled[idx] & ~f.motor_failed[idx] & powered).astype(int) << crtp.SB_CAN_FLY
    bits |= f.is_flying[idx].astype(int) << crtp.SB_IS_FLYING
    bits |= f.tumbled[idx].astype(int) << crtp.SB_IS_TUMBLED
    bits |= locked.astype(int) << crtp.SB_IS_LOCKED
    bits |= (f.tumbled[idx] & f.motor_failed[idx]).astype(int) << crtp.SB_IS_CRASHED
    bits |= (f.source[idx] == Source.HIGH_LEVEL).astype(int) << crtp.SB_HL_CONTROL_ACTIVE
    return bits


class SupervisorService(Service):
    port = crtp.PORT_SUPERVISOR

    def handle(self, u: UavState, ch: int, p: bytes, now: float) -> None:
        if not p:
            return
        if ch == 0:
            self._query(u, p[0], now)
        elif ch == 1:
            self.command(u, crtp.PORT_SUPERVISOR, p, now)

    def _query(self, u: UavState, q: int, now: float) -> None:
        bits = int(supervisor_bits(self.fleet, self.fw.sim_cfg, np.array([u.index]))[0])
        if q == crtp.SUP_GET_STATE_BITFIELD:
            self.reply(u, crtp.PORT_SUPERVISOR, 0, struct.pack("<BH", crtp.SUP_RESPONSE | q, bits), now)
        elif 1 <= q <= _LAST_BIT_QUERY:
            self.reply(u, crtp.PORT_SUPERVISOR, 0, bytes((crtp.SUP_RESPONSE | q, (bits >> (q - 1)) & 1)), now)

    def command(self, u: UavState, port: int, p: bytes, now: float) -> None:
        """A supervisor command (channel 1 of `port`): arm, crash recovery, emergency stop, its watchdog."""
        f, i = self.fleet, u.index
        cmd = p[0]
        if cmd == crtp.SUP_CMD_ARM:
            self.reply(u, port, 1, bytes((crtp.SUP_RESPONSE | cmd, 1, int(not f.locked[i]))), now)
        elif cmd == crtp.SUP_CMD_CRASH_RECOVERY:
            ok = int(not f.locked[i])
            self.reply(u, port, 1, bytes((crtp.SUP_RESPONSE | cmd, ok, ok)), now)
        elif cmd == crtp.SUP_CMD_EMERGENCY_STOP:
            f.emergency_stop(i, now)
            u.last_setpoint = "emergency_stop"
        elif cmd == crtp.SUP_CMD_EMERGENCY_STOP_WATCHDOG:
            u.estop_deadline_s = now + ESTOP_WATCHDOG_S


class LocalizationService(Service):
    """Port 6: only the protocol < 12 emergency stop and its watchdog (no positions are taken)."""

    port = crtp.PORT_LOCALIZATION

    def __init__(self, fw, supervisor: SupervisorService | None = None):
        super().__init__(fw)
        self.supervisor = supervisor if supervisor is not None else SupervisorService(fw)

    def handle(self, u: UavState, ch: int, p: bytes, now: float) -> None:
        if ch == 1 and p[:1] in (b"\x03", b"\x04"):  # protocol < 12 emergency stop (watchdog)
            self.supervisor.command(u, crtp.PORT_LOCALIZATION, p, now)
