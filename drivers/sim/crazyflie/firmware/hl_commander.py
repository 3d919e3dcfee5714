"""The high-level commander of one Crazyflie: CRTP port 8 commands in, a 100 Hz setpoint out.

Re-implemented from the firmware's crtp_commander_high_level.c (identical in 2025.12 and the golden
commit 2a18fc2). What it does, as the firmware:
- `handle(payload, t)` runs one port-8 packet and returns the errno the firmware puts in its reply;
  the firmware answers *every* packet (also unknown commands, ENOEXEC) with 4 bytes: the packet's
  first three bytes and the errno (`reply`, `handle_packet`). Planner refusals come back as 1 (takeoff when not
  IDLE, land while LANDING). EBUSY (16) for every flying command while the supervisor blocks the
  commander (`block`, the stabilizer calls it every tick with "not allowed to fly"); stop, set
  group mask and define trajectory are never blocked. Commands whose group mask is neither 0 nor
  shares a bit with `group_mask` are ignored (0). The command data is read from a packet buffer
  the firmware reuses, so a short packet reads the previous packet's bytes (kept here too).
- the old takeoff/land forms (1, 2) fly to yaw 0; takeoff/land "with velocity" (9, 10) take the time
  from the distance and the velocity, `vtoff_m_s`/`vland_m_s` (hlCommander.vtoff/vland, 0.5) when
  the velocity is not positive; go-to on a stopped or disabled planner starts from the last known
  setpoint (the state) with zero acceleration; start/define trajectory read poly4d pieces from the
  4 KiB trajectory memory (31 definitions).
- `setpoint(t, pos, vel, yaw_deg)` is crtpCommanderHighLevelGetSetpoint: on a stopped planner the
  null setpoint (motors off) and the state copied as the last setpoint; on a disabled one nothing;
  else the planner's sample (modeAbs x/y/z/yaw, yaw and rates in degrees). On the first tick a
  landing's time is up the planner turns IDLE, so that tick already gives the null setpoint (the
  planner's final sample is dropped): the motors stop whatever the height.
- `tell_state` is what notify-setpoint-stop does (commanderRelaxPriority) before the priority drops.
Times are the firmware's uptime in seconds, float32 as `usecTimestamp() / 1e6`.
"""

from __future__ import annotations

import enum
import logging
import math
import struct

import numpy as np

from gs_drivers.sim.crazyflie.firmware import layout as L
from gs_drivers.sim.crazyflie.firmware.planner import PP_SIZE, F, Planner, PlanState, Trajectory, TrajEval

log = logging.getLogger(__name__)

ENOEXEC, EBUSY = 8, 16
ALL_GROUPS = 0
TRAJECTORY_MEMORY_SIZE = 4096  # 31 poly4d pieces
NUM_TRAJECTORY_DEFINITIONS = 31
POLY4D_SIZE = (4 * PP_SIZE + 1) * 4  # struct poly4d: float p[4][8], float duration
TRAJ_LOCATION_MEM = 1
TRAJ_TYPE_POLY4D, TRAJ_TYPE_POLY4D_COMPRESSED = 0, 1
RAD2DEG = F(F(180.0) / F(math.pi))
DEG2RAD = F(F(math.pi) / F(180.0))


class Cmd(enum.IntEnum):
    SET_GROUP_MASK = 0
    TAKEOFF = 1
    LAND = 2
    STOP = 3
    GO_TO = 4
    START_TRAJECTORY = 5
    DEFINE_TRAJECTORY = 6
    TAKEOFF_2 = 7
    LAND_2 = 8
    TAKEOFF_WITH_VELOCITY = 9
    LAND_WITH_VELOCITY = 10
    SPIRAL = 11
    GO_TO_2 = 12
    START_TRAJECTORY_2 = 13


# Packed little-endian command data after the command byte (the firmware's data_* structs).
_DATA = {
    Cmd.SET_GROUP_MASK: struct.Struct("<B"),
    Cmd.TAKEOFF: struct.Struct("<Bff"),  # group, height, duration
    Cmd.LAND: struct.Struct("<Bff"),
    Cmd.STOP: struct.Struct("<B"),
    Cmd.GO_TO: struct.Struct("<BBfffff"),  # group, relative, x, y, z, yaw, duration
    Cmd.START_TRAJECTORY: struct.Struct("<BBBBf"),  # group, relative, reversed, id, timescale
    Cmd.DEFINE_TRAJECTORY: struct.Struct("<BBBIB"),  # id, location, type, offset, n_pieces
    Cmd.TAKEOFF_2: struct.Struct("<Bff?f"),  # group, height, yaw, use current yaw, duration
    Cmd.LAND_2: struct.Struct("<Bff?f"),
    Cmd.TAKEOFF_WITH_VELOCITY: struct.Struct("<Bf?f?f"),  # group, height, relative, yaw, use current, velocity
    Cmd.LAND_WITH_VELOCITY: struct.Struct("<Bf?f?f"),
    Cmd.SPIRAL: struct.Struct("<BBBfffff"),  # group, sideways, clockwise, phi, r0, rf, dz, duration
    Cmd.GO_TO_2: struct.Struct("<BBBfffff"),  # group, relative, linear, x, y, z, yaw, duration
    Cmd.START_TRAJECTORY_2: struct.Struct("<BBBBBf"),  # group, rel. position, rel. yaw, reversed, id, timescale
}


class HlOutput(enum.IntEnum):
    NONE = 0  # no setpoint this tick (not the HL tick, disabled, or not allowed to fly)
    NULL = 1  # the null setpoint: every mode disabled, thrust 0 (motors off)
    FLY = 2  # the planner's sample


class HlCommander:
    """One Crazyflie's high-level commander and its trajectory memory."""

    def __init__(self, group_mask: int = 0, vtoff_m_s: float = 0.5, vland_m_s: float = 0.5, compiled: bool = True):
        self.planner = Planner(compiled)  # compiled: its kernels by numba, else their numpy twins
        self.group_mask = int(group_mask)
        self.vtoff_m_s = float(vtoff_m_s)
        self.vland_m_s = float(vland_m_s)
        self.blocked = False
        self.pos = np.zeros(3, np.float32)  # last known setpoint (or state) [m]
        self.vel = np.zeros(3, np.float32)
        self.yaw_rad = F(0.0)
        self.memory = bytearray(TRAJECTORY_MEMORY_SIZE)
        self.definitions: dict[int, tuple[int, int, int, int]] = {}  # id -> (location, type, offset, n_pieces)
        self._buf = bytearray(31)  # the firmware's reused CRTP packet buffer

    # --- state ---------------------------------------------------------------------------------

    @property
    def state(self) -> PlanState:
        return self.planner.state

    @property
    def is_stopped(self) -> bool:
        return self.planner.is_stopped

    def is_finished(self, t_s: float) -> bool:
        return self.planner.is_finished(F(t_s))

    def peek(self, t_s: float) -> TrajEval | None:
        """The plan's sample at t_s without the side effects of a tick (None when the planner has no plan)."""
        if self.planner.state not in (PlanState.FLYING, PlanState.LANDING) or self.planner.trajectory is None:
            return None
        return self.planner._eval(F(t_s))

    def tell_state(self, pos_m, vel_m_s, yaw_deg: float) -> None:
        """crtpCommanderHighLevelTellState: the state becomes the last known setpoint."""
        self.pos = np.asarray(pos_m, np.float32).reshape(3).copy()
        self.vel = np.asarray(vel_m_s, np.float32).reshape(3).copy()
        self.yaw_rad = F(DEG2RAD * F(yaw_deg))

    def block(self, do_block: bool) -> None:
        """crtpCommanderBlock: the supervisor forbids flying; a flying plan is stopped once."""
        if do_block and not self.blocked and not self.planner.is_disabled and not self.planner.is_stopped:
            self.planner.stop()
        self.blocked = bool(do_block)

    def disable(self) -> None:
        self.planner.disable()

    # --- the 100 Hz setpoint ----------------------------------------------------------------------

    def setpoint(self, t_s: float, pos_m, vel_m_s, yaw_deg: float) -> tuple[HlOutput, TrajEval | None]:
        """crtpCommanderHighLevelGetSetpoint at uptime t_s with the state estimate (call it at 100 Hz and only
        while the supervisor allows flying, as the stabilizer does)."""
        ev = self.planner.current_goal(F(t_s))
        if self.planner.is_disabled or self.planner.is_stopped:
            self.tell_state(pos_m, vel_m_s, yaw_deg)
            return (HlOutput.NULL, None) if self.planner.is_stopped else (HlOutput.NONE, None)
        if ev.valid:
            self.pos, self.vel, self.yaw_rad = ev.pos.copy(), ev.vel.copy(), F(ev.yaw)
            return HlOutput.FLY, ev
        self.planner.disable()  # an invalid sample while flying: the firmware's "programming error" path
        return HlOutput.NONE, None

    @staticmethod
    def write_setpoint_row(kind: HlOutput, ev: TrajEval | None, row: np.ndarray) -> None:
        """The setpoint_t the commander gets, as a `layout` row (NULL: all zero, modes disabled)."""
        row[:] = 0.0
        if kind != HlOutput.FLY or ev is None:
            return
        for col in (L.SP_MODE_X, L.SP_MODE_Y, L.SP_MODE_Z, L.SP_MODE_YAW):
            row[col] = L.MODE_ABS
        row[L.SP_POS : L.SP_POS + 3] = ev.pos
        row[L.SP_VEL : L.SP_VEL + 3] = ev.vel
        row[L.SP_ACC : L.SP_ACC + 3] = ev.acc
        row[L.SP_JERK : L.SP_JERK + 3] = ev.jerk
        row[L.SP_ATT + 2] = RAD2DEG * F(ev.yaw)
        row[L.SP_ATT_RATE : L.SP_ATT_RATE + 3] = RAD2DEG * ev.omega

    # --- commands -------------------------------------------------------------------------------

    @staticmethod
    def takeoff_packet(height_m: float, duration_s: float, yaw_rad: float | None = None, group: int = 0) -> bytes:
        """COMMAND_TAKEOFF_2 as cflib sends it (yaw None: keep the current yaw)."""
        return bytes((Cmd.TAKEOFF_2,)) + _DATA[Cmd.TAKEOFF_2].pack(
            group, height_m, yaw_rad or 0.0, yaw_rad is None, duration_s
        )

    @staticmethod
    def land_packet(height_m: float, duration_s: float, yaw_rad: float | None = None, group: int = 0) -> bytes:
        return bytes((Cmd.LAND_2,)) + _DATA[Cmd.LAND_2].pack(
            group, height_m, yaw_rad or 0.0, yaw_rad is None, duration_s
        )

    @staticmethod
    def go_to_packet(pos_m, yaw_rad: float, duration_s: float, relative=False, linear=False, group: int = 0) -> bytes:
        x, y, z = (float(v) for v in pos_m)
        return bytes((Cmd.GO_TO_2,)) + _DATA[Cmd.GO_TO_2].pack(group, relative, linear, x, y, z, yaw_rad, duration_s)

    @staticmethod
    def stop_packet(group: int = 0) -> bytes:
        return bytes((Cmd.STOP, group))

    def reply(self, errno: int) -> bytes:
        """The firmware's answer to the last port-8 packet: the first three bytes of its (reused) packet
        buffer, then the errno; 4 bytes."""
        return bytes(self._buf[:3]) + bytes((errno & 0xFF,))

    def handle_packet(self, payload: bytes, t_s: float) -> bytes:
        """`handle`, then the reply the firmware sends."""
        return self.reply(self.handle(payload, t_s))

    def _in_group(self, g: int) -> bool:
        return g == ALL_GROUPS or (g & self.group_mask) != 0

    def handle(self, payload: bytes, t_s: float) -> int:
        """Run one port-8 packet at uptime t_s; the errno for the reply (0 = done or not for this group)."""
        n = min(len(payload), len(self._buf))
        self._buf[:n] = payload[:n]
        try:
            cmd = Cmd(self._buf[0])
        except ValueError:
            return ENOEXEC
        args = _DATA[cmd].unpack_from(self._buf, 1)
        return getattr(self, "_" + cmd.name.lower())(F(t_s), *args)

    def _set_group_mask(self, t, g) -> int:
        self.group_mask = g
        return 0

    def _flying(self, g) -> int | None:
        """EBUSY when blocked, 0 when not for this UAV, None to go on."""
        if self.blocked:
            return EBUSY
        return None if self._in_group(g) else 0

    def _vertical(self, t, g, height, hover_yaw, duration, land: bool) -> int:
        ret = self._flying(g)
        if ret is not None:
            return ret
        f = self.planner.land if land else self.planner.takeoff
        return f(self.pos, self.yaw_rad, height, hover_yaw, duration, t)

    def _takeoff(self, t, g, height, duration) -> int:
        return self._vertical(t, g, height, 0.0, duration, land=False)

    def _land(self, t, g, height, duration) -> int:
        return self._vertical(t, g, height, 0.0, duration, land=True)

    def _takeoff_2(self, t, g, height, yaw, use_current, duration) -> int:
        return self._vertical(t, g, height, self.yaw_rad if use_current else yaw, duration, land=False)

    def _land_2(self, t, g, height, yaw, use_current, duration) -> int:
        return self._vertical(t, g, height, self.yaw_rad if use_current else yaw, duration, land=True)

    def _with_velocity(self, t, g, height, relative, yaw, use_current, velocity, land: bool) -> int:
        ret = self._flying(g)
        if ret is not None:
            return ret
        z = self.pos[2]
        height = F(height)
        if relative:
            height = F(z - height) if land else F(height + z)
        default = self.vland_m_s if land else self.vtoff_m_s
        velocity = F(velocity) if velocity > 0 else F(default)
        duration = F(abs(F(height - z)) / velocity)
        hover_yaw = self.yaw_rad if use_current else yaw
        return self._vertical(t, g, height, hover_yaw, duration, land)

    def _takeoff_with_velocity(self, t, g, height, relative, yaw, use_current, velocity) -> int:
        return self._with_velocity(t, g, height, relative, yaw, use_current, velocity, land=False)

    def _land_with_velocity(self, t, g, height, relative, yaw, use_current, velocity) -> int:
        return self._with_velocity(t, g, height, relative, yaw, use_current, velocity, land=True)

    def _stop(self, t, g) -> int:
        if self._in_group(g):
            self.planner.stop()
        return 0

    def _from_last(self) -> TrajEval:
        z = np.zeros(3, np.float32)
        return TrajEval(self.pos.copy(), self.vel.copy(), z, z.copy(), z.copy(), self.yaw_rad)

    def _go_to(self, t, g, relative, x, y, z, yaw, duration) -> int:
        return self._go_to_2(t, g, relative, False, x, y, z, yaw, duration)

    def _go_to_2(self, t, g, relative, linear, x, y, z, yaw, duration) -> int:
        ret = self._flying(g)
        if ret is not None:
            return ret
        goal = (x, y, z)
        if self.planner.is_disabled or self.planner.is_stopped:
            return self.planner.go_to_from(self._from_last(), relative, linear, goal, yaw, duration, t)
        return self.planner.go_to(relative, linear, goal, yaw, duration, t)

    def _spiral(self, t, g, sideways, clockwise, phi, r0, rf, dz, duration) -> int:
        ret = self._flying(g)
        if ret is not None:
            return ret
        return self.planner.spiral_from(self._from_last(), sideways, clockwise, phi, r0, rf, dz, duration, t)

    def _start_trajectory(self, t, g, relative, reversed_, traj_id, timescale) -> int:
        return self._start_trajectory_2(t, g, relative, False, reversed_, traj_id, timescale)

    def _start_trajectory_2(self, t, g, rel_pos, rel_yaw, reversed_, traj_id, timescale) -> int:
        ret = self._flying(g)
        if ret is not None or traj_id >= NUM_TRAJECTORY_DEFINITIONS:
            return ret or 0
        location, kind, offset, n_pieces = self.definitions.get(traj_id, (0, 0, 0, 0))
        if location != TRAJ_LOCATION_MEM:
            return 0
        if kind == TRAJ_TYPE_POLY4D_COMPRESSED:
            if timescale != 1 or reversed_:
                return ENOEXEC
            log.warning("hl commander: compressed trajectories are not simulated; trajectory %d ignored", traj_id)
            return 0
        if kind != TRAJ_TYPE_POLY4D:
            return 0
        traj = self._read_trajectory(offset, n_pieces)
        if traj is None:
            return 0
        traj.t_begin, traj.timescale = t, F(timescale)
        return self.planner.start_trajectory(traj, reversed_, rel_pos, rel_yaw, self.pos, self.yaw_rad)

    def _read_trajectory(self, offset: int, n_pieces: int) -> Trajectory | None:
        end = offset + n_pieces * POLY4D_SIZE
        if n_pieces == 0 or end > len(self.memory):
            # The firmware would read past its 4 KiB buffer; refuse rather than fly garbage.
            log.warning("hl commander: trajectory of %d pieces at offset %d is outside the memory", n_pieces, offset)
            return None
        raw = np.frombuffer(bytes(self.memory[offset:end]), "<f4").reshape(n_pieces, 4 * PP_SIZE + 1)
        return Trajectory(raw[:, : 4 * PP_SIZE].reshape(n_pieces, 4, PP_SIZE).copy(), raw[:, -1].copy())

    def _define_trajectory(self, t, traj_id, location, kind, offset, n_pieces) -> int:
        if traj_id >= NUM_TRAJECTORY_DEFINITIONS:
            return ENOEXEC
        self.definitions[traj_id] = (location, kind, offset, n_pieces)
        return 0

    # --- the trajectory memory (MEM_TYPE_TRAJ) ---------------------------------------------------

    def mem_write(self, addr: int, data: bytes) -> bool:
        if addr + len(data) > len(self.memory):
            return False
        self.memory[addr : addr + len(data)] = data
        return True

    def mem_read(self, addr: int, n: int) -> bytes | None:
        if addr + n > len(self.memory):
            return None
        return bytes(self.memory[addr : addr + n])
