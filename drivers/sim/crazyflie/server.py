"""A simulated Crazyflie fleet served over CRTP on UDP, for the unchanged cflib `udp://` driver.

One `CrtpServer` serves N simulated Crazyflies, each on its own UDP port (19850 upwards, as
Crazyflie simulators do), from ONE thread. It composes the parts a Crazyflie's firmware has:
`transport` (the sockets, the link faults, the serving loop), one service per CRTP port
(`services/`: link, platform, memory, log, param, commander, high-level commander, supervisor,
localization), the firmware `timers` (physics step, log block periods, watchdogs, host timeout,
every 10 ms) and the `faults` injector. The fleet is only touched under `lock`, so `set_fault`,
`stats` and `true_positions` are safe from any thread. docs/crtp-sim.md lists what is simulated.

Faults (FaultsConfig keys), per UAV, at start from config or any time with `set_fault`:
`loss` drops streamed traffic (setpoints, echo, log data) with that probability each way; the
request/response traffic (TOC, params, commands) is acknowledged and retried on a real radio and is
never lost here. `latency_ms` delays both ways. `silent` drops everything. `refuse` closes the
port (cflib gets ECONNREFUSED). `battery_drain_v_per_min`, `motor_failure`, `drift_m_s` (xy, fixed
random direction per UAV), `land` (the UAV lands by itself) and `estimate_nan` (stateEstimate.*
turn NaN) act on the model; `flow_deck_missing` makes the read-only param deck.bcFlow2 read 0
(cflib reads every param once at connect, so set it before connecting).

Logged status follows the model: `kalman.varPX/PY/PZ` are `CrazyflieFleet.kalman_vel_var()`
(velocity variances, 1e-4 after kalman.resetEstimation, settled within about a second) and
`kalman.varX/Y/Z` `kalman_pos_var_m2()` (x, y never observed with a Flow deck: 100); `ctrltarget.x/y/z` is the position
the simulated controller is following, in the estimator frame; `ctrltarget.roll/pitch` the
attitude setpoint of the last legacy RPYT packet (0 under position control), which a zero-thrust
RPYT setpoint still sets while the motors stay off (what `gs bench` uses for its round trip);
`pm.state` 0 / 3 (below pm.lowVoltage) / 4 (below pm.criticalLowVoltage); `supervisor.info` is
the firmware supervisor's bitfield. A packet the firmware ASSERTs on (wrong size) reboots the UAV.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import random
import struct
import threading
import time
from collections.abc import Sequence
from typing import Any

import numpy as np

from groundstation.config import FaultsConfig
from groundstation.core.errors import ConfigError
from gs_drivers.sim.crazyflie import crtp
from gs_drivers.sim.crazyflie.faults import FAULT_KEYS, NO_FAULTS, FaultInjector, coerce_fault
from gs_drivers.sim.crazyflie.model import CrazyflieFleet, Source
from gs_drivers.sim.crazyflie.services import ALL_SERVICES, Firmware, Service
from gs_drivers.sim.crazyflie.services.base import FirmwareAssert
from gs_drivers.sim.crazyflie.state import UavState
from gs_drivers.sim.crazyflie.timers import TICK_S, FirmwareTimers
from gs_drivers.sim.crazyflie.toc import PARAMS
from gs_drivers.sim.crazyflie.transport import Endpoint, UdpTransport

log = logging.getLogger(__name__)


class CrtpServer:
    """N simulated Crazyflies on UDP ports `base_port + k` of `host` (base_port 0: free ports)."""

    def __init__(
        self,
        names: Sequence[str],
        initial_pos_m,
        sim_cfg,
        faults: Sequence[FaultsConfig] | None = None,
        events: Sequence = (),
        host: str = "127.0.0.1",
        base_port: int = 19850,
        seed: int = 1,
    ):
        self.names = tuple(names)
        self.host = host
        self.sim_cfg = sim_cfg
        self.lock = threading.Lock()
        self._k = {n: k for k, n in enumerate(self.names)}
        t0 = time.monotonic()
        self.t0_s = t0
        self.fleet = CrazyflieFleet(np.asarray(initial_pos_m, float), sim_cfg, np.random.default_rng(seed), t0_s=t0)
        self.uavs = self._boot_uavs(list(faults) if faults is not None else [None] * len(self.names), seed, t0)
        self.transport = UdpTransport(host, [u.link for u in self.uavs], self._on_packet, self._on_closed)
        self._faults = FaultInjector(self.uavs, self.fleet, self.transport, events, t0)
        fw = Firmware(self.fleet, sim_cfg, self._reply, t0)
        self.services: dict[int, Service] = {cls.port: cls(fw) for cls in ALL_SERVICES}
        self.timers = FirmwareTimers(self.uavs, self.fleet, self._faults, self.services[crtp.PORT_LOG], t0)
        self._thread: threading.Thread | None = None
        self._stopping = threading.Event()
        self.transport.bind_all(base_port)

    def _boot_uavs(self, faults: list[FaultsConfig | None], seed: int, t0: float) -> list[UavState]:
        dir_rng = random.Random(seed)
        uavs = []
        for k, name in enumerate(self.names):
            fl = dataclasses.asdict(faults[k] or NO_FAULTS)
            ang = dir_rng.uniform(0.0, 2 * math.pi)
            link = Endpoint(name, k, fl, random.Random(seed * 1000 + k))
            uavs.append(UavState(name, k, fl, link, drift_dir=(math.cos(ang), math.sin(ang))))
            self.fleet.reset_estimator(k, (0.0, 0.0, 0.0))  # like a real CF at boot: local frame
            uavs[-1].reset_s = t0
        return uavs

    # --- lifecycle ----------------------------------------------------------------------------

    @property
    def uris(self) -> dict[str, str]:
        return {u.name: f"udp://{self.host}:{u.link.port}" for u in self.uavs}

    def start(self) -> CrtpServer:
        self._thread = threading.Thread(target=self._run, name="simcf-crtp-server", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stopping.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None
        with self.lock:
            self.transport.close_all()
        self.transport.close()

    def arm_events(self, t0_s: float | None = None) -> None:
        """Count timed events' `t_s` from `t0_s` (monotonic; default now), e.g. when tracking starts."""
        with self.lock:
            self._faults.arm(time.monotonic() if t0_s is None else t0_s)

    # --- public API for the ground station, tests and metrics --------------------------------

    def set_fault(self, name: str, key: str, value) -> None:
        """Set fault `key` (a FaultsConfig field) of UAV `name` to `value`, effective at once."""
        if name not in self._k:
            raise ConfigError(f"mock: set_fault: UAV {name!r} is not one of {list(self.names)}")
        if key not in FAULT_KEYS:
            raise ConfigError(f"mock: set_fault: fault {key!r} is not one of {list(FAULT_KEYS)}")
        value = coerce_fault(key, value)
        with self.lock:
            self._faults.apply(self.uavs[self._k[name]], key, value, time.monotonic())

    def faults(self, name: str) -> dict[str, Any]:
        with self.lock:
            return dict(self.uavs[self._k[name]].faults)

    def true_positions(self) -> np.ndarray:
        """(N, 3) true world positions in `names` order (for metrics, never for control)."""
        with self.lock:
            return self.fleet.pos.copy()

    def stats(self, name: str) -> dict[str, Any]:
        with self.lock:
            u = self.uavs[self._k[name]]
            i = u.index
            f = self.fleet
            return {
                "rx": u.link.rx,
                "tx": u.link.tx,
                "dropped": u.link.dropped,
                "rejected": u.rejected,
                "setpoints": u.setpoints,
                "log_blocks_running": sum(b.running for b in u.blocks.values()),
                "last_setpoint": u.last_setpoint,
                "motors_on": bool(f.motors_on[i]),
                "locked": bool(f.locked[i]),
                "leveled": bool(f.leveled[i]),
                "can_fly": bool(f.can_fly[i]),
                "armed": bool(f.supervisor.armed[i]),
                "supervisor_state": f.supervisor_state_name(i),
                "source": Source(int(f.source[i])).name,
                "est_origin_m": f.est_origin[i].copy(),
                "params": {p.full_name: u.params[j] for j, p in enumerate(PARAMS)},
            }

    # --- the serving thread and packet dispatch ------------------------------------------------

    def _run(self) -> None:
        self.transport.serve(self._stopping, self.lock, TICK_S, self.timers.tick)

    def _on_packet(self, ep: Endpoint, data: bytes, now: float) -> None:
        u = self.uavs[ep.index]
        u.last_rx_s = now
        port, ch = crtp.split_header(data[0])
        p = data[1:]
        service = self.services.get(port)
        if service is None:
            u.rejected += 1
            log.debug("mock %s: ignoring port %d ch %d", u.name, port, ch)
            return
        try:
            service.handle(u, ch, p, now)
        except FirmwareAssert as exc:
            log.warning(
                "mock %s: the firmware asserts on port %d ch %d (%s): motors stop, it reboots", u.name, port, ch, exc
            )
            self._reboot(u, now)
        except (
            struct.error,
            IndexError,
            ValueError,
            KeyError,
            TypeError,
        ) as exc:  # a malformed packet never stops the server
            u.rejected += 1
            log.debug("mock %s: malformed packet port %d ch %d (%s): %s", u.name, port, ch, exc, bytes(data[:32]).hex())

    def _reboot(self, u: UavState, now: float) -> None:
        """The UAV's firmware restarts: motors off, log blocks cleared, parameters at their boot values
        with the persistent ones stored read back (the firmware's paramInit loads them from storage)."""
        self.fleet.reboot(u.index, now)
        u.blocks.clear()
        u.params = [p.boot_value for p in PARAMS]
        for idx, value in u.stored.items():
            u.params[idx] = value

    def _on_closed(self, ep: Endpoint) -> None:
        self.uavs[ep.index].blocks.clear()  # a closed port: the host is gone, and its log blocks with it

    def _reply(self, u: UavState, port: int, ch: int, payload: bytes, now: float | None = None) -> None:
        self.transport.send(u.link, port, ch, payload, now)
