"""One keepalive thread for the whole swarm, instead of cflib's 10 Hz latency ping thread per link.

Every UAV gets an echo at 4 Hz, which keeps the firmware's 1 s "host connected" timer alive between
streaming phases and still measures the latency: our own echo header and callback (cflib's is
removed, it ran np.percentile on every answer); `health()` computes the p95 of the kept round trips.
"""

from __future__ import annotations

import math
import struct
import threading
import time
from concurrent.futures import ThreadPoolExecutor

from gs_drivers.cflib.mailboxes import Uav
from gs_drivers.cflib.wire import (
    ECHO_CHANNEL,
    KEEPALIVE_ECHO_HEADER,
    KEEPALIVE_PERIOD_S,
    LINKCTRL_PORT,
    stop_latency_pings,
)

KEEPALIVE_SLICE_S = 0.01  # the keepalive wakes this often and pings the next UAVs in turn


class Keepalive:
    """The keepalive thread over the UAVs that connected (started by `start`, ended by `stop`)."""

    def __init__(self, uavs: list[Uav]):
        self._uavs = uavs
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    @property
    def started(self) -> bool:
        return self._thread is not None

    def start(self) -> None:
        self._thread = threading.Thread(target=self._loop, name="gs-cflib-keepalive", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)

    def _loop(self) -> None:
        from cflib.crtp.crtpstack import CRTPPacket, CRTPPort

        # Take over cflib's per-link ping threads (only the pings: the radio's link quality and RSSI
        # callbacks stay on, see wire.stop_latency_pings): stop() joins each (up to its 0.1 s sleep), so stop
        # them side by side once, at start; each link keeps cflib's ping until its own stop returns.
        ready = [u for u in self._uavs if u.ready]
        with ThreadPoolExecutor(max_workers=min(16, max(1, len(ready))), thread_name_prefix="gs-ping-stop") as ex:
            for u, _ in zip(ready, ex.map(lambda u: stop_latency_pings(u.cf), ready)):
                own_echo(u, CRTPPort)
                u.ping_owned = True
        # Round robin in small slices: a few echoes every KEEPALIVE_SLICE_S rather than a burst for every
        # UAV, so the thread never holds the GIL long when the tick wakes.
        uavs = self._uavs
        per_slice = max(1, math.ceil(len(uavs) * KEEPALIVE_SLICE_S / KEEPALIVE_PERIOD_S))
        k = 0
        while not self._stop.wait(KEEPALIVE_SLICE_S):
            now = time.monotonic()
            for _ in range(per_slice):
                u = uavs[k]
                k = (k + 1) % len(uavs)
                if (
                    u.ready
                    and u.ping_owned
                    and now - u.last_ping_s >= KEEPALIVE_PERIOD_S - KEEPALIVE_SLICE_S
                    and u.cf.link is not None
                ):
                    pk = CRTPPacket()
                    pk.set_header(LINKCTRL_PORT, ECHO_CHANNEL)
                    pk.data = struct.pack("<Bd", KEEPALIVE_ECHO_HEADER, now)
                    # through the link's sender: a radio link whose send blocks holds up only itself
                    u.sender.command(lambda cf=u.cf, pk=pk: cf.send_packet(pk))
                    u.last_ping_s = now


def own_echo(u: Uav, CRTPPort) -> None:
    """Answer the keepalive's echoes ourselves: cflib's Latency callback runs np.percentile over its
    last 100 pings on every answer (400 answers/s at 100 UAVs); we keep the round trips and compute
    the p95 only when health() asks."""
    lat = u.cf.link_statistics.latency
    u.cf.remove_header_callback(lat._ping_response, CRTPPort.LINKCTRL, ECHO_CHANNEL)

    def on_echo(pk, u=u):
        data = pk.data
        if len(data) == 9 and data[0] == KEEPALIVE_ECHO_HEADER:
            u.echo_rtt_s.append(time.monotonic() - struct.unpack_from("<d", data, 1)[0])

    u.cf.add_header_callback(on_echo, CRTPPort.LINKCTRL, ECHO_CHANNEL)
