"""The per-UAV core functions of the track tick are batch-ready as they are: on the rows of many runs
stacked end to end (a batched campaign, issue 14) each run's rows come out with the bits they have
alone. step_reference and limit_setpoints act row by row (no sum over UAVs), and a per-row fence
(every run has its own: the arena grows to hold its starting positions) broadcasts the same way.
"""

from __future__ import annotations

import numpy as np

from groundstation.core.safety import Fence, limit_setpoints
from groundstation.core.setpoints import Reference, step_reference
from groundstation.core.types import SetpointBatch, SetpointKind

SIZES = (2, 8, 5, 3)


def _runs(rng):
    out = []
    for r, n in enumerate(SIZES):
        pos = rng.normal(0.0, 2.0, (n, 3)) + (0, 0, 0.6)
        vel = rng.normal(0.0, 0.4, (n, 3))
        u = rng.normal(0.0, 3.0, (n, 3))
        prev = pos + rng.normal(0.0, 0.2, (n, 3))
        prev[0] = np.nan  # no previous setpoint
        active = rng.random(n) < (1.0 if r == 0 else 0.7)
        fence = Fence(np.array([-2.0 - r, -2.0, 0.2]), np.array([2.0 + r, 2.5, 1.5]), 0.3)
        out.append((pos, vel, u, prev, active, fence))
    return out


def test_stacked_runs_step_their_references_and_limit_their_setpoints_with_their_own_bits():
    rng = np.random.default_rng(14)
    runs = _runs(rng)
    cat = [np.concatenate(x) for x in zip(*(r[:5] for r in runs))]
    pos, vel, u, prev, active = cat
    rows = [len(r[0]) for r in runs]
    lo = np.concatenate([np.broadcast_to(r[5].min_m, (n, 3)) for r, n in zip(runs, rows)])
    hi = np.concatenate([np.broadcast_to(r[5].max_m, (n, 3)) for r, n in zip(runs, rows)])
    names = tuple(f"cf{k}" for k in range(len(pos)))
    ref_all, acc_all, lim_all = step_reference(Reference(pos, vel), u, active, 0.05, 0.5)
    b_all, l_all = limit_setpoints(
        SetpointBatch(names, SetpointKind.FULL_STATE, pos, vel, u), prev, Fence(lo, hi, 0.3), 0.15, 0.5
    )
    assert l_all.any  # the limits act (the comparison is not of untouched rows)
    edges = np.cumsum((0, *rows))
    for k, (p, v, a, pv, act, fence) in enumerate(runs):
        s = slice(edges[k], edges[k + 1])
        ref, acc, lim = step_reference(Reference(p, v), a, act, 0.05, 0.5)
        assert (
            ref.pos_m.tobytes() == ref_all.pos_m[s].tobytes() and ref.vel_m_s.tobytes() == ref_all.vel_m_s[s].tobytes()
        )
        assert acc.tobytes() == acc_all[s].tobytes() and np.array_equal(lim, lim_all[s])
        b, lm = limit_setpoints(SetpointBatch(names[s], SetpointKind.FULL_STATE, p, v, a), pv, fence, 0.15, 0.5)
        for f in ("pos_m", "vel_m_s", "acc_m_s2"):
            assert getattr(b, f).tobytes() == getattr(b_all, f)[s].tobytes(), (k, f)
        for f in ("fence", "step", "speed"):
            assert np.array_equal(getattr(lm, f), getattr(l_all, f)[s]), (k, f)
