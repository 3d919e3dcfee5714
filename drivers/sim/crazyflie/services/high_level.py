"""The high-level commander port (8): every packet goes to the UAV's re-implemented high-level commander.

`firmware.hl_commander` runs the command as crtp_commander_high_level.c does and the firmware's
4-byte reply goes back: the packet's first three bytes and the errno (0 done or not for this group,
1 refused by the planner, 8 ENOEXEC, 16 EBUSY while the supervisor forbids flying). The commander
flies in the model's true frame; packets carry the estimator frame, so absolute heights and goals are
moved by the estimator's offset here (true = est + origin - drift), as is an absolute trajectory.
hlCommander.groupmask/vtoff/vland are the UAV's parameters (set group mask writes groupmask).
"""

from __future__ import annotations

import numpy as np

from gs_drivers.sim.crazyflie import crtp
from gs_drivers.sim.crazyflie.firmware.hl_commander import _DATA, Cmd
from gs_drivers.sim.crazyflie.services.base import Service
from gs_drivers.sim.crazyflie.state import UavState

# Where the absolute position fields sit: command -> (index of the "relative" flag or None, indices of x/y/z
# or of the height), in the unpacked data tuple.
_HEIGHT = {Cmd.TAKEOFF: (None, 1), Cmd.LAND: (None, 1), Cmd.TAKEOFF_2: (None, 1), Cmd.LAND_2: (None, 1)}
_HEIGHT |= {Cmd.TAKEOFF_WITH_VELOCITY: (2, 1), Cmd.LAND_WITH_VELOCITY: (2, 1)}
_GOAL = {Cmd.GO_TO: (1, 2), Cmd.GO_TO_2: (1, 3)}
_TRAJ_RELATIVE = {Cmd.START_TRAJECTORY: 1, Cmd.START_TRAJECTORY_2: 1}


def to_true_frame(p: bytes, offset_m: np.ndarray) -> bytes:
    """The packet with its absolute height or goal moved from the estimator frame by offset_m (true - est)."""
    if not p or p[0] not in _HEIGHT and p[0] not in _GOAL:
        return p
    cmd = Cmd(p[0])
    fmt = _DATA[cmd]
    body = bytes(p[1 : 1 + fmt.size]).ljust(fmt.size, b"\0")
    args = list(fmt.unpack(body))
    if cmd in _HEIGHT:
        rel, k = _HEIGHT[cmd]
        if rel is None or not args[rel]:
            args[k] += float(offset_m[2])
    else:
        rel, k = _GOAL[cmd]
        if not args[rel]:
            for j in range(3):
                args[k + j] += float(offset_m[j])
    return bytes((p[0],)) + fmt.pack(*args) + bytes(p[1 + fmt.size :])


class HighLevelCommanderService(Service):
    port = crtp.PORT_HL

    def handle(self, u: UavState, ch: int, p: bytes, now: float) -> None:
        if not p:
            return
        f, i = self.fleet, u.index
        hl = f.hl_commander(i)
        hl.group_mask = int(u.param("hlCommander.groupmask"))
        hl.vtoff_m_s = float(u.param("hlCommander.vtoff"))
        hl.vland_m_s = float(u.param("hlCommander.vland"))
        offset = self.fw.true_from_est(i, (0.0, 0.0, 0.0))
        cmd = crtp.decode_hl(p)
        if cmd is not None and (cmd.group_mask == 0 or cmd.group_mask & hl.group_mask):
            u.last_setpoint = cmd
        before = hl.planner.trajectory
        reply = f.hl_packet(i, now, to_true_frame(p, offset))
        traj = hl.planner.trajectory
        if p[0] in _TRAJ_RELATIVE and len(p) > 2 and not p[1 + _TRAJ_RELATIVE[p[0]]] and traj is not before:
            traj.shift = traj.shift + offset.astype(np.float32)  # an absolute trajectory, in the true frame
        if hl.group_mask != int(u.param("hlCommander.groupmask")):
            u.set_param("hlCommander.groupmask", float(hl.group_mask))
        self.reply(u, crtp.PORT_HL, ch, reply, now)
