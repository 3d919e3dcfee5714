"""A simulated Turtlebot3 Burger: a unicycle whose wheel speeds follow commands with a short lag.

Commands come from a piecewise (v, ω) profile or from `command()` (what /cmd_vel sets), clamped to
the Burger's limits (0.22 m/s, 2.84 rad/s). Exposes the true position, velocity and acceleration in
the world frame, integrated exactly along arcs between steps.
"""

from __future__ import annotations

import math

import numpy as np

from groundstation.core.profiles import Profile

MAX_V_M_S = 0.22
MAX_OMEGA_RAD_S = 2.84


class Turtlebot3:
    def __init__(
        self,
        start_xy_m=(0.0, 0.0),
        start_yaw_rad: float = 0.0,
        profile: np.ndarray | None = None,
        loop: bool = False,
        t0_s: float = 0.0,
        wheel_tau_s: float = 0.06,
        substep_s: float = 0.025,
    ):
        self.x, self.y = float(start_xy_m[0]), float(start_xy_m[1])
        self.yaw = float(start_yaw_rad)
        self.v = 0.0
        self.omega = 0.0
        self.v_dot = 0.0
        self.profile = Profile(profile, loop) if profile is not None else None
        self.loop = loop
        self.profile_t0_s = t0_s
        self.profile_running = profile is not None
        self.cmd_v, self.cmd_omega = 0.0, 0.0
        self.wheel_tau_s = wheel_tau_s
        self.substep_s = substep_s
        self.t_s = float(t0_s)
        self.stalled = False

    def start_profile(self, t_s: float) -> None:
        """(Re)start the scripted profile at time t_s."""
        self.profile_t0_s = t_s
        self.profile_running = self.profile is not None

    def command(self, v_m_s: float, omega_rad_s: float) -> None:
        """What /cmd_vel sets; stops the scripted profile."""
        self.profile_running = False
        self.cmd_v = max(-MAX_V_M_S, min(MAX_V_M_S, float(v_m_s)))
        self.cmd_omega = max(-MAX_OMEGA_RAD_S, min(MAX_OMEGA_RAD_S, float(omega_rad_s)))

    def _cmd(self, t_s: float) -> tuple[float, float]:
        if self.stalled:
            return 0.0, 0.0
        if self.profile_running:
            v, w = self.profile.command_at(t_s - self.profile_t0_s)
            return max(-MAX_V_M_S, min(MAX_V_M_S, v)), max(-MAX_OMEGA_RAD_S, min(MAX_OMEGA_RAD_S, w))
        return self.cmd_v, self.cmd_omega

    def step_to(self, t_s: float) -> None:
        while self.t_s < t_s - 1e-12:
            h = min(self.substep_s, t_s - self.t_s)
            v_c, w_c = self._cmd(self.t_s)
            k = 1.0 - math.exp(-h / self.wheel_tau_s)
            v_new = self.v + (v_c - self.v) * k
            w_new = self.omega + (w_c - self.omega) * k
            self.v_dot = (v_new - self.v) / h
            v_mid, w_mid = 0.5 * (self.v + v_new), 0.5 * (self.omega + w_new)
            if abs(w_mid) > 1e-9:
                self.x += v_mid / w_mid * (math.sin(self.yaw + w_mid * h) - math.sin(self.yaw))
                self.y -= v_mid / w_mid * (math.cos(self.yaw + w_mid * h) - math.cos(self.yaw))
            else:
                self.x += v_mid * h * math.cos(self.yaw)
                self.y += v_mid * h * math.sin(self.yaw)
            self.yaw += w_mid * h
            self.v, self.omega = v_new, w_new
            self.t_s += h

    @property
    def pos_m(self) -> np.ndarray:
        return np.array([self.x, self.y, 0.0])

    @property
    def vel_m_s(self) -> np.ndarray:
        return np.array([self.v * math.cos(self.yaw), self.v * math.sin(self.yaw), 0.0])

    @property
    def acc_m_s2(self) -> np.ndarray:
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        centripetal = self.v * self.omega
        return np.array([self.v_dot * c - centripetal * s, self.v_dot * s + centripetal * c, 0.0])
