"""The simulated firmware's timers, run by the serving loop every TICK_S (10 ms).

Each tick, in this order: the timed fault events that are due; per UAV the battery-drain and
drift faults and the emergency-stop watchdog (no renewal within ESTOP_WATCHDOG_S: emergency stop);
the physics steps to now; then per UAV the host timeout (no packet from the host for
HOST_TIMEOUT_S: every log block is dropped, as the firmware's radio link timeout resets logging)
and the log blocks whose period is due, whose data packets the log service sends from one sample.

The firmware's link is "connected" while a radio packet arrived in the last second
(radiolink.c, RADIO_ACTIVITY_TIMEOUT_MS), and the log task resets logging when it is not. On a
radio the host never falls quiet while its program runs: the Crazyradio driver polls with a null
packet whenever it has nothing to send. cflib's udp driver sends only what the program sends, so
the mock polls in the radio's place while the host's socket is open (`Endpoint.host_open`: it
wrote to us and no datagram to it bounced) and the link is not `silent`. A program that ended or
closed its link, or a `silent` link, is silence, and its log blocks go HOST_TIMEOUT_S later.
A block's next deadline advances by its period, or restarts from now if the server fell behind.
"""

from __future__ import annotations

import logging

from gs_drivers.sim.crazyflie.faults import FaultInjector
from gs_drivers.sim.crazyflie.model import CrazyflieFleet
from gs_drivers.sim.crazyflie.services.log import LogService
from gs_drivers.sim.crazyflie.state import LogBlock, UavState

log = logging.getLogger(__name__)

TICK_S = 0.01  # physics + log emission period (the log period granularity is 10 ms)
HOST_TIMEOUT_S = 1.0  # firmware: no packet from the host for this long -> logReset


class FirmwareTimers:
    def __init__(
        self,
        uavs: list[UavState],
        fleet: CrazyflieFleet,
        faults: FaultInjector,
        log_service: LogService,
        t0_s: float,
    ):
        self.uavs = uavs
        self.fleet = fleet
        self.faults = faults
        self.log_service = log_service
        self._last_tick_s = t0_s

    def tick(self, now: float) -> None:
        dt = now - self._last_tick_s
        self._last_tick_s = now
        self.faults.run_due_events(now)
        for u in self.uavs:
            self._model_faults(u, dt)
        self.fleet.step_to(now)
        due = self._due_log_blocks(now)
        if due:
            self.log_service.emit(due, self.uavs, now)

    def _model_faults(self, u: UavState, dt: float) -> None:
        f, fl = self.fleet, u.faults
        if fl["battery_drain_v_per_min"]:
            f.drain_battery(u.index, fl["battery_drain_v_per_min"] * dt / 60.0)
        if fl["drift_m_s"] and f.motors_on[u.index]:
            d = fl["drift_m_s"] * dt
            f.add_drift(u.index, (d * u.drift_dir[0], d * u.drift_dir[1], 0.0))

    def _due_log_blocks(self, now: float) -> list[tuple[UavState, int, LogBlock]]:
        due: list[tuple[UavState, int, LogBlock]] = []
        for u in self.uavs:
            if not u.blocks:
                continue
            if u.link.host_open and not u.faults["silent"]:
                u.last_rx_s = now  # the radio's poll (see the module docstring)
            if now - u.last_rx_s > HOST_TIMEOUT_S:
                log.info("mock %s: no host traffic for %.1f s: log blocks reset", u.name, HOST_TIMEOUT_S)
                u.blocks.clear()
                continue
            for bid, b in u.blocks.items():
                if b.running and now >= b.next_s:
                    due.append((u, bid, b))
                    b.next_s += b.period_s
                    if b.next_s <= now:
                        b.next_s = now + b.period_s
        return due
