"""Which Crazyflie each configured UAV is on a real-time run, and the simulated ones to start.

    with cflib_uris(cfg, ctx) as uris:        # {"cf1": "radio://0/80/2M/E7E7E7E701", "cf2": "udp://127.0.0.1:19851"}
        link = open_swarm(uris, ctx)

A UAV with `uavs.<name>.uri` in the config is that URI (`radio://`, `udp://`, ...); every UAV
without one gets a simulated Crazyflie served over CRTP on loopback (`start_mock`). `mock://NAME`
(what a UAV without a URI is, or a config may say) is resolved here to the udp:// URI the mock
serves NAME on, so the cflib driver only ever sees cflib's own URIs. The mock goes into
`ctx.shared["mock"]` (truth for the metrics, timed events) and a fault injector over it into
`ctx.shared[FAULT_INJECTOR_KEY]`, through which the driver makes `motors` and `link` faults real.
The simulated Crazyflies are stopped when the block ends; from `mock.process_min_uavs` simulated
UAVs on they are served from a child process, so their per-packet work does not compete with the
tick for the GIL. The same code path serves real and simulated hardware: nothing downstream asks
which one it has. Used by `gs bench` and `gs fly`.
"""

from __future__ import annotations

import contextlib
import logging
from collections.abc import Iterator, Mapping

from groundstation.core.errors import LinkError

log = logging.getLogger(__name__)

MOCK_SCHEME = "mock://"


def simulated_names(cfg) -> tuple[str, ...]:
    """The UAVs with no URI in the config: the ones a run simulates."""
    return tuple(n for n, u in cfg.uavs.items() if not u.uri)


def resolve_mock_uris(uris: Mapping[str, str], mock) -> dict[str, str]:
    """`mock://` (or `mock://NAME`) is the udp:// URI the running mock serves that UAV (or NAME) on;
    every other URI is cflib's. LinkError when no mock serves it."""
    resolved = {}
    for name, uri in uris.items():
        if uri.startswith(MOCK_SCHEME):
            target = uri[len(MOCK_SCHEME) :] or name
            if mock is None or target not in mock.uris:
                raise LinkError(
                    f"uavs.{name}.uri: {uri!r} needs a running mock serving {target!r} "
                    f"(gs fly starts one when no radio URIs are configured)"
                )
            uri = mock.uris[target]
        resolved[name] = uri
    return resolved


@contextlib.contextmanager
def cflib_uris(cfg, ctx) -> Iterator[dict[str, str]]:
    """The URI of every configured UAV, simulating those without one for as long as the block runs."""
    need = simulated_names(cfg)
    uris = {n: (u.uri or f"{MOCK_SCHEME}{n}") for n, u in cfg.uavs.items()}
    if not need:
        yield resolve_mock_uris(uris, None)
        return
    from gs_drivers.cflib.settings import FAULT_INJECTOR_KEY
    from gs_drivers.sim.crazyflie.mock import start_mock
    from gs_drivers.sim.crazyflie.mock_faults import MockFaults

    process = len(need) >= cfg.mock.process_min_uavs
    mock = start_mock(cfg, need, process=process)
    # Timed `mock.events` count from tracking start (the mission calls arm_events then); until
    # then they wait, or a `t_s: 3` event would fire during connect or takeoff.
    mock.arm_events(float("inf"))
    ctx.shared["mock"] = mock
    ctx.shared[FAULT_INJECTOR_KEY] = MockFaults(mock)
    log.info(
        "simulated Crazyflies%s: %s",
        " (child process)" if process else "",
        ", ".join(f"{n} {u}" for n, u in mock.uris.items()),
    )
    try:
        yield resolve_mock_uris(uris, mock)
    finally:
        ctx.shared.pop(FAULT_INJECTOR_KEY, None)
        ctx.shared.pop("mock", None)
        mock.stop()
