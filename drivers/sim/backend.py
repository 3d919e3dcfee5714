"""The in-process simulated world behind `sim://` URIs: a Crazyflie fleet and a Turtlebot3.

`sim://cf1` UAVs and a `sim://turtlebot` target share one `SimWorld` per run, stepped by the
run's clock: on a `VirtualClock` the world advances whenever the clock does, so a mission runs
as fast as the CPU allows; on any other clock it catches up to `clock.now()` on each call.
This backend implements the same `SwarmLink` / `TargetSource` protocols as the cflib and rosbridge
drivers, plus `GroundTruth` for metrics.
"""

from __future__ import annotations

import bisect
import heapq
import itertools
import math
from collections.abc import Iterable

import numpy as np

from groundstation.core.errors import LinkError, NotSupportedError
from groundstation.core.profiles import resolve_profile
from groundstation.core.types import FailMode, SetpointBatch, SetpointKind, SwarmSnapshot, TargetState
from gs_drivers.sim.crazyflie.model import CrazyflieFleet
from gs_drivers.sim.turtlebot.model import Turtlebot3


class SimWorld:
    """Fleet + robot on one time axis."""

    def __init__(self, config, clock, names: tuple[str, ...]):
        self.config = config
        self.clock = clock
        rng = np.random.default_rng(config.sim.seed)
        self.rng = np.random.default_rng(config.sim.seed + 7919)  # faults' own stream
        self.names = names
        self.initial_pos_m = np.array([config.uavs[n].initial_pos_m for n in names], float)
        self.fleet = CrazyflieFleet(self.initial_pos_m, config.sim, rng, t0_s=clock.now())
        tc = config.target
        self.robot = Turtlebot3(
            tc.start_pos_m, math.radians(tc.start_yaw_deg), resolve_profile(tc), loop=tc.loop, t0_s=clock.now()
        )
        self.robot.profile_running = False  # starts when the mission starts tracking
        self.t_s = clock.now()
        self.pending: list = []  # (t_deliver, seq, apply) for delayed commands
        self._seq = itertools.count()
        self._listening = hasattr(clock, "add_listener")
        if self._listening:
            clock.add_listener(self.advance_to)

    def advance_to(self, t_s: float) -> None:
        if t_s > self.t_s:
            # Deliver delayed commands (link latency) at their own time within the step.
            while self.pending and self.pending[0][0] <= t_s:
                t_d, _, apply = heapq.heappop(self.pending)
                if t_d > self.t_s:
                    self.fleet.step_to(t_d)
                    self.robot.step_to(t_d)
                    self.t_s = t_d
                apply(self.t_s)
            self.fleet.step_to(t_s)
            self.robot.step_to(t_s)
            self.t_s = t_s

    def deliver(self, t_s: float, apply) -> None:
        """Run `apply(t)` when the world reaches t_s (a command in flight on a slow link)."""
        if t_s <= self.t_s:
            apply(self.t_s)
        else:
            heapq.heappush(self.pending, (t_s, next(self._seq), apply))

    def sync(self) -> float:
        """Bring the world to the clock's time when the clock does not drive it."""
        now = self.clock.now()
        if not self._listening:
            self.advance_to(now)
        return now


def _world(ctx, names=None) -> SimWorld:
    world = ctx.shared.get("sim_world")
    if world is None:
        world = SimWorld(ctx.config, ctx.clock, tuple(names or ctx.config.uav_names))
        ctx.shared["sim_world"] = world
    return world


class SimSwarmLink:
    """`SwarmLink` over the simulated fleet; link faults (silent, refused) live here."""

    def __init__(self, world: SimWorld, names: tuple[str, ...]):
        self.world = world
        self.names = names
        self._k = {n: k for k, n in enumerate(names)}
        self._ks: dict[tuple[str, ...], np.ndarray] = {}  # batch names -> their link indices (`send`)
        self._idx = np.array([world.names.index(n) for n in names], int)
        n = len(names)
        self.silent = np.zeros(n, bool)
        self.refused = np.zeros(n, bool)
        self.connected = np.zeros(n, bool)
        self.last_stamp = np.full(n, -np.inf)
        self.last_pos = np.full((n, 3), np.nan)
        self.last_vel = np.full((n, 3), np.nan)
        self.last_battery = np.full(n, np.nan)
        self.last_flying = np.zeros(n, bool)
        self.last_locked = np.zeros(n, bool)
        self.last_tumbled = np.zeros(n, bool)
        self.sent = np.zeros(n, int)
        self.local_frame = not world.config.sim.world_frame_reset
        self.frame_offset = world.initial_pos_m[self._idx] if self.local_frame else np.zeros((n, 3))
        self.flow_deck = np.ones(n, bool)
        self.loss = np.zeros(n)  # probability a packet (setpoint or state sample) is lost
        self.latency_s = np.zeros(n)  # one-way delay of setpoints and of state samples
        # Delayed state: the estimates' times, positions and velocities (one list each, in step).
        self._hist_t: list[float] = []
        self._hist_p: list[np.ndarray] = []
        self._hist_v: list[np.ndarray] = []
        mock = world.config.mock
        for name in names:
            for key, value in vars(mock.faults_for(name)).items():
                if value:
                    self.set_fault(name, key, value)
        self._events = sorted(mock.events, key=lambda e: e.t_s)
        self._events_t0: float | None = None

    def connect(self, timeout_s: float) -> dict[str, str | None]:
        out = {}
        f = self.world.fleet
        for k, name in enumerate(self.names):
            if self.refused[k]:
                out[name] = "link refused"
                continue
            i = self._idx[k]
            f.reset_estimator(i, None if self.local_frame else self.world.initial_pos_m[i])
            f.set_controller(i, self.world.config.controller.onboard)  # param stabilizer.controller
            self.connected[k] = True
            out[name] = None
        return out

    def arm_events(self, t0_s: float) -> None:
        """Timed faults (`mock.events`) count from t0_s (the mission calls this when tracking starts)."""
        self._events_t0 = t0_s

    def _fire_events(self, t_s: float) -> None:
        while self._events and self._events_t0 is not None and t_s >= self._events_t0 + self._events[0].t_s:
            ev = self._events.pop(0)
            for name in [ev.uav] if ev.uav else self.names:
                if name in self._k:
                    self.set_fault(name, ev.fault, ev.value)

    def set_fault(self, name: str, key: str, value) -> None:
        """Any `mock.faults` key, at once (the same keys the CRTP mock takes)."""
        k = self._k[name]
        i = self._idx[k]
        f = self.world.fleet
        t = self.world.t_s
        if key == "silent":
            self.silent[k] = bool(value)
        elif key == "refuse":
            self.refused[k] = bool(value)
        elif key == "motor_failure" and value:
            f.fail_motors(i)
        elif key == "land" and value:
            f.fail_land(i, t)
        elif key == "battery_drain_v_per_min":
            f.extra_drain_rate_v_per_min[i] = float(value)
        elif key == "drift_m_s":
            ang = self.world.rng.uniform(0, 2 * np.pi)
            f.drift_vel[i] = (float(value) * np.cos(ang), float(value) * np.sin(ang), 0.0)
        elif key == "flyaway_m_s":
            if value:
                ang = self.world.rng.uniform(0, 2 * np.pi)
                f.fly_away(i, t, (float(value) * np.cos(ang), float(value) * np.sin(ang), 0.0))
        elif key == "flow_deck_missing":
            self.flow_deck[k] = not value
        elif key == "estimate_nan":
            f.est_nan[i] = bool(value)
        elif key == "loss":
            self.loss[k] = float(value)
        elif key == "latency_ms":
            self.latency_s[k] = float(value) / 1000.0
        else:
            raise NotSupportedError(f"sim://: unknown fault {key!r}")

    def preflight_info(self, names) -> dict[str, dict]:
        f = self.world.fleet
        var = f.kalman_pos_var_m2()  # as the cflib link judges them: varZ alone with a Flow deck
        out = {}
        for n in names:
            k = self._k[n]
            i = self._idx[k]
            if not self.connected[k] or self.silent[k]:
                out[n] = {"connected": False}
                continue
            out[n] = {
                "connected": True,
                "protocol_version": 12,
                "flow_deck": bool(self.flow_deck[k]),
                "battery_v": float(f.battery_v[i]),
                "kalman_var_m2": var[i][2:].tolist() if self.flow_deck[k] else var[i].tolist(),
                "can_fly": bool(not f.locked[i] and not f.motor_failed[i] and f.battery_v[i] > f.cfg.battery_empty_v),
            }
        return out

    def read(self, t_s: float) -> SwarmSnapshot:
        self.world.sync()
        self._fire_events(t_s)
        f = self.world.fleet
        pos, vel = f.estimate()
        alive = self.connected & ~self.silent
        if np.count_nonzero(self.latency_s):
            pos, vel = self._delayed(t_s, pos, vel)
        if np.count_nonzero(self.loss):
            alive = alive & (self.world.rng.random(len(self.names)) >= self.loss)
        heard = self._idx[alive]  # fleet rows of the UAVs heard this tick
        if len(heard) == len(alive):
            alive = slice(None)  # every UAV heard (the usual tick): plain copies, cheaper than masked ones
        self.last_pos[alive] = pos[heard] + self.frame_offset[alive]
        self.last_vel[alive] = vel[heard]
        self.last_stamp[alive] = t_s
        # Status as last heard: a lost or silent link shows old values (and an old stamp), not zeros.
        self.last_battery[alive] = f.battery_v[heard]
        self.last_flying[alive] = f.is_flying[heard]
        self.last_locked[alive] = f.locked[heard]
        self.last_tumbled[alive] = f.tumbled[heard]
        return SwarmSnapshot(
            t_s,
            self.names,
            _ro_copy(self.last_pos),
            _ro_copy(self.last_vel),
            _ro_copy(self.last_stamp),
            _ro_copy(self.last_battery),
            _ro_copy(self.last_flying),
            _ro_copy(self.last_locked),
            _ro_copy(self.last_tumbled),
        )

    def _delayed(self, t_s: float, pos: np.ndarray, vel: np.ndarray):
        """The estimate as measured latency_s ago (linear between the two bracketing samples).
        Vectorised over the UAVs: each one's bracketing samples are gathered from the history (usually
        every link has the same latency, so one pair of samples serves them all)."""
        ht, hp, hv = self._hist_t, self._hist_p, self._hist_v
        ht.append(t_s)
        hp.append(pos)
        hv.append(vel)
        horizon = t_s - float(self.latency_s.max()) - 1.0
        while len(ht) > 2 and ht[1] < horizon:
            del ht[0], hp[0], hv[0]
        lat = self.latency_s
        if lat[0] > 0 and not np.count_nonzero(lat != lat[0]):  # one latency on every link (the usual case)
            return self._delayed_one(t_s - float(lat[0]), pos, vel)
        ks = (self.latency_s > 0).nonzero()[0]
        out_p, out_v = pos.copy(), vel.copy()
        if not len(ks):
            return out_p, out_v
        ts = np.array(ht)
        tq = t_s - self.latency_s[ks]
        js = np.searchsorted(ts, tq)
        rows = self._idx[ks]
        last = len(ts) - 1
        for j in np.unique(js).tolist():
            m = js == j
            i = rows[m]
            if j == 0 or j > last:
                out_p[i], out_v[i] = hp[min(j, last)][i], hv[min(j, last)][i]
                continue
            w = ((tq[m] - ts[j - 1]) / (ts[j] - ts[j - 1]))[:, None]
            p0, v0 = hp[j - 1][i], hv[j - 1][i]
            out_p[i] = p0 + w * (hp[j][i] - p0)
            out_v[i] = v0 + w * (hv[j][i] - v0)
        return out_p, out_v

    def _delayed_one(self, tq: float, pos: np.ndarray, vel: np.ndarray):
        """`_delayed` when every link has the same latency: one query time tq, one pair of samples, the
        same arithmetic (a float64 scalar weight instead of a column of equal ones: the same bits)."""
        ht, hp, hv = self._hist_t, self._hist_p, self._hist_v
        j = bisect.bisect_left(ht, tq)  # np.searchsorted(ht, tq) (side left)
        last = len(ht) - 1
        rows = self._idx
        out_p, out_v = pos.copy(), vel.copy()
        if j == 0 or j > last:
            out_p[rows], out_v[rows] = hp[min(j, last)][rows], hv[min(j, last)][rows]
            return out_p, out_v
        w = (tq - ht[j - 1]) / (ht[j] - ht[j - 1])
        p0, v0 = hp[j - 1][rows], hv[j - 1][rows]
        out_p[rows] = p0 + w * (hp[j][rows] - p0)
        out_v[rows] = v0 + w * (hv[j][rows] - v0)
        return out_p, out_v

    def _targets(self, names: Iterable[str]) -> list[tuple[int, int]]:
        out = []
        for n in names:
            k = self._k[n]
            if self.connected[k] and not self.silent[k]:
                out.append((k, self._idx[k]))
        return out

    def send(self, batch: SetpointBatch) -> None:
        t = self.world.sync()
        ks = self._ks.get(batch.names)
        if ks is None:  # the batch's links, by its names: the same few tuples each flight
            if len(self._ks) > 64:
                self._ks.clear()
            ks = self._ks[batch.names] = np.array([self._k[n] for n in batch.names], int)
            ks.setflags(write=False)
        if len(ks) == 0:
            return
        ok = (self.connected & ~self.silent)[ks]
        if np.count_nonzero(self.loss):
            ok &= self.world.rng.random(len(ks)) >= self.loss[ks]
        if np.count_nonzero(ok) == len(ok):  # every setpoint goes through (the usual tick)
            ks_ok, pos, vel, acc = ks, batch.pos_m, batch.vel_m_s, batch.acc_m_s2
        else:
            ks_ok, pos, vel, acc = ks[ok], batch.pos_m[ok], batch.vel_m_s[ok], batch.acc_m_s2[ok]
        pos = pos - self.frame_offset[ks_ok]
        self.sent[ks_ok] += 1
        fleet = self.world.fleet
        if not np.count_nonzero(self.latency_s[ks_ok]):
            self._apply(fleet, batch.kind, self._idx[ks_ok], t, pos, vel, acc)
            return
        lat = self.latency_s[ks_ok]
        rows = self._idx[ks_ok]
        if not np.count_nonzero(lat != lat[0]):  # one latency on every link (the usual case)
            groups = [(lat[0], rows, (pos, vel.copy(), acc.copy()))]  # copies: applied later, as the masks made
        else:
            groups = []
            for delay in np.unique(lat):
                m = lat == delay
                groups.append((delay, rows[m], (pos[m], vel[m], acc[m])))
        for delay, idx, args in groups:
            self.world.deliver(t + delay, lambda tt, idx=idx, args=args: self._apply(fleet, batch.kind, idx, tt, *args))

    @staticmethod
    def _apply(fleet, kind, idx, t, pos, vel, acc):
        if kind is SetpointKind.FULL_STATE:
            fleet.set_full_state_batch(idx, t, pos, vel, acc)
        else:
            fleet.set_position_batch(idx, t, pos)

    def takeoff(self, names, height_m: float, duration_s: float) -> None:
        t = self.world.sync()
        for k, i in self._targets(names):
            self.world.fleet.hl_takeoff(i, t, height_m - self.frame_offset[k, 2], duration_s)

    def land(self, names, duration_s: float) -> None:
        t = self.world.sync()
        for k, i in self._targets(names):
            self.world.fleet.notify_setpoint_stop(i, t)
            self.world.fleet.hl_land(i, t, 0.0 - self.frame_offset[k, 2], duration_s)

    def stop(self, names) -> None:
        t = self.world.sync()
        for _, i in self._targets(names):
            self.world.fleet.hl_stop(i, t)

    def emergency_stop(self, names) -> None:
        t = self.world.sync()
        for _, i in self._targets(names):
            self.world.fleet.emergency_stop(i, t)

    def inject_fault(self, name: str, mode: FailMode) -> None:
        self.world.sync()
        key = {FailMode.LAND: "land", FailMode.MOTORS: "motor_failure", FailMode.LINK: "silent"}[mode]
        self.set_fault(name, key, True)

    def refuse(self, name: str) -> None:
        """Fault injection: this UAV's link will refuse to connect."""
        self.refused[self._k[name]] = True

    def health(self) -> dict[str, dict[str, float]]:
        return {
            n: {"setpoints_sent": float(self.sent[k]), "silent": float(self.silent[k])}
            for k, n in enumerate(self.names)
        }

    def true_positions(self) -> np.ndarray:
        return self.world.fleet.pos[self._idx]  # a new array (indexed by an index array)

    def close(self) -> None:
        pass


class SimTargetSource:
    """`TargetSource` over the simulated robot: the exact state (the paper's assumption)."""

    def __init__(self, world: SimWorld):
        self.world = world

    def start(self, t_s: float) -> None:
        self.world.sync()
        self.world.robot.start_profile(t_s)

    def state(self, t_s: float) -> TargetState:
        self.world.sync()
        r = self.world.robot
        return TargetState(t_s, r.pos_m, r.vel_m_s, r.acc_m_s2, age_s=0.0)

    def true_state(self, t_s: float) -> TargetState:
        return self.state(t_s)

    def close(self) -> None:
        pass


def _ro_copy(a: np.ndarray) -> np.ndarray:
    a = a.copy()
    a.setflags(write=False)
    return a


def open_sim_swarm(uris: dict[str, str], ctx) -> SimSwarmLink:
    names = tuple(uris)
    for n, u in uris.items():
        if u.split("://", 1)[1] not in ("", n):
            raise LinkError(f"uavs.{n}.uri: {u!r}: a sim:// URI names its UAV (sim://{n})")
    return SimSwarmLink(_world(ctx, names), names)


def open_sim_target(uri: str, ctx) -> SimTargetSource:
    return SimTargetSource(_world(ctx))
