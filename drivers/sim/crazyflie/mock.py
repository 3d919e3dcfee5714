"""`start_mock`: simulated Crazyflies on loopback for `gs mock` and `gs fly` (the mock radio).

    with start_mock(config) as mock:          # one UDP port per UAV, base_port upwards
        mock.uris                             # {"cf1": "udp://127.0.0.1:19850", ...}
        mock.set_fault("cf2", "silent", True) # any FaultsConfig key, at once
        mock.true_positions()                 # (N, 3) world, for metrics only

Faults come from `config.mock.faults`, then `config.mock.uavs.<name>.faults`; timed
`config.mock.events` count from the start of the mock, or from `arm_events(t0_s)` (e.g. when
tracking starts). `MockFaults(mock)` (drivers/sim/crazyflie/mock_faults.py) is the fault injector
through which the cflib driver makes `motors` and `link` failures real on it.

`start_mock(config, process=True)` serves the same fleet from a child process (`MockProcess`, the
same methods): the simulated Crazyflies' per-packet Python work and their 100 Hz physics then run
off the ground station's GIL and on the other core, as real Crazyflies would. Commands go over a
pipe; `true_positions()` reads a shared-memory copy the child refreshes every 10 ms, so the
mission may ask every tick. `.server` (the CrtpServer object) exists only in process.
"""

from __future__ import annotations

import logging
import multiprocessing as mp
import threading
import time
from collections.abc import Sequence

import numpy as np

from groundstation.core.errors import ConfigError, LinkError, NotSupportedError
from gs_drivers.sim.crazyflie.server import CrtpServer
from gs_drivers.spawn import main_not_reimported

log = logging.getLogger(__name__)
TRUTH_PERIOD_S = 0.01  # the child copies the true positions to shared memory this often
CHILD_START_TIMEOUT_S = 60.0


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

    def __enter__(self) -> MockServer:
        return self

    def __exit__(self, *exc) -> None:
        self.stop()


def start_mock(
    config, names: Sequence[str] | None = None, base_port: int | None = None, process: bool = False
) -> MockServer | MockProcess:
    """Serve the configured UAVs (or `names`, a subset) on `config.mock.host`.

    UAV k listens on `base_port + k` (default `config.mock.base_port`; 0 picks free ports).
    `process`: serve them from a child process (module docstring). Raises LinkError if a port is taken.
    """
    if process:
        return MockProcess(config, names, base_port)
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


def _serve_child(config_dict, names, base_port, conn, truth) -> None:
    """The child process of MockProcess: a MockServer, answering the parent's commands."""
    import signal

    from groundstation.config import build_config
    from groundstation.core.realtime import settle_heap

    # Ctrl-C and a terminal's hang-up reach the whole process group; the ground station lands the
    # swarm on them and stops this process afterwards (or its pipe's end closes): the simulated
    # fleet must fly on meanwhile.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGHUP, signal.SIG_IGN)

    try:
        mock = start_mock(build_config(config_dict, "<gs mock parent>"), names, base_port)
    except (LinkError, ConfigError) as exc:
        conn.send(("error", exc))
        return
    stop = threading.Event()
    n = len(mock.names)
    shared = np.frombuffer(truth.get_obj(), dtype=float, count=n * 3).reshape(n, 3)

    def copy_truth():
        while not stop.wait(TRUTH_PERIOD_S):
            pos = mock.true_positions()
            with truth.get_lock():
                shared[:] = pos

    # The fleet's long-lived objects, once: a generation-2 collection walking them holds a core for
    # tens of ms, which on a 2-core machine stalls the ground station's processes too.
    settle_heap()
    pos0 = mock.true_positions()
    with truth.get_lock():
        shared[:] = pos0
    threading.Thread(target=copy_truth, name="simcf-truth", daemon=True).start()
    conn.send(("ok", mock.uris))
    try:
        while True:
            try:
                cmd, args = conn.recv()
            except EOFError:  # the parent died: stop serving
                break
            if cmd == "stop":
                break
            try:
                conn.send(("ok", getattr(mock, cmd)(*args)))
            except (ConfigError, KeyError) as exc:
                conn.send(("error", exc))
    finally:
        stop.set()
        mock.stop()
        try:
            conn.send(("ok", None))
        except OSError:
            pass  # the parent is gone


class MockProcess:
    """A MockServer in a child process (same methods; see the module docstring)."""

    def __init__(self, config, names: Sequence[str] | None = None, base_port: int | None = None):
        self.names = tuple(names) if names is not None else config.uav_names
        unknown = [n for n in self.names if n not in config.uavs]
        if unknown:
            raise ConfigError(f"mock: UAVs {unknown} are not in the config (known: {list(config.uavs)})")
        ctx = mp.get_context("spawn")
        self._truth = ctx.Array("d", 3 * len(self.names))
        self._conn, child = ctx.Pipe()
        self._lock = threading.Lock()
        self._proc = ctx.Process(
            target=_serve_child,
            args=(config.to_dict(), self.names, base_port, child, self._truth),
            name="simcf-mock",
            daemon=True,
        )
        with main_not_reimported():
            self._proc.start()
        child.close()
        if not self._conn.poll(CHILD_START_TIMEOUT_S):
            self._proc.kill()
            raise LinkError(f"mock: the child process did not start within {CHILD_START_TIMEOUT_S:.0f} s")
        status, value = self._conn.recv()
        if status == "error":
            self._proc.join(5)
            raise value
        self._uris = value
        self._truth_view = np.frombuffer(self._truth.get_obj(), dtype=float, count=3 * len(self.names)).reshape(-1, 3)
        self._stopped = False

    def _call(self, cmd: str, *args):
        with self._lock:
            if self._stopped:
                raise LinkError(f"mock: {cmd}: the simulated fleet's process has stopped")
            self._conn.send((cmd, args))
            status, value = self._conn.recv()
        if status == "error":
            raise value
        return value

    @property
    def uris(self) -> dict[str, str]:
        return dict(self._uris)

    @property
    def server(self):
        raise NotSupportedError("mock: the CrtpServer object lives in the child process (start_mock(process=False))")

    def set_fault(self, name: str, key: str, value) -> None:
        self._call("set_fault", name, key, value)

    def faults(self, name: str) -> dict:
        return self._call("faults", name)

    def arm_events(self, t0_s: float | None = None) -> None:
        # time.monotonic() is the same clock in both processes (CLOCK_MONOTONIC)
        self._call("arm_events", time.monotonic() if t0_s is None else t0_s)

    def true_positions(self) -> np.ndarray:
        with self._truth.get_lock():
            return self._truth_view.copy()

    def stats(self, name: str) -> dict:
        return self._call("stats", name)

    def stop(self) -> None:
        with self._lock:
            if self._stopped:
                return
            self._stopped = True
            try:
                self._conn.send(("stop", ()))
                if self._conn.poll(5.0):
                    self._conn.recv()
            except (OSError, EOFError) as exc:
                log.debug("mock child: stop: %s", exc)
        self._proc.join(5.0)
        if self._proc.is_alive():
            self._proc.kill()
            self._proc.join(2.0)

    def __enter__(self) -> MockProcess:
        return self

    def __exit__(self, *exc) -> None:
        self.stop()
