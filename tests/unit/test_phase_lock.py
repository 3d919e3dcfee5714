"""The scheduler's phase lock, on a virtual clock: ticks move to just after the state estimates'
arrival, slowly and boundedly, and stay on their own deadlines when no estimate arrives."""

import numpy as np

from groundstation.core.clock import VirtualClock
from groundstation.core.scheduler import PhaseLock, PhaseLockParams, Scheduler

DT_S = 0.05


def _fly(phases_s, seconds: float, jitter_s: float = 0.0005, period_s: float = DT_S, stop_after_s=None, seed=1):
    """Ticks of a phase-locked 20 Hz scheduler while UAVs stream estimates every `period_s`, UAV i
    starting at phases_s[i] (plus arrival jitter). Returns (deadlines, ages at each tick (K, N), lock)."""
    rng = np.random.default_rng(seed)
    clock = VirtualClock(100.0)
    lock = PhaseLock(DT_S)
    s = Scheduler(clock, 1.0 / DT_S, phase_lock=lock)
    phases = np.asarray(phases_s, float)
    n_emit = int(seconds / period_s) + 2
    arrive = clock.now() + phases[None, :] + period_s * np.arange(n_emit)[:, None]
    arrive = arrive + rng.exponential(jitter_s, arrive.shape)  # late, never early
    if stop_after_s is not None:
        arrive[arrive > clock.now() + stop_after_s] = np.inf
    deadlines, ages = [], []
    t_start = clock.now()
    for _ in range(int(seconds / DT_S)):
        due = s.wait_next()
        now = clock.now()
        got = np.maximum.accumulate(np.where(arrive <= now, arrive, -np.inf)[: int((now - t_start) / period_s) + 2])
        stamps = got[-1]
        s.note_arrivals(stamps)
        deadlines.append(due)
        ages.append(due - stamps)
        clock.advance(0.003)  # the tick's work
        s.done_tick()
    return np.array(deadlines), np.array(ages), lock


def test_the_ticks_move_to_just_after_the_estimates_arrival_and_stay_there():
    deadlines, ages, lock = _fly([0.013, 0.0132, 0.0135, 0.0131], 30.0)  # arrivals 37 ms before each tick
    settled = ages[len(ages) // 3 :]
    assert np.percentile(settled, 99) < 0.005  # was 37 ms: the margin and the jitter's tail remain
    assert np.all(settled >= 0)  # ... and no tick before its estimate (an age of a whole period)
    assert lock.moves <= 6  # one move to the arrivals, then small corrections for the jitter


def test_ticks_are_never_closer_than_the_bound_and_the_rate_is_unchanged_on_average():
    deadlines, _, lock = _fly([0.013, 0.04], 20.0, jitter_s=0.002)
    gaps = np.diff(deadlines)
    assert gaps.min() >= DT_S - PhaseLockParams().max_step_s - 1e-9
    assert gaps.max() <= DT_S + PhaseLockParams().max_step_s + 1e-9
    assert abs(np.mean(gaps[len(gaps) // 2 :]) - DT_S) < 1e-4


def test_it_follows_a_crazyflie_clock_that_runs_slow():
    _, ages, _ = _fly([0.02] * 3, 120.0, period_s=DT_S * (1 + 2e-4))  # 200 ppm: 24 ms over two minutes
    assert np.percentile(ages[-400:], 99) < 0.005


def test_two_groups_of_uavs_at_different_phases_get_the_tick_that_minimises_the_oldest_estimate():
    _, ages, _ = _fly([0.010, 0.010, 0.022, 0.022], 20.0)  # 12 ms apart
    late = ages[-100:]
    assert np.percentile(late, 99) < 0.012 + 0.004  # the earlier group waits for the later one, no longer
    assert np.all(late >= 0)


def test_estimates_stamped_on_the_deadline_move_the_grid_by_the_margin_once_and_no_more():
    """A world stepped to each deadline: every estimate is as fresh as it can be, the lock only
    adds its margin (a real arrival may come a little later) and then stays."""
    clock = VirtualClock()
    p = PhaseLockParams()
    s = Scheduler(clock, 20.0, phase_lock=PhaseLock(DT_S, p))
    offsets = []
    for _ in range(400):
        due = s.wait_next()
        s.note_arrivals(np.full(3, due - s.offset_s))  # the estimate of the nominal deadline
        clock.advance(0.001)
        s.done_tick()
        offsets.append(s.offset_s)
    assert s.phase_lock.moves == 1 and offsets[-1] == p.margin_s and max(offsets) == p.margin_s


def test_no_estimate_arriving_never_stalls_or_moves_the_ticks():
    clock = VirtualClock()
    s = Scheduler(clock, 20.0, phase_lock=PhaseLock(DT_S))
    for k in range(200):
        assert s.wait_next() == s.t0_s + k * DT_S
        s.note_arrivals(np.full(2, -np.inf))
        s.done_tick()
    assert s.timing.late_ticks == 0


def test_a_stream_that_stops_leaves_the_offset_where_it_was_and_the_ticks_going():
    deadlines, _, lock = _fly([0.013] * 2, 20.0, stop_after_s=8.0)
    gaps = np.diff(deadlines)
    assert len(deadlines) == 400
    assert np.allclose(gaps[-150:], DT_S)  # on the (shifted) grid
    assert lock.offset_s != 0.0
