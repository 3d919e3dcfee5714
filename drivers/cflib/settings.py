"""What the cflib driver is given besides its URIs: `LinkSettings` (read once from the config, and
what the link process's child gets, pickled) and the `FaultInjector` for `motors` and `link` faults.

A fault injector is whatever can make a UAV's hardware fail; the run that owns one (the simulated
Crazyflies of groundstation.apps.hardware) puts it into `RunContext.shared[FAULT_INJECTOR_KEY]`.
Without one, those faults raise NotSupportedError: a real Crazyflie can only be made to land.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Protocol

from groundstation.core.errors import LinkError, NotSupportedError
from groundstation.core.types import FailMode

FAULT_INJECTOR_KEY = "fault_injector"


class FaultInjector(Protocol):
    def inject_fault(self, name: str, uri: str, mode: FailMode) -> None:
        """Make UAV `name` on `uri` fail in `mode` (MOTORS or LINK); NotSupportedError if it cannot."""


@dataclass(frozen=True)
class UavStart:
    """Where a UAV stands when `connect` runs: the estimator is reset to this pose (world frame)."""

    initial_pos_m: tuple[float, float, float]
    initial_yaw_deg: float


@dataclass(frozen=True)
class LinkSettings:
    """The config's facts the link needs, as plain values (picklable for the link process)."""

    starts: Mapping[str, UavStart]
    land_duration_s: float  # the `land` fault's and the orphaned link process's landing
    landed_z_m: float  # below this a UAV counts as on the ground (the orphaned link process)
    start_method: str | None = None  # the link process's multiprocessing start method; None: the platform's
    onboard_controller: str | None = None  # controller.onboard: written to stabilizer.controller at connect

    @classmethod
    def from_config(cls, cfg, uris: Mapping[str, str]) -> LinkSettings:
        """Raises LinkError for a URI whose UAV has no entry in the config."""
        starts = {}
        for name, uri in uris.items():
            if name not in cfg.uavs:
                raise LinkError(f"uavs.{name}: {uri!r} has no entry in the config (initial position needed)")
            u = cfg.uavs[name]
            starts[name] = UavStart(tuple(u.initial_pos_m), u.initial_yaw_deg)
        return cls(
            starts,
            cfg.mission.land_duration_s,
            cfg.detection.landed_z_m,
            cfg.radio.start_method,
            cfg.controller.onboard,
        )


def inject_hardware_fault(faults: FaultInjector | None, name: str, uri: str, mode: FailMode) -> None:
    """A `motors` or `link` fault through the run's fault injector, if it has one."""
    if faults is None:
        raise NotSupportedError(
            f"fault {mode.value!r} on {name} ({uri}) needs the simulated Crazyflie "
            f"(gs fly without radio URIs); a real one can only be made to land"
        )
    faults.inject_fault(name, uri, mode)
