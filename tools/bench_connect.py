"""Benchmark the connect: gs's connect path (drivers/cflib, bringup.py) against `gs mock` with the firmware's full tables.

    .venv/bin/python tools/bench_connect.py [--uavs 1,4] [--radio-hz 1000] [--repeats 2] [--timeout-s 60]

cflib reads the log TOC, the memories, the param TOC, the extended type of every param that has one
(the 136 persistent ones) and the value of every param (335) at each connect, one request at a time
per link; with a cold TOC cache it also fetches every TOC item (567 log + 335 param). Over `udp://`
nothing paces it, so the tool also puts a simulated Crazyradio between cflib and the mock
(`RadioRelay`): one shared radio doing `--radio-hz` transactions a second (about 1000 for a
Crazyradio PA), each serving one link (round robin, as cflib's shared radio takes the links'
transactions in turn); a transaction carries one packet up (the oldest the host has queued, else a
null packet) and brings back in its ack one packet the Crazyflie had queued before it (so a reply
comes back on the link's next transaction, as with the real radio); a link whose last 10 acks were
empty waits 10 ms before its next transaction (cflib's radio driver relaxation).

Prints one row per (UAVs, cache, link): connect seconds (the median over `--repeats`, the slowest
UAV; the mock runs in a child process so its CPU is not the ground station's) and the packets each
UAV received. Cold: a fresh TOC cache directory; warm: the cache the cold connect filled. No
asserts: this machine is shared and noisy; read the columns.
"""

from __future__ import annotations

import argparse
import collections
import logging
import multiprocessing as mp
import os
import select
import socket
import statistics
import sys
import tempfile
import threading
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

RELAX_AFTER_EMPTY = 10  # cflib radiodriver: after 10 empty acks ...
RELAX_S = 0.01  # ... it waits 10 ms before the next transaction


class RadioRelay:
    """A simulated Crazyradio between cflib's udp:// links and the mock's UDP ports (one thread)."""

    def __init__(self, upstream: dict[str, tuple[str, int]], rate_hz: float):
        self.slot_s = 1.0 / rate_hz
        self.names = list(upstream)
        self.front = {n: self._sock(("127.0.0.1", 0)) for n in self.names}
        self.back = {n: self._sock(("127.0.0.1", 0), upstream[n]) for n in self.names}
        self.client: dict[str, tuple] = {}
        self.up = {n: collections.deque() for n in self.names}
        self.down = {n: collections.deque() for n in self.names}
        self.empty = dict.fromkeys(self.names, 0)
        self.ready_at = dict.fromkeys(self.names, 0.0)
        self.transactions = 0
        self._rr = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="radio-relay", daemon=True)

    @staticmethod
    def _sock(bind, connect=None) -> socket.socket:
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.bind(bind)
        if connect is not None:
            s.connect(connect)
        s.setblocking(False)
        return s

    @property
    def uris(self) -> dict[str, str]:
        return {n: f"udp://127.0.0.1:{s.getsockname()[1]}" for n, s in self.front.items()}

    def start(self) -> RadioRelay:
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        for s in (*self.front.values(), *self.back.values()):
            s.close()

    def _drain(self, timeout_s: float) -> None:
        socks = {**{s: ("front", n) for n, s in self.front.items()}, **{s: ("back", n) for n, s in self.back.items()}}
        readable, _, _ = select.select(list(socks), [], [], max(0.0, timeout_s))
        now = time.monotonic()
        for s in readable:
            side, n = socks[s]
            while True:
                try:
                    data, addr = s.recvfrom(64)
                except (BlockingIOError, ConnectionRefusedError):
                    break
                if side == "front":
                    self.client[n] = addr
                    self.up[n].append((now, data))
                else:
                    self.down[n].append((now, data))

    def _transaction(self, t: float) -> None:
        """One radio transaction at time t, for the next link (round robin) that is not relaxing."""
        for k in range(len(self.names)):
            n = self.names[(self._rr + k) % len(self.names)]
            if self.ready_at[n] <= t or self.up[n]:
                self._rr = (self._rr + k + 1) % len(self.names)
                break
        else:
            return  # every link relaxes: the radio is idle
        self.transactions += 1
        got = bool(self.down[n]) and self.down[n][0][0] <= t and n in self.client
        if got:  # the ack carries what the Crazyflie had queued before this transaction
            self.front[n].sendto(self.down[n].popleft()[1], self.client[n])
        if self.up[n] and self.up[n][0][0] <= t:
            self.back[n].send(self.up[n].popleft()[1])
        self.empty[n] = 0 if got else self.empty[n] + 1
        self.ready_at[n] = t + (RELAX_S if self.empty[n] >= RELAX_AFTER_EMPTY else 0.0)

    def _run(self) -> None:
        t_next = time.monotonic()
        while not self._stop.is_set():
            self._drain(t_next - time.monotonic())
            now = time.monotonic()
            while t_next <= now:
                self._transaction(t_next)
                t_next += self.slot_s
            if now - t_next > 0.005:  # this process stalled: the lost slots are lost, no burst
                t_next = now


def _serve(n_uavs: int, radio_hz: float, conn) -> None:
    """Child process: the mock (and the radio relay in front of it); answer rx counts until told to stop."""
    from groundstation.config import load_config
    from gs_drivers.sim.crazyflie.mock import start_mock

    logging.basicConfig(level=logging.WARNING)
    cfg = load_config(uavs=n_uavs)
    with start_mock(cfg, base_port=0) as mock:
        direct = mock.uris
        relay = None
        if radio_hz > 0:
            upstream = {n: (u.split("//")[1].split(":")[0], int(u.rsplit(":", 1)[1])) for n, u in direct.items()}
            relay = RadioRelay(upstream, radio_hz).start()
        conn.send({"udp": direct, "radio": relay.uris if relay else None})
        while (msg := conn.recv()) != "stop":
            if msg == "rx":
                conn.send({n: mock.stats(n)["rx"] for n in mock.names})
        if relay is not None:
            relay.stop()


def connect_once(cfg, uris: dict[str, str], timeout_s: float) -> tuple[float, dict]:
    """gs's connect (radio.link_process as configured) to `uris`: seconds until every UAV is up, errors."""
    from groundstation.core.clock import RealClock
    from groundstation.core.interfaces import RunContext
    from gs_drivers.cflib.factory import open_cflib_swarm

    link = open_cflib_swarm(uris, RunContext(cfg, RealClock()))
    t0 = time.monotonic()
    try:
        errors = link.connect(timeout_s)
        return time.monotonic() - t0, {n: e for n, e in errors.items() if e}
    finally:
        link.close()


def bench(n_uavs: int, radio_hz: float, repeats: int, timeout_s: float, link_process: bool) -> list[dict]:
    from groundstation.config import load_config

    ctx = mp.get_context("spawn")
    parent, child = ctx.Pipe()
    proc = ctx.Process(target=_serve, args=(n_uavs, radio_hz, child), daemon=True)
    proc.start()
    if not parent.poll(60):
        raise RuntimeError("the mock did not start")
    uris = parent.recv()
    cfg = load_config(uavs=n_uavs, overrides=[f"radio.link_process={str(link_process).lower()}"])
    rows = []
    try:
        for kind in ("udp", "radio") if uris["radio"] else ("udp",):
            times = {"cold": [], "warm": []}
            rx = {"cold": 0, "warm": 0}
            errors = {}
            for _ in range(repeats):
                with tempfile.TemporaryDirectory() as cache:
                    os.environ["XDG_CACHE_HOME"] = cache  # gs_drivers.cflib.wire.toc_cache_dir()
                    for cache_state in ("cold", "warm"):
                        parent.send("rx")
                        rx0 = parent.recv()
                        dt, err = connect_once(cfg, uris[kind], timeout_s)
                        parent.send("rx")
                        rx1 = parent.recv()
                        times[cache_state].append(dt)
                        errors.update(err)
                        rx[cache_state] = max(rx1[n] - rx0[n] for n in rx0)
            for cache_state, ts in times.items():
                rows.append(
                    {
                        "uavs": n_uavs,
                        "link": f"radio {radio_hz:.0f}/s" if kind == "radio" else "udp (unpaced)",
                        "cache": cache_state,
                        "connect_s": statistics.median(ts),
                        "max_s": max(ts),
                        "packets_per_uav": rx[cache_state],
                        "errors": len(errors),
                    }
                )
    finally:
        parent.send("stop")
        proc.join(5)
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--uavs", default="1,4")
    ap.add_argument("--radio-hz", type=float, default=1000.0, help="radio transactions per second; 0: udp only")
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--timeout-s", type=float, default=60.0)
    ap.add_argument("--in-process", action="store_true", help="radio.link_process=false (cflib in this process)")
    args = ap.parse_args()
    logging.getLogger("cflib").setLevel(logging.ERROR)
    print(f"{'UAVs':>4}  {'link':<16} {'cache':<5} {'connect s':>9} {'max s':>6} {'rx/UAV':>7} {'errors':>6}")
    for n in (int(x) for x in args.uavs.split(",")):
        for r in bench(n, args.radio_hz, args.repeats, args.timeout_s, not args.in_process):
            print(
                f"{r['uavs']:>4}  {r['link']:<16} {r['cache']:<5} {r['connect_s']:>9.2f} {r['max_s']:>6.2f}"
                f" {r['packets_per_uav']:>7} {r['errors']:>6}",
                flush=True,
            )


if __name__ == "__main__":
    main()
