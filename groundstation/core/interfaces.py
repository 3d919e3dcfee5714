"""The seams of the system, written down as Protocols. Every backend is tested against them.

* `SwarmLink` — the Crazyflies: connect, read one snapshot, send one setpoint batch, high-level
  takeoff/land/stop, emergency stop, health. Implemented by the cflib driver (`radio://`,
  `udp://`), the in-process simulator (`sim://`).
* `TargetSource` — the ground robot: its state at a given time and how old the data behind it is.
  Implemented by the rosbridge client (`ws://`) and the in-process simulated robot (`sim://`).
* `GroundTruth` — optional, offered by simulated backends only: the true state, used for metrics
  (collisions on true positions, estimate errors), never for control.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

import numpy as np

from groundstation.core.types import FailMode, SetpointBatch, SwarmSnapshot, TargetState


@runtime_checkable
class SwarmLink(Protocol):
    names: tuple[str, ...]

    def connect(self, timeout_s: float) -> Mapping[str, str | None]:
        """Open every UAV's link; name → None if it connected, else why not. Never raises for one UAV."""

    def read(self, t_s: float) -> SwarmSnapshot:
        """The latest state of every UAV (NaN/-inf stamps where nothing arrived), frozen at t_s."""

    def send(self, batch: SetpointBatch) -> None:
        """Hand one setpoint per named UAV to the transport; must not block on the network."""

    def takeoff(self, names: Iterable[str], height_m: float, duration_s: float) -> None: ...

    def land(self, names: Iterable[str], duration_s: float) -> None:
        """Hand over from streaming to the high-level commander and land (notify-setpoint-stop + land)."""

    def stop(self, names: Iterable[str]) -> None:
        """Motors off (high-level stop). Only for UAVs on the ground, or as a last resort."""

    def emergency_stop(self, names: Iterable[str]) -> None:
        """Motors off and latched until reboot."""

    def inject_fault(self, name: str, mode: FailMode) -> None:
        """Make `name` fail in `mode` (simulated worlds; raises NotSupportedError where impossible)."""

    def health(self) -> Mapping[str, Mapping[str, float]]:
        """Per-UAV link statistics (packets sent/received, loss, ...)."""

    def close(self) -> None: ...


@runtime_checkable
class TargetSource(Protocol):
    def start(self, t_s: float) -> None:
        """Begin delivering (subscribe, start the robot's profile)."""

    def state(self, t_s: float) -> TargetState:
        """Position, velocity, acceleration in the world frame at t_s (extrapolated a little at most)."""

    def close(self) -> None: ...


@runtime_checkable
class GroundTruth(Protocol):
    def true_positions(self) -> np.ndarray:
        """(N, 3) true positions in the world frame, in the link's name order."""


@dataclass
class RunContext:
    """What every backend of one run shares: the config, the clock and a cache (e.g. the sim world)."""

    config: Any
    clock: Any
    shared: dict = field(default_factory=dict)
