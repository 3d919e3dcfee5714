"""The mission: connect → preflight → take off → track → land, per UAV and for the swarm, around the
20 Hz tick. `machine.Mission` is a small phase machine composed of parts with one job each:
`events` (the event log), `modes` (the phases, the mode book), `supervision` (failure decisions),
`separation` (close pairs, collision risk), `operator` (the command queue), `tracking` (the track
phase's command) and `gate` (every setpoint out through the safety limits).

Imports groundstation.core and groundstation.config only; links and targets reach it through the
interfaces in groundstation.core.interfaces, never as drivers.
"""

from groundstation.core.obstacles import failed_obstacles, out_of_formation
from groundstation.mission.events import EVENTS_KEPT, EventLog
from groundstation.mission.machine import ALTITUDE_REACHED_M, Mission, MissionResult, land_phase_over
from groundstation.mission.modes import AIRBORNE_MODES, ModeBook, Phase
from groundstation.mission.operator import OperatorQueue
from groundstation.mission.separation import SEPARATION_HYSTERESIS, SeparationMonitor
from groundstation.mission.supervision import Failure, Supervisor

__all__ = [
    "AIRBORNE_MODES",
    "ALTITUDE_REACHED_M",
    "EVENTS_KEPT",
    "SEPARATION_HYSTERESIS",
    "EventLog",
    "Failure",
    "Mission",
    "MissionResult",
    "ModeBook",
    "OperatorQueue",
    "Phase",
    "SeparationMonitor",
    "Supervisor",
    "failed_obstacles",
    "land_phase_over",
    "out_of_formation",
]
