"""Clocks and the fixed-rate scheduler: absolute deadlines, late ticks counted, never a burst."""

from groundstation.core.clock import VirtualClock
from groundstation.core.scheduler import Scheduler


def test_the_virtual_clock_jumps_and_advances_its_listeners_first():
    clock = VirtualClock()
    seen = []
    clock.add_listener(lambda t: seen.append((t, clock.now())))
    clock.sleep_until(1.5)
    assert clock.now() == 1.5 and seen == [(1.5, 0.0)]
    clock.sleep_until(1.0)  # the past: no-op
    assert clock.now() == 1.5 and len(seen) == 1


def test_ticks_fall_on_absolute_deadlines_without_drift():
    clock = VirtualClock()
    s = Scheduler(clock, 20.0)
    due = []
    for _ in range(1000):
        due.append(s.wait_next())
        clock.advance(0.013)  # work
        s.done_tick()
    assert due[-1] == s.t0_s + 999 * 0.05
    assert s.timing.late_ticks == 0


def test_a_slow_tick_is_counted_and_missed_deadlines_are_skipped_not_burst():
    clock = VirtualClock()
    s = Scheduler(clock, 20.0)
    due = []
    for k in range(10):
        due.append(s.wait_next())
        clock.advance(0.17 if k == 3 else 0.01)  # tick 3 overruns by more than 3 periods
        s.done_tick()
    gaps = [b - a for a, b in zip(due, due[1:])]
    assert min(gaps) >= 0.05 - 1e-9  # never two ticks closer than one period
    assert s.timing.skipped == 3
    assert due[4] - due[3] == 0.2  # resumes on the grid
