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

    def set(self, i: int, mode: UavMode, t_s: float, why: str = "") -> None:
        if self.modes[i] is mode:
            return
        old = self.modes[i]
        self.modes[i] = mode
        self.codes[i] = MODE_CODES[mode]
        nm = self.names[i]
        self._emit(t_s, "mode", nm, f"{nm}: {old.value} -> {mode.value}" + (f" ({why})" if why else ""))

    def mask(self, modes: np.ndarray) -> np.ndarray:
        """Which UAVs are in the set `modes` (one of the `_In` tables), as a new array."""
        return modes[self.codes]

    def names_in(self, mask: np.ndarray) -> list[str]:
        return [self.names[i] for i in np.flatnonzero(mask)]
