"""The one place that chooses how cflib runs: in a child process (the link process, the default) or
in the ground station's own process. The backend registry maps `radio://`, `usb://`, `udp://` and
`mock://` here.
"""

from __future__ import annotations


def open_cflib_swarm(uris: dict[str, str], ctx):
    """The SwarmLink for `radio://`, `usb://`, `udp://` URIs: cflib in a child process when
    `radio.link_process` is on (drivers/cflib/linkproc.py), else in this one (CflibSwarmLink)."""
    if ctx.config.radio.link_process:
        from gs_drivers.cflib.linkproc import open_link_process

        return open_link_process(uris, ctx)
    from gs_drivers.cflib.link import CflibSwarmLink, resolve_uris

    return CflibSwarmLink(resolve_uris(uris, ctx), ctx)
