"""The one place that chooses how cflib runs: in a child process (the link process, the default) or
in the ground station's own process. The backend registry maps `radio://`, `usb://` and `udp://`
here. Both paths get the same things: the URIs, the `LinkSettings` read from the config once, the
clock, and the run's fault injector if it has one (`ctx.shared[FAULT_INJECTOR_KEY]`).
"""

from __future__ import annotations

from gs_drivers.cflib.settings import FAULT_INJECTOR_KEY, LinkSettings


def open_cflib_swarm(uris: dict[str, str], ctx):
    """The SwarmLink for `radio://`, `usb://`, `udp://` URIs: cflib in a child process when
    `radio.link_process` is on (drivers/cflib/linkproc.py), else in this one (CflibSwarmLink)."""
    settings = LinkSettings.from_config(ctx.config, uris)
    faults = ctx.shared.get(FAULT_INJECTOR_KEY)
    if ctx.config.radio.link_process:
        from gs_drivers.cflib.linkproc import LinkProcess

        return LinkProcess(uris, settings, ctx.clock, faults)
    from gs_drivers.cflib.link import CflibSwarmLink

    return CflibSwarmLink(uris, settings, ctx.clock, faults)
