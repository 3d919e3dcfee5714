"""The simulated Crazyflie's CRTP port services: one small class per port, as the firmware splits it.

`base` (the context every service shares), `link` (link control and platform ports), `memory`,
`log`, `param`, `commander` (generic and legacy setpoints), `high_level` (high-level commander),
`supervisor` (and the localization port's legacy emergency stop). Each service answers its port's
channels for one UAV's `UavState` at a time. Imports the sibling modules crtp, toc, model, state.
"""

from gs_drivers.sim.crazyflie.services.base import Firmware, Service
from gs_drivers.sim.crazyflie.services.commander import GenericCommanderService, LegacyCommanderService
from gs_drivers.sim.crazyflie.services.high_level import HighLevelCommanderService
from gs_drivers.sim.crazyflie.services.link import LinkService, PlatformService
from gs_drivers.sim.crazyflie.services.log import LogService
from gs_drivers.sim.crazyflie.services.memory import MemoryService
from gs_drivers.sim.crazyflie.services.param import ParamService
from gs_drivers.sim.crazyflie.services.supervisor import LocalizationService, SupervisorService

ALL_SERVICES: tuple[type[Service], ...] = (
    LinkService,
    PlatformService,
    MemoryService,
    LogService,
    ParamService,
    GenericCommanderService,
    LegacyCommanderService,
    HighLevelCommanderService,
    SupervisorService,
    LocalizationService,
)

__all__ = [
    "ALL_SERVICES",
    "Firmware",
    "GenericCommanderService",
    "HighLevelCommanderService",
    "LegacyCommanderService",
    "LinkService",
    "LocalizationService",
    "LogService",
    "MemoryService",
    "ParamService",
    "PlatformService",
    "Service",
    "SupervisorService",
]
