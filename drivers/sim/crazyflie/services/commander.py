"""The commander ports: generic setpoints (7) and the legacy roll/pitch/yawrate/thrust setpoint (3).

Port 7 channel 0 carries a setpoint type byte and its body (`crtp.decode_generic_setpoint`):
position, full state (mm, mm/s, mm/s^2, compressed quaternion), world velocity, hover (body
velocity, yaw rate, height), stop; channel 1 meta commands, of which notify-setpoint-stop.
Port 3 channel 0 is `[roll f32, pitch f32, yawrate f32, thrust u16]`; only thrust 0 is simulated
(cflib's close_link sends it): the motors stop, and roll/pitch still reach ctrltarget.roll/pitch.
Setpoints are in the estimator frame and flown in the model's true frame (`Firmware.true_from_est`).

Sizes as the firmware checks them (crtp_commander_generic.c, crtp_commander.c): an empty generic
setpoint, a fixed-size type (velocity, z-distance, alt-hold, hover, full state, manual, their legacy
forms) of any other size, and a notify-setpoint-stop without its 4-byte argument fail an ASSERT: the
Crazyflie stops its motors and reboots (`FirmwareAssert`). A position setpoint is not checked: a
short one reads zeros for the missing bytes here. An unknown type is decoded as the zeroed (null)
setpoint with CRTP priority: motors off, as a stop setpoint.
"""

from __future__ import annotations

import logging
import math
import struct

from gs_drivers.sim.crazyflie import crtp
from gs_drivers.sim.crazyflie.firmware.commander import NOTIFY_SETPOINT_STOP_SIZE
from gs_drivers.sim.crazyflie.services.base import FirmwareAssert, Service
from gs_drivers.sim.crazyflie.state import UavState

log = logging.getLogger(__name__)

_RPYT = struct.Struct("<fffH")
# Generic setpoint types whose decoder ASSERTs its body size (type byte excluded).
_ASSERTED_SIZE = {1: 16, 2: 16, 4: 16, 5: 16, 6: 28, 8: 16, 9: 16, 10: 16, 11: 15}
_POSITION_SIZE = 16


class GenericCommanderService(Service):
    port = crtp.PORT_GENERIC

    def handle(self, u: UavState, ch: int, p: bytes, now: float) -> None:
        f, i = self.fleet, u.index
        if ch == 1:
            if p[:1] == bytes((crtp.META_NOTIFY_SETPOINT_STOP,)):
                if len(p) != NOTIFY_SETPOINT_STOP_SIZE:
                    raise FirmwareAssert(f"notify-setpoint-stop of {len(p)} bytes")
                f.notify_setpoint_stop(i, now)
                u.last_setpoint = "notify_setpoint_stop"
            return
        if ch != 0:
            return
        if not p:
            raise FirmwareAssert("empty generic setpoint")
        size = _ASSERTED_SIZE.get(p[0])
        if size is not None and len(p) - 1 != size:
            raise FirmwareAssert(f"generic setpoint type {p[0]} of {len(p) - 1} bytes (expects {size})")
        if p[0] == crtp.SP_POSITION and len(p) - 1 < _POSITION_SIZE:
            p = p.ljust(1 + _POSITION_SIZE, b"\0")
        sp = crtp.decode_generic_setpoint(p)
        if sp is None:
            if p[0] > crtp.SP_MANUAL:  # no decoder: the zeroed setpoint, motors off
                sp = crtp.StopSetpoint()
            else:
                log.debug("mock %s: setpoint type %s not simulated", u.name, p[:1].hex())
                return
        u.setpoints += 1
        u.last_setpoint = sp
        u.ctrl_rp_deg = (0.0, 0.0)  # position/velocity control: no attitude setpoint
        if isinstance(sp, crtp.PositionSetpoint):
            f.set_position(i, now, self.fw.true_from_est(i, sp.pos_m), sp.yaw_deg)
        elif isinstance(sp, crtp.FullStateSetpoint):
            yaw_deg = crtp.yaw_deg_from_quat(sp.quat_xyzw)  # the firmware flies the quaternion's yaw
            f.set_full_state(i, now, self.fw.true_from_est(i, sp.pos_m), sp.vel_m_s, sp.acc_m_s2, yaw_deg)
        elif isinstance(sp, crtp.VelocityWorldSetpoint):
            f.set_velocity_world(i, now, sp.vel_m_s)
        elif isinstance(sp, crtp.HoverSetpoint):
            self._hover(u, sp, now)
        elif isinstance(sp, crtp.StopSetpoint):
            f.stop_setpoint(i, now)

    def _hover(self, u: UavState, sp: crtp.HoverSetpoint, now: float) -> None:
        f, i = self.fleet, u.index
        yaw = math.radians(f.yaw_deg[i])
        vx, vy = sp.vel_body_m_s
        z_true = self.fw.true_from_est(i, (0.0, 0.0, sp.z_m))[2]
        vz = self.fw.sim_cfg.pos_gain_z_1_s * (z_true - f.pos[i, 2])
        f.set_velocity_world(
            i, now, (vx * math.cos(yaw) - vy * math.sin(yaw), vx * math.sin(yaw) + vy * math.cos(yaw), vz)
        )


class LegacyCommanderService(Service):
    port = crtp.PORT_COMMANDER

    def handle(self, u: UavState, ch: int, p: bytes, now: float) -> None:
        if len(p) < _RPYT.size:
            return
        roll, pitch, _, thrust = _RPYT.unpack_from(p)
        if thrust == 0:  # e.g. cflib's close_link: a zero-thrust setpoint stops the motors
            self.fleet.stop_setpoint(u.index, now)
            u.last_setpoint = "rpyt_zero_thrust"
            u.setpoints += 1
            # The firmware still hands roll/pitch to the controller (ctrltarget.roll/pitch);
            # thrust 0 makes the PID output nothing. cflib sends pitch negated.
            u.ctrl_rp_deg = (roll, pitch)
