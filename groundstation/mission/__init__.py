"""The mission: connect → preflight → take off → track → land, per UAV and for the swarm, around the
20 Hz tick; failure supervision, the separation monitor, operator commands.

Imports groundstation.core and groundstation.config only; links and targets reach it through the
interfaces in groundstation.core.interfaces, never as drivers.
"""

from groundstation.mission.machine import (  # noqa: F401
    AIRBORNE_MODES,
    ALTITUDE_REACHED_M,
    EVENTS_KEPT,
    SEPARATION_HYSTERESIS,
    Mission,
    MissionResult,
    failed_obstacles,
    out_of_formation,
)
