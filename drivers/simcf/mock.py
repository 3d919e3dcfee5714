"""`start_mock`: simulated Crazyflies on loopback for `gs mock` and `gs fly` (the mock radio).

    with start_mock(config) as mock:          # one UDP port per UAV, base_port upwards
        mock.uris                             # {"cf1": "udp://127.0.0.1:19850", ...}
        mock.set_fault("cf2", "silent", True) # any FaultsConfig key, at once
        mock.true_positions()                 # (N, 3) world, for metrics only

Faults come from `config.mock.faults`, then `config.mock.uavs.<name>.faults`; timed
`config.mock.events` count from the start of the mock, or from `arm_events(t0_s)` (e.g. when
tracking starts). Put the MockServer into `RunContext.shared["mock"]` so the cflib driver can
inject `motors` and `link` failures through it.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from drivers.simcf.crtp_server import CrtpServer
from groundstation.errors import ConfigError


class MockServer:
    """A running fleet of simulated Crazyflies served over CRTP/UDP (a context manager)."""

    def __init__(self, server: CrtpServer):
        self._server = server
        self.names = server.names

    @property
    def uris(self) -> dict[str, str]:
        return self._server.uris

    @property
    def server(self) -> CrtpServer:
        return self._server

    def set_fault(self, name: str, key: str, value) -> None:
        self._server.set_fault(name, key, value)

    def faults(self, name: str) -> dict:
        return self._server.faults(name)

    def arm_events(self, t0_s: float | None = None) -> None:
        self._server.arm_events(t0_s)

    def true_positions(self) -> np.ndarray:
        return self._server.true_positions()

    def stats(self, name: str) -> dict:
        return self._server.stats(name)

    def stop(self) -> None:
        self._server.stop()

    def __enter__(self) -> "MockServer":
        return self

    def __exit__(self, *exc) -> None:
        self.stop()


def start_mock(config, names: Sequence[str] | None = None, base_port: int | None = None) -> MockServer:
    """Serve the configured UAVs (or `names`, a subset) on `config.mock.host`.

    UAV k listens on `base_port + k` (default `config.mock.base_port`; 0 picks free ports).
    Raises LinkError if a port is taken.
    """
    names = tuple(names) if names is not None else config.uav_names
    unknown = [n for n in names if n not in config.uavs]
    if unknown:
        raise ConfigError(f"mock: UAVs {unknown} are not in the config (known: {list(config.uavs)})")
    m = config.mock
    server = CrtpServer(
        names,
        [config.uavs[n].initial_pos_m for n in names],
        config.sim,
        faults=[m.faults_for(n) for n in names],
        events=m.events,
        host=m.host,
        base_port=m.base_port if base_port is None else base_port,
        seed=config.sim.seed,
    )
    return MockServer(server.start())
