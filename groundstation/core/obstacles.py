"""Which UAVs the formation must steer around: the ones out of it (failed, landing) that may still
be in the air. Pure functions of arrays and config; the mission calls them every tick and
`gs replay --recompute` calls them on a log's arrays, so both see the same obstacles.
"""

from __future__ import annotations

import numpy as np

from groundstation.core.kernels import count_nonzero
from groundstation.core.records import MODE_CODES
from groundstation.core.types import UavMode

OUT_OF_FORMATION_MODES = (UavMode.FAILED, UavMode.LANDING)


def mode_table(*modes: UavMode) -> np.ndarray:
    """A read-only look-up table on the mode codes: `table[codes]` says which UAVs are in `modes`."""
    table = np.zeros(len(MODE_CODES), bool)
    for m in modes:
        table[MODE_CODES[m]] = True
    table.setflags(write=False)
    return table


OUT_OF_FORMATION = mode_table(*OUT_OF_FORMATION_MODES)


def out_of_formation(mode_codes: np.ndarray) -> np.ndarray:
    """Which UAVs (MODE_CODES per UAV) are failed or landing: obstacles while still up."""
    return OUT_OF_FORMATION[mode_codes]


def failed_obstacles(pos_m: np.ndarray, age_s: np.ndarray, out_of_formation: np.ndarray, cfg) -> np.ndarray | None:
    """Positions of UAVs out of the formation (failed, landing) that may still be in the air:
    seen above the floor and heard recently, or unheard for less than safety.lost_obstacle_s
    (a silent Crazyflie hovers until its watchdog cuts it). None when there is none."""
    sc = cfg.safety
    if not sc.avoid_failed_uavs or not count_nonzero(out_of_formation):
        return None
    up = np.logical_and.reduce(np.isfinite(pos_m), 1) & (pos_m[:, 2] > cfg.detection.landed_z_m)
    keep = out_of_formation & up & (age_s <= max(sc.lost_obstacle_s, cfg.detection.stale_s))
    return pos_m[keep] if count_nonzero(keep) else None
