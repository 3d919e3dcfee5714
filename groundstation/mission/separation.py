"""The separation monitor: pairs of UAVs closer than `safety.min_separation_m` (a `separation`
event each time a pair becomes close) and pairs newly closer than `safety.collision_distance_m`
(returned: the mission decides the response)."""

from __future__ import annotations

import numpy as np

from groundstation.core.safety import close_pairs

SEPARATION_HYSTERESIS = 1.2  # a close pair is cleared only 20 % beyond safety.min_separation_m


class SeparationMonitor:
    """Remembers the close pairs and the colliding pairs of the previous tick, as index pairs."""

    def __init__(self, safety_cfg, names: tuple[str, ...], emit):
        self.sc = safety_cfg
        self.names = names
        self._emit = emit
        self.close_pairs: set[tuple[int, int]] = set()
        self.collision_pairs: set[tuple[int, int]] = set()

    def update(self, pos_m: np.ndarray, watched: np.ndarray, t_s: float) -> tuple[int, int, float] | None:
        """Say which watched pairs became close; return the first pair (i, j, distance_m) that came
        within the collision distance this tick, or None."""
        sc = self.sc
        # A pair is "close" below min_separation_m and stays so until it is 20 % beyond it again
        # (hysteresis), so estimate noise around the threshold does not flood the log with events.
        watch = close_pairs(pos_m, watched, sc.min_separation_m * SEPARATION_HYSTERESIS)
        now = set()
        for i, j, d in watch:
            if (i, j) in self.close_pairs or d < sc.min_separation_m:
                now.add((i, j))
                if (i, j) not in self.close_pairs:
                    self._emit(
                        t_s,
                        "separation",
                        None,
                        f"{self.names[i]}-{self.names[j]} {d:.2f} m apart (below {sc.min_separation_m} m)",
                        "warning",
                    )
        self.close_pairs = now
        collide = [(i, j, d) for i, j, d in watch if d < sc.min_separation_m and d < sc.collision_distance_m]
        new_risk = {(i, j) for i, j, _ in collide} - self.collision_pairs
        self.collision_pairs = {(i, j) for i, j, _ in collide}
        if not new_risk:
            return None
        return next(c for c in collide if (c[0], c[1]) in new_risk)
