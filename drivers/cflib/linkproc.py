"""cflib's links in a child process: the tick's interpreter never waits for cflib's threads.

    link = LinkProcess(uris, settings, clock, faults)   # a SwarmLink, like CflibSwarmLink, same methods

Why: cflib runs about three Python threads per link (300 at 100 UAVs). In one interpreter the tick
that wakes on time must still win the GIL from them, which can take CPython's 5 ms switch interval:
that was the tail of gs's tick lateness. Here one child process owns every cflib object through a
`CflibSwarmLink` (drivers/cflib/linkchild.py); the ground station's process keeps the tick, the
recorder and the target client. Every UAV of one Crazyradio dongle must be in one process (cflib
shares a dongle between the links of its process only), so a swarm gets one child. It is started
with `radio.start_method` (`spawn` by default: no thread of the ground station is forked).

The tick path never waits for the child (how the shared memory stays correct on any CPU without
blocking: drivers/cflib/shm.py):
* state: the child's cflib callbacks copy every new state and status mailbox row into shared
  memory; `read` copies the rows and keeps its previous read for a block it could not take at once.
* setpoints: `send` writes the batch into a free shared-memory slot and rings a doorbell, one byte
  on a non-blocking pipe; the child's sender thread wakes, takes the newest batch and hands it to
  each link's sender (drivers/cflib/sender.py: on a radio link a thread of its own, so a link whose
  cflib send waits never holds up the next one). A child that falls behind skips to the newest batch (stale setpoints are worth nothing)
  and a full doorbell pipe just means a wake-up is pending, so a stuck child can never block the tick.
* commands (takeoff, land, stop, emergency stop, the `land` fault) go in order on a pipe, each
  tagged with the last batch sent before it; the child hands that batch to cflib first, so a
  setpoint computed before `land` can never reach the Crazyflie after it.
Everything else (connect, health, preflight_info, bench_probe, latency_stats, close) is a call
answered by the child, with a timeout: a dead or hung child raises LinkError instead of hanging.
A child that dies stops updating the state rows; the mission sees every estimate go stale, which is
its link-lost failure, and the first `read` after the death logs it. If instead the ground station
dies (its end of the pipe closes), the child lands every UAV that is flying (high-level land in
place, as the mission's land), waits for them to touch down, then closes its links and exits:
closing at once would send cflib's zero-thrust setpoint to a flying Crazyflie.

The latency figure (`latency_stats`) is measured in the child: from the estimate's arrival stamp to
the setpoint handed to cflib, so it includes the hop between the processes (each hop on its own:
drivers/cflib/latency.py). time.monotonic() is the
same clock in both (CLOCK_MONOTONIC). `motors` and `link` faults go to the run's fault injector from
this process, as with the in-process driver.
"""

from __future__ import annotations

import logging
import logging.handlers
import multiprocessing as mp
import os
import threading
import time
from collections.abc import Iterable, Mapping

import numpy as np

from groundstation.core.errors import LinkError
from groundstation.core.types import FailMode, SetpointBatch, SwarmSnapshot
from gs_drivers.cflib.arrivals import PipeArrivals
from gs_drivers.cflib.bench_probe import ProbeTiming
from gs_drivers.cflib.linkchild import KIND_CODE, child_main
from gs_drivers.cflib.mailboxes import empty_rows, snapshot_from_mailboxes
from gs_drivers.cflib.settings import FaultInjector, LinkSettings, inject_hardware_fault
from gs_drivers.cflib.shm import SP_LEN, SharedBlock
from gs_drivers.spawn import main_not_reimported

log = logging.getLogger(__name__)

START_TIMEOUT_S = 60.0  # spawn + import cflib
CALL_TIMEOUT_S = 10.0  # health, preflight_info, ... (connect and bench_probe get their own)
CLOSE_TIMEOUT_S = 15.0


class LinkProcess:
    """`SwarmLink` whose cflib links live in a child process (module docstring)."""

    def __init__(self, uris: Mapping[str, str], settings: LinkSettings, clock, faults: FaultInjector | None = None):
        self.names = tuple(uris)
        for name, uri in uris.items():
            if name not in settings.starts:
                raise LinkError(f"uavs.{name}: {uri!r} has no entry in the config (initial position needed)")
        self._uris = dict(uris)
        self._settings = settings
        self._clock = clock
        self._faults = faults
        self._block: SharedBlock | None = None
        self._proc = None
        self._calls = self._commands = self._doorbell = self._arrivals = None
        self._log_listener = None
        self._call_lock = threading.Lock()
        self._cmd_lock = threading.Lock()
        self._batch_no = 0
        self._last_state, self._last_status = empty_rows(len(self.names))
        self._index = {k: i for i, k in enumerate(self.names)}
        self._stamps = self._last_state[:, 6].copy()
        self._dead_logged = False
        self._closed = False

    # --- the child's life ------------------------------------------------------------------------

    def _start(self) -> None:
        try:
            mpc = mp.get_context(self._settings.start_method)
        except ValueError as exc:
            raise LinkError(f"radio.start_method: {self._settings.start_method!r}: {exc}") from None
        self._block = SharedBlock.create(len(self.names), mpc)
        self._calls, calls_child = mpc.Pipe()
        commands_child, self._commands = mpc.Pipe(duplex=False)
        doorbell_child, self._doorbell = mpc.Pipe(duplex=False)
        os.set_blocking(self._doorbell.fileno(), False)
        self._arrivals, arrivals_child = mpc.Pipe(duplex=False)  # the child rings on each state arrival
        log_queue = mpc.Queue()
        self._log_listener = logging.handlers.QueueListener(log_queue, _Relay(), respect_handler_level=False)
        self._log_listener.start()
        ours = (self._calls, self._commands, self._doorbell, self._arrivals)
        inherited = [c.fileno() for c in ours] if mpc.get_start_method() == "fork" else []
        self._proc = mpc.Process(
            target=child_main,
            name="gs-linkproc",
            daemon=True,
            args=(
                self._settings,
                self._uris,
                self._block.handle,
                (calls_child, commands_child, doorbell_child, arrivals_child),
                log_queue,
                logging.getLogger().getEffectiveLevel(),
                inherited,
            ),
        )
        with main_not_reimported():
            self._proc.start()
        for end in (calls_child, commands_child, doorbell_child, arrivals_child):
            end.close()
        self._answer("start", START_TIMEOUT_S)
        log.info("cflib links in a child process (pid %d) for %d UAVs", self._proc.pid, len(self.names))

    def _answer(self, what: str, timeout_s: float):
        deadline = time.monotonic() + timeout_s
        while not self._calls.poll(0.05):
            if not self._proc.is_alive():
                raise LinkError(f"link process: died during {what} (exit code {self._proc.exitcode})")
            if time.monotonic() > deadline:
                raise LinkError(f"link process: no answer to {what} within {timeout_s:g} s")
        try:
            status, value = self._calls.recv()
        except (EOFError, OSError) as exc:
            raise LinkError(f"link process: {what}: the pipe closed ({exc})") from None
        if status == "error":
            raise value
        return value

    def _call(self, method: str, *args, timeout_s: float = CALL_TIMEOUT_S, **kwargs):
        with self._call_lock:
            if self._proc is None or self._closed:
                raise LinkError(f"link process: {method}: not running")
            try:
                self._calls.send((method, args, kwargs))
            except (OSError, ValueError) as exc:
                raise LinkError(f"link process: {method}: {exc}") from None
            return self._answer(method, timeout_s)

    def _command(self, op: str, *args) -> None:
        """In order with the setpoints; never raises for a dead child (it is reported by read)."""
        if self._proc is None or self._closed:
            return
        with self._cmd_lock:
            try:
                self._commands.send((op, self._batch_no, args))
            except (OSError, ValueError) as exc:
                log.error("link process: %s not delivered: %s", op, exc)
                return
        self._ring()

    def _ring(self) -> None:
        try:
            os.write(self._doorbell.fileno(), b"\0")
        except BlockingIOError:
            pass  # a wake-up is already pending
        except OSError as exc:
            log.debug("link process doorbell: %s", exc)

    # --- SwarmLink --------------------------------------------------------------------------------

    def connect(self, timeout_s: float) -> dict[str, str | None]:
        self._start()
        return self._call("connect", timeout_s, timeout_s=timeout_s + CALL_TIMEOUT_S)

    def read(self, t_s: float) -> SwarmSnapshot:
        block = self._block
        if block is None or block.lay is None:
            st, ss = self._last_state, self._last_status
        else:
            st = self._last_state = block.read_state(self._last_state)
            ss = self._last_status = block.read_status(self._last_status)
            if not self._dead_logged and self._proc.exitcode is not None and not self._closed:
                self._dead_logged = True
                log.error(
                    "link process died (exit code %s): every estimate goes stale from now on", self._proc.exitcode
                )
        snap = snapshot_from_mailboxes(t_s, self.names, st, ss)
        self._stamps = snap.stamp_s
        return snap

    def state_arrivals(self) -> PipeArrivals | None:
        """The scheduler's StateArrivals (WakeOnState): the child rings on each estimate written
        (drivers/cflib/arrivals.py); None before connect."""
        if self._arrivals is None:
            return None
        return PipeArrivals(self._arrivals, self._arrival_stamps)

    def _arrival_stamps(self) -> np.ndarray:
        block = self._block
        if block is None or block.lay is None:
            return self._last_state[:, 6]
        return block.read_state(self._last_state)[:, 6]

    def send(self, batch: SetpointBatch) -> None:
        block = self._block
        if block is None or self._closed:
            return
        idx = [self._index[n] for n in batch.names]
        values = np.empty((len(idx), SP_LEN))
        values[:, 0:3] = batch.pos_m
        values[:, 3:6] = batch.vel_m_s
        values[:, 6:9] = batch.acc_m_s2
        values[:, 9] = batch.yaw_deg
        values[:, 10] = self._stamps[idx]
        values[:, 11] = self._clock.now()
        with self._cmd_lock:
            self._batch_no += 1
            if not block.write_setpoints(self._batch_no, KIND_CODE[batch.kind], idx, values):
                log.error("link process: both setpoint slots busy; batch %d dropped", self._batch_no)
        self._ring()

    def takeoff(self, names: Iterable[str], height_m: float, duration_s: float) -> None:
        self._command("takeoff", list(names), height_m, duration_s)

    def land(self, names: Iterable[str], duration_s: float) -> None:
        self._command("land", list(names), duration_s)

    def stop(self, names: Iterable[str]) -> None:
        self._command("stop", list(names))

    def emergency_stop(self, names: Iterable[str]) -> None:
        """Safe from a signal handler (the second Ctrl-C): a flag per UAV in shared memory and the
        doorbell, no lock and no pipe message; the child acts on it before anything else."""
        block = self._block
        if block is None or self._closed:
            return
        block.set_estop([self._index[n] for n in names])
        self._ring()

    def inject_fault(self, name: str, mode: FailMode) -> None:
        if mode is FailMode.LAND:
            self._command("fault_land", name)
        else:
            inject_hardware_fault(self._faults, name, self._uris[name], mode)

    def preflight_info(self, names: Iterable[str]) -> dict[str, dict]:
        return self._call("preflight_info", list(names))

    def bench_probe(self, names: Iterable[str], duration_s: float, **timing) -> dict[str, dict]:
        """CflibSwarmLink.bench_probe in the child; waited for as long as the probe can take."""
        wait_s = ProbeTiming(**timing).longest_s(duration_s) + CALL_TIMEOUT_S
        return self._call("bench_probe", list(names), duration_s, timeout_s=wait_s, **timing)

    def health(self) -> dict[str, dict[str, float]]:
        if self._proc is None or self._closed or not self._proc.is_alive():
            now = self._clock.now()
            return {
                n: {"connected": 0.0, "estimate_age_s": now - self._last_state[i, 6]} for i, n in enumerate(self.names)
            }
        return self._call("health")

    def latency_stats(self) -> dict[str, float]:
        return self._call("latency_stats")

    def reset_latency_stats(self) -> None:
        self._call("reset_latency_stats")

    def cpu_s(self) -> float:
        """The link process's CPU time so far (for the benchmarks: gs's cost is both processes')."""
        return self._call("cpu_s")

    @property
    def pid(self) -> int | None:
        return self._proc.pid if self._proc is not None else None

    def close(self) -> None:
        if self._closed:
            return
        try:
            if self._proc is not None and self._proc.is_alive():
                with self._call_lock:
                    try:
                        self._calls.send(("close", (), {}))
                        self._answer("close", CLOSE_TIMEOUT_S)
                    except (LinkError, OSError) as exc:
                        log.error("link process: close: %s; killing it", exc)
        finally:
            self._closed = True
            self._end_child()

    def _end_child(self) -> None:
        if self._proc is not None:
            self._proc.join(5.0)
            if self._proc.is_alive():
                self._proc.kill()
                self._proc.join(2.0)
        for conn in (self._calls, self._commands, self._doorbell, self._arrivals):
            if conn is not None:
                conn.close()
        if self._log_listener is not None:
            self._log_listener.stop()
        if self._block is not None:
            self._block.close()
            self._block = None


class _Relay(logging.Handler):
    """Log records from the child, handed to this process's logger of the same name."""

    def emit(self, record: logging.LogRecord) -> None:
        logger = logging.getLogger(record.name)
        if logger.isEnabledFor(record.levelno):
            logger.handle(record)
