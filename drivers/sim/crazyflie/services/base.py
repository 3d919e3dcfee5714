"""What every port service shares: the fleet model, the simulation config, the way to reply.

A service gets each packet of its port as (UAV state, channel, payload, now) and answers through
`Firmware.reply`, which goes out through the transport and its link faults. Setpoints arrive in
the UAV's estimator frame; `true_from_est`/`est_from_true` convert to the model's true frame, so
estimator drift moves the real UAV as it would.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from gs_drivers.sim.crazyflie.model import CrazyflieFleet
from gs_drivers.sim.crazyflie.state import UavState


class FirmwareAssert(Exception):
    """A packet the firmware ASSERTs on (wrong size for its type): a real Crazyflie stops its motors and
    reboots. The server answers it by rebooting that UAV (`CrtpServer`)."""


Reply = Callable[[UavState, int, int, bytes, float], None]  # (uav, port, channel, payload, now)


@dataclass(frozen=True)
class Firmware:
    fleet: CrazyflieFleet
    sim_cfg: Any  # SimConfig
    reply: Reply
    boot_s: float  # monotonic time the firmware booted (log timestamps count from it)

    def true_from_est(self, i: int, p) -> np.ndarray:
        return np.asarray(p, float) + self.fleet.est_origin[i] - self.fleet.drift[i]

    def est_from_true(self, i: int, p) -> np.ndarray:
        return np.asarray(p, float) - self.fleet.est_origin[i] + self.fleet.drift[i]


class Service:
    """One CRTP port of the simulated firmware; `handle` gets every packet for `port`."""

    port: ClassVar[int]

    def __init__(self, fw: Firmware):
        self.fw = fw
        self.fleet = fw.fleet
        self.reply = fw.reply

    def handle(self, u: UavState, ch: int, p: bytes, now: float) -> None:
        raise NotImplementedError
