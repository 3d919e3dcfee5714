"""The mission: connect → preflight → take off → track → land, around one fixed-rate tick.

Every tick: read one snapshot of the swarm, estimate the target, apply operator commands, supervise
(the Supervisor decides which UAVs failed; the separation monitor watches pairs), run the phase,
send one setpoint batch through the gate, hand a `TickRecord` to the recorders. A UAV that fails
leaves the formation; the controller simply sees a smaller swarm.

Scripted failures (`failure.at_s`) are injected through the swarm link (`inject_fault`) so that the
mission has to notice them the same way it would notice a real one.
"""

from __future__ import annotations

import threading
from array import array
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from groundstation.core.clock import Clock
from groundstation.core.controller import AUTO_ALL_PAIRS_UP_TO
from groundstation.core.formation import settled_radius_m
from groundstation.core.interfaces import SwarmLink, TargetSource
from groundstation.core.kernels import count_nonzero
from groundstation.core.obstacles import failed_obstacles, out_of_formation
from groundstation.core.records import Event, Recorder, TickRecord
from groundstation.core.safety import Fence, preflight_checks
from groundstation.core.scheduler import PhaseLock, PhaseLockParams, Scheduler, WakeOnState
from groundstation.core.types import SwarmSnapshot, TargetState, UavMode
from groundstation.mission.events import EventLog
from groundstation.mission.gate import SetpointGate
from groundstation.mission.modes import AIRBORNE_MODES, ModeBook, Phase, _In
from groundstation.mission.operator import OperatorQueue
from groundstation.mission.separation import SeparationMonitor
from groundstation.mission.supervision import Supervisor
from groundstation.mission.tracking import Tracker

ALTITUDE_REACHED_M = 0.07
_PHASE_VALUE = {p: p.value for p in Phase}  # enum .value is a descriptor call: ~1 µs a tick saved
NO_COMMAND = (None, None, None, None)  # a track tick that computed no command: terms, pos, vel, batch


def land_phase_over(still_landing: bool, failed_still_up: bool, timed_out: bool) -> bool:
    """The land phase ends when it has timed out, or else once no UAV is still landing and no failed
    UAV is still seen in the air (one that may yet come down on its own or by its stop time)."""
    return timed_out or not (still_landing or failed_still_up)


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
    """One flight. `stop_event` set from outside (Ctrl-C) ends tracking early and lands everyone.

    A phase machine (`phase`, one method per phase) that has its parts, each with one job: the
    event log, the mode book (`uavs`), the supervisor, the separation monitor, the operator queue,
    the tracker (the track phase's command) and the setpoint gate (limits, then the link)."""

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
        phase_lock: PhaseLockParams | None = None,
        wake: WakeOnState | None = None,
    ):
        """`uav_truth` / `target_truth`: ground truth from a simulated world, for metrics only.
        `on_track_start`: called with the clock time when tracking starts (e.g. arm timed faults).
        `on_connected`: called once the links are up, before the first tick (e.g. settle the heap).
        `phase_lock`: tick just after the state estimates arrive (groundstation.core.scheduler; gs fly).
        `wake`: tick on the estimates' arrival, within its deadline, if the link signals arrivals
        (`state_arrivals()`; groundstation.core.scheduler.WakeOnState; gs fly)."""
        self.cfg = config
        self._phase_lock = phase_lock
        self._wake = wake
        self.link = link
        self.target = target
        self.clock = clock
        self.stop_event = stop_event or threading.Event()
        self.names = names = tuple(link.names)
        self.log = EventLog(list(recorders))
        self._emit = emit = self.log.emit
        self.uavs = ModeBook(names, emit)
        self.tracker = Tracker(config, names, emit)
        init = np.array([config.uavs[nm].initial_pos_m for nm in names], float)
        fence = Fence.from_config(
            config.safety.fence, init, config.controller.altitude_m, self._formation_radius_m(init)
        )
        self.supervisor = Supervisor(config, names, fence)
        self.separation = SeparationMonitor(config.safety, names, emit)
        self.gate = SetpointGate(config, names, fence, link, emit)
        handlers = {"land": self._on_land, "hold": self._on_hold, "resume": self._on_resume, "kill": self._on_kill}
        self.operator = OperatorQueue(names, handlers, emit)
        self.phase = Phase.CONNECT
        self.phase_t0 = 0.0
        self.t_track0: float | None = None
        self.land_t0 = -np.inf
        self.target_stale_since: float | None = None
        self.tick = 0
        self.failures: dict[str, dict] = {}
        self.fault_injected = False
        self.stop_at = np.full(len(names), np.inf)  # motors off at this time for UAVs that cannot confirm a landing
        self._n_pending_stops = 0  # how many of stop_at are finite (kept with it: checked every tick)
        self.connect_errors: dict[str, str] = {}
        self.preflight_report: dict[str, list] = {}
        self.timing: dict = {}
        self._uav_truth = uav_truth
        self._target_truth = target_truth
        self._on_track_start = list(on_track_start)
        self._on_connected = list(on_connected)
        self.latency_s = array("d")  # state received -> setpoint handed to the link, per tick (8 B each)
        self._last_work_s = 0.0

    @property
    def events(self):
        """The latest events (bounded); the log and the recorders get every one."""
        return self.log.latest

    def _formation_radius_m(self, init_m: np.ndarray) -> float:
        """For the fence's auto_grow: how far from the target the settled formation reaches. Up to
        AUTO_ALL_PAIRS_UP_TO UAVs it is the paper's ring (< 1 m with the defaults, and config's ring
        check refuses a fence it does not fit), so only larger swarms are relaxed."""
        if not self.cfg.safety.fence.auto_grow or len(init_m) <= AUTO_ALL_PAIRS_UP_TO:
            return 0.0
        return settled_radius_m(init_m, self.tracker.params, self.cfg.controller.max_speed_m_s)

    def _t_track(self, t_s: float) -> float:
        return t_s - self.t_track0 if self.t_track0 is not None else float("nan")

    # --- operator commands --------------------------------------------------------------------

    def request(self, command: str, uav: str | None = None) -> None:
        """Operator control, from any thread: `land`, `hold`, `resume` or `kill` one UAV or all
        (uav None). Applied at the start of the next tick. `kill` is an emergency stop (latched)."""
        self.operator.request(command, uav)

    def _on_kill(self, who: list[int], uav: str | None, snap: SwarmSnapshot, t_s: float) -> None:
        self.link.emergency_stop([self.names[i] for i in who])
        for i in who:
            if self.uavs.modes[i] not in (UavMode.LANDED, UavMode.IDLE) or uav:
                self._fail(i, t_s, "operator kill (emergency stop, latched)", land=False)
        if not uav:
            self.phase = Phase.DONE
            self._emit(t_s, "phase", None, "done (operator kill)")

    def _on_land(self, who: list[int], uav: str | None, snap: SwarmSnapshot, t_s: float) -> None:
        if not uav:
            self.stop_event.set()
            if self.phase in (Phase.PREFLIGHT, Phase.TAKEOFF):
                self._start_landing(t_s, "operator land")
            return
        i = who[0]
        if self.uavs.modes[i] in AIRBORNE_MODES:
            self.link.land([self.names[i]], self.cfg.mission.land_duration_s)
            self.uavs.set(i, UavMode.LANDING, t_s, "operator land")

    def _on_hold(self, who: list[int], uav: str | None, snap: SwarmSnapshot, t_s: float) -> None:
        for i in who:
            if self.uavs.modes[i] is UavMode.TRACKING:
                self._hold(i, snap, t_s, "operator hold")

    def _on_resume(self, who: list[int], uav: str | None, snap: SwarmSnapshot, t_s: float) -> None:
        for i in who:
            if self.uavs.modes[i] is UavMode.HOLDING and self.tracker.operator_hold[i]:
                self.tracker.release(i, snap)
                self.uavs.set(i, UavMode.TRACKING, t_s, "operator resume")

    def _hold(self, i: int, snap: SwarmSnapshot, t_s: float, why: str) -> None:
        self.tracker.hold(i, snap)
        self.uavs.set(i, UavMode.HOLDING, t_s, why)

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
                self.uavs.set(i, UavMode.FAILED, t, f"connect: {errors[name]}")
                self._emit(t, "connect_failed", name, f"{name} did not connect: {errors[name]}", "error")
        n_ok = sum(1 for m in self.uavs.modes if m is UavMode.IDLE)
        if n_ok == 0:
            return self._result(False, "no UAV connected")
        if self.connect_errors and not cfg.mission.fly_with_missing:
            self.link.close()
            return self._result(False, f"UAVs did not connect: {sorted(self.connect_errors)}")
        rate = cfg.scheduler.rate_hz
        lock = PhaseLock(1.0 / rate, self._phase_lock) if self._phase_lock is not None else None
        arrivals = getattr(self.link, "state_arrivals", None)
        arrivals = arrivals() if self._wake is not None and arrivals is not None else None
        sched = Scheduler(self.clock, rate, phase_lock=lock, wake=self._wake, arrivals=arrivals)
        self.phase, self.phase_t0 = Phase.PREFLIGHT, sched.deadline()
        while self.phase is not Phase.DONE:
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
        completed = all(m in (UavMode.LANDED, UavMode.FAILED) for m in self.uavs.modes)
        return self._result(completed, None if completed else "not every UAV landed")

    def _result(self, completed: bool, reason: str | None) -> MissionResult:
        return MissionResult(
            completed,
            reason,
            self.connect_errors,
            dict(zip(self.names, self.uavs.modes)),
            list(self.failures.values()),
            list(self.events),
            self.t_track0 if self.t_track0 is not None else float("nan"),
            self.timing,
            self.preflight_report,
        )

    def _tick(self, t_s: float, sched: Scheduler) -> None:
        snap = self.link.read(t_s)
        sched.note_arrivals(snap.stamp_s)
        tgt = self.target.state(t_s)
        self.operator.apply(snap, t_s)
        self._supervise(snap, t_s)
        self._touchdowns(snap, t_s)
        terms = ctrl_pos = ctrl_vel = batch = None
        phase = self.phase
        if phase is Phase.PREFLIGHT:
            self._preflight(snap, t_s)
        elif phase is Phase.TAKEOFF:
            self._takeoff(snap, t_s)
        elif phase is Phase.TRACK:
            terms, ctrl_pos, ctrl_vel, batch = self._track(snap, tgt, t_s)
        elif phase is Phase.LAND:
            self._land(snap, t_s)
        rec = TickRecord(
            tick=self.tick,
            t_s=t_s,
            t_track_s=self._t_track(t_s),
            phase=_PHASE_VALUE[phase],
            snapshot=snap,
            modes=self.uavs.modes_tuple(),
            active=self.uavs.mask(_In.FORMATION),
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
        for r in self.log.recorders:
            r.put(rec)
        self.tick += 1
        self._last_work_s = self.clock.now() - t_s

    # --- failures -----------------------------------------------------------------------------

    def _supervise(self, snap: SwarmSnapshot, t_s: float) -> None:
        """Act on the supervisor's decisions, then watch the pairs still flying."""
        watched = self.uavs.mask(_In.WATCHED)
        for i, why in self.supervisor.decide(snap, t_s, self.uavs, watched):
            self._fail(i, t_s, why)
        if self.uavs.count(_In.WATCHED):
            self._separation(snap, t_s)

    def _separation(self, snap: SwarmSnapshot, t_s: float) -> None:
        risk = self.separation.update(snap.pos_m, self.uavs.mask(_In.WATCHED), t_s)
        if risk is None or self.phase is not Phase.TRACK:  # act (and say so) once per pair entering the zone
            return
        i, j, d = risk
        response = self.cfg.safety.collision_response
        self._emit(t_s, "collision_risk", None, f"{self.names[i]}-{self.names[j]} {d:.2f} m apart: {response}", "error")
        if response == "land_all":
            self._start_landing(t_s, "collision risk")
        else:
            tracking = self.uavs.mask(_In.TRACKING)
            for k in np.flatnonzero(tracking):
                self._hold(k, snap, t_s, "collision risk")
            self.tracker.separate(i, j, snap.pos_m, self.cfg.safety.min_separation_m, tracking)

    def _fail(self, i: int, t_s: float, why: str, land: bool = True) -> None:
        name = self.names[i]
        was = self.uavs.modes[i]
        self.uavs.set(i, UavMode.FAILED, t_s, why)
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
            self._n_pending_stops = int(count_nonzero(np.isfinite(self.stop_at)))

    def _touchdowns(self, snap: SwarmSnapshot, t_s: float) -> None:
        """A landing UAV on the floor (or no longer flying) is landed; its motors are stopped.
        A failed UAV is stopped once down, or when its landing is overdue."""
        n_pending = self._n_pending_stops
        if not (n_pending or self.uavs.count(_In.LANDING)):
            return
        pending = np.isfinite(self.stop_at)
        landing = self.uavs.mask(_In.LANDING)
        down = (snap.pos_m[:, 2] < self.cfg.detection.landed_z_m) | ~snap.is_flying
        if n_pending:
            failed = self.uavs.mask(_In.FAILED)
            due = pending & failed & ((down & np.isfinite(snap.pos_m[:, 2])) | (t_s >= self.stop_at))
            for i in np.flatnonzero(due):
                self.link.stop([self.names[i]])
                if t_s >= self.stop_at[i]:
                    msg = f"{self.names[i]}: motors stopped (landing not confirmed)"
                    self._emit(t_s, "stopped", self.names[i], msg, "warning")
                self.stop_at[i] = np.inf
            self._n_pending_stops = int(count_nonzero(np.isfinite(self.stop_at)))
        for i in np.flatnonzero(landing & down & (t_s - self.land_t0 >= 0.5)):
            self.uavs.set(i, UavMode.LANDED, t_s)
            self._emit(t_s, "landed", self.names[i], f"{self.names[i]} landed")
            self.link.stop([self.names[i]])

    # --- phases -------------------------------------------------------------------------------

    def _preflight(self, snap: SwarmSnapshot, t_s: float) -> None:
        idle = self.uavs.mask(_In.IDLE)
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
            checks = report.get(nm, [])
            failed = [c for c in checks if not c.ok]
            for c in checks:
                verdict = "pass" if c.ok else "FAIL"
                self._emit(t_s, "preflight", nm, f"{nm}: {verdict} {c.name}: {c.detail}", "info" if c.ok else "error")
            if not fresh[i]:
                self._fail(i, t_s, "no state estimate before takeoff", land=False)
            elif failed and nm in p.force:
                which = ", ".join(c.name for c in failed)
                msg = f"{nm}: flying despite failed checks ({which}): forced by preflight.force"
                self._emit(t_s, "preflight_forced", nm, msg, "warning")
            elif failed:
                why = "pre-flight check failed: " + "; ".join(f"{c.name} ({c.detail})" for c in failed)
                self._fail(i, t_s, why, land=False)
        go = self.uavs.mask(_In.IDLE)
        if not go.any():
            self._emit(t_s, "phase", None, "done (no UAV may take off)")
            self.phase = Phase.DONE
            return
        self.link.takeoff(self.uavs.names_in(go), self.cfg.controller.altitude_m, self.cfg.mission.takeoff_duration_s)
        for i in np.flatnonzero(go):
            self.uavs.set(i, UavMode.TAKING_OFF, t_s)
        self.phase, self.phase_t0 = Phase.TAKEOFF, t_s
        self._emit(t_s, "phase", None, "takeoff")

    def _checks(self, snap: SwarmSnapshot, idle: np.ndarray) -> dict:
        names = self.uavs.names_in(idle)
        info = self.link.preflight_info(names) if hasattr(self.link, "preflight_info") else {}
        out = {}
        for nm in names:
            i = self.names.index(nm)
            facts = {"connected": True, "battery_v": float(snap.battery_v[i]), **info.get(nm, {})}
            out[nm] = preflight_checks(facts, self.cfg, self.cfg.uav_type(nm))
        return out

    def _takeoff(self, snap: SwarmSnapshot, t_s: float) -> None:
        m = self.cfg.mission
        up = self.uavs.mask(_In.TAKING_OFF)
        elapsed = t_s - self.phase_t0
        reached = np.abs(snap.pos_m[:, 2] - self.cfg.controller.altitude_m) < ALTITUDE_REACHED_M
        if elapsed >= m.takeoff_duration_s and (np.all(reached[up]) or elapsed > m.takeoff_timeout_s):
            for i in np.flatnonzero(up & ~reached):
                self._fail(i, t_s, "did not reach the formation altitude")
            go = self.uavs.mask(_In.TAKING_OFF)
            if not go.any():
                self._start_landing(t_s, "no UAV reached altitude")
                return
            for i in np.flatnonzero(go):
                self.uavs.set(i, UavMode.TRACKING, t_s)
            self.tracker.start(snap)
            self.t_track0 = t_s
            self.target.start(t_s)
            for hook in self._on_track_start:
                hook(t_s)
            self.phase, self.phase_t0 = Phase.TRACK, t_s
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
        """(terms, controller position, controller velocity, setpoints sent), each None when not computed."""
        self._inject(t_s)
        if self.stop_event.is_set() or self._t_track(t_s) >= self.cfg.mission.duration_s - 1e-9:
            self._start_landing(t_s, "operator stop" if self.stop_event.is_set() else "mission complete")
            return NO_COMMAND
        flying = self.uavs.mask(_In.FORMATION)
        if not self.uavs.count(_In.FORMATION):
            if not self.uavs.count(_In.LANDING):
                self._start_landing(t_s, "no UAV left tracking")
            return NO_COMMAND
        if self._target_stale(snap, tgt, t_s, flying):
            if self.phase is not Phase.TRACK:  # the target is lost: landing
                return NO_COMMAND
            return None, None, None, self.gate.send(self.tracker.hold_batch(flying), t_s)
        active = self.uavs.mask(_In.TRACKING)
        held = self.uavs.mask(_In.HOLDING)  # operator holds: obstacles in the sum, not commanded
        terms, ctrl_pos, ctrl_vel, batch = self.tracker.command(snap, tgt, active, held, self._obstacles(snap), t_s)
        batch = self.gate.send(batch, t_s)
        if self.uavs.count(_In.TRACKING):
            self.latency_s.append(self.clock.now() - float(np.maximum.reduce(snap.stamp_s[active], None)))
        return terms, ctrl_pos, ctrl_vel, batch

    def _target_stale(self, snap: SwarmSnapshot, tgt: TargetState, t_s: float, flying: np.ndarray) -> bool:
        """Target freshness: hold after target.stale_hold_s, land after stale_land_s. True while stale."""
        tc = self.cfg.target
        if (not tgt.valid) or tgt.age_s > tc.stale_hold_s:
            if self.target_stale_since is None:
                self.target_stale_since = t_s
                self.tracker.hold_where_they_are(flying, snap)
                for i in np.flatnonzero(flying):
                    self.uavs.set(i, UavMode.HOLDING, t_s, "target stale")
                self._emit(t_s, "target_stale", None, f"target data {tgt.age_s:.2f} s old: holding", "warning")
            if tgt.age_s > tc.stale_land_s or t_s - self.target_stale_since > tc.stale_land_s - tc.stale_hold_s:
                self._emit(t_s, "target_lost", None, "target lost: landing", "error")
                self._start_landing(t_s, "target lost")
            return True
        if self.target_stale_since is not None:
            self.target_stale_since = None
            for i in np.flatnonzero(self.uavs.mask(_In.HOLDING) & ~self.tracker.operator_hold):
                self.uavs.set(i, UavMode.TRACKING, t_s, "target back")
            self._emit(t_s, "target_fresh", None, "target data fresh again: tracking")
            self.tracker.restart_reference(snap)
        return False

    def _obstacles(self, snap: SwarmSnapshot) -> np.ndarray | None:
        """UAVs out of the formation that may still be in the air: where the survivors must not go."""
        return failed_obstacles(snap.pos_m, snap.age_s, out_of_formation(self.uavs.codes), self.cfg)

    def _start_landing(self, t_s: float, why: str) -> None:
        airborne = self.uavs.mask(_In.AIRBORNE)
        if airborne.any():
            self.link.land(self.uavs.names_in(airborne), self.cfg.mission.land_duration_s)
        for i in np.flatnonzero(airborne):
            self.uavs.set(i, UavMode.LANDING, t_s, why)
        self.land_t0 = t_s
        self.phase, self.phase_t0 = Phase.LAND, t_s
        self._emit(t_s, "phase", None, f"land ({why})")

    def _land(self, snap: SwarmSnapshot, t_s: float) -> None:
        elapsed = t_s - self.phase_t0
        timed_out = elapsed > self.cfg.mission.land_timeout_s
        landing = self.uavs.mask(_In.LANDING)
        if timed_out:
            for i in np.flatnonzero(landing):
                self._emit(t_s, "land_timeout", self.names[i], f"{self.names[i]} did not land in time", "error")
        down = (snap.pos_m[:, 2] < self.cfg.detection.landed_z_m) | ~snap.is_flying
        failed_up = self.uavs.mask(_In.FAILED) & ~down & (snap.age_s <= self.cfg.detection.stale_s)
        if land_phase_over(bool(landing.any()), bool(failed_up.any()), timed_out):
            # Motors off for everything on the floor we can still reach (HL stop).
            self.link.stop(self.uavs.names_in(self.uavs.mask(_In.LANDED_OR_FAILED) & down))
            self.phase = Phase.DONE
            self._emit(t_s, "phase", None, "done" + (" (land timeout)" if timed_out else ""))
