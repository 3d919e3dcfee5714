"""A simulated Crazyflie fleet: firmware-like flight, Flow-deck estimate, battery, watchdog, faults.

One vectorised model for N Crazyflies (arrays of shape (N, ...)), stepped to an absolute time.
It is the single model behind every simulated backend: the in-process `sim://` link calls it
directly on a virtual clock, and the CRTP server (`gs mock`) decodes cflib's packets into the
same calls on a real clock.

Flight (`model="crazyflie"`), like the firmware's cascaded PID:
  position loop   v_cmd = kp_pos (p_sp - p) + v_ff, xy speed capped at `max_vel_xy_m_s` (1 m/s)
  velocity loop   a_cmd = kv (v_cmd - v) + a_ff, xy tilt-limited to g·tan(max_tilt)
  attitude lag    a ← a + (a_cmd - a) dt / τ
`model="ideal"` is the paper's own: a double integrator driven by the setpoint's acceleration
(exact for a held acceleration), perfect state; high-level plans are followed exactly.

Commander rules kept from the firmware (its commander, high-level commander and supervisor):
a streamed setpoint overrides and stops a high-level plan; `notify_setpoint_stop`
hands control back to the high-level commander, which outputs motors-off unless a high-level
command follows at once; the high-level `stop` and the stop setpoint cut the motors. The firmware's
supervisor (`firmware.supervisor`, 25 Hz) decides what may run: while flying, a setpoint older than
0.5 s levels the UAV (roll/pitch zero, height kept), older than 2 s locks it (the high-level
commander restamps its setpoints, so it has no watchdog); outside Arming..Landed the motors are
blocked, and while it cannot fly a high-level plan is stopped; emergency stop cuts and latches;
"is flying" is thrust-based with 2 s hysteresis; arming per `sim.platform`, behaviour per
`sim.firmware` (`firmware.versions`). `can_fly` / `motors_blocked` say what it allows. When a
high-level landing ends on the floor the motors stop (the ground station also sends `stop`).

Estimate: in the world frame when the estimator was reset with kalman.initialX/Y/Z (the default),
otherwise in the UAV's local frame whose origin is where it was at reset. Gaussian noise per read,
and an xy random-walk drift like the Flow deck's.
"""

from __future__ import annotations

import enum

import numpy as np

from gs_drivers.sim.crazyflie.firmware import supervisor as fw_supervisor
from gs_drivers.sim.crazyflie.firmware.commander import PRIORITY_CRTP, PRIORITY_HIGHLEVEL
from gs_drivers.sim.crazyflie.fleet_firmware import init_firmware, supervise

G = 9.81
FREE_FALL_M_S2 = np.array([0.0, 0.0, -G])  # what an unpowered UAV does (the ideal model)
FREE_FALL_M_S2.setflags(write=False)
HANDOVER_GRACE_S = 0.02  # after notify_setpoint_stop, the next HL tick decides (firmware: 100 Hz)


class Source(enum.IntEnum):
    NONE = 0  # nothing commands the UAV: motors off
    HIGH_LEVEL = 1
    LOW_LEVEL = 2


class LowKind(enum.IntEnum):
    POSITION = 0
    FULL_STATE = 1
    VELOCITY = 2


# Plain ints for the per-step code paths (enum attribute look-ups are slow in a 100 Hz loop).
_NONE, _HL, _LOW = int(Source.NONE), int(Source.HIGH_LEVEL), int(Source.LOW_LEVEL)
_POS, _FULL, _VEL = int(LowKind.POSITION), int(LowKind.FULL_STATE), int(LowKind.VELOCITY)


def _row_norm(v: np.ndarray) -> np.ndarray:
    """np.linalg.norm(v, axis=1), computed the same way (sqrt of the row sum of squares), without
    its overhead: it runs on every physics substep."""
    return np.sqrt((v * v).sum(axis=1))


class CrazyflieFleet:
    """N simulated Crazyflies. Commands take the UAV index and the time they arrive."""

    def __init__(self, initial_pos_m, cfg, rng: np.random.Generator | None = None, t0_s: float = 0.0):
        p0 = np.array(initial_pos_m, float).reshape(-1, 3)
        n = len(p0)
        self.n = n
        self.cfg = cfg
        self.ideal = cfg.model == "ideal"
        self.rng = rng if rng is not None else np.random.default_rng(cfg.seed)
        self.t_s = float(t0_s)
        self.pos = p0.copy()
        self.vel = np.zeros((n, 3))
        self.acc = np.zeros((n, 3))
        self.yaw_deg = np.zeros(n)
        self.motors_on = np.zeros(n, bool)
        self.locked = np.zeros(n, bool)
        self.tumbled = np.zeros(n, bool)
        self.motor_failed = np.zeros(n, bool)
        self.source = np.full(n, _NONE, int)
        self.relaxed_at = np.full(n, np.nan)
        # Low-level (streamed) setpoint.
        self.sp_kind = np.zeros(n, int)
        self.sp_pos = p0.copy()
        self.sp_vel = np.zeros((n, 3))
        self.sp_acc = np.zeros((n, 3))
        self.sp_time = np.full(n, -np.inf)
        self.leveled = np.zeros(n, bool)
        # High-level plan: min-jerk from start to goal over [t0, t0 + T].
        self.hl_start = p0.copy()
        self.hl_goal = p0.copy()
        self.hl_t0 = np.zeros(n)
        self.hl_T = np.ones(n)
        self.hl_landing = np.zeros(n, bool)
        # Faults owned by the UAV itself.
        self.fault_landing = np.zeros(n, bool)
        # Estimator.
        self.est_origin = np.zeros((n, 3))  # estimate = true - origin (+ drift)
        self.drift = np.zeros((n, 3))
        self.est_reset_t = np.full(n, -np.inf)  # variance converges after a reset (kalman.varPX/PY/PZ)
        self.est_nan = np.zeros(n, bool)  # estimator failure: the estimate turns NaN
        self.drift_vel = np.zeros((n, 3))  # a steady extra drift [m/s] (fault)
        # Battery.
        self.flight_time_s = np.zeros(n)
        self.extra_drain_v = np.zeros(n)
        self.extra_drain_rate_v_per_min = np.zeros(n)  # fault: extra drain while the motors run
        self.battery_v = np.full(n, cfg.battery_full_v)
        self.ctrl_target = p0.copy()  # what the controller is aiming at (ctrltarget.x/y/z)
        self._init_firmware(cfg, t0_s)

    def _init_firmware(self, cfg, t0_s: float) -> None:
        init_firmware(self, cfg, t0_s)

    # --- commands --------------------------------------------------------------------------

    def _accepts_low_level(self, i: int) -> bool:
        return not (self.locked[i] or self.motor_failed[i] or self.fault_landing[i])

    def _low_level(self, i, t, kind, pos, vel, acc):
        if not self._accepts_low_level(i):
            return
        self.sp_kind[i] = kind
        self.sp_pos[i] = pos
        self.sp_vel[i] = vel
        self.sp_acc[i] = acc
        self.sp_time[i] = t
        self.commander.set_setpoint(i, t, PRIORITY_CRTP)
        self.hl_planner_enabled[i] = True  # a CRTP setpoint stops the planner (stopped, not disabled)
        self.relaxed_at[i] = np.nan
        self.source[i] = _LOW  # a streamed setpoint stops any high-level plan
        if not self.motors_on[i]:
            self.motors_on[i] = True
        self.leveled[i] = False

    def set_position(self, i: int, t: float, pos_m, yaw_deg: float = 0.0) -> None:
        self._low_level(i, t, _POS, pos_m, (0, 0, 0), (0, 0, 0))
        self.yaw_deg[i] = yaw_deg

    def set_full_state(self, i: int, t: float, pos_m, vel_m_s, acc_m_s2) -> None:
        self._low_level(i, t, _FULL, pos_m, vel_m_s, acc_m_s2)

    def set_velocity_world(self, i: int, t: float, vel_m_s) -> None:
        self._low_level(i, t, _VEL, self.pos[i], vel_m_s, (0, 0, 0))

    def set_full_state_batch(self, idx: np.ndarray, t: float, pos_m, vel_m_s, acc_m_s2) -> None:
        ignores = (self.locked | self.motor_failed | self.fault_landing)[idx]  # as `_accepts_low_level`
        if np.count_nonzero(ignores):
            ok = ~ignores
            idx, pos_m, vel_m_s, acc_m_s2 = idx[ok], pos_m[ok], vel_m_s[ok], acc_m_s2[ok]
        self.sp_kind[idx] = _FULL
        self.sp_pos[idx] = pos_m
        self.sp_vel[idx] = vel_m_s
        self.sp_acc[idx] = acc_m_s2
        self.sp_time[idx] = t
        self.commander.set_setpoint_batch(idx, t, PRIORITY_CRTP)
        self.hl_planner_enabled[idx] = True
        self.relaxed_at[idx] = np.nan
        self.source[idx] = _LOW
        self.motors_on[idx] = True
        self.leveled[idx] = False

    def set_position_batch(self, idx: np.ndarray, t: float, pos_m) -> None:
        z = np.zeros_like(pos_m)
        self.set_full_state_batch(idx, t, pos_m, z, z)
        self.sp_kind[idx] = _POS

    def stop_setpoint(self, i: int, t: float) -> None:
        """The commander's stop setpoint (CRTP priority, motors off; the watchdog still ages it)."""
        self.source[i] = _NONE
        self.motors_on[i] = False
        self.sp_time[i] = t
        self.commander.set_setpoint(i, t, PRIORITY_CRTP)
        self.hl_planner_enabled[i] = True

    def notify_setpoint_stop(self, i: int, t: float) -> None:
        self.commander.relax(i)  # commanderRelaxPriority: the planner's next setpoint is taken
        if self.source[i] == _LOW:
            self.source[i] = _HL
            self.relaxed_at[i] = t
            # The HL commander starts from the current state with no plan.
            self.hl_start[i] = self.hl_goal[i] = self.pos[i]
            self.hl_T[i] = 0.0

    def _hl_plan(self, i, t, goal, duration_s, landing=False):
        if self.locked[i] or self.motor_failed[i]:
            return
        if self.source[i] == _LOW:
            return  # the firmware ignores HL commands while a streamed setpoint has priority
        self.source[i] = _HL
        self.relaxed_at[i] = np.nan
        self.hl_start[i] = self.pos[i]
        self.hl_goal[i] = goal
        self.hl_t0[i] = t
        self.hl_T[i] = max(float(duration_s), 1e-3)
        self.hl_landing[i] = landing
        self.motors_on[i] = True
        self.hl_planner_enabled[i] = True

    def hl_takeoff(self, i: int, t: float, height_m: float, duration_s: float) -> None:
        goal = self.pos[i].copy()
        goal[2] = height_m
        self._hl_plan(i, t, goal, duration_s)

    def hl_land(self, i: int, t: float, height_m: float, duration_s: float) -> None:
        goal = self.pos[i].copy()
        goal[2] = height_m
        self._hl_plan(i, t, goal, duration_s, landing=True)

    def hl_go_to(self, i: int, t: float, pos_m, duration_s: float) -> None:
        self._hl_plan(i, t, np.asarray(pos_m, float), duration_s)

    def hl_stop(self, i: int, t: float) -> None:
        if self.source[i] != _LOW:
            self.source[i] = _NONE
            self.motors_on[i] = False

    def emergency_stop(self, i: int, t: float) -> None:
        """Emergency stop: latched in the supervisor (ExceptFreeFall, then Locked at its next 25 Hz
        ticks); the motors are cut here at once, at most 40 ms before the firmware would."""
        self.supervisor.emergency_stop(i)
        self.source[i] = _NONE
        self.motors_on[i] = False
        self.locked[i] = True

    def estop_watchdog(self, i: int, t: float) -> None:
        """The emergency-stop watchdog notification: from now on it must be renewed within 1 s."""
        self.supervisor.notify_estop_watchdog(i, t)

    def reboot(self, i: int, t: float) -> None:
        """The firmware restarts (an assert, a reboot): motors off, supervisor and commander from boot."""
        self.source[i] = _NONE
        self.motors_on[i] = False
        self.locked[i] = False
        self.supervisor.reboot([i])
        self.commander.reboot([i], t)
        self.hl_planner_enabled[i] = False
        self.kvar.reset(i, t)

    @property
    def can_fly(self) -> np.ndarray:
        """(N,) the supervisor lets the UAV fly (else high-level commands answer EBUSY)."""
        return self.supervisor.can_fly

    @property
    def motors_blocked(self) -> np.ndarray:
        """(N,) the supervisor stops the motors whatever the setpoint."""
        return self.supervisor.motors_blocked

    def supervisor_state_name(self, i: int) -> str:
        return fw_supervisor.State(int(self.supervisor.state[i])).name

    def kalman_pos_var_m2(self) -> np.ndarray:
        """(N, 3) kalman.varX/varY/varZ [m²]: x, y never observed with a Flow deck (100), z pinned by the ToF."""
        self.kvar.advance(self.t_s, self.pos[:, 2])
        return self.kvar.pos_var_m2()

    def kalman_vel_var(self) -> np.ndarray:
        """(N, 3) kalman.varPX/varPY/varPZ [(m/s)²], body-frame velocity variances."""
        self.kvar.advance(self.t_s, self.pos[:, 2])
        return self.kvar.vel_var()

    def kalman_var_m2(self) -> np.ndarray:
        """(N, 3) what kalman.varPX/PY/PZ log (velocity variances; the name is kept for its callers):
        about 1e-4 right after a reset, settling within about a second (`firmware.kalman_var`)."""
        return self.kalman_vel_var()

    def reset_estimator(self, i: int, initial_pos_m=None) -> None:
        """kalman.resetEstimation: world frame if initial_pos_m (kalman.initialX/Y/Z) is given."""
        self.drift[i] = 0.0
        self.est_reset_t[i] = self.t_s
        self.kvar.advance(self.t_s, self.pos[:, 2])
        self.kvar.reset(i, self.t_s)
        if initial_pos_m is None:
            self.est_origin[i] = self.pos[i]
        else:
            self.est_origin[i] = self.pos[i] - np.asarray(initial_pos_m, float)

    # --- faults ---------------------------------------------------------------------------

    def fail_motors(self, i: int) -> None:
        self.motor_failed[i] = True
        self.motors_on[i] = False
        self.source[i] = _NONE

    def fail_land(self, i: int, t: float, duration_s: float = 2.0) -> None:
        """The UAV lands by itself and ignores streamed setpoints from now on."""
        self.fault_landing[i] = True
        self.source[i] = _HL
        goal = self.pos[i].copy()
        goal[2] = 0.0
        self.hl_start[i] = self.pos[i]
        self.hl_goal[i] = goal
        self.hl_t0[i] = t
        self.hl_T[i] = duration_s
        self.hl_landing[i] = True
        self.hl_planner_enabled[i] = True
        self.commander.priority[i] = PRIORITY_HIGHLEVEL  # the UAV's own plan is not overridden

    def fly_away(self, i: int, t: float, vel_m_s) -> None:
        """Fault: the UAV ignores streamed setpoints and flies off at vel_m_s (a Flow-deck flyaway)."""
        self.fault_landing[i] = True  # streamed setpoints are ignored from now on
        self.source[i] = _LOW
        self.sp_kind[i] = _VEL
        self.sp_vel[i] = vel_m_s
        self.sp_pos[i] = self.pos[i]
        self.sp_time[i] = np.inf  # no watchdog: the fault keeps commanding it
        self.commander.stamp_t[i] = np.inf

    def drain_battery(self, i: int, volts: float) -> None:
        self.extra_drain_v[i] += volts

    def add_drift(self, i: int, offset_m) -> None:
        self.drift[i] += np.asarray(offset_m, float)

    # --- readouts -------------------------------------------------------------------------

    def estimate(self, noise: bool = True) -> tuple[np.ndarray, np.ndarray]:
        """(pos, vel) estimates of all UAVs in their estimator frames."""
        pos = self.pos - self.est_origin + self.drift
        vel = self.vel.copy()
        if np.count_nonzero(self.est_nan):
            pos[self.est_nan] = np.nan
            vel[self.est_nan] = np.nan
        if noise and not self.ideal:
            c = self.cfg
            pos = pos + self.rng.normal(0.0, c.est_noise_pos_m, pos.shape) if c.est_noise_pos_m else pos
            vel = vel + self.rng.normal(0.0, c.est_noise_vel_m_s, vel.shape) if c.est_noise_vel_m_s else vel
        return pos, vel

    @property
    def is_flying(self) -> np.ndarray:
        """The supervisor's "is flying" (Flying or WarningLevelOut): thrust above idle within the last 2 s."""
        return self.supervisor.is_flying

    # --- physics --------------------------------------------------------------------------

    def _hl_state(self, t: float, idx: np.ndarray):
        T = self.hl_T[idx]
        tau = np.clip((t - self.hl_t0[idx]) / np.where(T > 0, T, 1.0), 0.0, 1.0)
        tau = np.where(T > 0, tau, 1.0)
        s = tau**3 * (10 - 15 * tau + 6 * tau * tau)
        ds = 30 * tau**2 * (1 - tau) ** 2 / np.where(T > 0, T, 1.0)
        dds = 60 * tau * (1 - tau) * (1 - 2 * tau) / np.where(T > 0, T * T, 1.0)
        d = self.hl_goal[idx] - self.hl_start[idx]
        return (self.hl_start[idx] + d * s[:, None], d * ds[:, None], d * dds[:, None], tau >= 1.0)

    def _targets(self, t: float):
        """Setpoint (pos, vel ff, acc ff) and a 'hold z only' mask for every UAV at time t."""
        sp_p, sp_v, sp_a = self.sp_pos.copy(), self.sp_vel.copy(), self.sp_acc.copy()
        low = self._supervise(t)
        level = low & self._sup_level
        self.leveled = level
        vel_mode = low & (self.sp_kind == _VEL)
        hl = (self.source == _HL).nonzero()[0]
        if len(hl):
            p, v, a, done = self._hl_state(t, hl)
            sp_p[hl], sp_v[hl], sp_a[hl] = p, v, a
            finished_landing = done & self.hl_landing[hl] & (self.pos[hl, 2] < 0.03)
            if np.count_nonzero(finished_landing):
                off = hl[finished_landing]
                self.motors_on[off] = False
                self.source[off] = _NONE
            relaxed = ~np.isnan(self.relaxed_at[hl]) & (t - np.nan_to_num(self.relaxed_at[hl]) > HANDOVER_GRACE_S)
            if np.count_nonzero(relaxed):  # handed back with no HL command: the planner outputs motors-off
                off = hl[relaxed]
                self.motors_on[off] = False
                self.source[off] = _NONE
                self.relaxed_at[off] = np.nan
        return sp_p, sp_v, sp_a, level, vel_mode

    def _supervise(self, t: float) -> np.ndarray:
        return supervise(self, t)

    def step_to(self, t_s: float) -> None:
        """Advance the physics to absolute time t_s."""
        dt_total = t_s - self.t_s
        if dt_total <= 0:
            return
        c = self.cfg
        if np.count_nonzero(self.drift_vel):
            self.drift += np.where(self.motors_on[:, None], self.drift_vel * dt_total, 0.0)
        if not self.ideal and c.est_drift_m_sqrt_s > 0:
            flying = self.motors_on[:, None]
            step = self.rng.normal(0.0, c.est_drift_m_sqrt_s * np.sqrt(dt_total), (self.n, 3))
            step[:, 2] = 0.0
            self.drift += np.where(flying, step, 0.0)
        if self.ideal:
            self._step_ideal(t_s, dt_total)
        else:
            nsub = max(1, int(np.ceil(dt_total / c.substep_s - 1e-9)))
            h = dt_total / nsub
            for k in range(nsub):
                self._step_pid(self.t_s + (k + 1) * h, h)
        self.t_s = t_s
        on = self.motors_on
        self.flight_time_s[on] += dt_total
        if np.count_nonzero(self.extra_drain_rate_v_per_min):  # a fault; else the update would add 0
            self.extra_drain_v[on] += self.extra_drain_rate_v_per_min[on] * dt_total / 60.0
        self.battery_v = c.battery_full_v - c.battery_drain_v_per_min * self.flight_time_s / 60.0 - self.extra_drain_v
        empty = self.battery_v <= c.battery_empty_v
        if np.count_nonzero(empty):
            self.motors_on[empty] = False
            self.source[empty] = _NONE

    def _ground(self):
        below = self.pos[:, 2] <= 0.0
        if np.count_nonzero(below):
            rest = below & ~self.motors_on
            falling = rest & (self.vel[:, 2] < -1.0)
            self.tumbled |= falling & self.motor_failed
            # In place through views and where= (half the cost of masked row writes; a UAV that
            # has failed rests here every step for the rest of the run).
            self.pos[:, 2][below] = 0.0
            vz = self.vel[:, 2]
            np.maximum(vz, 0.0, out=vz, where=below)
            np.copyto(self.vel, 0.0, where=rest[:, None])
            np.copyto(self.acc, 0.0, where=rest[:, None])

    def _step_ideal(self, t_s: float, dt: float) -> None:
        sp_p, sp_v, sp_a, level, vel_mode = self._targets(self.t_s)
        on = self.motors_on
        a = sp_a if np.count_nonzero(on) == len(on) else np.where(on[:, None], sp_a, FREE_FALL_M_S2)
        low = self.source == _LOW
        pos_kind = low & (self.sp_kind == _POS)
        if np.count_nonzero(pos_kind):  # no acceleration to follow: a first-order position follower
            self.vel[pos_kind] = self.cfg.pos_gain_xy_1_s * (sp_p[pos_kind] - self.pos[pos_kind])
            a[pos_kind] = 0.0
        if np.count_nonzero(level):  # (a masked write costs ~1 us even when the mask is empty)
            a[level] = 0.0
        self.pos += self.vel * dt + 0.5 * a * dt * dt
        self.vel += a * dt
        self.acc = a
        idx = ((self.source == _HL) & on).nonzero()[0]
        if len(idx):
            p, v, acc, _ = self._hl_state(t_s, idx)
            self.pos[idx], self.vel[idx], self.acc[idx] = p, v, acc
        self.ctrl_target = sp_p
        self._ground()

    def _step_pid(self, t_s: float, h: float) -> None:
        c = self.cfg
        sp_p, sp_v, sp_a, level, vel_mode = self._targets(t_s)
        kp = np.array([c.pos_gain_xy_1_s, c.pos_gain_xy_1_s, c.pos_gain_z_1_s])
        kv = np.array([c.vel_gain_xy_1_s, c.vel_gain_xy_1_s, c.vel_gain_z_1_s])
        v_cmd = kp * (sp_p - self.pos) + sp_v
        if np.count_nonzero(vel_mode):  # (masked writes cost ~1 us each even with an empty mask)
            v_cmd[vel_mode] = sp_v[vel_mode]
        vxy = _row_norm(v_cmd[:, :2])
        over = vxy > c.max_vel_xy_m_s
        if np.count_nonzero(over):
            v_cmd[over, :2] *= (c.max_vel_xy_m_s / vxy[over])[:, None]
        v_cmd[:, 2] = np.clip(v_cmd[:, 2], -c.max_vel_z_m_s, c.max_vel_z_m_s)
        a_cmd = kv * (v_cmd - self.vel) + sp_a
        a_max = G * np.tan(np.radians(c.max_tilt_deg))
        axy = _row_norm(a_cmd[:, :2])
        over = axy > a_max
        if np.count_nonzero(over):
            a_cmd[over, :2] *= (a_max / axy[over])[:, None]
        a_cmd[:, 2] = np.clip(a_cmd[:, 2], -0.8 * G, 1.0 * G)
        if np.count_nonzero(level):
            a_cmd[level, :2] = 0.0  # watchdog: level out, keep height
        self.acc += (a_cmd - self.acc) * min(1.0, h / c.attitude_tau_s)
        off = ~self.motors_on
        if np.count_nonzero(off):
            self.acc[off] = (0.0, 0.0, -G)
        self.vel += self.acc * h
        self.pos += self.vel * h
        self.ctrl_target = sp_p
        self._ground()
