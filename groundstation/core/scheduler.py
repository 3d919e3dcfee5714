"""A fixed-rate scheduler: tick k is due at t0 + k·dt (+ a phase offset); late ticks are counted, never burst.

If a tick runs past the next deadline, the scheduler skips the deadlines already missed and waits
for the next one ahead (counted in `skipped`), so a slow moment never becomes a burst of setpoints.

Phase lock (`PhaseLock`, optional): a Crazyflie streams its state log on its own clock at the tick
rate, so an estimate waits anything up to one period for the tick that uses it. Fed each tick with
the snapshot's estimate stamps (`Scheduler.note_arrivals`), the lock learns where in the period
the estimates arrive (every UAV's, a window of seconds) and moves the grid's offset so that the
tick comes just after them: the offset that minimises a high quantile of the estimates' age at the
tick (several UAVs at different phases: the best compromise), plus a margin. It moves slowly and
boundedly (at most `max_step_s` a tick, so two ticks are never closer than dt - max_step_s; the
rate is unchanged on average): later as soon as the arrivals creep up on the tick (a Crazyflie
clock a little slower than ours: half the margin gone), earlier only when that gains more than `hysteresis_s`. It only ever
shifts deadlines that the scheduler keeps on its own: no estimate arriving (a lost link) leaves
the offset where it is, and the ticks on their deadlines.

Wake on arrival (`WakeOnState`, optional): with the phase lock alone the tick still waits from
the estimates' arrival to a deadline placed after nearly all of them (their jitter). Instead, tick
k fires as soon as every live UAV has a new estimate since tick k-1 that arrived after the deadline
of tick k-1 (its slot of the grid; `FreshEstimates`: the link's arrival stamps, woken by its
arrival signal), or `grace_s` after the slot's first new estimate without the stragglers if they
are fewer than half (a lost packet, a slow radio: their estimates wait for the next tick, the
others do not wait for them).
Never later than its deadline, never sooner than `min_spacing_s` after tick k-1 and never before
the deadline of tick k-1: exactly one tick per period of the grid, 20 Hz on average, no two ticks
closer than `min_spacing_s` unless a deadline asks for it (after a late tick). A UAV whose
estimate is older than `stale_s` (a lost link) is not waited for; with no live UAV the ticks fall
on their deadlines. So a missing or dead link never delays a tick past its deadline: the heartbeat
does not depend on any link. Lateness is measured against the deadline: a tick that fires early
is not late (`early_s` says by how much it was early).
With both (`PhaseLockParams.centre`), the phase lock places the deadlines half a period after the
arrivals' median: the arrivals fall mid-way between two deadlines, so an arrival may come up to
about half a period early or late (less the spacing) and still fire its own tick at once.
"""

from __future__ import annotations

import math
from array import array
from dataclasses import dataclass, field

import numpy as np

from groundstation.core.clock import Clock


def _series() -> array:
    return array("d")


@dataclass
class TickTiming:
    """Per-tick lateness (wake time minus deadline) and work time, for summaries and logs. Packed
    doubles (8 bytes a tick, 0.6 MB per series for an hour at 20 Hz), not lists of float objects."""

    lateness_s: array = field(default_factory=_series)
    work_s: array = field(default_factory=_series)
    early_s: array = field(default_factory=_series)  # how long before its deadline the tick fired (0: on it or late)
    late_ticks: int = 0
    skipped: int = 0
    on_state_ticks: int = 0  # fired on the estimates' arrival (WakeOnState), not on the deadline
    phase_lock: PhaseLock | None = None  # the scheduler's, if it has one (its state goes in the summary)
    wake: WakeOnState | None = None

    def summary(self) -> dict:
        lat = np.asarray(self.lateness_s) if self.lateness_s else np.zeros(1)
        work = np.asarray(self.work_s) if self.work_s else np.zeros(1)
        return {
            "ticks": len(self.lateness_s),
            "late_ticks": self.late_ticks,
            "skipped_deadlines": self.skipped,
            "lateness_ms_p50": float(np.percentile(lat, 50) * 1e3),
            "lateness_ms_p99": float(np.percentile(lat, 99) * 1e3),
            "lateness_ms_max": float(lat.max() * 1e3),
            "work_ms_p50": float(np.percentile(work, 50) * 1e3),
            "work_ms_p99": float(np.percentile(work, 99) * 1e3),
            **({"phase_lock": self.phase_lock.summary()} if self.phase_lock is not None else {}),
            **({"wake_on_state": self._wake_summary()} if self.wake is not None else {}),
        }

    def _wake_summary(self) -> dict:
        early = np.asarray(self.early_s) if self.early_s else np.zeros(1)
        return {
            "on_state_ticks": self.on_state_ticks,
            "on_deadline_ticks": len(self.lateness_s) - self.on_state_ticks,
            "early_ms_p50": float(np.percentile(early, 50) * 1e3),
            "early_ms_max": float(early.max() * 1e3),
            "min_spacing_ms": self.wake.min_spacing_s * 1e3,
        }


@dataclass(frozen=True)
class PhaseLockParams:
    """How the phase lock estimates and moves (module docstring); defaults for 20 Hz."""

    window_ticks: int = 40  # arrivals kept per UAV (2 s at 20 Hz)
    update_ticks: int = 20  # re-estimate the best offset this often (1 s)
    min_samples: int = 40  # no estimate from fewer arrivals
    quantile: float = 0.99  # of the estimates' age at the tick: what the offset minimises
    margin_s: float = 0.001  # added after the best offset: an arrival a little later still makes it
    hysteresis_s: float = 0.002  # move only if that lowers the quantile by more than this
    max_step_s: float = 0.002  # the most the offset moves in one tick (ticks >= dt - this apart)
    bin_s: float = 0.00025  # resolution of the phase estimate
    centre: bool = False  # WakeOnState: the deadline half a period after the arrivals' median instead


class PhaseLock:
    """Where the state estimates arrive within the tick period, and the deadline offset that follows
    them (module docstring). Pure: fed stamps and deadlines, no clock of its own."""

    def __init__(self, dt_s: float, params: PhaseLockParams = PhaseLockParams()):
        self.dt_s = dt_s
        self.p = params
        self.offset_s = 0.0  # added to every nominal deadline
        self.goal_s = 0.0
        self.updates = 0
        self.moves = 0  # how often a new goal was set
        self._n_bins = max(2, int(round(dt_s / params.bin_s)))
        self._lead = np.full((params.window_ticks, 0), np.nan)  # (window, N): nominal deadline - arrival
        self._row = 0
        self._ticks = 0
        self._last: np.ndarray | None = None

    def summary(self) -> dict:
        """The offset reached, how often it was re-aimed, and the age quantile there (ms)."""
        here = self.age_quantile_s(np.zeros(1))[0]
        return {
            "offset_ms": self.offset_s * 1e3,
            "moves": self.moves,
            "updates": self.updates,
            f"age_ms_q{self.p.quantile * 100:g}": float(here * 1e3) if np.isfinite(here) else None,
        }

    def observe(self, nominal_s: float, stamps_s: np.ndarray) -> None:
        """One tick's snapshot stamps (one per UAV; -inf or NaN: never heard) and the tick's nominal
        deadline (without the offset). Only stamps that changed since the last tick are arrivals."""
        stamps = np.asarray(stamps_s, float)
        if self._last is None or self._last.shape != stamps.shape:
            self._last = np.full(stamps.shape, np.nan)
            self._lead = np.full((self.p.window_ticks, len(stamps)), np.nan)
        new = np.isfinite(stamps) & (stamps != self._last)
        self._last = stamps.copy()
        row = self._lead[self._row % self.p.window_ticks]
        row.fill(np.nan)
        row[new] = np.mod(nominal_s - stamps[new], self.dt_s)
        self._row += 1

    def step(self) -> float:
        """After each tick: re-estimate every `update_ticks`, then move toward the goal by at most
        `max_step_s`. Returns the offset for the next deadline."""
        self._ticks += 1
        if self._ticks % self.p.update_ticks == 0:
            self._update()
        gap = self.goal_s - self.offset_s
        self.offset_s += min(max(gap, -self.p.max_step_s), self.p.max_step_s)
        return self.offset_s

    def age_quantile_s(self, shifts_s: np.ndarray) -> np.ndarray:
        """The `quantile` of the estimates' age at the tick, were the offset moved by each of
        `shifts_s` (within half a period) from the goal; NaN without enough arrivals."""
        lead = self._lead[np.isfinite(self._lead)]
        shifts = np.asarray(shifts_s, float)
        if len(lead) < self.p.min_samples:
            return np.full(shifts.shape, np.nan)
        nb, w = self._n_bins, self.dt_s / self._n_bins
        counts = np.bincount(np.floor(np.mod(lead + self.goal_s, self.dt_s) / w).astype(np.int64) % nb, minlength=nb)
        j = np.round(shifts / w).astype(np.int64)
        shifted = counts[(np.arange(nb)[None, :] - j[:, None]) % nb]  # ages with the tick j bins later
        k = np.argmax(np.cumsum(shifted, axis=1) >= self.p.quantile * len(lead), axis=1)
        return (k + 1) * w

    def _update(self) -> None:
        if self.p.centre:
            self._update_centre()
            return
        nb, w = self._n_bins, self.dt_s / self._n_bins
        shifts = (np.arange(nb) - nb // 2) * w  # -dt/2 .. dt/2: the shorter way round
        cost = self.age_quantile_s(shifts)
        if not np.isfinite(cost).all():
            return
        self.updates += 1
        here = float(cost[nb // 2])
        best = int(np.argmin(cost))
        shift = float(shifts[best]) + self.p.margin_s
        # Later at once (arrivals creeping up on the tick would soon miss it); earlier only for a gain.
        if shift > max(w, self.p.margin_s / 2) or (shift < 0 and here > float(cost[best]) + self.p.hysteresis_s):
            self.goal_s += shift
            self.moves += 1

    def _update_centre(self) -> None:
        """`centre`: the arrivals mid-way between two deadlines, as far from either as they can be
        (a tick woken on arrival then has half a period of jitter either way before it misses)."""
        lead = self._lead[np.isfinite(self._lead)]
        if len(lead) < self.p.min_samples:
            return
        self.updates += 1
        dt = self.dt_s
        goal = dt / 2 - arrival_phase_s(lead, dt)  # lead + offset = dt/2: the age at the deadline
        shift = float(np.mod(goal - self.goal_s + dt / 2, dt) - dt / 2)  # the shorter way round
        if abs(shift) > self.p.hysteresis_s:
            self.goal_s += shift
            self.moves += 1


@dataclass(frozen=True)
class WakeOnState:
    """When a tick may fire on the estimates' arrival (module docstring)."""

    min_spacing_s: float = 0.030  # never two ticks closer (unless a deadline asks for it)
    stale_s: float = 0.1  # a UAV whose latest estimate is older is not waited for (a lost link)
    quorum: float = 1.0  # the fraction of the live UAVs whose new estimate fires the tick
    grace_s: float = 0.010  # or this long after the slot's first new estimate (a straggler waits a tick)


class StateArrivals:
    """What a link offers for `WakeOnState`: its estimates' arrival stamps, read without waiting
    (one per UAV, -inf: none yet), and a signal of a new arrival. A real link implements `wait`; a
    simulated one on a virtual clock `next_s` (groundstation.core.clock.Wakeup)."""

    def stamps(self) -> np.ndarray:
        raise NotImplementedError

    def wait(self, timeout_s: float) -> None:
        raise NotImplementedError

    def next_s(self) -> float:
        return math.inf


class FreshEstimates:
    """The `Wakeup` of a tick on the estimates' arrival: ready when at least `quorum` of the live UAVs
    (latest estimate younger than `stale_s`) have a new one since the stamps of the last tick
    (`mark`); never with no live UAV. Pure but for the clock it reads the estimates' age on."""

    def __init__(self, arrivals: StateArrivals, clock: Clock, params: WakeOnState):
        self.arrivals = arrivals
        self.clock = clock
        self.p = params
        self._used: np.ndarray | None = None  # the stamps the last tick read
        self._after_s = -math.inf
        self._first_s = math.inf  # the slot's first new estimate (for grace_s)

    def mark(self, stamps_s: np.ndarray) -> None:
        self._used = np.asarray(stamps_s, float).copy()

    def open_slot(self, start_s: float) -> None:
        """Only estimates that arrived after `start_s` (the last deadline) count for this tick."""
        self._after_s = start_s

    def ready(self) -> bool:
        st, now, p = self.arrivals.stamps(), self.clock.now(), self.p
        self._first_s = first_new_s(st, self._used, now, p.stale_s, self._after_s)
        if fresh_quorum(st, self._used, now, p.stale_s, p.quorum, self._after_s):
            return True
        # grace_s after the first: without the stragglers, if they are fewer than half (a lone late
        # estimate of the slot before must not fire the tick ahead of the punctual ones)
        return now >= self._first_s + p.grace_s and fresh_quorum(
            st, self._used, now, p.stale_s, GRACE_QUORUM, self._after_s
        )

    def _grace_s(self) -> float:
        """When the grace of this slot ends, if it is still ahead (else inf)."""
        end = self._first_s + self.p.grace_s
        return end if end > self.clock.now() else math.inf

    def wait(self, timeout_s: float) -> None:
        self.arrivals.wait(min(timeout_s, self._grace_s() - self.clock.now()))

    def next_s(self) -> float:
        return min(self.arrivals.next_s(), self._grace_s())


GRACE_QUORUM = 0.5 + 1e-6  # more than half of the live UAVs


def first_new_s(stamps_s: np.ndarray, used_s: np.ndarray | None, now_s: float, stale_s: float, after_s: float) -> float:
    """When the first new estimate of the slot arrived (as `fresh_quorum` counts them); inf: none yet."""
    st = np.asarray(stamps_s, float)
    new = np.isfinite(st) & (now_s - st < stale_s) & (st > after_s)
    if used_s is not None and len(used_s) == len(st):
        new &= ~(st <= used_s)
    return float(st[new].min()) if new.any() else math.inf


def fresh_quorum(
    stamps_s: np.ndarray,
    used_s: np.ndarray | None,
    now_s: float,
    stale_s: float,
    quorum: float,
    after_s: float = -math.inf,
) -> bool:
    """Whether at least `quorum` of the live UAVs (estimate younger than `stale_s` at `now_s`) have an
    estimate newer than `used_s` (the last tick's; None: every estimate is new) that arrived after
    `after_s` (the tick's slot: one that came before the last deadline belongs to the tick before,
    else the ticks could settle a whole arrival behind). False with none live."""
    st = np.asarray(stamps_s, float)
    live = np.isfinite(st) & (now_s - st < stale_s)
    n_live = int(np.count_nonzero(live))
    if not n_live:
        return False
    new = live & (st > after_s)
    if used_s is not None and len(used_s) == len(st):
        new &= ~(st <= used_s)
    return int(np.count_nonzero(new)) >= math.ceil(quorum * n_live - 1e-9)


class Scheduler:
    """Run ticks at `rate_hz` on `clock`. A tick is late if it starts more than `late_fraction`·dt
    after its deadline. With `phase_lock`, deadlines follow the state estimates' arrival phase
    (`note_arrivals`); with `wake` and `arrivals`, a tick fires as soon as the estimates are in,
    bounded by its deadline (module docstring)."""

    def __init__(
        self,
        clock: Clock,
        rate_hz: float,
        late_fraction: float = 0.5,
        phase_lock: PhaseLock | None = None,
        wake: WakeOnState | None = None,
        arrivals: StateArrivals | None = None,
    ):
        self.clock = clock
        self.dt_s = 1.0 / rate_hz
        self.late_s = late_fraction * self.dt_s
        self.timing = TickTiming()
        self.t0_s = clock.now()
        self.k = 0
        self.fresh = FreshEstimates(arrivals, clock, wake) if wake is not None and arrivals is not None else None
        if phase_lock is not None and phase_lock.p.centre and self.fresh is None:
            phase_lock = None  # centred deadlines are for ticks woken on arrival: the worst place for the others
        self.phase_lock = phase_lock
        self.timing.phase_lock = phase_lock
        self.offset_s = 0.0
        self.timing.wake = wake if self.fresh is not None else None
        self._fired_s = -math.inf  # when the last tick fired

    def deadline(self, k: int | None = None) -> float:
        return self.t0_s + (self.k if k is None else k) * self.dt_s + self.offset_s

    def note_arrivals(self, stamps_s: np.ndarray) -> None:
        """The estimate stamps the current tick read (one per UAV), for the phase lock."""
        if self.phase_lock is not None:
            self.phase_lock.observe(self.t0_s + self.k * self.dt_s, stamps_s)
        if self.fresh is not None:
            self.fresh.mark(stamps_s)

    def wait_next(self) -> float:
        """Sleep until the next tick's deadline (or, with `wake`, until the estimates are in, within
        its bounds); return the tick's time: its deadline, or when it fired if that was earlier."""
        due = self.deadline()
        if self.fresh is None:
            self.clock.sleep_until(due)
        else:
            spacing = self.fresh.p.min_spacing_s
            # Not sooner than the spacing after the last tick, nor before the last deadline (one tick
            # per period); the deadline itself wins over the spacing (after a late tick).
            self.fresh.open_slot(due - self.dt_s)
            self.clock.sleep_until(min(max(self._fired_s + spacing, due - self.dt_s), due))
            if self.clock.wait_until(due, self.fresh) and self.clock.now() < due:
                self.timing.on_state_ticks += 1
        woke = self.clock.now()
        self._fired_s = woke
        late = woke - due
        self.timing.lateness_s.append(max(late, 0.0))
        if self.fresh is not None:
            self.timing.early_s.append(max(-late, 0.0))
        if late > self.late_s:
            self.timing.late_ticks += 1
        return min(due, woke)

    def done_tick(self) -> None:
        """Mark the tick's work done; advance to the next deadline still ahead."""
        now = self.clock.now()
        self.timing.work_s.append(now - min(self.deadline(), self._fired_s))
        self.k += 1
        if self.phase_lock is not None:
            self.offset_s = self.phase_lock.step()
        due = self.deadline()
        behind = int((now - due) // self.dt_s) + 1 if now > due else 0
        if behind > 0:
            self.k += behind
            self.timing.skipped += behind


def arrival_phase_s(stamps_s: np.ndarray, period_s: float) -> float:
    """Where in the period a stream's arrivals fall (seconds in [0, period)): the circular median,
    robust to a few late ones; NaN without a finite stamp."""
    st = np.asarray(stamps_s, float)
    st = st[np.isfinite(st)]
    if not len(st):
        return math.nan
    ph = np.mod(st, period_s)
    ref = ph[0]
    rel = np.mod(ph - ref + period_s / 2, period_s) - period_s / 2  # around the first one, no wrap
    return float(np.mod(ref + np.median(rel), period_s))


def phase_restarts(phases_s: np.ndarray, period_s: float, tol_s: float) -> tuple[float, np.ndarray]:
    """Streams (a log block per UAV, each on its Crazyflie's timer) to restart so that all arrive in
    step: the reference phase is the one most streams share within `tol_s` (ties: the first); the
    streams further than `tol_s` from it are the ones to restart. Returns (reference, their mask)."""
    ph = np.asarray(phases_s, float)
    ok = np.isfinite(ph)
    if not ok.any():
        return math.nan, np.zeros(len(ph), bool)
    d = np.abs(np.mod(ph[:, None] - ph[None, :] + period_s / 2, period_s) - period_s / 2)
    near = np.where(ok[:, None] & ok[None, :], d <= tol_s, False).sum(axis=1)
    ref = float(ph[int(np.argmax(near))])
    off = np.abs(np.mod(ph - ref + period_s / 2, period_s) - period_s / 2)
    return ref, ok & (off > tol_s)
