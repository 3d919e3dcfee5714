"""Ticks woken on the state estimates' arrival (groundstation.core.scheduler.WakeOnState), on the
virtual clock: fire on readiness, never after the deadline, never closer than the minimum spacing,
one tick per period, and a dead link never delays a tick."""

import math
import os
import threading

import numpy as np
import pytest

from groundstation.core.clock import RealClock, VirtualClock
from groundstation.core.scheduler import (
    FreshEstimates,
    PhaseLock,
    PhaseLockParams,
    Scheduler,
    StateArrivals,
    WakeOnState,
    fresh_quorum,
)

DT = 0.05


class Scheduled(StateArrivals):
    """Arrivals at given times, per UAV (a column each; NaN: lost), on a virtual clock."""

    def __init__(self, clock, times_s):
        self.clock = clock
        self.t = np.asarray(times_s, float)

    def stamps(self):
        now = self.clock.now()
        out = np.full(self.t.shape[1], -math.inf)
        for j in range(self.t.shape[1]):
            got = self.t[:, j][self.t[:, j] <= now]
            if len(got):
                out[j] = got.max()
        return out

    def next_s(self):
        later = self.t[self.t > self.clock.now()]
        return float(later.min()) if len(later) else math.inf


def run(times_s, n_ticks, wake=None, lock=None, t0=0.0):
    wake = wake or WakeOnState()
    clock = VirtualClock(t0)
    arr = Scheduled(clock, times_s)
    s = Scheduler(clock, 1 / DT, phase_lock=lock, wake=wake, arrivals=arr)
    ticks = []  # (tick time, deadline, stamps read)
    for _ in range(n_ticks):
        due = s.deadline()
        t = s.wait_next()
        st = arr.stamps()
        ticks.append((t, due, st))
        s.note_arrivals(st)
        s.done_tick()
    return s, ticks


def grid(n, phase_s, n_uavs=3, jitter=None):
    t = phase_s + DT * np.arange(n)[:, None] + np.zeros((1, n_uavs))
    return t if jitter is None else t + jitter


def test_a_tick_fires_on_the_arrival_of_every_uavs_estimate_not_on_its_deadline():
    times = grid(60, 0.021)
    times[:, 1] += 0.002  # the last UAV's estimate comes 2 ms after the others'
    s, ticks = run(times, 40)
    for t, due, st in ticks[2:]:  # tick 1 waits out the spacing after tick 0 (at t = 0)
        assert t <= due
        assert t == pytest.approx(st.max())  # at the last arrival, age 0 for it
    assert s.timing.late_ticks == 0 and s.timing.on_state_ticks >= 38
    assert s.timing.summary()["wake_on_state"]["early_ms_p50"] == pytest.approx(27.0, abs=0.01)


def test_never_after_the_deadline_when_the_estimates_miss_it():
    times = grid(60, 0.003)  # arrivals 3 ms after each deadline (no phase lock to move it)
    times[::2, 0] += DT * 0.9  # and every other one of one UAV very late
    s, ticks = run(times, 40)
    assert all(t <= due for t, due, _ in ticks)
    assert s.timing.late_ticks == 0 and max(s.timing.lateness_s) == 0.0


def test_no_two_ticks_closer_than_the_minimum_spacing_and_one_tick_per_period():
    times = np.sort(np.concatenate([grid(80, 0.01), grid(80, 0.02)]), axis=0)  # 40 Hz estimates, in pairs
    s, ticks = run(times, 60, WakeOnState(min_spacing_s=0.03))
    t = np.array([x[0] for x in ticks])
    assert np.diff(t).min() >= 0.03 - 1e-9
    assert t[-1] <= ticks[-1][1] and t[-1] > ticks[-1][1] - DT  # the 60th tick in the 60th period: 20 Hz


def test_a_dead_link_never_delays_a_tick_and_is_no_longer_waited_for():
    times = grid(100, 0.02)
    times[20:, 2] = np.nan  # cf3's link dies at t = 1 s
    s, ticks = run(times, 80, WakeOnState(stale_s=0.1))
    assert all(t <= due for t, due, _ in ticks)
    later = [(t, st) for t, _, st in ticks if t > 1.2]  # past stale_s: fired on the live ones' arrival
    assert later and all(t == pytest.approx(st[:2].max()) for t, st in later)


def test_with_every_link_dead_the_ticks_keep_their_deadlines():
    times = grid(10, 0.02)
    s, ticks = run(times, 30)
    tail = ticks[15:]  # the estimates stopped at 0.47 s
    assert all(t == pytest.approx(due) for t, due, _ in tail)
    assert s.timing.late_ticks == 0


def test_an_estimate_from_before_the_last_deadline_does_not_fire_the_tick_early():
    """Arrivals 22 ms into the period: a tick must fire on its own slot's arrival (age 0), never
    settle at the slot's start on the previous slot's estimate (age 28 ms)."""
    times = grid(60, 0.022)
    _, ticks = run(times, 40, t0=0.0)
    ages = [t - st.max() for t, _, st in ticks[2:]]
    assert max(ages) == pytest.approx(0.0, abs=1e-9)


def test_the_ready_rule_counts_live_new_estimates_only():
    used = np.array([1.0, 1.0, 1.0, 1.0])
    st = np.array([1.05, 1.05, 1.0, -np.inf])
    assert not fresh_quorum(st, used, 1.06, 0.1, 1.0)  # cf3 live and not new yet
    assert fresh_quorum(st, used, 1.06, 0.1, 0.6)  # 2 of 3 live is enough for a 0.6 quorum
    assert fresh_quorum(st, used, 1.2, 0.1, 1.0) is False  # nobody live: never ready
    assert fresh_quorum(np.array([1.05, 1.05, 0.9, -np.inf]), used, 1.06, 0.1, 1.0)  # cf3 stale: not waited for
    assert not fresh_quorum(st, used, 1.06, 0.1, 0.5, after_s=1.06)  # all before the slot


def test_the_centred_phase_lock_puts_the_deadlines_half_a_period_after_the_arrivals():
    lock = PhaseLock(DT, PhaseLockParams(centre=True, max_step_s=0.002))
    times = grid(400, 0.007, 4, jitter=np.random.default_rng(1).normal(0, 0.002, (400, 4)))
    s, ticks = run(times, 300, lock=lock)
    lead = np.mod(np.array([due for _, due, _ in ticks[-40:]])[:, None] - times[260:300], DT)
    assert np.median(lead) == pytest.approx(DT / 2, abs=0.003)
    assert s.timing.late_ticks == 0


def test_the_real_clock_returns_on_the_signal_before_its_deadline():
    r, w = os.pipe()
    stamps = [-math.inf]

    class Piped(StateArrivals):
        def stamps(self):
            return np.array(stamps)

        def wait(self, timeout_s):
            import select

            if select.select([r], [], [], timeout_s)[0]:
                os.read(r, 64)

    clock = RealClock()
    fresh = FreshEstimates(Piped(), clock, WakeOnState())

    def arrive():
        stamps[0] = clock.now()
        os.write(w, b"\0")

    timer = threading.Timer(0.02, arrive)
    timer.start()
    try:
        assert clock.wait_until(clock.now() + 5.0, fresh) is True
    finally:
        timer.cancel()
        os.close(r)
        os.close(w)


def test_a_straggler_is_waited_for_grace_s_at_most():
    times = grid(60, 0.02)
    times[5::3, 2] += 0.03  # cf3's estimate 30 ms late every third period
    s, ticks = run(times, 40, WakeOnState(grace_s=0.01))
    for t, due, st in ticks[2:]:
        first = st[:2].max()  # the punctual ones arrived together
        assert t <= due and t <= first + 0.01 + 1e-9
    assert s.timing.late_ticks == 0


def test_centred_deadlines_only_for_ticks_woken_on_arrival():
    clock = VirtualClock()
    lock = PhaseLock(DT, PhaseLockParams(centre=True))
    assert Scheduler(clock, 1 / DT, phase_lock=lock).phase_lock is None  # a link without arrival signal
    assert (
        Scheduler(
            clock, 1 / DT, phase_lock=lock, wake=WakeOnState(), arrivals=Scheduled(clock, grid(2, 0.0))
        ).phase_lock
        is lock
    )
