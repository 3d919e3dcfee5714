"""Fault injection into the simulated fleet: checking a fault's value, applying it, timed events.

Faults are the FaultsConfig keys, per UAV: from config at start, from `CrtpServer.set_fault` at
any time, or from timed events (`mock.events`, counted from the start or from `arm`). The link
faults (loss, latency_ms, silent) are read by the transport at each packet; `refuse` closes or
reopens the port; motor_failure, land and estimate_nan act on the model at once; battery drain
and drift act every firmware tick (timers.py); flow_deck_missing is read by the param service.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import typing
from collections.abc import Sequence

import numpy as np

from groundstation.config import FaultsConfig
from groundstation.core.errors import ConfigError
from gs_drivers.sim.crazyflie.model import CrazyflieFleet
from gs_drivers.sim.crazyflie.state import UavState
from gs_drivers.sim.crazyflie.transport import UdpTransport

log = logging.getLogger(__name__)

FAULT_KEYS = tuple(f.name for f in dataclasses.fields(FaultsConfig))
BOOL_FAULTS = frozenset(k for k, tp in typing.get_type_hints(FaultsConfig).items() if tp is bool)
NO_FAULTS = FaultsConfig(**{k: (False if k in BOOL_FAULTS else 0.0) for k in FAULT_KEYS})


def coerce_fault(key: str, value):
    """The fault's value as a bool or a float >= 0 (loss at most 1); ConfigError if it is neither."""
    if key in BOOL_FAULTS:
        if not isinstance(value, (bool, np.bool_)):
            raise ConfigError(f"mock: fault {key}: {value!r} must be true or false")
        return bool(value)
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) or value < 0:
        raise ConfigError(f"mock: fault {key}: {value!r} must be a number >= 0")
    if key == "loss" and value > 1:
        raise ConfigError(f"mock: fault loss: {value!r} must be between 0 and 1")
    return float(value)


class FaultInjector:
    """Applies faults to `uavs` (model and transport) and runs the timed fault events."""

    def __init__(
        self, uavs: list[UavState], fleet: CrazyflieFleet, transport: UdpTransport, events: Sequence, t0_s: float
    ):
        self.uavs = uavs
        self.fleet = fleet
        self.transport = transport
        self._k = {u.name: u.index for u in uavs}
        self._events = sorted(((float(e.t_s), i, e) for i, e in enumerate(events)), key=lambda x: x[:2])
        self._events_t0_s = t0_s
        for u in uavs:
            if u.faults["estimate_nan"]:
                fleet.est_nan[u.index] = True

    def arm(self, t0_s: float) -> None:
        """Count the timed events' `t_s` from `t0_s` (monotonic)."""
        self._events_t0_s = t0_s

    def apply(self, u: UavState, key: str, value, now: float) -> None:
        old = u.faults[key]
        u.faults[key] = value
        log.info("mock %s: fault %s = %r", u.name, key, value)
        i = u.index
        if key == "refuse" and value != old:
            self.transport.set_refuse(u.link, bool(value))
        elif key == "motor_failure" and value:
            self.fleet.fail_motors(i)
        elif key == "land" and value and not old:
            self.fleet.fail_land(i, now)
        elif key == "estimate_nan":
            self.fleet.est_nan[i] = bool(value)

    def run_due_events(self, now: float) -> None:
        while self._events and self._events_t0_s + self._events[0][0] <= now:
            _, _, ev = self._events.pop(0)
            targets = self.uavs if ev.uav is None else [self.uavs[self._k[ev.uav]]] if ev.uav in self._k else []
            for u in targets:
                self.apply(u, ev.fault, coerce_fault(ev.fault, ev.value), now)
