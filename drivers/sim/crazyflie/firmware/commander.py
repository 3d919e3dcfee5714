"""The Crazyflie commander: setpoint priorities, relax (notify-setpoint-stop), the setpoint's age.

Re-implemented from the firmware's commander.c, crtp_commander.c and the stabilizer loop (2026.08;
unchanged since 2025.12). Vectorised over N UAVs.

- One setpoint slot and one priority per UAV. `set_setpoint(i, t, priority)` is
  commanderSetSetpoint: accepted if `priority >= current`, which stamps the setpoint with t and
  takes the priority. CRTP setpoints (ports 3 and 7, priority 2) therefore override the high-level
  commander (1) at once, and accepting one above HIGHLEVEL stops the high-level planner (it
  forgets its plan: `crtpCommanderHighLevelStop`). External receivers (extrx, 3) are not simulated.
- `relax(i)` is commanderRelaxPriority (the notify-setpoint-stop meta command): the priority drops
  to LOWEST (= HIGHLEVEL), so the planner's next 100 Hz setpoint is taken. It does not restamp the
  setpoint: what happens next is the planner's (a stopped planner outputs the null setpoint:
  motors off).
- An unknown generic setpoint type still writes a zeroed setpoint (the null setpoint, motors off)
  with CRTP priority; so does the stop setpoint (type 0).
- There is no watchdog in the commander itself: the supervisor reads the setpoint's age
  (`age_s`) and levels the UAV out after 500 ms, locks it after 2 s, but only while flying. The
  high-level commander restamps the setpoint every tick while its planner is enabled (flying a plan
  or stopped, i.e. outputting the null setpoint) and its priority is not overridden; a disabled
  planner (at boot, before any high-level command or CRTP setpoint) writes nothing.
"""

from __future__ import annotations

import numpy as np

PRIORITY_DISABLE = 0
PRIORITY_LOWEST = 1
PRIORITY_HIGHLEVEL = 1
PRIORITY_CRTP = 2
PRIORITY_EXTRX = 3
NOTIFY_SETPOINT_STOP_SIZE = 5  # meta type byte + uint32 remainValidMillisecs (asserted)


class Commander:
    """The commanders of N UAVs: priority (N,) int and setpoint stamp time (N,) [s]."""

    def __init__(self, n: int, t0_s: float = 0.0):
        self.n = n
        self.priority = np.full(n, PRIORITY_DISABLE, int)
        self.stamp_t = np.full(n, float(t0_s) - 1e9)  # the boot null setpoint: timestamp 0 (very old)

    def reboot(self, idx, t_s: float) -> None:
        self.priority[idx] = PRIORITY_DISABLE
        self.stamp_t[idx] = t_s - 1e9

    def set_setpoint(self, i: int, t_s: float, priority: int) -> bool:
        """commanderSetSetpoint for UAV i: True if the setpoint was taken."""
        if priority < self.priority[i]:
            return False
        self.stamp_t[i] = t_s
        self.priority[i] = priority
        return True

    def set_setpoint_batch(self, idx: np.ndarray, t_s: float, priority: int) -> np.ndarray:
        ok = priority >= self.priority[idx]
        taken = idx[ok]
        self.stamp_t[taken] = t_s
        self.priority[taken] = priority
        return ok

    def relax(self, i: int) -> None:
        self.priority[i] = PRIORITY_LOWEST

    def hl_tick(self, t_s: float, planner_enabled: np.ndarray) -> np.ndarray:
        """The high-level commander's 100 Hz setpoint: stamps the UAVs whose planner is enabled and whose
        priority lets it through; returns that mask."""
        writes = np.asarray(planner_enabled, bool) & (self.priority <= PRIORITY_HIGHLEVEL)
        if np.count_nonzero(writes):  # none while a streamed setpoint holds every UAV (the usual tick)
            self.stamp_t[writes] = t_s
            self.priority[writes] = PRIORITY_HIGHLEVEL
        return writes

    def age_s(self, t_s: float) -> np.ndarray:
        return t_s - self.stamp_t
