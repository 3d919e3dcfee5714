"""The firmware state of one simulated Crazyflie that its port services and timers share.

`UavState` holds what the firmware keeps per UAV besides the physics (which is one row of
`CrazyflieFleet`): the parameter values (and the persistent ones stored), the log blocks, the emergency-stop watchdog's deadline,
the time of the last host packet, the live faults and the counters `CrtpServer.stats` reports.
`link` is its UDP endpoint in the transport (socket, client address, rx/tx counters).
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from gs_drivers.sim.crazyflie import crtp
from gs_drivers.sim.crazyflie.crtp import LOG_TYPE_SIZE
from gs_drivers.sim.crazyflie.toc import PARAM_INDEX, PARAMS
from gs_drivers.sim.crazyflie.transport import Endpoint


@dataclass
class LogBlock:
    """One log block: its variables, its period and when its next data packet is due."""

    vars: list[tuple[int, int]] = field(default_factory=list)  # (fetch type, log var index)
    period_s: float = 0.1
    next_s: float = math.inf
    running: bool = False
    fmt: struct.Struct | None = None

    @property
    def size(self) -> int:
        return sum(LOG_TYPE_SIZE[t] for t, _ in self.vars)

    def compile(self) -> None:
        """Precompute the data packet's layout, its columns of the log values and which are integers."""
        self.fmt = crtp.log_data_format([t for t, _ in self.vars])
        self.cols = np.array([v for _, v in self.vars], int)
        self.is_int = [t != 7 and t != 8 for t, _ in self.vars]


@dataclass
class UavState:
    name: str
    index: int
    faults: dict[str, Any]  # the same dict object as link.faults: set_fault changes both
    link: Endpoint
    last_rx_s: float = -math.inf
    blocks: dict[int, LogBlock] = field(default_factory=dict)
    params: list[float] = field(default_factory=lambda: [p.boot_value for p in PARAMS])
    stored: dict[int, float] = field(default_factory=dict)  # persistent params stored (param index -> value)
    reset_s: float = 0.0  # when the estimator was last reset
    drift_dir: tuple[float, float] = (1.0, 0.0)
    rejected: int = 0  # packets for no known port, or that a handler could not decode
    setpoints: int = 0
    last_setpoint: Any = None
    ctrl_rp_deg: tuple[float, float] = (0.0, 0.0)  # attitude setpoint (ctrltarget.roll/pitch)

    def param(self, full_name: str) -> float:
        return self.params[PARAM_INDEX[full_name]]

    def set_param(self, full_name: str, value: float) -> None:
        self.params[PARAM_INDEX[full_name]] = value
