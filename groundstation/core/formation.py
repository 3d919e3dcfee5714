"""Where the formation settles: the paper's law relaxed to rest around a still target (pure).

Used to size the arena before a flight: `safety.fence.auto_grow` makes room for the settled
formation, so a large swarm (whose lattice spreads over metres) is not clamped into the fence's
walls. The relaxation is the mission's own `reference` loop (`control()` and `step_reference`,
with the configured gains and limits) from the configured starting positions; ~0.2 s for 100 UAVs.
"""

from __future__ import annotations

import functools

import numpy as np

from groundstation.core.controller import ControlParams, control
from groundstation.core.setpoints import Reference, step_reference

RELAX_DT_S = 0.05
RELAX_T_S = 60.0  # the 100-UAV lattice with a = 4 m² has settled to cm after ~30 s


def settled_radius_m(initial_xy_m: np.ndarray, p: ControlParams, max_speed_m_s: float = 0.0) -> float:
    """Largest distance from the target of any UAV once the formation has settled around a still
    target (x-y). The target sits at the starting positions' centroid."""
    xy = np.asarray(initial_xy_m, float)[:, :2]
    return _settled_radius(tuple(map(tuple, xy.round(3))), p, float(max_speed_m_s))


@functools.lru_cache(maxsize=16)
def _settled_radius(xy: tuple, p: ControlParams, max_speed_m_s: float) -> float:
    n = len(xy)
    if n < 2:
        return 0.0
    pos = np.zeros((n, 3))
    pos[:, :2] = np.array(xy)
    pos[:, 2] = p.altitude_m
    ref = Reference.seeded(pos, np.zeros((n, 3)))
    tgt = np.append(pos[:, :2].mean(axis=0), 0.0)
    zero = np.zeros(3)
    active = np.ones(n, bool)
    for _ in range(int(RELAX_T_S / RELAX_DT_S)):
        u = control(ref.pos_m, ref.vel_m_s, active, tgt, zero, zero, p).u_m_s2
        ref, _, _ = step_reference(ref, u, active, RELAX_DT_S, max_speed_m_s)
    return float(np.linalg.norm(ref.pos_m[:, :2] - tgt[:2], axis=1).max())
