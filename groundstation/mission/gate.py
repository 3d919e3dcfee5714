"""The one place setpoints leave the mission: the safety limits (fence, per-tick step, speed),
a `limit` event when a UAV's setpoint starts being limited, then the link."""

from __future__ import annotations

import numpy as np

from groundstation.core.interfaces import SwarmLink
from groundstation.core.safety import Fence, limit_setpoints
from groundstation.core.types import SetpointBatch


class SetpointGate:
    """Remembers per UAV the last position setpoint sent and whether a limit touched it."""

    def __init__(self, config, names: tuple[str, ...], fence: Fence, link: SwarmLink, emit):
        self.cfg = config
        self.names = names
        self.fence = fence
        self.link = link
        self._emit = emit
        self._index = {nm: i for i, nm in enumerate(names)}
        self._rows: dict[tuple[str, ...], np.ndarray] = {}  # batch names -> their rows (the same few each flight)
        self.prev_sp = np.full((len(names), 3), np.nan)  # last position setpoint sent, per UAV
        self.limited = np.zeros(len(names), bool)  # a safety limit touched this UAV's last setpoint

    def send(self, batch: SetpointBatch, t_s: float) -> SetpointBatch:
        """Limit `batch`, send it, and return what was sent."""
        if not len(batch.names):
            return batch
        idx = self._rows.get(batch.names)
        if idx is None:
            if len(self._rows) > 64:  # subsets change only with modes: a few per flight
                self._rows.clear()
            idx = self._rows[batch.names] = np.array([self._index[nm] for nm in batch.names], int)
        batch, lim = limit_setpoints(
            batch, self.prev_sp[idx], self.fence, self.cfg.safety.max_step_m, self.cfg.controller.max_speed_m_s
        )
        now_lim = np.zeros(len(self.names), bool)
        if lim.any:
            now_lim[idx] = lim.fence | lim.step | lim.speed
            for k in np.flatnonzero(now_lim[idx] & ~self.limited[idx]):
                why = [w for w, m in (("fence", lim.fence), ("step", lim.step), ("speed", lim.speed)) if m[k]]
                self._emit(
                    t_s, "limit", batch.names[k], f"{batch.names[k]}: setpoint limited ({', '.join(why)})", "warning"
                )
        self.limited = now_lim
        self.prev_sp[idx] = batch.pos_m
        self.link.send(batch)
        return batch
