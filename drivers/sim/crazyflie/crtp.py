"""CRTP packet layouts the simulated Crazyflie speaks: ports, channels, decoders, encoders.

Pure functions and constants only (no sockets, no model), so every layout can be unit-tested
against what cflib 0.1.34 packs. Layouts follow the firmware's generic and high-level commanders,
supervisor, log and param subsystems and its quaternion compression (docs/crtp-sim.md describes
them); all little-endian. A packet is `bytes`: header byte, then up to 30 payload bytes.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass

from gs_drivers.sim.crazyflie.firmware.quatcompress import quat_xyzw_from_word

MAX_PAYLOAD = 30
PROTOCOL_VERSION = 12
LINK_SOURCE_MAGIC = b"Bitcraze Crazyflie"

# Ports (header >> 4) and channels (header & 3).
PORT_CONSOLE = 0
PORT_PARAM = 2
PORT_COMMANDER = 3  # legacy roll/pitch/yawrate/thrust
PORT_MEM = 4
PORT_LOG = 5
PORT_LOCALIZATION = 6
PORT_GENERIC = 7  # generic setpoints (ch 0) and meta commands (ch 1)
PORT_HL = 8
PORT_SUPERVISOR = 9
PORT_PLATFORM = 13
PORT_LINK = 15

CH_TOC, CH_READ, CH_WRITE, CH_MISC = 0, 1, 2, 3  # param; log uses TOC 0, control 1, data 2
CH_LOG_CONTROL, CH_LOG_DATA = 1, 2
CH_LINK_ECHO, CH_LINK_SOURCE, CH_LINK_NULL = 0, 1, 3

# Generic setpoint types (port 7 ch 0).
SP_STOP = 0
SP_VELOCITY_WORLD_LEGACY = 1
SP_FULL_STATE = 6
SP_POSITION = 7
SP_VELOCITY_WORLD = 8
SP_ZDISTANCE = 9
SP_HOVER = 10
SP_MANUAL = 11
META_NOTIFY_SETPOINT_STOP = 0

# High-level commander commands (port 8).
HL_SET_GROUP_MASK = 0
HL_TAKEOFF = 1
HL_LAND = 2
HL_STOP = 3
HL_GO_TO = 4
HL_TAKEOFF_2 = 7
HL_LAND_2 = 8
HL_GO_TO_2 = 12

# Supervisor (port 9): ch 0 info queries, ch 1 commands.
SUP_GET_STATE_BITFIELD = 0x0C
SUP_CMD_ARM = 0x01
SUP_CMD_CRASH_RECOVERY = 0x02
SUP_CMD_EMERGENCY_STOP = 0x03
SUP_CMD_EMERGENCY_STOP_WATCHDOG = 0x04
SUP_RESPONSE = 0x80

# Supervisor bitfield bits (as the firmware's supervisor and cflib's Supervisor number them).
SB_CAN_BE_ARMED = 0
SB_IS_ARMED = 1
SB_AUTO_ARM = 2
SB_CAN_FLY = 3
SB_IS_FLYING = 4
SB_IS_TUMBLED = 5
SB_IS_LOCKED = 6
SB_IS_CRASHED = 7
SB_HL_CONTROL_ACTIVE = 8
SB_HL_TRAJ_FINISHED = 9
SB_HL_CONTROL_DISABLED = 10

# Log control commands (port 5 ch 1) and the errno values cflib knows.
LOG_DELETE_BLOCK = 2
LOG_START = 3
LOG_STOP = 4
LOG_RESET = 5
LOG_CREATE_BLOCK_V2 = 6
LOG_APPEND_BLOCK_V2 = 7
LOG_START_V2 = 8
ENOENT, E2BIG, ENOEXEC, ENOMEM, EEXIST = 2, 7, 8, 12, 17

TOC_GET_ITEM_V2 = 2
TOC_GET_INFO_V2 = 3

# Log variable types (TOC id → struct code), shared with LogConfig fetch types.
LOG_TYPES = {1: "B", 2: "H", 3: "I", 4: "b", 5: "h", 6: "i", 7: "f", 8: "e"}
LOG_TYPE_SIZE = {k: struct.calcsize("<" + v) for k, v in LOG_TYPES.items()}
LOG_MAX_BLOCK_BYTES = 26
LOG_MAX_BLOCKS = 16

# Param types: low nibble of the TOC type byte; flags above.
PARAM_TYPES = {
    0x08: "B",
    0x09: "H",
    0x0A: "I",
    0x0B: "Q",
    0x00: "b",
    0x01: "h",
    0x02: "i",
    0x03: "q",
    0x05: "e",
    0x06: "f",
    0x07: "d",
}
PARAM_CORE = 0x20
PARAM_RO = 0x40


def header(port: int, channel: int) -> int:
    """The header byte as firmware sends it (cflib ignores bits 2-3 on receive)."""
    return ((port & 0x0F) << 4) | (channel & 0x03)


def split_header(hdr: int) -> tuple[int, int]:
    return hdr >> 4, hdr & 0x03


def packet(port: int, channel: int, payload: bytes) -> bytes:
    return bytes((header(port, channel),)) + payload


# --- commander ---------------------------------------------------------------------------------


@dataclass(frozen=True)
class PositionSetpoint:
    pos_m: tuple[float, float, float]
    yaw_deg: float


@dataclass(frozen=True)
class FullStateSetpoint:
    pos_m: tuple[float, float, float]
    vel_m_s: tuple[float, float, float]
    acc_m_s2: tuple[float, float, float]
    quat_xyzw: tuple[float, float, float, float]
    rates_rad_s: tuple[float, float, float]  # roll, pitch, yaw rate as the firmware decodes them


@dataclass(frozen=True)
class VelocityWorldSetpoint:
    vel_m_s: tuple[float, float, float]
    yaw_rate_deg_s: float


@dataclass(frozen=True)
class HoverSetpoint:
    vel_body_m_s: tuple[float, float]
    yaw_rate_deg_s: float
    z_m: float


@dataclass(frozen=True)
class StopSetpoint:
    pass


_FULL_STATE = struct.Struct("<hhhhhhhhhIhhh")
_FFFF = struct.Struct("<ffff")


def decompress_quaternion(comp: int) -> tuple[float, float, float, float]:
    """The firmware's quatdecompress (float32, its largest element >= 0): firmware/quatcompress.py."""
    return quat_xyzw_from_word(comp)


def yaw_deg_from_quat(q: tuple[float, float, float, float]) -> float:
    x, y, z, w = q
    return math.degrees(math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z)))


def decode_generic_setpoint(payload: bytes):
    """Port 7 ch 0 → a setpoint dataclass, or None for types the simulator does not fly."""
    if not payload:
        return None
    kind = payload[0]
    body = payload[1:]
    if kind == SP_STOP:
        return StopSetpoint()
    if kind == SP_POSITION and len(body) >= 16:
        x, y, z, yaw = _FFFF.unpack_from(body)
        return PositionSetpoint((x, y, z), yaw)
    if kind == SP_FULL_STATE and len(body) >= _FULL_STATE.size:
        x, y, z, vx, vy, vz, ax, ay, az, quat, rr, pr, yr = _FULL_STATE.unpack_from(body)
        mm = 1e-3
        return FullStateSetpoint(
            (x * mm, y * mm, z * mm),
            (vx * mm, vy * mm, vz * mm),
            (ax * mm, ay * mm, az * mm),
            decompress_quaternion(quat),
            (rr * mm, pr * mm, yr * mm),
        )  # firmware: milliradians per second
    if kind == SP_VELOCITY_WORLD and len(body) >= 16:
        vx, vy, vz, yawrate = _FFFF.unpack_from(body)
        return VelocityWorldSetpoint((vx, vy, vz), yawrate)
    if kind == SP_HOVER and len(body) >= 16:
        vx, vy, yawrate, z = _FFFF.unpack_from(body)
        return HoverSetpoint((vx, vy), yawrate, z)
    return None


# --- high-level commander ----------------------------------------------------------------------


@dataclass(frozen=True)
class HlCommand:
    cmd: int
    group_mask: int
    height_m: float = 0.0
    pos_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    yaw_rad: float = 0.0
    use_current_yaw: bool = False
    duration_s: float = 0.0
    relative: bool = False
    linear: bool = False


_HL_TAKEOFF_LAND_2 = struct.Struct("<Bff?f")
_HL_GO_TO_2 = struct.Struct("<BBBfffff")
_HL_GO_TO = struct.Struct("<BBfffff")
_HL_TAKEOFF_LAND = struct.Struct("<Bff")


def decode_hl(payload: bytes) -> HlCommand | None:
    if len(payload) < 2:
        return None
    cmd, body = payload[0], payload[1:]
    if cmd in (HL_TAKEOFF_2, HL_LAND_2) and len(body) >= _HL_TAKEOFF_LAND_2.size:
        group, h, yaw, use_current, dur = _HL_TAKEOFF_LAND_2.unpack_from(body)
        return HlCommand(cmd, group, height_m=h, yaw_rad=yaw, use_current_yaw=use_current, duration_s=dur)
    if cmd in (HL_TAKEOFF, HL_LAND) and len(body) >= _HL_TAKEOFF_LAND.size:
        group, h, dur = _HL_TAKEOFF_LAND.unpack_from(body)
        return HlCommand(
            HL_TAKEOFF_2 if cmd == HL_TAKEOFF else HL_LAND_2, group, height_m=h, use_current_yaw=True, duration_s=dur
        )
    if cmd == HL_GO_TO_2 and len(body) >= _HL_GO_TO_2.size:
        group, rel, lin, x, y, z, yaw, dur = _HL_GO_TO_2.unpack_from(body)
        return HlCommand(cmd, group, pos_m=(x, y, z), yaw_rad=yaw, duration_s=dur, relative=bool(rel), linear=bool(lin))
    if cmd == HL_GO_TO and len(body) >= _HL_GO_TO.size:
        group, rel, x, y, z, yaw, dur = _HL_GO_TO.unpack_from(body)
        return HlCommand(HL_GO_TO_2, group, pos_m=(x, y, z), yaw_rad=yaw, duration_s=dur, relative=bool(rel))
    if cmd in (HL_STOP, HL_SET_GROUP_MASK):
        return HlCommand(cmd, body[0])
    return None


# --- log data ----------------------------------------------------------------------------------


def log_data_format(fetch_types: list[int]) -> struct.Struct:
    """Struct for a log data packet: block id, 24-bit ms timestamp, values in fetch types."""
    return struct.Struct("<B3s" + "".join(LOG_TYPES[t] for t in fetch_types))


def timestamp_24(ms: int) -> bytes:
    return (ms & 0xFFFFFF).to_bytes(3, "little")
