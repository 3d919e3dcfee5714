"""The UDP side of the simulated fleet: one socket per UAV, the link faults, the serving loop.

UAV k listens on its own port (`base_port + k`, or a free one); one CRTP packet per datagram,
answered to the newest client address (cflib's `udp://` driver connects a fresh socket on every
reconnect). The host counts as present (`Endpoint.host_open`) from its first packet until a datagram
to it bounces: on Linux the sockets ask for ICMP errors (IP_RECVERR), so a program that ended or
closed its link is noticed at the next log packet, while one that only listens stays connected, as
it would on a Crazyradio, which polls the Crazyflie for as long as the link is open (timers.py).

`UdpTransport.serve` is the single serving thread's loop: it waits on every socket with a selector,
hands each received packet to `on_packet`, sends the packets a latency fault held back once due,
and calls `on_tick` every `tick_s` (never bursting to catch up).

Link faults live here: `silent` drops everything; `loss` drops streamed traffic (the STREAMED_*
sets) with that probability each way (request/response traffic is acknowledged and retried on a
real radio, so it is never lost here); `latency_ms` delays both ways; `refuse` closes the port.
"""

from __future__ import annotations

import heapq
import logging
import random
import selectors
import socket
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from groundstation.core.errors import LinkError
from gs_drivers.sim.crazyflie import crtp

log = logging.getLogger(__name__)

# (port, channel) of the streamed packets a `loss` fault drops: setpoints and echo from the host,
# log data and echo from the UAV.
STREAMED_IN = {(crtp.PORT_GENERIC, 0), (crtp.PORT_COMMANDER, 0), (crtp.PORT_LINK, crtp.CH_LINK_ECHO)}
STREAMED_OUT = {(crtp.PORT_LOG, crtp.CH_LOG_DATA), (crtp.PORT_LINK, crtp.CH_LINK_ECHO)}

# Linux's IP_RECVERR (11; Python 3.12 names it): ICMP errors for an unconnected UDP socket are queued
# with the address they were sent to. Elsewhere the mock cannot tell a quiet host from a gone one.
IP_RECVERR = getattr(socket, "IP_RECVERR", 11 if sys.platform.startswith("linux") else None)


@dataclass
class Endpoint:
    """One UAV's UDP address: its socket, the host that last wrote to it, its link counters."""

    name: str
    index: int
    faults: dict[str, Any]  # the UAV's live faults (shared with its firmware state)
    rng: random.Random  # draws this UAV's `loss` decisions
    port: int = 0
    sock: socket.socket | None = None
    client: tuple | None = None
    host_open: bool = False  # the client's socket is open: it wrote to us and nothing to it bounced
    rx: int = 0
    tx: int = 0
    dropped: int = 0


class UdpTransport:
    """The sockets of `endpoints` on `host`; `on_packet(ep, data, now)` gets every packet let through."""

    def __init__(
        self,
        host: str,
        endpoints: list[Endpoint],
        on_packet: Callable[[Endpoint, bytes, float], None],
        on_closed: Callable[[Endpoint], None],
    ):
        self.host = host
        self.endpoints = endpoints
        self._on_packet = on_packet
        self._on_closed = on_closed  # a closed port loses its host: the firmware's log blocks go too
        self._sel = selectors.DefaultSelector()
        self._delayed: list = []  # heap of (due_s, seq, "in" | "out", endpoint, data)
        self._seq = 0
        self._pending_socket_ops: list[tuple[Endpoint, bool]] = []
        self.detects_closed_host = False  # set by `_open` when the kernel reports bounced datagrams

    # --- sockets --------------------------------------------------------------------------------

    def bind_all(self, base_port: int) -> None:
        """Bind every endpoint (base_port 0: free ports); a `refuse` fault leaves its port closed."""
        for ep in self.endpoints:
            sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            try:
                sock.bind((self.host, base_port + ep.index if base_port else 0))
            except OSError as exc:
                sock.close()
                self.close_all()
                raise LinkError(
                    f"mock: cannot bind udp://{self.host}:{base_port + ep.index} for {ep.name}: "
                    f"{exc.strerror} (is another gs mock running? set mock.base_port)"
                ) from None
            ep.port = sock.getsockname()[1]
            if ep.faults["refuse"]:
                sock.close()  # nothing listens: the client gets ICMP port unreachable
            else:
                self._open(ep, sock)

    def _open(self, ep: Endpoint, sock: socket.socket | None = None) -> None:
        if sock is None:
            sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            sock.bind((self.host, ep.port))
        sock.setblocking(False)
        if IP_RECVERR is not None:
            try:
                sock.setsockopt(socket.IPPROTO_IP, IP_RECVERR, 1)
                self.detects_closed_host = True
            except OSError as exc:
                log.debug("mock %s: no IP_RECVERR (%s): a quiet host counts as gone", ep.name, exc)
        ep.sock = sock
        ep.client = None
        ep.host_open = False
        self._sel.register(sock, selectors.EVENT_READ, ep)

    def _close(self, ep: Endpoint) -> None:
        if ep.sock is not None:
            self._sel.unregister(ep.sock)
            ep.sock.close()
            ep.sock = None
            ep.host_open = False
            self._on_closed(ep)

    def close_all(self) -> None:
        for ep in self.endpoints:
            if ep.sock is not None:
                self._close(ep)

    def close(self) -> None:
        """Close the selector (after `close_all`, once the serving thread has stopped)."""
        self._sel.close()

    def set_refuse(self, ep: Endpoint, refuse: bool) -> None:
        """Close (or reopen) the port; done by the serving thread at its next wake-up."""
        self._pending_socket_ops.append((ep, refuse))

    def _apply_socket_ops(self) -> None:
        for ep, refuse in self._pending_socket_ops:
            if refuse:
                self._close(ep)
            elif ep.sock is None:
                self._open(ep)
        self._pending_socket_ops.clear()

    # --- the serving loop -------------------------------------------------------------------------

    def serve(self, stopping: threading.Event, lock: threading.Lock, tick_s: float, on_tick) -> None:
        """Serve until `stopping` is set; packets, held-back packets and `on_tick(now)` run under `lock`."""
        next_tick = time.monotonic() + tick_s
        while not stopping.is_set():
            now = time.monotonic()
            due = next_tick
            if self._delayed:
                due = min(due, self._delayed[0][0])
            try:
                events = self._sel.select(max(0.0, due - now))
            except OSError:  # a socket closed under us by stop()
                continue
            with lock:
                self._apply_socket_ops()
                now = time.monotonic()
                for key, _ in events:
                    if key.data.sock is not None and key.fileobj is key.data.sock:
                        self._drain(key.data, now)
                self._release_delayed(now)
                if now >= next_tick:
                    on_tick(now)
                    next_tick += tick_s
                    if next_tick <= now:  # fell behind: never burst to catch up
                        next_tick = now + tick_s

    def _release_delayed(self, now: float) -> None:
        while self._delayed and self._delayed[0][0] <= now:
            _, _, kind, ep, data = heapq.heappop(self._delayed)
            if kind == "in":
                self._on_packet(ep, data, now)
            else:
                self._sendto(ep, data)

    def _drain(self, ep: Endpoint, now: float) -> None:
        self._read_bounces(ep)
        while ep.sock is not None:
            try:
                data, addr = ep.sock.recvfrom(64)
            except (BlockingIOError, InterruptedError):
                return
            except OSError as exc:  # ICMP errors from a vanished client surface here
                log.debug("mock %s: recv: %s", ep.name, exc)
                if self._read_bounces(ep):
                    continue
                return
            if not data:
                continue
            f = ep.faults
            if f["silent"]:
                ep.dropped += 1
                continue
            port, ch = crtp.split_header(data[0])
            if f["loss"] and (port, ch) in STREAMED_IN and ep.rng.random() < f["loss"]:
                ep.dropped += 1  # never heard: it does not count as host traffic either
                continue
            ep.client = addr  # always answer the newest source: every reconnect has a new port
            ep.host_open = self.detects_closed_host
            ep.rx += 1
            if f["latency_ms"] > 0:
                self._delay(now + f["latency_ms"] * 1e-3, "in", ep, data)
            else:
                self._on_packet(ep, data, now)

    def _delay(self, at: float, kind: str, ep: Endpoint, data: bytes) -> None:
        self._seq += 1
        heapq.heappush(self._delayed, (at, self._seq, kind, ep, data))

    # --- sending ----------------------------------------------------------------------------------

    def send(self, ep: Endpoint, port: int, ch: int, payload: bytes, now: float | None = None) -> None:
        """Send one packet to the endpoint's host, through its link faults."""
        data = crtp.packet(port, ch, payload)
        f = ep.faults
        if f["silent"] or ep.client is None:
            return
        if f["loss"] and (port, ch) in STREAMED_OUT and ep.rng.random() < f["loss"]:
            ep.dropped += 1
            return
        if f["latency_ms"] > 0:
            self._delay((now or time.monotonic()) + f["latency_ms"] * 1e-3, "out", ep, data)
        else:
            self._sendto(ep, data)

    def _sendto(self, ep: Endpoint, data: bytes) -> None:
        if ep.sock is None or ep.client is None:
            return
        try:
            ep.sock.sendto(data, ep.client)
            ep.tx += 1
        except OSError as exc:  # on loopback an earlier datagram's ICMP error is reported at once
            log.debug("mock %s: send: %s", ep.name, exc)
            self._read_bounces(ep)

    def _read_bounces(self, ep: Endpoint) -> int:
        """Read the socket's queued ICMP errors; one for the current client means its socket is closed."""
        if not self.detects_closed_host or ep.sock is None:
            return 0
        n = 0
        while True:
            try:
                _, _, _, addr = ep.sock.recvmsg(64, 512, socket.MSG_ERRQUEUE)
            except OSError:  # BlockingIOError: the queue is empty
                return n
            n += 1
            if addr == ep.client and ep.host_open:
                ep.host_open = False
                log.info("mock %s: the host at %s:%d is gone (its datagrams bounce)", ep.name, *addr[:2])
