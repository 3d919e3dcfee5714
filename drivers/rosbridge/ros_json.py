"""rosbridge v2 JSON ↔ our types: the only place that knows ROS message layouts.

Small pure `x_from_y` functions shared by the client and the simulated Turtlebot3's server: ROS 2
and ROS 1 stamps (`null`, rosbridge's NaN/Inf, becomes NaN for the caller to reject),
nav_msgs/Odometry ↔ `OdomSample`, the odom frame placed in the world (`sample_world_from_odom`),
Twist and TwistStamped, and the op builders (subscribe, advertise, publish, unadvertise, status).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from groundstation.core.target_estimator import TargetSample

ROS2, ROS1 = "ros2", "ros1"


class MessageError(ValueError):
    """A rosbridge message we cannot use; `reason` is the drop counter's key."""

    def __init__(self, reason: str, detail: str):
        super().__init__(f"{reason}: {detail}")
        self.reason = reason


@dataclass(frozen=True)
class OdomSample:
    """nav_msgs/Odometry reduced to the plane: pose in the odom frame, twist in the body frame."""

    stamp_s: float  # robot clock
    x_m: float
    y_m: float
    yaw_rad: float
    vx_m_s: float
    vy_m_s: float
    omega_rad_s: float
    frame_id: str = ""
    child_frame_id: str = ""


# --- scalars -----------------------------------------------------------------------------------


def _num(node: Any, key: str, where: str) -> float:
    if not isinstance(node, Mapping):
        raise MessageError("bad_msg", f"{where} is {type(node).__name__}, not an object")
    if key not in node:
        raise MessageError("bad_msg", f"{where}.{key} is missing")
    v = node[key]
    if v is None:  # rosbridge sends NaN and ±Inf as null
        return math.nan
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise MessageError("bad_msg", f"{where}.{key} = {v!r} is not a number")
    try:
        return float(v)
    except OverflowError:  # a JSON integer beyond float range
        raise MessageError("not_finite", f"{where}.{key} is too large for a float") from None


def _get(node: Any, key: str, where: str) -> Any:
    if not isinstance(node, Mapping) or key not in node:
        raise MessageError("bad_msg", f"{where}.{key} is missing")
    return node[key]


def stamp_s_from_ros(stamp: Any) -> float:
    """builtin_interfaces/Time (sec, nanosec) or ROS 1 time (secs, nsecs) → seconds."""
    if not isinstance(stamp, Mapping):
        raise MessageError("bad_stamp", f"stamp {stamp!r} is not an object")
    if "sec" in stamp:
        sec, nsec = stamp.get("sec"), stamp.get("nanosec")
    elif "secs" in stamp:
        sec, nsec = stamp.get("secs"), stamp.get("nsecs")
    else:
        raise MessageError("bad_stamp", f"stamp {stamp!r} has neither sec/nanosec nor secs/nsecs")
    for v in (sec, nsec):
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not (-1e18 < v < 1e18):  # also NaN
            raise MessageError("bad_stamp", f"stamp {str(stamp)[:80]} has a non-numeric or out-of-range field")
    return float(sec) + float(nsec) * 1e-9


def stamp_to_ros(t_s: float, flavor: str = ROS2) -> dict:
    sec = math.floor(t_s)
    nsec = min(int(round((t_s - sec) * 1e9)), 999_999_999)
    return {"sec": sec, "nanosec": nsec} if flavor == ROS2 else {"secs": sec, "nsecs": nsec}


def yaw_from_quaternion(q: Mapping) -> float:
    x, y, z, w = (_num(q, k, "orientation") for k in ("x", "y", "z", "w"))
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def quaternion_from_yaw(yaw_rad: float) -> dict:
    return {"x": 0.0, "y": 0.0, "z": math.sin(yaw_rad / 2), "w": math.cos(yaw_rad / 2)}


# --- nav_msgs/Odometry -------------------------------------------------------------------------


def odom_sample_from_ros(msg: Any) -> OdomSample:
    """Parse a nav_msgs/Odometry `msg` (either dialect); raise MessageError(reason) if unusable."""
    if not isinstance(msg, Mapping):
        raise MessageError("bad_msg", f"msg is {type(msg).__name__}, not an object")
    header = _get(msg, "header", "msg")
    stamp = stamp_s_from_ros(_get(header, "stamp", "header"))
    pose = _get(_get(msg, "pose", "msg"), "pose", "pose")
    twist = _get(_get(msg, "twist", "msg"), "twist", "twist")
    pos = _get(pose, "position", "pose")
    lin = _get(twist, "linear", "twist")
    ang = _get(twist, "angular", "twist")
    sample = OdomSample(
        stamp_s=stamp,
        x_m=_num(pos, "x", "position"),
        y_m=_num(pos, "y", "position"),
        yaw_rad=yaw_from_quaternion(_get(pose, "orientation", "pose")),
        vx_m_s=_num(lin, "x", "linear"),
        vy_m_s=_num(lin, "y", "linear"),
        omega_rad_s=_num(ang, "z", "angular"),
        frame_id=str(header.get("frame_id", "")) if isinstance(header, Mapping) else "",
        child_frame_id=str(msg.get("child_frame_id", "")),
    )
    if not all(
        math.isfinite(v)
        for v in (sample.x_m, sample.y_m, sample.yaw_rad, sample.vx_m_s, sample.vy_m_s, sample.omega_rad_s)
    ):
        raise MessageError("not_finite", f"odometry at stamp {stamp:.3f} has NaN/null fields")
    return sample


def odom_to_ros(s: OdomSample, flavor: str = ROS2, seq: int = 0) -> dict:
    """An OdomSample as rosbridge JSON in the given dialect (what TB3's turtlebot3_node publishes)."""
    header = {"stamp": stamp_to_ros(s.stamp_s, flavor), "frame_id": s.frame_id or "odom"}
    if flavor == ROS1:
        header = {"seq": seq, **header}
    zeros = [0.0] * 36  # TB3 publishes all-zero covariances
    return {
        "header": header,
        "child_frame_id": s.child_frame_id or "base_footprint",
        "pose": {
            "pose": {"position": {"x": s.x_m, "y": s.y_m, "z": 0.0}, "orientation": quaternion_from_yaw(s.yaw_rad)},
            "covariance": zeros,
        },
        "twist": {
            "twist": {
                "linear": {"x": s.vx_m_s, "y": s.vy_m_s, "z": 0.0},
                "angular": {"x": 0.0, "y": 0.0, "z": s.omega_rad_s},
            },
            "covariance": zeros,
        },
    }


def sample_world_from_odom(
    s: OdomSample, world_from_odom: tuple[float, float, float], twist_frame: str = "body"
) -> TargetSample:
    """Place an odom-frame sample in the world: p_w = R(Θ)·p + T, yaw_w = yaw + Θ.

    `world_from_odom` = (X_m, Y_m, Θ_rad). The twist stays in the body frame (the estimator rotates
    it by the world yaw); a driver that publishes it in the odom frame (`twist_frame="odom"`) is
    rotated into the body frame here.
    """
    tx, ty, th = world_from_odom
    c, sn = math.cos(th), math.sin(th)
    vx, vy = s.vx_m_s, s.vy_m_s
    if twist_frame == "odom":
        cy, sy = math.cos(s.yaw_rad), math.sin(s.yaw_rad)
        vx, vy = cy * s.vx_m_s + sy * s.vy_m_s, -sy * s.vx_m_s + cy * s.vy_m_s
    return TargetSample(
        stamp_s=s.stamp_s,
        x_m=tx + c * s.x_m - sn * s.y_m,
        y_m=ty + sn * s.x_m + c * s.y_m,
        yaw_rad=s.yaw_rad + th,
        vx_body_m_s=vx,
        vy_body_m_s=vy,
        omega_rad_s=s.omega_rad_s,
    )


# --- geometry_msgs/Twist(Stamped) --------------------------------------------------------------

TWIST, TWIST_STAMPED = "geometry_msgs/Twist", "geometry_msgs/TwistStamped"


def normalise_type(ros_type: str) -> str:
    """`pkg/msg/Name` → `pkg/Name` (ROS 2 rosbridge accepts both spellings)."""
    parts = ros_type.split("/")
    return f"{parts[0]}/{parts[2]}" if len(parts) == 3 and parts[1] == "msg" else ros_type


def twist_to_ros(
    v_m_s: float, omega_rad_s: float, ros_type: str = TWIST, stamp_s: float | None = None, flavor: str = ROS2
) -> dict:
    twist = {
        "linear": {"x": float(v_m_s), "y": 0.0, "z": 0.0},
        "angular": {"x": 0.0, "y": 0.0, "z": float(omega_rad_s)},
    }
    if normalise_type(ros_type) == TWIST_STAMPED:
        return {"header": {"stamp": stamp_to_ros(stamp_s or 0.0, flavor), "frame_id": "base_footprint"}, "twist": twist}
    return twist


def twist_from_ros(msg: Any, ros_type: str = TWIST) -> tuple[float, float]:
    """(v, ω) from a Twist or TwistStamped message; raise MessageError if it does not conform."""
    if normalise_type(ros_type) == TWIST_STAMPED:
        msg = _get(msg, "twist", "msg")
    v = _num(_get(msg, "linear", "twist"), "x", "linear")
    w = _num(_get(msg, "angular", "twist"), "z", "angular")
    if not (math.isfinite(v) and math.isfinite(w)):
        raise MessageError("not_finite", "cmd_vel has NaN/null fields")
    return v, w


# --- ops ---------------------------------------------------------------------------------------


def subscribe_op(topic: str, ros_type: str, sub_id: str) -> dict:
    return {
        "op": "subscribe",
        "id": sub_id,
        "topic": topic,
        "type": ros_type,
        "throttle_rate": 0,
        "queue_length": 0,
        "compression": "none",
    }


def advertise_op(topic: str, ros_type: str, adv_id: str) -> dict:
    return {"op": "advertise", "id": adv_id, "topic": topic, "type": ros_type}


def unadvertise_op(topic: str, adv_id: str) -> dict:
    return {"op": "unadvertise", "id": adv_id, "topic": topic}


def publish_op(topic: str, msg: dict) -> dict:
    return {"op": "publish", "topic": topic, "msg": msg}


def status_op(level: str, text: str, op_id: Any = None) -> dict:
    out = {"op": "status", "level": level, "msg": text}
    if op_id is not None:
        out["id"] = op_id
    return out
