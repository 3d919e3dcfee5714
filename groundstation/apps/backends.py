"""Backends are chosen by URI scheme, never by `if sim:` in the logic.

`open_swarm` groups the configured UAVs by the scheme of their URI and asks the registered
factory for each scheme to open them; `open_target` does the same for the target source.
Factories are imported lazily, so the core never imports cflib or websockets unless a URI asks.
"""

from __future__ import annotations

import importlib

from groundstation.core.errors import ConfigError
from groundstation.core.interfaces import RunContext  # noqa: F401 - re-exported: backends take one

SWARM_BACKENDS = {
    "sim": "gs_drivers.sim.backend:open_sim_swarm",
    "udp": "gs_drivers.cflib.factory:open_cflib_swarm",
    "radio": "gs_drivers.cflib.factory:open_cflib_swarm",
    "usb": "gs_drivers.cflib.factory:open_cflib_swarm",
    "mock": "gs_drivers.cflib.factory:open_cflib_swarm",
}
TARGET_BACKENDS = {
    "sim": "gs_drivers.sim.backend:open_sim_target",
    "ws": "gs_drivers.rosbridge:open_rosbridge_target",
    "wss": "gs_drivers.rosbridge:open_rosbridge_target",
}


def scheme(uri: str) -> str:
    return uri.split("://", 1)[0] if "://" in uri else ""


def _load(path: str):
    mod, fn = path.split(":")
    return getattr(importlib.import_module(mod), fn)


def open_swarm(uris: dict[str, str], ctx: RunContext):
    schemes = {scheme(u) for u in uris.values()}
    for name, uri in uris.items():
        if scheme(uri) not in SWARM_BACKENDS:
            raise ConfigError(f"uavs.{name}.uri: {uri!r} has no known scheme (known: {sorted(SWARM_BACKENDS)})")
    if len(schemes) > 1:
        groups = {s: [n for n, u in uris.items() if scheme(u) == s] for s in schemes}
        factories = {_load(SWARM_BACKENDS[s]) for s in schemes}
        if len(factories) > 1:
            raise ConfigError(f"uavs: mixing backends {groups} in one swarm is not supported yet")
    factory = _load(SWARM_BACKENDS[next(iter(schemes))])
    return factory(uris, ctx)


def open_target(uri: str, ctx: RunContext):
    s = scheme(uri)
    if s not in TARGET_BACKENDS:
        raise ConfigError(f"target.source: {uri!r} has no known scheme (known: {sorted(TARGET_BACKENDS)})")
    return _load(TARGET_BACKENDS[s])(uri, ctx)
