"""The firmware releases the simulated Crazyflie can emulate, and what differs between them.

`sim.firmware` names a release; its CRTP protocol version (platform port, version command 0) is
what cflib 0.1.34 branches on:
- protocol >= 12 (2026.04, 2026.08): the supervisor port (9) answers state queries and takes arming,
  crash recovery and emergency stop; the supervisor has its Arming state (spin-up before ReadyToFly).
- protocol < 12 (2025.12, 2025.09: 10; 2025.02: 9; 2024.10: 8): no supervisor port (the firmware
  ignores it; cflib arms on the platform port, channel 0 command 1, and sends the emergency stop and
  its watchdog on the localization port, channel 1 types 3 and 4); the platform's arming answer is
  `[1, success]` (2 bytes: the is-armed byte was cut off before 2026.04); no Arming state.
- protocol < 11: cflib uses param protocol V1 (no extended types / persistent queries); < 10:
  supervisor.info lacks the high-level bits 8-10 and cflib sends start_trajectory v1; <= 8: cflib
  sends the legacy velocity/hover/z-distance setpoint types (negated yaw rate).
Behaviour read from `git show <tag>:src/modules/src/...` of crazyflie-firmware; 2025.02 and 2024.10
take 2025.12's supervisor (their differences there are in parts not simulated).
"""

from __future__ import annotations

from dataclasses import dataclass

DEFAULT_RELEASE = "2026.08"


@dataclass(frozen=True)
class Release:
    name: str
    protocol: int

    @property
    def has_supervisor_port(self) -> bool:
        return self.protocol >= 12

    @property
    def arming_reply_has_is_armed(self) -> bool:
        return self.protocol >= 12


RELEASES = {
    r.name: r
    for r in (
        Release("2026.08", 12),
        Release("2026.04", 12),
        Release("2025.12", 10),
        Release("2025.09", 10),
        Release("2025.02", 9),
        Release("2024.10", 8),
    )
}
ARMING_PLATFORMS = ("cf21bl", "bolt")  # CONFIG_MOTORS_REQUIRE_ARMING in their defconfigs
PLATFORMS = ("cf2", *ARMING_PLATFORMS)


def firmware_release(name: str | None) -> Release:
    if name is None:
        return RELEASES[DEFAULT_RELEASE]
    try:
        return RELEASES[str(name)]
    except KeyError:
        raise ValueError(f"sim.firmware: {name!r} is not one of {list(RELEASES)}") from None


def requires_arming(platform: str) -> bool:
    if platform not in PLATFORMS:
        raise ValueError(f"sim.platform: {platform!r} is not one of {list(PLATFORMS)}")
    return platform in ARMING_PLATFORMS
