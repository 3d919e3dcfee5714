"""Turtlebot3 drive profiles: piecewise-constant (v, ω) segments, built-in by name or from config."""

from __future__ import annotations

import bisect

import numpy as np

from groundstation.core.errors import ConfigError

# Each row: v [m/s], omega [rad/s], duration [s]. All within a Turtlebot3 Burger's limits
# (0.22 m/s, 2.84 rad/s).
BUILTIN_PROFILES: dict[str, list[list[float]]] = {
    # The paper's MATLAB path: straight, a small circle (r = 0.3 m), then gentle curves.
    "paper": [[0.12, 0.0, 8.0], [0.12, 0.4, 15.7], [0.15, 0.05, 12.0], [0.12, -0.15, 14.0], [0.1, 0.0, 10.3]],
    # A long, slow figure for 100 s runs (Gazebo-like): curves both ways and one loop.
    "gazebo": [
        [0.1, 0.0, 10.0],
        [0.12, 0.2, 15.0],
        [0.12, -0.2, 15.0],
        [0.1, 0.35, 18.0],
        [0.12, 0.0, 12.0],
        [0.1, -0.1, 30.0],
    ],
    # The lab runs: a curved path at moderate speed, like the paper's Figs. 6-7.
    "lab": [[0.1, 0.0, 5.0], [0.12, 0.25, 12.0], [0.12, -0.15, 12.0], [0.1, 0.1, 11.0]],
    "circle": [[0.15, 0.3, 60.0]],
    "line": [[0.1, 0.0, 60.0]],
    "stationary": [[0.0, 0.0, 1.0]],
}


def resolve_profile(target_cfg, source: str = "<config>") -> np.ndarray:
    """The profile as an (K, 3) array [v_m_s, omega_rad_s, duration_s]; raises ConfigError if invalid."""
    prof = target_cfg.profile
    if isinstance(prof, str):
        if prof not in BUILTIN_PROFILES:
            raise ConfigError(
                f"{source}: target.profile: {prof!r} is not a built-in profile "
                f"(one of {sorted(BUILTIN_PROFILES)}) or a list of [v_m_s, omega_rad_s, duration_s]"
            )
        rows = BUILTIN_PROFILES[prof]
    else:
        rows = prof
    try:
        arr = np.array(rows, dtype=float)
    except (TypeError, ValueError):
        raise ConfigError(
            f"{source}: target.profile: {prof!r} must be a list of [v_m_s, omega_rad_s, duration_s]"
        ) from None
    if arr.ndim != 2 or arr.shape[1] != 3 or len(arr) == 0 or not np.all(np.isfinite(arr)):
        raise ConfigError(f"{source}: target.profile: {prof!r} must be a list of [v_m_s, omega_rad_s, duration_s]")
    if np.any(np.abs(arr[:, 0]) > target_cfg.max_speed_m_s + 1e-9):
        raise ConfigError(
            f"{source}: target.profile: {prof!r} exceeds target.max_speed_m_s ({target_cfg.max_speed_m_s})"
        )
    if np.any(np.abs(arr[:, 1]) > target_cfg.max_omega_rad_s + 1e-9):
        raise ConfigError(
            f"{source}: target.profile: {prof!r} exceeds target.max_omega_rad_s ({target_cfg.max_omega_rad_s})"
        )
    if np.any(arr[:, 2] <= 0):
        raise ConfigError(f"{source}: target.profile: {prof!r} durations must be > 0")
    return arr


class Profile:
    """A resolved profile, ready for fast look-ups (called every physics step)."""

    def __init__(self, rows: np.ndarray, loop: bool):
        rows = np.asarray(rows, float)
        self.rows = rows
        self.loop = loop
        self.v = rows[:, 0].tolist()
        self.omega = rows[:, 1].tolist()
        self.ends = np.cumsum(rows[:, 2]).tolist()
        self.total_s = self.ends[-1]

    def command_at(self, t_s: float) -> tuple[float, float]:
        """The (v, ω) command at t_s since the profile started; zero before it and after its end."""
        if t_s < 0:
            return 0.0, 0.0
        if self.loop:
            t_s = t_s % self.total_s
        elif t_s >= self.total_s:
            return 0.0, 0.0
        k = min(bisect.bisect_right(self.ends, t_s), len(self.v) - 1)
        return self.v[k], self.omega[k]


def command_at(profile: np.ndarray, t_s: float, loop: bool) -> tuple[float, float]:
    """The (v, ω) command the profile gives at time t_s since it started; zero after its end."""
    return Profile(profile, loop).command_at(t_s)
