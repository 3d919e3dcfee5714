"""Which Crazyflie each configured UAV is on a real-time run, and the simulated ones to start.

    with cflib_uris(cfg, ctx) as uris:        # {"cf1": "radio://0/80/2M/E7E7E7E701", "cf2": "mock://cf2"}
        link = open_swarm(uris, ctx)

A UAV with `uavs.<name>.uri` in the config is that URI (`radio://`, `udp://`, ...); every UAV
without one gets a simulated Crazyflie served over CRTP on loopback (`start_mock`), named
`mock://<name>` so the cflib driver resolves it through `ctx.shared["mock"]`, which is set here
(the driver also injects `motors` and `link` faults through it). The simulated Crazyflies are
stopped when the block ends; from `mock.process_min_uavs` simulated UAVs on they are served from a
child process, so their per-packet work does not compete with the tick for the GIL. The same code
path serves real and simulated hardware: nothing
downstream asks which one it has. Used by `gs bench`; `gs fly` follows the same pattern.
"""

from __future__ import annotations

import contextlib
import logging
from collections.abc import Iterator

log = logging.getLogger(__name__)


def simulated_names(cfg) -> tuple[str, ...]:
    """The UAVs with no URI in the config: the ones a run simulates."""
    return tuple(n for n, u in cfg.uavs.items() if not u.uri)


@contextlib.contextmanager
def cflib_uris(cfg, ctx) -> Iterator[dict[str, str]]:
    """The URI of every configured UAV, simulating those without one for as long as the block runs."""
    need = simulated_names(cfg)
    uris = {n: (u.uri or f"mock://{n}") for n, u in cfg.uavs.items()}
    if not need:
        yield uris
        return
    from gs_drivers.sim.crazyflie.mock import start_mock

    process = len(need) >= cfg.mock.process_min_uavs
    mock = start_mock(cfg, need, process=process)
    # Timed `mock.events` count from tracking start (the mission calls arm_events then); until
    # then they wait, or a `t_s: 3` event would fire during connect or takeoff.
    mock.arm_events(float("inf"))
    ctx.shared["mock"] = mock
    log.info(
        "simulated Crazyflies%s: %s",
        " (child process)" if process else "",
        ", ".join(f"{n} {u}" for n, u in mock.uris.items()),
    )
    try:
        yield uris
    finally:
        ctx.shared.pop("mock", None)
        mock.stop()
