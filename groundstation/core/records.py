"""What one tick produced (`TickRecord`), mission events (`Event`), and where they go (`Recorder`).

The mission hands every `TickRecord` and `Event` to its recorders: the in-memory trace and the
MCAP writer (groundstation.record). Pure data, no I/O.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Protocol

import numpy as np

from groundstation.core.frozen import fast_init
from groundstation.core.types import SetpointBatch, SwarmSnapshot, TargetState, UavMode

if TYPE_CHECKING:  # an annotation only: reading a log (gs replay) needs no controller nor scipy.spatial
    from groundstation.core.controller import ControlTerms

MODE_CODES = {m: k for k, m in enumerate(UavMode)}
MODES_BY_CODE = list(UavMode)
PHASES = ("connect", "preflight", "takeoff", "track", "land", "done")


@dataclass(frozen=True)
class Event:
    """Something the operator should know: a failure detected, a UAV landed, a stale target ..."""

    t_s: float  # clock time
    kind: str  # e.g. failure_detected, fault_injected, landed, target_stale, separation, collision
    uav: str | None
    message: str
    level: str = "info"  # info | warning | error


@fast_init
@dataclass(frozen=True)
class TickRecord:
    tick: int
    t_s: float  # clock time of the tick's deadline
    t_track_s: float  # seconds since tracking started (negative before, during takeoff)
    phase: str
    snapshot: SwarmSnapshot  # estimates as the ground station saw them
    modes: tuple[UavMode, ...]
    active: np.ndarray  # (N,) bool: in the controller's sum this tick
    target: TargetState  # the target as the ground station estimated it
    true_pos_m: np.ndarray | None = None  # (N, 3) ground truth when the backend offers it
    target_true: TargetState | None = None
    ctrl_pos_m: np.ndarray | None = None  # (N, 3) the controller's input state (reference or measured)
    ctrl_vel_m_s: np.ndarray | None = None
    terms: ControlTerms | None = None
    setpoints: SetpointBatch | None = None
    lateness_s: float = 0.0
    work_s: float = 0.0  # time the previous tick's work took


class Recorder(Protocol):
    def put(self, record: TickRecord) -> None: ...

    def event(self, event: Event) -> None: ...

    def close(self) -> None: ...
