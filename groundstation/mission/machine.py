"""The mission: connect → preflight → take off → track → land, around one fixed-rate tick.

Every tick: read one snapshot of the swarm, estimate the target, supervise (detect failures from
what is observed: estimate age, supervisor flags, altitude, NaN), compute every command from that
one snapshot with the pure controller, send one setpoint batch, hand a `TickRecord` to the
recorders. A UAV that fails leaves `active`; the controller simply sees a smaller swarm.

Scripted failures (`failure.at_s`) are injected through the swarm link (`inject_fault`) so that the
mission has to notice them the same way it would notice a real one.
"""

from __future__ import annotations

import collections
import logging
import queue
import threading
from array import array
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from groundstation.core.clock import Clock
from groundstation.core.controller import AUTO_ALL_PAIRS_UP_TO, ControlParams, control
from groundstation.core.formation import settled_radius_m
from groundstation.core.interfaces import SwarmLink, TargetSource
from groundstation.core.records import MODE_CODES, Event, Recorder, TickRecord
from groundstation.core.safety import Fence, close_pairs, limit_setpoints, preflight_checks
from groundstation.core.scheduler import Scheduler
from groundstation.core.setpoints import (
    Reference,
    hold_setpoints,
    measured_setpoints,
    reference_setpoints,
    step_reference,
)
from groundstation.core.types import SetpointBatch, SwarmSnapshot, TargetState, UavMode

log = logging.getLogger(__name__)


def failed_obstacles(pos_m: np.ndarray, age_s: np.ndarray, out_of_formation: np.ndarray, cfg) -> np.ndarray | None:
    """Positions of UAVs out of the formation (failed, landing) that may still be in the air:
    seen above the floor and heard recently, or unheard for less than safety.lost_obstacle_s
    (a silent Crazyflie hovers until its watchdog cuts it). Pure: `gs replay --recompute` uses it."""
    sc = cfg.safety
    if not sc.avoid_failed_uavs or not np.count_nonzero(out_of_formation):
        return None
    up = np.isfinite(pos_m).all(axis=1) & (pos_m[:, 2] > cfg.detection.landed_z_m)
    keep = out_of_formation & up & (age_s <= max(sc.lost_obstacle_s, cfg.detection.stale_s))
    return pos_m[keep] if np.count_nonzero(keep) else None


def _concat(a: SetpointBatch, b: SetpointBatch) -> SetpointBatch:
    return SetpointBatch(
        a.names + b.names,
        a.kind,
        np.concatenate([a.pos_m, b.pos_m]),
        np.concatenate([a.vel_m_s, b.vel_m_s]),
        np.concatenate([a.acc_m_s2, b.acc_m_s2]),
        np.concatenate([a.yaw_deg, b.yaw_deg]),
    )


def _finite(a: np.ndarray) -> np.ndarray:
    """`a` with non-finite entries (UAVs never heard from) set to 0."""
    ok = np.isfinite(a)
    return a if np.count_nonzero(ok) == ok.size else np.where(ok, a, 0.0)


AIRBORNE_MODES = (UavMode.TAKING_OFF, UavMode.TRACKING, UavMode.HOLDING)


def _mode_table(*modes: UavMode) -> np.ndarray:
    table = np.array([m in modes for m in UavMode], bool)
    table.setflags(write=False)
    return table


class _In:
    """Sets of modes as look-up tables on the mode codes: `table[codes]` says which UAVs are in the
    set. Fixed tables, not tuples of enums, because masks are taken about ten times a tick and
    hashing the enum members to find a table cost more than the look-up itself."""

    IDLE = _mode_table(UavMode.IDLE)
    TAKING_OFF = _mode_table(UavMode.TAKING_OFF)
    TRACKING = _mode_table(UavMode.TRACKING)
    HOLDING = _mode_table(UavMode.HOLDING)
    FAILED = _mode_table(UavMode.FAILED)
    LANDING = _mode_table(UavMode.LANDING)
    AIRBORNE = _mode_table(*AIRBORNE_MODES)
    WATCHED = _mode_table(*AIRBORNE_MODES, UavMode.LANDING)  # supervised for failures
    FORMATION = _mode_table(UavMode.TRACKING, UavMode.HOLDING)  # in the controller's sum
    OUT_OF_FORMATION = _mode_table(UavMode.FAILED, UavMode.LANDING)  # obstacles while still up
    LANDED_OR_FAILED = _mode_table(UavMode.LANDED, UavMode.FAILED)


def out_of_formation(mode_codes: np.ndarray) -> np.ndarray:
    """Which UAVs (trace.MODE_CODES per UAV) are failed or landing: obstacles while still up."""
    return _In.OUT_OF_FORMATION[mode_codes]


ALTITUDE_REACHED_M = 0.07
SEPARATION_HYSTERESIS = 1.2  # a close pair is cleared only 20 % beyond safety.min_separation_m
EVENTS_KEPT = 10_000  # events held in memory for MissionResult (the log keeps all of them)


@dataclass
class MissionResult:
    completed: bool  # reached the end and landed everything it could
    aborted_reason: str | None
    connect_errors: dict[str, str]
    final_modes: dict[str, UavMode]
    failures: list[dict] = field(default_factory=list)
    events: list[Event] = field(default_factory=list)
    t_track0_s: float = float("nan")
    timing: dict = field(default_factory=dict)
    preflight: dict = field(default_factory=dict)  # name -> [{name, ok, detail}, ...]
    recording_errors: list[str] = field(default_factory=list)
    signals: list[str] = field(default_factory=list)  # SIGINT/SIGTERM received during the run (gs fly)


class Mission:
    """One flight. `stop_event` set from outside (Ctrl-C) ends tracking early and lands everyone."""

    def __init__(
        self,
        config,
        link: SwarmLink,
        target: TargetSource,
        clock: Clock,
        recorders: list[Recorder] = (),
        stop_event: threading.Event | None = None,
        uav_truth: Callable[[], np.ndarray] | None = None,
        target_truth: Callable[[float], TargetState] | None = None,
        on_track_start: list[Callable[[float], None]] = (),
        on_connected: list[Callable[[], object]] = (),
    ):
        """`uav_truth` / `target_truth`: ground truth from a simulated world, for metrics only.
        `on_track_start`: called with the clock time when tracking starts (e.g. arm timed faults).
        `on_connected`: called once the links are up, before the first tick (e.g. settle the heap)."""
        self.cfg = config
        self.link = link
        self.target = target
        self.clock = clock
        self.recorders = list(recorders)
        self.stop_event = stop_event or threading.Event()
        self.names = tuple(link.names)
        self._index = {nm: i for i, nm in enumerate(self.names)}
        n = len(self.names)
        self.modes = [UavMode.IDLE] * n
        self._codes = np.full(n, MODE_CODES[UavMode.IDLE], int)
        self.params = ControlParams.from_config(config.controller, len(self.names))
        self.dt_s = 1.0 / config.scheduler.rate_hz
        self.reference: Reference | None = None
        self.hold_pos = np.zeros((n, 3))
        self.phase = "connect"
        self.phase_t0 = 0.0
        self.t_track0: float | None = None
        # The latest events, for the run's result; the log and the recorders get every one. Bounded,
        # so a long flight with a noisy alarm (100 UAVs near the separation threshold) stays flat.
        self.events: collections.deque[Event] = collections.deque(maxlen=EVENTS_KEPT)
        self.failures: dict[str, dict] = {}
        self.fault_injected = False
        self.connect_errors: dict[str, str] = {}
        self.target_stale_since: float | None = None
        self.tick = 0
        self._uav_truth = uav_truth
        self._target_truth = target_truth
        self._on_track_start = list(on_track_start)
        self._on_connected = list(on_connected)
        self.latency_s = array("d")  # state received -> setpoint handed to the link, per tick (8 B each)
        self._last_work_s = 0.0
        init = np.array([config.uavs[nm].initial_pos_m for nm in self.names], float)
        self.fence = Fence.from_config(
            config.safety.fence, init, config.controller.altitude_m, self._formation_radius_m(init)
        )
        self.prev_sp = np.full((n, 3), np.nan)  # last position setpoint sent, per UAV
        self.limited = np.zeros(n, bool)  # a safety limit touched this UAV's last setpoint
        self.operator_hold = np.zeros(n, bool)
        self.last_pos = np.full((n, 3), np.nan)
        self.low_battery_since = np.full(n, np.nan)
        self.close_pairs: set[tuple[int, int]] = set()
        self.collision_pairs: set[tuple[int, int]] = set()
        self.requests: queue.Queue = queue.Queue()
        self.preflight_report: dict[str, list] = {}
        self.land_t0 = -np.inf
        self._crit_v = np.array([config.uav_type(nm).battery_critical_v for nm in self.names])
        self._jump2 = config.safety.estimate_jump_m**2
        self.stop_at = np.full(n, np.inf)  # motors off at this time for UAVs that cannot confirm a landing

    # --- helpers ------------------------------------------------------------------------------

    def _formation_radius_m(self, init_m: np.ndarray) -> float:
        """For the fence's auto_grow: how far from the target the settled formation reaches. Up to
        AUTO_ALL_PAIRS_UP_TO UAVs it is the paper's ring (< 1 m with the defaults, and config's ring
        check refuses a fence it does not fit), so only larger swarms are relaxed."""
        if not self.cfg.safety.fence.auto_grow or len(init_m) <= AUTO_ALL_PAIRS_UP_TO:
            return 0.0
        return settled_radius_m(init_m, self.params, self.cfg.controller.max_speed_m_s)

    def _emit(self, t_s: float, kind: str, uav: str | None, message: str, level: str = "info") -> None:
        ev = Event(t_s, kind, uav, message, level)
        self.events.append(ev)
        getattr(log, "warning" if level != "info" else "info")("%s %s", kind, message)
        for r in self.recorders:
            r.event(ev)

    def _set_mode(self, i: int, mode: UavMode, t_s: float, why: str = "") -> None:
        if self.modes[i] is mode:
            return
        old = self.modes[i]
        self.modes[i] = mode
        self._codes[i] = MODE_CODES[mode]
        self._emit(
            t_s, "mode", self.names[i], f"{self.names[i]}: {old.value} -> {mode.value}" + (f" ({why})" if why else "")
        )

    def _mask(self, modes: np.ndarray) -> np.ndarray:
        """Which UAVs are in the set `modes` (one of the `_In` tables), as a new array."""
        return modes[self._codes]

    def _names(self, mask: np.ndarray) -> list[str]:
        return [self.names[i] for i in np.flatnonzero(mask)]

    def _t_track(self, t_s: float) -> float:
        return t_s - self.t_track0 if self.t_track0 is not None else float("nan")

    def request(self, command: str, uav: str | None = None) -> None:
        """Operator control, from any thread: `land`, `hold`, `resume` or `kill` one UAV or all
        (uav None). Applied at the start of the next tick. `kill` is an emergency stop (latched)."""
        if command not in ("land", "hold", "resume", "kill"):
            raise ValueError(f"unknown operator command {command!r} (land, hold, resume, kill)")
        if uav is not None and uav not in self.names:
            raise ValueError(f"unknown UAV {uav!r} (one of {list(self.names)})")
        self.requests.put((command, uav))

    def _operator(self, snap: SwarmSnapshot, t_s: float) -> None:
        if self.requests.empty():  # the usual tick: cheaper than get_nowait() raising queue.Empty
            return
        while True:
            try:
                command, uav = self.requests.get_nowait()
            except queue.Empty:
                return
            who = [self.names.index(uav)] if uav else list(range(len(self.names)))
            label = uav or "all"
            self._emit(t_s, "operator", uav, f"operator: {command} {label}", "warning")
            if command == "kill":
                names = [self.names[i] for i in who]
                self.link.emergency_stop(names)
                for i in who:
                    if self.modes[i] not in (UavMode.LANDED, UavMode.IDLE) or uav:
                        self._fail(i, t_s, "operator kill (emergency stop, latched)", land=False)
                if not uav:
                    self.phase = "done"
                    self._emit(t_s, "phase", None, "done (operator kill)")
            elif command == "land":
                if not uav:
                    self.stop_event.set()
                    if self.phase in ("preflight", "takeoff"):
                        self._start_landing(t_s, "operator land")
                    continue
                i = who[0]
                if self.modes[i] in AIRBORNE_MODES:
                    self.link.land([self.names[i]], self.cfg.mission.land_duration_s)
                    self._set_mode(i, UavMode.LANDING, t_s, "operator land")
            elif command == "hold":
                for i in who:
                    if self.modes[i] is UavMode.TRACKING:
                        self.hold_pos[i] = _finite(snap.pos_m[i])
                        self.operator_hold[i] = True
                        self._set_mode(i, UavMode.HOLDING, t_s, "operator hold")
            elif command == "resume":
                for i in who:
                    if self.modes[i] is UavMode.HOLDING and self.operator_hold[i]:
                        self.operator_hold[i] = False
                        self._set_mode(i, UavMode.TRACKING, t_s, "operator resume")
                        if self.reference is not None:
                            self.reference = self.reference.reseed(
                                np.arange(len(self.names)) == i, _finite(snap.pos_m), _finite(snap.vel_m_s)
                            )

    def _send(self, batch: SetpointBatch, t_s: float) -> SetpointBatch:
        """The one place setpoints leave: safety limits (fence, step, speed), then the link."""
        if not len(batch.names):
            return batch
        idx = np.array([self._index[nm] for nm in batch.names], int)
        batch, lim = limit_setpoints(
            batch, self.prev_sp[idx], self.fence, self.cfg.safety.max_step_m, self.cfg.controller.max_speed_m_s
        )
        now_lim = np.zeros(len(self.names), bool)
        if lim.any:
            now_lim[idx] = lim.fence | lim.step | lim.speed
            for k in np.flatnonzero(now_lim[idx] & ~self.limited[idx]):
                why = [w for w, m in (("fence", lim.fence), ("step", lim.step), ("speed", lim.speed)) if m[k]]
                self._emit(
                    t_s, "limit", batch.names[k], f"{batch.names[k]}: setpoint limited ({', '.join(why)})", "warning"
                )
        self.limited = now_lim
        self.prev_sp[idx] = batch.pos_m
        self.link.send(batch)
        return batch

    # --- the run ------------------------------------------------------------------------------

    def run(self) -> MissionResult:
        cfg = self.cfg
        t = self.clock.now()
        errors = self.link.connect(cfg.mission.connect_timeout_s)
        self.connect_errors = {k: v for k, v in errors.items() if v}
        for hook in self._on_connected:
            hook()
        for i, name in enumerate(self.names):
            if errors.get(name):
                self._set_mode(i, UavMode.FAILED, t, f"connect: {errors[name]}")
                self._emit(t, "connect_failed", name, f"{name} did not connect: {errors[name]}", "error")
        n_ok = sum(1 for m in self.modes if m is UavMode.IDLE)
        if n_ok == 0:
            return self._result(False, "no UAV connected")
        if self.connect_errors and not cfg.mission.fly_with_missing:
            self.link.close()
            return self._result(False, f"UAVs did not connect: {sorted(self.connect_errors)}")
        sched = Scheduler(self.clock, cfg.scheduler.rate_hz)
        self.phase, self.phase_t0 = "preflight", sched.deadline()
        while self.phase != "done":
            due = sched.wait_next()
            try:
                self._tick(due, sched)
            finally:
                sched.done_tick()
        self.timing = sched.timing.summary()
        if self.latency_s:
            lat = np.asarray(self.latency_s) * 1e3
            self.timing.update(
                {
                    "state_to_setpoint_ms_p50": float(np.percentile(lat, 50)),
                    "state_to_setpoint_ms_p99": float(np.percentile(lat, 99)),
                }
            )
        completed = all(m in (UavMode.LANDED, UavMode.FAILED) for m in self.modes)
        return self._result(completed, None if completed else "not every UAV landed")

    def _result(self, completed: bool, reason: str | None) -> MissionResult:
        return MissionResult(
            completed,
            reason,
            self.connect_errors,
            dict(zip(self.names, self.modes)),
            list(self.failures.values()),
            list(self.events),
            self.t_track0 if self.t_track0 is not None else float("nan"),
            getattr(self, "timing", {}),
            self.preflight_report,
        )

    def _tick(self, t_s: float, sched: Scheduler) -> None:
        snap = self.link.read(t_s)
        tgt = self.target.state(t_s)
        self._operator(snap, t_s)
        self._supervise(snap, t_s)
        self._touchdowns(snap, t_s)
        terms = ctrl_pos = ctrl_vel = batch = None
        phase = self.phase
        if phase == "preflight":
            self._preflight(snap, t_s)
        elif phase == "takeoff":
            self._takeoff(snap, t_s)
        elif phase == "track":
            terms, ctrl_pos, ctrl_vel, batch = self._track(snap, tgt, t_s)
        elif phase == "land":
            self._land(snap, t_s)
        self.last_pos = snap.pos_m
        active = self._mask(_In.FORMATION)
        rec = TickRecord(
            tick=self.tick,
            t_s=t_s,
            t_track_s=self._t_track(t_s),
            phase=phase,
            snapshot=snap,
            modes=tuple(self.modes),
            active=active,
            target=tgt,
            true_pos_m=self._uav_truth() if self._uav_truth is not None else None,
            target_true=self._target_truth(t_s) if self._target_truth is not None else None,
            ctrl_pos_m=ctrl_pos,
            ctrl_vel_m_s=ctrl_vel,
            terms=terms,
            setpoints=batch,
            lateness_s=sched.timing.lateness_s[-1],
            work_s=self._last_work_s,
        )
        for r in self.recorders:
            r.put(rec)
        self.tick += 1
        self._last_work_s = self.clock.now() - t_s

    # --- supervision --------------------------------------------------------------------------

    def _fail(self, i: int, t_s: float, why: str, land: bool = True) -> None:
        name = self.names[i]
        was = self.modes[i]
        self._set_mode(i, UavMode.FAILED, t_s, why)
        rec = self.failures.setdefault(name, {"uav": name, "t_fail_s": None, "t_detected_s": None, "reason": why})
        rec["t_detected_s"] = self._t_track(t_s) if self.t_track0 is not None else None
        rec["reason"] = why
        rec["mode_when_failed"] = was.value
        self._emit(t_s, "failure_detected", name, f"{name} failed: {why}", "error")
        # Whatever went wrong, a UAV we no longer steer must come down: hand it to the HL lander.
        # If we cannot watch it land (no valid estimate), cut its motors once the landing is due
        # to be over, so it cannot hover on indefinitely.
        if land:
            self.link.land([name], self.cfg.mission.land_duration_s)
            self.stop_at[i] = t_s + self.cfg.mission.land_timeout_s

    def _supervise(self, snap: SwarmSnapshot, t_s: float) -> None:
        d = self.cfg.detection
        watched = self._mask(_In.WATCHED)
        if not np.count_nonzero(watched):
            return
        age = snap.age_s
        stale = age > d.stale_s
        finite_pos, finite_vel = np.isfinite(snap.pos_m), np.isfinite(snap.vel_m_s)
        if np.count_nonzero(finite_pos) + np.count_nonzero(finite_vel) == finite_pos.size + finite_vel.size:
            nonfinite = np.zeros(len(age), bool)  # the usual tick: no row to reduce
        else:
            nonfinite = ~(finite_pos.all(axis=1) & finite_vel.all(axis=1))
        locked = snap.is_locked | snap.is_tumbled
        flying_modes = self._mask(_In.FORMATION)
        grounded = flying_modes & ~snap.is_flying
        low = flying_modes & (
            (snap.pos_m[:, 2] < self.cfg.controller.altitude_m - d.altitude_drop_m)
            | (snap.vel_m_s[:, 2] < -d.descent_m_s)
        )
        landing = self._mask(_In.LANDING)
        airborne = self._mask(_In.AIRBORNE)
        fence = airborne & self.fence.breached(snap.pos_m)
        step = snap.pos_m - self.last_pos  # NaN rows compare False below: no warning, no failure
        jump = airborne & (np.einsum("ij,ij->i", step, step) > self._jump2)
        battery = self._battery(snap, t_s, airborne)
        bad = watched & (stale | nonfinite | locked | grounded | low | fence | jump | battery)
        bad &= ~landing | stale  # a landing UAV is only failed when we cannot hear it any more
        for i in bad.nonzero()[0]:
            if stale[i]:
                why = f"state estimate {age[i]:.2f} s old (link lost)"
            elif nonfinite[i]:
                why = "state estimate is not finite"
            elif jump[i]:
                why = (
                    f"state estimate jumped {np.linalg.norm(snap.pos_m[i] - self.last_pos[i]):.2f} m in one tick"
                    " (estimator fault)"
                )
            elif fence[i]:
                why = f"estimate {np.round(snap.pos_m[i], 2).tolist()} left the fence (+{self.fence.margin_m} m margin)"
            elif battery[i]:
                why = (
                    f"battery {snap.battery_v[i]:.2f} V below critical "
                    f"{self.cfg.uav_type(self.names[i]).battery_critical_v} V for {self.cfg.safety.battery_debounce_s} s"
                )
            elif locked[i]:
                why = "supervisor reports locked/tumbled"
            elif grounded[i]:
                why = "supervisor reports not flying"
            elif snap.vel_m_s[i, 2] < -d.descent_m_s:
                why = f"descending at {-snap.vel_m_s[i, 2]:.2f} m/s while it should hold the formation altitude"
            else:
                why = f"altitude {snap.pos_m[i, 2]:.2f} m, {d.altitude_drop_m} m below the formation"
            self._fail(i, t_s, why)

        self._separation(snap, t_s)

    def _battery(self, snap: SwarmSnapshot, t_s: float, airborne: np.ndarray) -> np.ndarray:
        low = airborne & (snap.battery_v < self._crit_v)
        if not np.count_nonzero(low) and np.count_nonzero(np.isnan(self.low_battery_since)) == len(low):
            return low
        self.low_battery_since = np.where(
            low, np.where(np.isnan(self.low_battery_since), t_s, self.low_battery_since), np.nan
        )
        return low & (t_s - self.low_battery_since >= self.cfg.safety.battery_debounce_s - 1e-9)

    def _separation(self, snap: SwarmSnapshot, t_s: float) -> None:
        sc = self.cfg.safety
        airborne = self._mask(_In.WATCHED)
        # A pair is "close" below min_separation_m and stays so until it is 20 % beyond it again
        # (hysteresis), so estimate noise around the threshold does not flood the log with events.
        watch = close_pairs(snap.pos_m, airborne, sc.min_separation_m * SEPARATION_HYSTERESIS)
        now = set()
        for i, j, d in watch:
            if (i, j) in self.close_pairs or d < sc.min_separation_m:
                now.add((i, j))
                if (i, j) not in self.close_pairs:
                    self._emit(
                        t_s,
                        "separation",
                        None,
                        f"{self.names[i]}-{self.names[j]} {d:.2f} m apart (below {sc.min_separation_m} m)",
                        "warning",
                    )
        self.close_pairs = now
        pairs = [(i, j, d) for i, j, d in watch if d < sc.min_separation_m]
        collide = [(i, j, d) for i, j, d in pairs if d < sc.collision_distance_m]
        new_risk = {(i, j) for i, j, _ in collide} - self.collision_pairs
        self.collision_pairs = {(i, j) for i, j, _ in collide}
        if new_risk and self.phase == "track":  # act (and say so) once per pair entering the zone
            i, j, d = next(c for c in collide if (c[0], c[1]) in new_risk)
            self._emit(
                t_s,
                "collision_risk",
                None,
                f"{self.names[i]}-{self.names[j]} {d:.2f} m apart: {sc.collision_response}",
                "error",
            )
            if sc.collision_response == "land_all":
                self._start_landing(t_s, "collision risk")
            else:
                for k in np.flatnonzero(self._mask(_In.TRACKING)):
                    self.hold_pos[k] = _finite(snap.pos_m[k])
                    self.operator_hold[k] = True
                    self._set_mode(k, UavMode.HOLDING, t_s, "collision risk")

    def _touchdowns(self, snap: SwarmSnapshot, t_s: float) -> None:
        """A landing UAV on the floor (or no longer flying) is landed; its motors are stopped.
        A failed UAV is stopped once down, or when its landing is overdue."""
        pending = np.isfinite(self.stop_at)
        landing = self._mask(_In.LANDING)
        if not (np.count_nonzero(pending) or np.count_nonzero(landing)):
            return
        down = (snap.pos_m[:, 2] < self.cfg.detection.landed_z_m) | ~snap.is_flying
        if np.count_nonzero(pending):
            due = pending & self._mask(_In.FAILED) & ((down & np.isfinite(snap.pos_m[:, 2])) | (t_s >= self.stop_at))
            for i in np.flatnonzero(due):
                self.link.stop([self.names[i]])
                if t_s >= self.stop_at[i]:
                    self._emit(
                        t_s,
                        "stopped",
                        self.names[i],
                        f"{self.names[i]}: motors stopped (landing not confirmed)",
                        "warning",
                    )
                self.stop_at[i] = np.inf
        for i in np.flatnonzero(landing & down & (t_s - self.land_t0 >= 0.5)):
            self._set_mode(i, UavMode.LANDED, t_s)
            self._emit(t_s, "landed", self.names[i], f"{self.names[i]} landed")
            self.link.stop([self.names[i]])

    # --- phases -------------------------------------------------------------------------------

    def _preflight(self, snap: SwarmSnapshot, t_s: float) -> None:
        idle = self._mask(_In.IDLE)
        fresh = snap.age_s <= self.cfg.detection.stale_s
        waited = t_s - self.phase_t0
        p = self.cfg.preflight
        report = self._checks(snap, idle) if p.enabled else {}
        passed = np.array([all(c.ok for c in report.get(nm, [])) for nm in self.names])
        ready = fresh & (passed | ~np.array([p.enabled] * len(self.names)))
        timeout = max(self.cfg.mission.connect_timeout_s if not p.enabled else p.timeout_s, 0.0)
        if not (np.all(ready[idle]) or waited > timeout):
            return
        self.preflight_report = {nm: [vars(c) for c in cs] for nm, cs in report.items()}
        for i in np.flatnonzero(idle):
            nm = self.names[i]
            failed = [c for c in report.get(nm, []) if not c.ok]
            for c in report.get(nm, []):
                self._emit(
                    t_s,
                    "preflight",
                    nm,
                    f"{nm}: {'pass' if c.ok else 'FAIL'} {c.name}: {c.detail}",
                    "info" if c.ok else "error",
                )
            if not fresh[i]:
                self._fail(i, t_s, "no state estimate before takeoff", land=False)
            elif failed and nm in p.force:
                self._emit(
                    t_s,
                    "preflight_forced",
                    nm,
                    f"{nm}: flying despite failed checks "
                    f"({', '.join(c.name for c in failed)}): forced by preflight.force",
                    "warning",
                )
            elif failed:
                self._fail(
                    i,
                    t_s,
                    "pre-flight check failed: " + "; ".join(f"{c.name} ({c.detail})" for c in failed),
                    land=False,
                )
        go = self._mask(_In.IDLE)
        if not go.any():
            self._emit(t_s, "phase", None, "done (no UAV may take off)")
            self.phase = "done"
            return
        self.link.takeoff(self._names(go), self.cfg.controller.altitude_m, self.cfg.mission.takeoff_duration_s)
        for i in np.flatnonzero(go):
            self._set_mode(i, UavMode.TAKING_OFF, t_s)
        self.phase, self.phase_t0 = "takeoff", t_s
        self._emit(t_s, "phase", None, "takeoff")

    def _checks(self, snap: SwarmSnapshot, idle: np.ndarray) -> dict:
        names = self._names(idle)
        info = self.link.preflight_info(names) if hasattr(self.link, "preflight_info") else {}
        out = {}
        for nm in names:
            i = self.names.index(nm)
            facts = {"connected": True, "battery_v": float(snap.battery_v[i]), **info.get(nm, {})}
            out[nm] = preflight_checks(facts, self.cfg, self.cfg.uav_type(nm))
        return out

    def _takeoff(self, snap: SwarmSnapshot, t_s: float) -> None:
        m = self.cfg.mission
        up = self._mask(_In.TAKING_OFF)
        elapsed = t_s - self.phase_t0
        reached = np.abs(snap.pos_m[:, 2] - self.cfg.controller.altitude_m) < ALTITUDE_REACHED_M
        if elapsed >= m.takeoff_duration_s and (np.all(reached[up]) or elapsed > m.takeoff_timeout_s):
            for i in np.flatnonzero(up & ~reached):
                self._fail(i, t_s, "did not reach the formation altitude")
            go = self._mask(_In.TAKING_OFF)
            if not go.any():
                self._start_landing(t_s, "no UAV reached altitude")
                return
            for i in np.flatnonzero(go):
                self._set_mode(i, UavMode.TRACKING, t_s)
            self.reference = Reference.seeded(_finite(snap.pos_m), _finite(snap.vel_m_s))
            self.hold_pos = _finite(snap.pos_m).copy()
            self.t_track0 = t_s
            self.target.start(t_s)
            for hook in self._on_track_start:
                hook(t_s)
            self.phase, self.phase_t0 = "track", t_s
            self._emit(t_s, "phase", None, "track")

    def _inject(self, t_s: float) -> None:
        f = self.cfg.failure
        if f.at_s is None or self.fault_injected or self._t_track(t_s) < f.at_s - 1e-9:
            return
        self.fault_injected = True
        name = f.uav or self.names[-1]
        self.link.inject_fault(name, f.mode)
        rec = self.failures.setdefault(name, {"uav": name, "t_fail_s": None, "t_detected_s": None, "reason": None})
        rec["t_fail_s"] = self._t_track(t_s)
        rec["injected_mode"] = f.mode.value
        self._emit(t_s, "fault_injected", name, f"{name}: injected failure '{f.mode.value}'", "warning")

    def _track(self, snap: SwarmSnapshot, tgt: TargetState, t_s: float):
        c = self.cfg.controller
        self._inject(t_s)
        if self.stop_event.is_set() or self._t_track(t_s) >= self.cfg.mission.duration_s - 1e-9:
            self._start_landing(t_s, "operator stop" if self.stop_event.is_set() else "mission complete")
            return None, None, None, None
        flying = self._mask(_In.FORMATION)
        if not np.count_nonzero(flying):
            if not np.count_nonzero(self._mask(_In.LANDING)):
                self._start_landing(t_s, "no UAV left tracking")
            return None, None, None, None
        # Target freshness: hold after stale_hold_s, land after stale_land_s.
        tc = self.cfg.target
        stale = (not tgt.valid) or tgt.age_s > tc.stale_hold_s
        if stale:
            if self.target_stale_since is None:
                self.target_stale_since = t_s
                self.hold_pos = np.where((flying & ~self.operator_hold)[:, None], _finite(snap.pos_m), self.hold_pos)
                for i in np.flatnonzero(flying):
                    self._set_mode(i, UavMode.HOLDING, t_s, "target stale")
                self._emit(t_s, "target_stale", None, f"target data {tgt.age_s:.2f} s old: holding", "warning")
            if tgt.age_s > tc.stale_land_s or t_s - self.target_stale_since > tc.stale_land_s - tc.stale_hold_s:
                self._emit(t_s, "target_lost", None, "target lost: landing", "error")
                self._start_landing(t_s, "target lost")
                return None, None, None, None
            idx = np.flatnonzero(flying)
            batch = self._send(hold_setpoints(self.names, self.hold_pos, idx, c.setpoint), t_s)
            return None, None, None, batch
        if self.target_stale_since is not None:
            self.target_stale_since = None
            for i in np.flatnonzero(self._mask(_In.HOLDING) & ~self.operator_hold):
                self._set_mode(i, UavMode.TRACKING, t_s, "target back")
            self._emit(t_s, "target_fresh", None, "target data fresh again: tracking")
            self.reference = Reference.seeded(_finite(snap.pos_m), _finite(snap.vel_m_s))
        active = self._mask(_In.TRACKING)
        held = self._mask(_In.HOLDING)  # operator holds: obstacles in the sum, not commanded
        any_held = bool(np.count_nonzero(held))
        in_sum = active | held
        idx = active.nonzero()[0]
        pos_meas = _finite(snap.pos_m)
        vel_meas = _finite(snap.vel_m_s)
        if c.feedback == "reference":
            ref = self.reference
            d = ref.pos_m - pos_meas
            dev = np.sqrt((d * d).sum(axis=1))  # np.linalg.norm(d, axis=1), exactly, without its overhead
            bad = active & (dev > c.deviation_alarm_m)
            if np.count_nonzero(bad):
                for i in bad.nonzero()[0]:
                    self._emit(
                        t_s,
                        "deviation",
                        self.names[i],
                        f"{self.names[i]}: {dev[i]:.2f} m from its reference",
                        "warning",
                    )
                if c.reseed_on_deviation:
                    ref = ref.reseed(bad, pos_meas, vel_meas)
            if any_held:
                ref = ref.reseed(held, self.hold_pos, np.zeros_like(vel_meas))
            terms = control(
                ref.pos_m, ref.vel_m_s, in_sum, tgt.pos_m, tgt.vel_m_s, tgt.acc_m_s2, self.params, self._obstacles(snap)
            )
            self.reference, acc, _ = step_reference(ref, terms.u_m_s2, active, self.dt_s, c.max_speed_m_s)
            batch = reference_setpoints(self.names, ref, acc, idx, c.setpoint, c.position_gain_1_s)
            ctrl_pos, ctrl_vel = ref.pos_m, ref.vel_m_s
        else:
            terms = control(
                pos_meas, vel_meas, in_sum, tgt.pos_m, tgt.vel_m_s, tgt.acc_m_s2, self.params, self._obstacles(snap)
            )
            batch, _ = measured_setpoints(
                self.names,
                pos_meas,
                vel_meas,
                terms.u_m_s2,
                idx,
                self.dt_s,
                c.setpoint,
                c.max_speed_m_s,
                c.position_gain_1_s,
            )
            ctrl_pos, ctrl_vel = pos_meas, vel_meas
        if any_held:
            batch = _concat(batch, hold_setpoints(self.names, self.hold_pos, np.flatnonzero(held), c.setpoint))
        batch = self._send(batch, t_s)
        if len(idx):
            self.latency_s.append(self.clock.now() - float(np.max(snap.stamp_s[idx])))
        return terms, ctrl_pos, ctrl_vel, batch

    def _obstacles(self, snap: SwarmSnapshot) -> np.ndarray | None:
        """UAVs out of the formation that may still be in the air: where the survivors must not go."""
        return failed_obstacles(snap.pos_m, snap.age_s, out_of_formation(self._codes), self.cfg)

    def _start_landing(self, t_s: float, why: str) -> None:
        airborne = self._mask(_In.AIRBORNE)
        if airborne.any():
            self.link.land(self._names(airborne), self.cfg.mission.land_duration_s)
        for i in np.flatnonzero(airborne):
            self._set_mode(i, UavMode.LANDING, t_s, why)
        self.land_t0 = t_s
        self.phase, self.phase_t0 = "land", t_s
        self._emit(t_s, "phase", None, f"land ({why})")

    def _land(self, snap: SwarmSnapshot, t_s: float) -> None:
        elapsed = t_s - self.phase_t0
        timed_out = elapsed > self.cfg.mission.land_timeout_s
        if timed_out:
            for i in np.flatnonzero(self._mask(_In.LANDING)):
                self._emit(t_s, "land_timeout", self.names[i], f"{self.names[i]} did not land in time", "error")
        down = (snap.pos_m[:, 2] < self.cfg.detection.landed_z_m) | ~snap.is_flying
        failed_up = self._mask(_In.FAILED) & ~down & (snap.age_s <= self.cfg.detection.stale_s)
        if not self._mask(_In.LANDING).any() and (not failed_up.any() or timed_out) or timed_out:
            # Motors off for everything on the floor we can still reach (HL stop).
            self.link.stop(self._names(self._mask(_In.LANDED_OR_FAILED) & down))
            self.phase = "done"
            self._emit(t_s, "phase", None, "done" + (" (land timeout)" if timed_out else ""))
