"""The stabilizer kernel for many fleets stacked as one: a tick count per UAV.

A batched campaign (many runs stepped together, the rows of R runs' fleets in one set of arrays)
must keep every run's own step partition: a run's physics is stepped at its own times (its link
latency delivers setpoints between ticks) and its setpoints are rebuilt at its own chunk boundaries,
and the model's results depend on that partition. `run_ticks_each` advances each UAV by its own
number of 1 ms ticks in one call, so one call serves every run, and each UAV gets exactly the bits
`stabilizer.run_ticks(n_ticks[i], ...)` gives it in a fleet of its own (UAVs are independent: one
touches only its own rows). Kept out of stabilizer.py so that file's numba cache stays valid.
"""

from __future__ import annotations

from numba import njit

from .physics import PHYS_TAU_MOTOR, arm_xy_m, motor_lag
from .stabilizer import TICK_S, run_uav


@njit(cache=True)
def run_ticks_each(
    n_ticks, tick, ctrl_id, sp, pid_state, mel_state, ctl, st, gyro_lpf,
    pos, vel, acc, quat, omega, motor_f, pwm, enabled, battery_v, vbat_filt, params, impact,
):  # fmt: skip
    """`stabilizer.run_ticks` with n_ticks an (N,) int64 array: UAV i advances by n_ticks[i] ticks
    (0 leaves it untouched, its last state row `st[i]` included). Every other argument as there."""
    lag, arm = motor_lag(TICK_S, params[PHYS_TAU_MOTOR]), arm_xy_m(params)
    for i in range(tick.shape[0]):
        run_uav(i, n_ticks[i], tick, ctrl_id, sp, pid_state, mel_state, ctl, st, gyro_lpf,
                pos, vel, acc, quat, omega, motor_f, pwm, enabled, battery_v, vbat_filt, params, impact, lag, arm)  # fmt: skip
