"""Many fleets stacked as one, each run stepped by its own tick counts, keep their own bits.

The batched campaign's keystone (docs/performance.md, issue 14): `run_ticks_each` advances the
stacked rows of several runs in one call with a tick count per UAV; each run must end exactly where
its own fleet, stepped alone by `run_ticks` with the same partition, ends.
"""

from __future__ import annotations

import numpy as np
import pytest

from gs_drivers.sim.crazyflie.firmware import layout as L
from gs_drivers.sim.crazyflie.firmware.physics import default_params
from gs_drivers.sim.crazyflie.firmware.stabilizer import StabilizerArrays, run_ticks

ARRAYS = ("tick", "ctrl_id", "sp", "pid_state", "mel_state", "ctl", "st", "gyro_lpf", "quat", "omega", "motor_f",
          "pwm", "enabled", "vbat_filt", "impact")  # fmt: skip


class _Fleet:
    def __init__(self, n: int):
        self.a = StabilizerArrays(np.zeros((n, 3)))
        self.pos, self.vel, self.acc = np.zeros((n, 3)), np.zeros((n, 3)), np.zeros((n, 3))
        self.bv = np.full(n, 4.0)
        self.p = default_params()

    def args(self):
        a = self.a
        return (a.tick, a.ctrl_id, a.sp, a.pid_state, a.mel_state, a.ctl, a.st, a.gyro_lpf, self.pos, self.vel,
                self.acc, a.quat, a.omega, a.motor_f, a.pwm, a.enabled, self.bv, a.vbat_filt, self.p, a.impact)  # fmt: skip


def _stack(fleets: list[_Fleet]) -> _Fleet:
    out = _Fleet(sum(len(f.pos) for f in fleets))
    for name in ARRAYS:
        setattr(out.a, name, np.concatenate([getattr(f.a, name) for f in fleets]))
    for name in ("pos", "vel", "acc", "bv"):
        setattr(out, name, np.concatenate([getattr(f, name) for f in fleets]))
    return out


def _hover(f: _Fleet, i: int, pos_m) -> None:
    for j in (0, 1, 2, 5):
        f.a.sp[i, L.SP_MODE_X + j] = L.MODE_ABS
    f.a.sp[i, L.SP_POS : L.SP_POS + 3] = pos_m


@pytest.mark.slow  # compiles run_ticks_each (tens of seconds cold, once per source change)
def test_stacked_runs_stepped_by_their_own_tick_counts_end_with_the_bits_of_each_run_alone():
    from gs_drivers.sim.crazyflie.firmware.stabilizer_batch import run_ticks_each

    sizes = (2, 5, 3)
    rng = np.random.default_rng(14)
    alone = [_Fleet(n) for n in sizes]
    for r, f in enumerate(alone):
        f.a.enabled[:] = True
        f.a.enabled[-1] = r != 1  # one UAV of run 1 with its motors off
        for i in range(len(f.pos)):
            _hover(f, i, (0.2 * i - 0.1 * r, 0.1 * r, 0.3 + 0.05 * i))
        f.a.set_controller(0, L.CONTROLLER_MELLINGER)  # both controllers in every run
    batch = _stack(alone)
    rows = np.cumsum((0, *sizes))
    # Each run's own partition: chunks of 1..50 ticks, different for every run, some runs idle in a call.
    for _call in range(40):
        k_run = rng.integers(0, 51, len(sizes))
        for r, f in enumerate(alone):
            new_z = 0.3 + 0.2 * rng.random()
            f.a.sp[:, L.SP_POS + 2] = new_z  # setpoints change between chunks, as the fleet rebuilds them
            batch.a.sp[rows[r] : rows[r + 1], L.SP_POS + 2] = new_z
            run_ticks(int(k_run[r]), *f.args())
        run_ticks_each(np.repeat(k_run, sizes).astype(np.int64), *batch.args())
    for r, f in enumerate(alone):
        s = slice(rows[r], rows[r + 1])
        for name in ARRAYS:
            assert np.array_equal(getattr(batch.a, name)[s], getattr(f.a, name)), (r, name)
        for name in ("pos", "vel", "acc"):
            assert np.array_equal(getattr(batch, name)[s], getattr(f, name)), (r, name)
    assert np.abs(batch.pos[:, 2]).max() > 0.2  # they flew (the comparison is not of UAVs at rest)
