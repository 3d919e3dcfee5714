"""The high-level commander port (8): takeoff, land, go-to, stop and the group mask.

Channel 0 `[command, group mask, ...]` (`crtp.decode_hl`; the old takeoff/land/go-to forms are
read as their v2 forms). A command whose group mask is 0 or shares a bit with the UAV's
hlCommander.groupmask is flown; set-group-mask sets that param. Every decoded command is answered
`[its first 3 bytes, error]` (error 22 for a go-to of no duration). Heights and goals are in the
estimator frame; a relative go-to counts from the UAV's current estimate.
"""

from __future__ import annotations

import numpy as np

from gs_drivers.sim.crazyflie import crtp
from gs_drivers.sim.crazyflie.services.base import Service
from gs_drivers.sim.crazyflie.state import UavState

EINVAL = 22


class HighLevelCommanderService(Service):
    port = crtp.PORT_HL

    def handle(self, u: UavState, ch: int, p: bytes, now: float) -> None:
        cmd = crtp.decode_hl(p)
        if cmd is None:
            return
        ret = 0
        if cmd.cmd == crtp.HL_SET_GROUP_MASK:
            u.set_param("hlCommander.groupmask", float(cmd.group_mask))
        elif cmd.group_mask == 0 or cmd.group_mask & int(u.param("hlCommander.groupmask")):
            u.last_setpoint = cmd
            ret = self._fly(u, cmd, now)
        self.reply(u, crtp.PORT_HL, 0, (p[:3].ljust(3, b"\0")) + bytes((ret,)), now)

    def _fly(self, u: UavState, cmd: crtp.HlCommand, now: float) -> int:
        f, fw, i = self.fleet, self.fw, u.index
        if cmd.cmd == crtp.HL_TAKEOFF_2:
            f.hl_takeoff(i, now, fw.true_from_est(i, (0, 0, cmd.height_m))[2], cmd.duration_s)
        elif cmd.cmd == crtp.HL_LAND_2:
            f.hl_land(i, now, fw.true_from_est(i, (0, 0, cmd.height_m))[2], cmd.duration_s)
        elif cmd.cmd == crtp.HL_GO_TO_2:
            if not cmd.duration_s > 0:
                return EINVAL  # the firmware's planner would divide by zero
            goal_est = np.asarray(cmd.pos_m, float)
            if cmd.relative:
                goal_est = goal_est + fw.est_from_true(i, f.pos[i])
            f.hl_go_to(i, now, fw.true_from_est(i, goal_est), cmd.duration_s)
        elif cmd.cmd == crtp.HL_STOP:
            f.hl_stop(i, now)
        return 0
