"""The firmware supervisor's kernel needs no batched variant: the rows of many runs' fleets stacked
as one, updated on the rows of the runs due (gather, kernel, scatter), keep each run's own bits.

In a batched campaign (issue 14, docs/campaign/batching.md) every run's supervisor ticks on the same
25 Hz grid, but each run evaluates a tick at its own step time: the stack updates a tick's rows in
groups of runs, as they come due.
"""

from __future__ import annotations

import numpy as np

from gs_drivers.sim.crazyflie.firmware import supervisor as S
from gs_drivers.sim.crazyflie.firmware import supervisor_kernel as K

SIZES = (2, 8, 5, 3)
PACKED = ("state", "tm", "fl", "par", "conditions", "info")


def _inputs(rng, n: int, k: int):
    thrust = rng.random(n) < (0.2 if k < 20 else 0.9)  # on the floor first, then mostly flying
    acc = np.tile((0.0, 0.0, 1.0), (n, 1)) + rng.normal(0.0, 0.05, (n, 3))
    age = rng.uniform(0.0, 0.3, n)
    if k > 150:  # later, UAV 0 of every run turns upside down and its setpoints go stale (lock)
        acc[0, 2] = -0.5
        age[0] = 2.5
    hl = rng.random((n, 3)) < 0.5
    return thrust, acc, age, hl


def test_stacked_supervisors_updated_in_groups_of_runs_keep_each_runs_bits():
    rng = np.random.default_rng(25)
    alone = [S.Supervisor(n) for n in SIZES]
    stack = S.Supervisor(sum(SIZES))
    edges = np.cumsum((0, *SIZES))
    t = 0.0
    seen = set()
    for k in range(300):  # 12 s of 25 Hz ticks
        ins = [_inputs(rng, n, k) for n in SIZES]
        for sup, (thrust, acc, age, hl) in zip(alone, ins):
            sup.update(t, thrust, acc, age, *hl.T)
        thrust, acc, age, hl = (np.concatenate(x) for x in zip(*ins))
        due = rng.permutation(len(SIZES))
        cut = int(rng.integers(1, len(SIZES)))
        for group in (due[:cut], due[cut:]):  # two groups of runs, in a random order
            rows = np.concatenate([np.arange(edges[r], edges[r + 1]) for r in group])
            sub = {name: getattr(stack, name)[rows] for name in PACKED}
            K.update(t, thrust[rows], acc[rows], age[rows], hl[rows], sub["state"], sub["tm"], sub["fl"], sub["par"],
                     sub["conditions"], sub["info"], stack.table, stack.ntrans, stack.auto_arming,
                     stack.hl_info_bits, S._LUT)  # fmt: skip
            for name in PACKED:
                getattr(stack, name)[rows] = sub[name]
        seen |= set(stack.state.tolist())
        t += S.PERIOD_S
    for r, sup in enumerate(alone):
        s = slice(edges[r], edges[r + 1])
        for name in PACKED:
            a, b = getattr(stack, name)[s], getattr(sup, name)
            assert a.tobytes() == b.tobytes(), (r, name)
    assert len(seen) >= 4 and stack.locks.any() and not stack.locks.all()  # many states passed, some UAVs locked
