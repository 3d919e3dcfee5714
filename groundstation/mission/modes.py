"""The mission's phase (`Phase`) and the mode book: each UAV's `UavMode`, the sets of modes as
look-up tables (`_In`), and the one place a UAV changes mode (which says so as a `mode` event)."""

from __future__ import annotations

import enum
from collections.abc import Callable

import numpy as np

from groundstation.core.obstacles import OUT_OF_FORMATION, mode_table
from groundstation.core.records import MODE_CODES
from groundstation.core.types import UavMode


class Phase(enum.StrEnum):
    """The swarm's phase. The values are what the log and `TickRecord.phase` carry (records.PHASES)."""

    CONNECT = "connect"
    PREFLIGHT = "preflight"
    TAKEOFF = "takeoff"
    TRACK = "track"
    LAND = "land"
    DONE = "done"


AIRBORNE_MODES = (UavMode.TAKING_OFF, UavMode.TRACKING, UavMode.HOLDING)


class _In:
    """Sets of modes as look-up tables on the mode codes: `table[codes]` says which UAVs are in the
    set. Fixed tables, not tuples of enums, because masks are taken about ten times a tick and
    hashing the enum members to find a table cost more than the look-up itself."""

    IDLE = mode_table(UavMode.IDLE)
    TAKING_OFF = mode_table(UavMode.TAKING_OFF)
    TRACKING = mode_table(UavMode.TRACKING)
    HOLDING = mode_table(UavMode.HOLDING)
    FAILED = mode_table(UavMode.FAILED)
    LANDING = mode_table(UavMode.LANDING)
    AIRBORNE = mode_table(*AIRBORNE_MODES)
    WATCHED = mode_table(*AIRBORNE_MODES, UavMode.LANDING)  # supervised for failures
    FORMATION = mode_table(UavMode.TRACKING, UavMode.HOLDING)  # in the controller's sum
    OUT_OF_FORMATION = OUT_OF_FORMATION  # obstacles while still up (core.obstacles)
    LANDED_OR_FAILED = mode_table(UavMode.LANDED, UavMode.FAILED)


class ModeBook:
    """Each UAV's mode, as enums (`modes`, for records and results) and as codes (`codes`, for masks)."""

    def __init__(self, names: tuple[str, ...], emit: Callable[..., None]):
        self.names = names
        self.modes = [UavMode.IDLE] * len(names)
        self.codes = np.full(len(names), MODE_CODES[UavMode.IDLE], int)
        self._emit = emit
        # Modes change a few times a flight, masks are taken about ten times a tick: keep each
        # mask (read-only, shared) and its count until the next change.
        self._masks: dict[int, tuple[np.ndarray, int]] = {}
        self._modes_tuple: tuple[UavMode, ...] | None = None

    def set(self, i: int, mode: UavMode, t_s: float, why: str = "") -> None:
        if self.modes[i] is mode:
            return
        old = self.modes[i]
        self.modes[i] = mode
        self.codes[i] = MODE_CODES[mode]
        self._masks.clear()
        self._modes_tuple = None
        nm = self.names[i]
        self._emit(t_s, "mode", nm, f"{nm}: {old.value} -> {mode.value}" + (f" ({why})" if why else ""))

    def mask(self, modes: np.ndarray) -> np.ndarray:
        """Which UAVs are in the set `modes` (one of the `_In` tables), read-only (the same array
        until a UAV changes mode: combine it into new arrays, never change it in place)."""
        hit = self._masks.get(id(modes))
        if hit is None:
            hit = self._cache(modes)
        return hit[0]

    def count(self, modes: np.ndarray) -> int:
        """How many UAVs are in the set `modes`: `np.count_nonzero(self.mask(modes))`."""
        hit = self._masks.get(id(modes))
        if hit is None:
            hit = self._cache(modes)
        return hit[1]

    def _cache(self, modes: np.ndarray) -> tuple[np.ndarray, int]:
        m = modes[self.codes]
        m.setflags(write=False)
        hit = self._masks[id(modes)] = (m, int(np.count_nonzero(m)))
        return hit

    def modes_tuple(self) -> tuple[UavMode, ...]:
        """`tuple(self.modes)`, the same object until a UAV changes mode."""
        if self._modes_tuple is None:
            self._modes_tuple = tuple(self.modes)
        return self._modes_tuple

    def names_in(self, mask: np.ndarray) -> list[str]:
        return [self.names[i] for i in np.flatnonzero(mask)]
