"""A simulated Crazyflie fleet: firmware-like flight, Flow-deck estimate, battery, watchdog, faults.

One vectorised model for N Crazyflies (arrays of shape (N, ...)), stepped to an absolute time.
It is the single model behind every simulated backend: the in-process `sim://` link calls it
directly on a virtual clock, and the CRTP server (`gs mock`) decodes cflib's packets into the
same calls on a real clock.

Flight (`model="crazyflie"`): the firmware's own stabilizer, re-implemented in `firmware/`:
every 1 ms tick the onboard controller (PID by default as on a Crazyflie 2.1, Mellinger when
`set_controller` selects it), power distribution with battery compensation, motors with a lag
and a rigid body with ground contact. Commands become firmware `setpoint_t` rows the way its
commander decodes each packet: position -> modeAbs x/y/z + absolute yaw; full state ->
modeAbs pos/vel/acc + the attitude quaternion (yaw) and rates; velocity world -> modeVelocity;
the high-level planner's output -> modeAbs pos/vel/acc + yaw. The controller sees the ground
truth (the Kalman estimator is not simulated); only the gyro passes the sensor low-pass. The
`sim.*` gains, `substep_s` and `attitude_tau_s` no longer apply to this model.
`model="ideal"` is the paper's own: a double integrator driven by the setpoint's acceleration
(exact for a held acceleration), perfect state; high-level plans are followed exactly.

Commander rules kept from the firmware (its commander, high-level commander and supervisor):
each UAV has the firmware's high-level commander (`firmware.hl_commander`: planner, replies,
refusals), ticked at 100 Hz of uptime and set at high-level priority. A streamed setpoint takes the
higher CRTP priority and stops the plan; `notify_setpoint_stop` tells the commander the state and
relaxes the priority, so its next tick outputs its plan if a high-level command came first, else
the null setpoint (motors off). A streamed setpoint older than 0.5 s levels the UAV (roll/pitch
zero, height kept), older than 2 s cuts the motors and locks it; the high-level `stop` and the stop
setpoint cut the motors; emergency stop cuts and latches. There is no watchdog under the high-level
commander. A high-level landing cuts the motors on the tick its time is up, whatever the height.
The firmware's supervisor (`firmware.supervisor`, 25 Hz; `fleet_firmware.py`) decides what may
run: while flying, a setpoint older than 0.5 s levels the UAV, older than 2 s locks it (the
high-level commander restamps its setpoints while its planner is enabled); outside Arming..Landed
the motors are blocked, and while it cannot fly a high-level plan is stopped and high-level
commands answer EBUSY; "is flying" is thrust-based with 2 s hysteresis; arming per `sim.platform`,
behaviour per `sim.firmware` (`firmware.versions`). One commander (`firmware.commander`) holds
each UAV's setpoint priority and stamp; `priority` is its array.

Estimate: in the world frame when the estimator was reset with kalman.initialX/Y/Z (the default),
otherwise in the UAV's local frame whose origin is where it was at reset. Gaussian noise per read,
and an xy random-walk drift like the Flow deck's.
"""

from __future__ import annotations

import enum
import logging
import math

import numpy as np

from gs_drivers.sim.crazyflie.firmware import layout as fw
from gs_drivers.sim.crazyflie.firmware import supervisor as fw_supervisor
from gs_drivers.sim.crazyflie.firmware.commander import PRIORITY_CRTP
from gs_drivers.sim.crazyflie.firmware.hl_commander import HlCommander, HlOutput
from gs_drivers.sim.crazyflie.firmware.jit import numba_loaded
from gs_drivers.sim.crazyflie.firmware.planner import PlanState, warm_up
from gs_drivers.sim.crazyflie.fleet_firmware import init_firmware, supervise

# numba loads only for model="crazyflie" (the stabilizer's kernels) or a large fleet: an ideal fleet's
# supervisor and planner run the same kernels as plain Python / numpy (bit for bit the compiled ones), which
# spares a `gs sim` of a few ideal UAVs numba's import and first dispatch (~1 s of CPU), at ~0.1 ms a tick
# more; once numba is loaded in the process (a campaign worker's second run), the compiled ones again.
COMPILED_MIN_UAVS = 16  # an ideal fleet this large runs the compiled supervisor and planner

log = logging.getLogger(__name__)

G = 9.81
FREE_FALL_M_S2 = np.array([0.0, 0.0, -G])  # what an unpowered UAV does (the ideal model)
FREE_FALL_M_S2.setflags(write=False)
TICK_S = 0.001  # the stabilizer's tick (firmware.stabilizer.TICK_S)
CHUNK_TICKS = 10  # setpoints are rebuilt every 10 ms while a high-level plan runs (the HL's 100 Hz)
LONG_CHUNK_TICKS = 50  # ... else at least every 50 ms (the watchdog's thresholds are 0.5 and 2 s)
CONTROLLERS = {"pid": fw.CONTROLLER_PID, "mellinger": fw.CONTROLLER_MELLINGER}
HL_RATE_HZ = 100  # the firmware evaluates the high-level commander on every 10th 1 kHz stabilizer tick
_PRIO_HL, _PRIO_CRTP = 1, 2  # commander.h COMMANDER_PRIORITY_* (firmware.commander)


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
_IDLE = int(PlanState.IDLE)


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
        self._rows = np.arange(n)  # every UAV's row, in order
        self.cfg = cfg
        self.ideal = cfg.model == "ideal"
        # the firmware kernels by numba (see above); the results are the same either way
        self.compiled = not self.ideal or n >= COMPILED_MIN_UAVS or numba_loaded()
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
        # High-level commander (`firmware.hl_commander`), one per UAV, in the model's frame, on the
        # firmware's uptime (t - boot_s). The commander's priority decides which setpoint the stabilizer
        # gets; hl_sp_* hold the high-level commander's last accepted setpoint (held between its ticks).
        self.boot_s = float(t0_s)
        if self.compiled:
            warm_up()
        self.hl = [HlCommander(compiled=self.compiled) for _ in range(n)]
        self.hl_state = np.zeros(n, int)  # mirror of each planner's state (PlanState)
        self.hl_tick = -1  # index of the last high-level tick run
        self.hl_sp_pos = p0.copy()
        self.hl_sp_vel = np.zeros((n, 3))
        self.hl_sp_acc = np.zeros((n, 3))
        self.hl_sp_yaw_deg = np.zeros(n)
        # Faults owned by the UAV itself.
        self.fault_landing = np.zeros(n, bool)
        self.flyaway_t0 = np.full(n, np.nan)  # fault: since when the UAV flies off on its own (nan: never)
        self._flying_away = False  # any flyaway_t0 set (skips its mask on every step)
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
        # The onboard controller per UAV (stabilizer.controller), and the firmware's own state.
        self.controller = np.full(n, fw.CONTROLLER_PID, np.int64)
        init_firmware(self, cfg, t0_s)  # supervisor, commander, Kalman variances
        self.priority = self.commander.priority  # one priority per UAV: the commander's (same array)
        if not self.ideal:
            self._init_firmware(p0)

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
        self._low_priority(np.array([i]))
        if not self.motors_on[i]:
            self.motors_on[i] = True
        self.leveled[i] = False

    def set_position(self, i: int, t: float, pos_m, yaw_deg: float = 0.0) -> None:
        self._low_level(i, t, _POS, pos_m, (0, 0, 0), (0, 0, 0))
        self.yaw_deg[i] = yaw_deg

    def set_full_state(self, i: int, t: float, pos_m, vel_m_s, acc_m_s2, yaw_deg: float | None = None) -> None:
        """yaw_deg: the packet's attitude quaternion as a yaw (None keeps the last one; gs sends 0)."""
        self._low_level(i, t, _FULL, pos_m, vel_m_s, acc_m_s2)
        if yaw_deg is not None:
            self.yaw_deg[i] = yaw_deg

    def set_velocity_world(self, i: int, t: float, vel_m_s) -> None:
        self._low_level(i, t, _VEL, self.pos[i], vel_m_s, (0, 0, 0))

    def set_full_state_batch(self, idx: np.ndarray, t: float, pos_m, vel_m_s, acc_m_s2) -> None:
        ignores = (self.locked | self.motor_failed | self.fault_landing)[idx]  # as `_accepts_low_level`
        if np.count_nonzero(ignores):
            ok = ~ignores
            idx, pos_m, vel_m_s, acc_m_s2 = idx[ok], pos_m[ok], vel_m_s[ok], acc_m_s2[ok]
        elif len(idx) == self.n and not np.count_nonzero(idx != self._rows):
            self._full_state_all(t, pos_m, vel_m_s, acc_m_s2)  # every UAV in order (the usual tick)
            return
        self.sp_kind[idx] = _FULL
        self.sp_pos[idx] = pos_m
        self.sp_vel[idx] = vel_m_s
        self.sp_acc[idx] = acc_m_s2
        self.sp_time[idx] = t
        self.commander.set_setpoint_batch(idx, t, PRIORITY_CRTP)
        self.hl_planner_enabled[idx] = True
        self.relaxed_at[idx] = np.nan
        self.source[idx] = _LOW
        self._low_priority(idx)
        self.motors_on[idx] = True
        self.leveled[idx] = False

    def _full_state_all(self, t: float, pos_m, vel_m_s, acc_m_s2) -> None:
        """`set_full_state_batch` for every UAV, none ignoring it: the same writes as whole arrays."""
        self.sp_kind[:] = _FULL
        self.sp_pos[:] = pos_m
        self.sp_vel[:] = vel_m_s
        self.sp_acc[:] = acc_m_s2
        self.sp_time[:] = t
        cmd = self.commander
        taken = PRIORITY_CRTP >= cmd.priority  # commanderSetSetpoint, as Commander.set_setpoint_batch
        if np.count_nonzero(taken) == self.n:
            cmd.stamp_t[:] = t
            cmd.priority[:] = PRIORITY_CRTP
        else:
            cmd.stamp_t[taken] = t
            cmd.priority[taken] = PRIORITY_CRTP
        self.hl_planner_enabled[:] = True
        self.relaxed_at[:] = np.nan
        self.source[:] = _LOW
        self._low_priority(self._rows)
        self.motors_on[:] = True
        self.leveled[:] = False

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

    # --- the high-level commander ---------------------------------------------------------------

    def _low_priority(self, idx: np.ndarray) -> None:
        """commanderSetSetpoint at CRTP priority: the streamed setpoint wins and stops the planner."""
        self.priority[idx] = _PRIO_CRTP
        flying = idx[self.hl_state[idx] != _IDLE]
        if not len(flying):
            return
        for i in flying:
            self.hl[i].planner.stop()
        self.hl_state[flying] = _IDLE

    def hl_commander(self, i: int) -> HlCommander:
        """UAV i's high-level commander (its trajectory memory is the memory port's MEM_TYPE_TRAJ)."""
        return self.hl[i]

    def uptime_s(self, t: float) -> float:
        return t - self.boot_s

    def _hl_blocked(self) -> np.ndarray:
        """Where the supervisor forbids flying: the high-level commander refuses (EBUSY) and stops.
        The firmware blocks it on !supervisorCanFly() (2026.08; 2025.12: !supervisorAreMotorsAllowedToRun());
        the model's own faults (failed motors, an empty battery) block it too."""
        blocked = self.locked | self.motor_failed | self.tumbled | (self.battery_v <= self.cfg.battery_empty_v)
        return blocked | ~self.supervisor.can_fly

    def hl_packet(self, i: int, t: float, payload: bytes) -> bytes:
        """A high-level commander packet (port 8) at time t, in the model's frame: the firmware's reply."""
        hl = self.hl[i]
        if hl.planner.is_stopped or hl.planner.is_disabled:  # the last state it saw (its 100 Hz tick copies it)
            hl.tell_state(self.pos[i], self.vel[i], self.yaw_deg[i])
        hl.block(bool(self._hl_blocked()[i]))
        self.hl_planner_enabled[i] = True  # any high-level command enables the planner (it then stamps)
        reply = hl.handle_packet(payload, self.uptime_s(t))
        self.hl_state[i] = int(hl.state)
        return reply

    def notify_setpoint_stop(self, i: int, t: float) -> None:
        """commanderRelaxPriority: the high-level commander takes the state as its last setpoint and the
        priority drops; its next tick outputs its plan, or the null setpoint (motors off) if it has none."""
        self.hl[i].tell_state(self.pos[i], self.vel[i], self.yaw_deg[i])
        self.commander.relax(i)  # priority to LOWEST (= high level)
        self.relaxed_at[i] = t

    def _hl_plan(self, i, t, payload) -> int:
        """Send one high-level command; its errno (0 done, 1 refused by the planner, 16 EBUSY)."""
        return self.hl_packet(i, t, payload)[3]

    def hl_takeoff(self, i: int, t: float, height_m: float, duration_s: float) -> int:
        return self._hl_plan(i, t, HlCommander.takeoff_packet(height_m, duration_s))

    def hl_land(self, i: int, t: float, height_m: float, duration_s: float) -> int:
        return self._hl_plan(i, t, HlCommander.land_packet(height_m, duration_s))

    def hl_go_to(self, i: int, t: float, pos_m, duration_s: float, yaw_rad: float = 0.0, relative=False) -> int:
        return self._hl_plan(i, t, HlCommander.go_to_packet(pos_m, yaw_rad, duration_s, relative))

    def hl_stop(self, i: int, t: float) -> None:
        """The high-level stop: its next tick outputs the null setpoint, unless a streamed setpoint has priority."""
        self._hl_plan(i, t, HlCommander.stop_packet())

    def emergency_stop(self, i: int, t: float) -> None:
        """Emergency stop: latched in the supervisor (ExceptFreeFall, then Locked at its next 25 Hz
        ticks); the motors are cut here at once, at most 40 ms before the firmware would."""
        self.supervisor.emergency_stop(i)
        self.source[i] = _NONE
        self.motors_on[i] = False
        self.locked[i] = True

    def set_controller(self, i: int, kind) -> None:
        """stabilizer.controller: "pid" | "mellinger" (or the firmware's id, 0 = auto = PID)."""
        cid = CONTROLLERS[kind] if isinstance(kind, str) else int(kind)
        cid = fw.CONTROLLER_PID if cid == fw.CONTROLLER_AUTO else cid
        if cid not in CONTROLLERS.values():
            raise ValueError(f"unknown controller {kind!r}")
        if self.ideal:
            self.controller[i] = cid
            return
        self._stab.set_controller(i, cid)  # self.controller is a view of its ids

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
        self.hl[i].block(True)
        self.hl_state[i] = int(self.hl[i].state)

    def fail_land(self, i: int, t: float, duration_s: float = 2.0) -> None:
        """The UAV lands by itself and ignores streamed setpoints from now on."""
        self.fault_landing[i] = True
        hl = self.hl[i]
        hl.tell_state(self.pos[i], self.vel[i], self.yaw_deg[i])
        hl.planner.stop()
        hl.planner.land(
            self.pos[i], np.radians(self.yaw_deg[i]), 0.0, np.radians(self.yaw_deg[i]), duration_s, self.uptime_s(t)
        )
        self.hl_state[i] = int(hl.state)
        self.priority[i] = _PRIO_HL
        self.hl_planner_enabled[i] = True

    def fly_away(self, i: int, t: float, vel_m_s) -> None:
        """Fault: the UAV ignores streamed setpoints and flies off at vel_m_s (a Flow-deck flyaway)."""
        self.fault_landing[i] = True  # streamed setpoints are ignored from now on
        self.source[i] = _LOW
        self._low_priority(np.array([i]))
        self.sp_kind[i] = _VEL
        self.sp_vel[i] = vel_m_s
        self.sp_pos[i] = self.pos[i]
        self.sp_time[i] = np.inf  # no watchdog: the fault keeps commanding it
        self.commander.stamp_t[i] = np.inf
        if not self.ideal:  # the firmware's controllers: an absolute setpoint moving at vel_m_s (Mellinger
            self.sp_kind[i] = _FULL  # ignores velocity-mode setpoints), from where the UAV is now
            self.flyaway_t0[i] = t
            self._flying_away = True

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
        """The high-level plans of UAVs idx at time t, evaluated exactly (no tick, no state change):
        (pos, vel, acc, finished) as today's callers want them."""
        up = self.uptime_s(t)
        p, v, a = self.hl_sp_pos[idx].copy(), self.hl_sp_vel[idx].copy(), self.hl_sp_acc[idx].copy()
        done = np.ones(len(idx), bool)
        if abs(up - self.hl_tick / HL_RATE_HZ) < 1e-6:  # a tick at t just sampled the plans: reuse them
            for k, i in enumerate(idx):
                done[k] = self.hl[i].is_finished(up)
            return p, v, a, done
        for k, i in enumerate(idx):
            ev = self.hl[i].peek(up)
            if ev is not None:
                p[k], v[k], a[k] = ev.pos, ev.vel, ev.acc
                done[k] = self.hl[i].is_finished(up)
        return p, v, a, done

    def _hl_ticks(self, t: float) -> None:
        """Run the high-level commander's 100 Hz tick if one fell due by t (crtpCommanderHighLevelGetSetpoint
        then commanderSetSetpoint at HL priority, as the stabilizer does)."""
        k = math.floor((t - self.boot_s) * HL_RATE_HZ + 1e-9)
        if k <= self.hl_tick:
            return
        self.hl_tick = k
        up = k / HL_RATE_HZ
        idle = _IDLE
        planning = self.hl_state != idle
        if not np.count_nonzero(planning) and not np.count_nonzero(
            (self.priority <= _PRIO_HL) & (self.source != _NONE)
        ):
            return  # no plan and no streamed setpoint to replace (the usual tracking tick): nothing changes
        busy = planning.nonzero()[0]
        blocked = self._hl_blocked()
        for i in busy:
            hl = self.hl[i]
            if blocked[i]:
                hl.block(True)  # not allowed to fly: plan stopped, no setpoint
            else:
                kind, ev = hl.setpoint(up, self.pos[i], self.vel[i], self.yaw_deg[i])
                if kind == HlOutput.FLY and self.priority[i] <= _PRIO_HL:
                    self.priority[i] = _PRIO_HL
                    self.hl_sp_pos[i], self.hl_sp_vel[i], self.hl_sp_acc[i] = ev.pos, ev.vel, ev.acc
                    self.hl_sp_yaw_deg[i] = np.degrees(float(ev.yaw))
                    self.source[i] = _HL
                    self.motors_on[i] = True
                    self.relaxed_at[i] = np.nan
            self.hl_state[i] = int(hl.state)
        # A stopped planner outputs the null setpoint; it wins where nothing of higher priority holds.
        null = (self.hl_state == idle) & (self.priority <= _PRIO_HL) & (self.source != _NONE) & ~blocked
        if np.count_nonzero(null):
            self.priority[null] = _PRIO_HL
            self.source[null] = _NONE
            self.motors_on[null] = False
            self.relaxed_at[null] = np.nan

    def _targets(self, t: float):
        """Setpoint (pos, vel ff, acc ff) and a 'hold z only' mask for every UAV at time t."""
        sp_p, sp_v, sp_a = self.sp_pos.copy(), self.sp_vel.copy(), self.sp_acc.copy()
        low = self._supervise(t)
        level = low & self._sup_level
        self.leveled = level
        if self._flying_away:
            away = ~np.isnan(self.flyaway_t0)
            sp_p[away] = self.sp_pos[away] + self.sp_vel[away] * (t - self.flyaway_t0[away])[:, None]
        self._hl_ticks(t)
        hl = (self.source == _HL).nonzero()[0]
        if len(hl):
            sp_p[hl], sp_v[hl], sp_a[hl] = self.hl_sp_pos[hl], self.hl_sp_vel[hl], self.hl_sp_acc[hl]
        return sp_p, sp_v, sp_a, level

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
        n_on = np.count_nonzero(self.motors_on)
        if not self.ideal and c.est_drift_m_sqrt_s > 0:
            step = self.rng.normal(0.0, c.est_drift_m_sqrt_s * np.sqrt(dt_total), (self.n, 3))
            step[:, 2] = 0.0
            if n_on == self.n:  # every UAV flying: np.where would select every step
                self.drift += step
            else:
                self.drift += np.where(self.motors_on[:, None], step, 0.0)
        if self.ideal:
            self._step_ideal(t_s, dt_total)
        else:
            self._step_firmware(t_s)
        self.t_s = t_s
        self._supervise(t_s)  # the supervisor's ticks due by t_s (its state is read between steps)
        on = self.motors_on
        if np.count_nonzero(on) == self.n:
            self.flight_time_s += dt_total
        else:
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
        sp_p, sp_v, sp_a, level = self._targets(self.t_s)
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
        self._hl_ticks(t_s)  # a plan started in this step is followed from its first tick on
        on = self.motors_on
        idx = ((self.source == _HL) & on).nonzero()[0]
        if len(idx):
            p, v, acc, done = self._hl_state(t_s, idx)
            # A finished plan holds still (the firmware's end sample has no velocity); its sample at exactly
            # the end carries float32 rounding (~1e-6 m/s) that this double integrator would keep forever.
            v[done], acc[done] = 0.0, 0.0
            self.pos[idx], self.vel[idx], self.acc[idx] = p, v, acc
        self.ctrl_target = sp_p
        self._ground()

    # --- the firmware model (model="crazyflie") --------------------------------------------

    def _init_firmware(self, p0: np.ndarray) -> None:
        from gs_drivers.sim.crazyflie.firmware.physics import default_params
        from gs_drivers.sim.crazyflie.firmware.setpoints import SRC_HL, SRC_LOW, fill_setpoints
        from gs_drivers.sim.crazyflie.firmware.stabilizer import StabilizerArrays, select_run_ticks

        assert (SRC_HL, SRC_LOW) == (_HL, _LOW)
        self._run_ticks = select_run_ticks(self.n)  # parallel over UAVs for a large fleet
        self._fill_setpoints = fill_setpoints
        self._stab = StabilizerArrays(p0)
        self.controller = self._stab.ctrl_id
        self._phys = default_params()
        self._phys_t = self.t_s  # the physics runs on whole 1 ms ticks from here
        self.quat = self._stab.quat  # (N, 4) x, y, z, w body -> world
        self.omega = self._stab.omega  # (N, 3) body rates [rad/s]
        self.pwm = self._stab.pwm  # (N, 4) motor ratios M1..M4
        self._warm_up_firmware()

    def _warm_up_firmware(self) -> None:
        """Compile (or load from numba's cache) the kernels now, with this fleet's own arrays and no ticks:
        a cold compile takes half a minute and must not fall on a flying UAV's first tick."""
        import time

        t0 = time.perf_counter()
        a = self._stab
        self._fill_setpoints(
            a.sp, self.sp_pos, self.sp_vel, self.sp_acc, self.leveled, self.motors_on, self.source, self.sp_kind,
            self.yaw_deg,
        )  # fmt: skip
        self._run_ticks(0, a.tick, a.ctrl_id, a.sp, a.pid_state, a.mel_state, a.ctl, a.st, a.gyro_lpf,
                        self.pos, self.vel, self.acc, a.quat, a.omega, a.motor_f, a.pwm, a.enabled,
                        self.battery_v, a.vbat_filt, self._phys, a.impact)  # fmt: skip
        took_s = time.perf_counter() - t0
        if took_s > 2.0:
            log.info("compiled the simulated Crazyflie's stabilizer in %.0f s (cached for the next runs)", took_s)

    def _firmware_setpoints(self, t: float) -> None:
        """setpoint_t rows for every UAV at time t, as the firmware's commander would hold them."""
        sp_p, sp_v, sp_a, level = self._targets(t)
        on = self.motors_on
        self._fill_setpoints(self._stab.sp, sp_p, sp_v, sp_a, level, on, self.source, self.sp_kind, self.yaw_deg)
        self._stab.enabled[:] = on & ~self.motor_failed & ~self.locked
        self.ctrl_target = sp_p

    def _step_firmware(self, t_s: float) -> None:
        """Run the stabilizer's 1 ms ticks up to t_s, rebuilding the setpoints every CHUNK_TICKS."""
        a = self._stab
        todo = int(np.floor((t_s - self._phys_t) / TICK_S + 1e-6))
        run_ticks = self._run_ticks
        while todo > 0:
            # The high-level planner runs at 100 Hz; streamed setpoints hold between commands.
            k = min(todo, CHUNK_TICKS if np.count_nonzero(self.source == _HL) else LONG_CHUNK_TICKS)
            self._firmware_setpoints(self._phys_t)
            run_ticks(k, a.tick, a.ctrl_id, a.sp, a.pid_state, a.mel_state, a.ctl, a.st, a.gyro_lpf,
                      self.pos, self.vel, self.acc, a.quat, a.omega, a.motor_f, a.pwm, a.enabled,
                      self.battery_v, a.vbat_filt, self._phys, a.impact)  # fmt: skip
            self._phys_t += k * TICK_S
            todo -= k
        hard = a.impact < -1.0
        if np.count_nonzero(hard):  # an unpowered fall onto the floor tumbles it
            self.tumbled |= hard & self.motor_failed
            a.impact[:] = 0.0
