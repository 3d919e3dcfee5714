"""Unit conversions at the cflib boundary, the one place: position setpoints carry yaw in degrees,
the high-level commander takes radians, full-state body rates go as rad/s."""

from __future__ import annotations

import math


def hl_yaw_rad_from_deg(yaw_deg: float) -> float:
    """The high-level commander takes radians."""
    return math.radians(yaw_deg)


def quat_xyzw_from_yaw_deg(yaw_deg: float) -> tuple[float, float, float, float]:
    """Full-state orientation: a level attitude with this yaw."""
    half = math.radians(yaw_deg) / 2.0
    return (0.0, 0.0, math.sin(half), math.cos(half))


def full_state_rates_arg_from_rad_s(rate_rad_s: float) -> float:
    """cflib documents deg/s but sends int(v*1000) and the firmware decodes mrad/s: pass rad/s."""
    return rate_rad_s
