"""cflib's links in a child process: the tick's interpreter never waits for cflib's threads.

    link = open_link_process(uris, ctx)       # a SwarmLink, like CflibSwarmLink, same methods

Why: cflib runs about three Python threads per link (300 at 100 UAVs). In one interpreter the tick
that wakes on time must still win the GIL from them, which can take CPython's 5 ms switch interval:
that was the tail of gs's tick lateness. Here one child process (spawned, so no thread is forked)
owns every cflib object through a `CflibSwarmLink`; the ground station's process keeps the tick,
the recorder and the target client. Every UAV of one Crazyradio dongle must be in one process
(cflib shares a dongle between the links of its process only), so a swarm gets one child.

The tick path never waits for the child:
* state: the child's cflib callbacks copy every new state and status mailbox row into shared
  memory under a per-row sequence counter (odd while a row is written); `read` copies the rows and
  takes, for a row caught mid-write, the value of its previous read (an estimate one sample older,
  with its own older stamp, so ages stay true).
* setpoints: `send` writes the batch into a shared-memory slot (sequence-counted the same way) and
  rings a doorbell, one byte on a non-blocking pipe; the child's sender thread wakes, takes the
  newest batch and hands it to cflib. A child that falls behind skips to the newest batch (stale
  setpoints are worth nothing) and a full doorbell pipe just means a wake-up is pending, so a
  stuck child can never block the tick.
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
the setpoint handed to cflib, so it includes the hop between the processes. time.monotonic() is the
same clock in both (CLOCK_MONOTONIC). `motors` and `link` faults go to the simulated Crazyflie from
this process (`ctx.shared["mock"]`), as with the in-process driver.

Unverified: the sequence counters rely on the stores of one process being seen in order by the
other, which x86-64 guarantees; on a weakly ordered CPU (ARM) a torn row is possible in principle.
"""

from __future__ import annotations

import inspect
import logging
import logging.handlers
import math
import multiprocessing as mp
import multiprocessing.connection
import os
import signal
import threading
import time
from collections.abc import Iterable, Mapping
from multiprocessing import shared_memory
from types import SimpleNamespace

import numpy as np

from groundstation.core.errors import LinkError
from groundstation.core.types import FailMode, SetpointBatch, SetpointKind, SwarmSnapshot
from gs_drivers.cflib.link import CflibSwarmLink, inject_mock_fault, resolve_uris, snapshot_from_mailboxes
from gs_drivers.spawn import main_not_reimported

log = logging.getLogger(__name__)

START_TIMEOUT_S = 60.0  # spawn + import cflib
CALL_TIMEOUT_S = 10.0  # health, preflight_info, ... (connect and bench_probe get their own)
CLOSE_TIMEOUT_S = 15.0
ROW_RETRIES = 50  # reads of a row caught mid-write before taking its previous value
_KIND_CODE = {k: i for i, k in enumerate(SetpointKind)}
_KINDS = tuple(SetpointKind)


class _Layout:
    """The shared block: state and status rows with their counters, and one setpoint slot."""

    def __init__(self, buf, n: int):
        f8, i8 = np.dtype(float), np.dtype(np.int64)
        off = 0

        def take(dtype, shape):
            nonlocal off
            a = np.ndarray(shape, dtype, buf, off)
            off += -(-a.nbytes // 8) * 8  # the next array 8-byte aligned
            return a

        self.state_seq = take(i8, (n,))
        self.status_seq = take(i8, (n,))
        self.state = take(f8, (n, 7))  # x, y, z, vx, vy, vz, stamp_s (the `_Uav.state` mailbox)
        self.status = take(f8, (n, 7))  # vbat, pm.state, supervisor.info, var x/y/z, stamp_s
        self.sp_seq = take(i8, (1,))  # odd while the parent writes the slot
        self.sp_batch = take(i8, (1,))  # batch number, from 1
        self.sp_kind = take(i8, (1,))
        self.sp_mask = take(np.dtype(bool), (n,))  # which UAVs this batch names
        self.sp = take(f8, (n, 11))  # pos 3, vel 3, acc 3, yaw_deg, state stamp_s
        self.estop = take(np.dtype(bool), (n,))  # set from any thread or signal handler, no lock
        self.nbytes = off

    @classmethod
    def size(cls, n: int) -> int:
        return cls(bytearray(8 * (32 * n + 16)), n).nbytes


def _write_row(seq: np.ndarray, rows: np.ndarray, i: int, row) -> None:
    seq[i] += 1
    rows[i] = row
    seq[i] += 1


def _read_rows(seq: np.ndarray, rows: np.ndarray, last: np.ndarray) -> np.ndarray:
    """A consistent copy of every row; a row still being written after ROW_RETRIES reads keeps `last`."""
    s1 = seq.copy()
    out = rows.copy()
    s2 = seq.copy()
    bad = np.flatnonzero((s1 != s2) | (s1 & 1).astype(bool))
    for i in bad:
        for _ in range(ROW_RETRIES):
            a = int(seq[i])
            r = rows[i].copy()
            if a & 1 == 0 and int(seq[i]) == a:
                out[i] = r
                break
        else:
            out[i] = last[i]
    return out


# --- the child ---------------------------------------------------------------------------------


class _Mirror:
    """CflibSwarmLink's mirror: mailbox rows into the shared block (one writer per row: its link's thread)."""

    def __init__(self, lay: _Layout):
        self._lay = lay

    def state(self, i: int, row) -> None:
        _write_row(self._lay.state_seq, self._lay.state, i, row)

    def status(self, i: int, row) -> None:
        _write_row(self._lay.status_seq, self._lay.status, i, row)


def _child_main(spec: dict, shm_name: str, calls, commands, doorbell, log_queue) -> None:
    """The link process: a CflibSwarmLink, its sender thread, and the call loop."""
    from groundstation.core.clock import RealClock
    from groundstation.core.interfaces import RunContext
    from groundstation.core.realtime import settle_heap

    # Ctrl-C reaches the whole process group: the ground station lands the swarm on it, and this
    # process must keep the links up meanwhile (the parent closes it, or its pipe's end does).
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    root = logging.getLogger()
    root.handlers[:] = [logging.handlers.QueueHandler(log_queue)]
    root.setLevel(spec["log_level"])
    shm = shared_memory.SharedMemory(name=shm_name)
    names = tuple(spec["names"])
    lay = _Layout(shm.buf, len(names))
    config = SimpleNamespace(
        uavs={n: SimpleNamespace(initial_pos_m=tuple(p), initial_yaw_deg=y) for n, (p, y) in spec["poses"].items()},
        mission=SimpleNamespace(land_duration_s=spec["land_duration_s"]),
    )
    link = CflibSwarmLink(dict(zip(names, spec["uris"])), RunContext(config, RealClock()), mirror=_Mirror(lay))
    stop = threading.Event()
    sent_batch = [0]
    estopped = np.zeros(len(names), bool)

    def peek_batch():
        """The newest setpoint batch not yet handed to cflib: (number, batch, stamps), or None."""
        for _ in range(1000):
            a = int(lay.sp_seq[0])
            if a & 1 == 0:
                batch_no, kind, mask, sp = int(lay.sp_batch[0]), int(lay.sp_kind[0]), lay.sp_mask.copy(), lay.sp.copy()
                if int(lay.sp_seq[0]) == a:
                    break
            time.sleep(0)
        else:
            return None  # the tick is mid-write for this long: it rings again when done
        if batch_no <= sent_batch[0]:
            return None
        idx = np.flatnonzero(mask)
        rows = sp[idx]
        stamps = np.full(len(names), math.nan)
        stamps[idx] = rows[:, 10]
        batch = SetpointBatch(
            tuple(names[i] for i in idx), _KINDS[kind], rows[:, 0:3], rows[:, 3:6], rows[:, 6:9], rows[:, 9].copy()
        )
        return batch_no, batch, stamps

    def hand_over(got):
        batch_no, batch, stamps = got
        sent_batch[0] = batch_no
        link.note_state_stamps(stamps)
        try:
            link.send(batch)
        except LinkError as exc:
            log.error("link process: setpoints: %s", exc)

    def run_command(op, args):
        try:
            if op == "fault_land":
                link.inject_fault(args[0], FailMode.LAND)
            else:
                getattr(link, op)(*args)
        except Exception as exc:  # noqa: BLE001 - logged, the others still fly
            log.error("link process: %s%r: %s: %s", op, args, type(exc).__name__, exc)

    def serve_once():
        """Commands and setpoints in the order the tick issued them. A command is tagged with the
        last batch written before it: that batch goes first (if it is still the newest; a newer one
        was written after the command, so it waits). A batch is handed over only when no command is
        pending, checked after reading it: the tick sends a command before it writes the next batch,
        so a batch newer than a command is never handed over before it."""
        while not stop.is_set():
            new_stop = lay.estop & ~estopped
            if new_stop.any():  # before anything else
                estopped[:] |= new_stop
                link.emergency_stop([names[i] for i in np.flatnonzero(new_stop)])
            while commands.poll():
                try:
                    op, after_batch, args = commands.recv()
                except (EOFError, OSError):
                    stop.set()
                    return
                got = peek_batch()
                if got is not None and got[0] <= after_batch:
                    hand_over(got)
                run_command(op, args)
            got = peek_batch()
            if got is None:
                return
            if commands.poll():
                continue  # a command came before this batch
            hand_over(got)
            return

    def sender():
        ring = doorbell.fileno()
        while not stop.is_set():
            ready = mp.connection.wait([doorbell, commands], timeout=0.5)
            if doorbell in ready:
                try:
                    if not os.read(ring, 4096):
                        break  # the ground station's end closed
                except BlockingIOError:
                    pass
                except OSError:
                    break
            serve_once()

    sender_thread = threading.Thread(target=sender, name="gs-linkproc-sender", daemon=True)
    sender_thread.start()
    calls.send(("ok", os.getpid()))
    orphaned = False
    try:
        while True:
            try:
                method, args, kwargs = calls.recv()
            except (EOFError, OSError):  # the ground station is gone: land what flies, then close
                orphaned = True
                break
            if method == "close":
                break
            try:
                if method == "cpu_s":
                    value = time.process_time()
                else:
                    value = getattr(link, method)(*args, **kwargs)
                if method == "connect":
                    settle_heap()  # cflib's per-link objects: never walked again by a gen-2 collection
                calls.send(("ok", value))
            except Exception as exc:  # noqa: BLE001 - re-raised in the parent
                calls.send(("error", exc if _picklable(exc) else LinkError(f"{type(exc).__name__}: {exc}")))
    finally:
        stop.set()
        sender_thread.join(2.0)
        if orphaned:
            _land_airborne(link, spec["land_duration_s"], spec["landed_z_m"])
        link.close()
        try:
            calls.send(("ok", None))
        except OSError:
            pass
        try:
            shm.close()
        except BufferError:
            pass  # the mirror's views are still alive; the mapping goes with the process


def _land_airborne(link, land_s: float, landed_z_m: float) -> None:
    """The ground station died: land every UAV that flies (closing a link sends a zero-thrust
    setpoint, which would drop it), wait out the landing, then let the caller close the links. A
    UAV on the ground gets no command: a high-level land there could spin its motors."""
    try:
        snap = link.read(time.monotonic())
        fresh = snap.age_s < 1.0
        airborne = [
            n
            for n, fly, z, ok in zip(snap.names, snap.is_flying, snap.pos_m[:, 2], fresh)
            if ok and (fly or z > landed_z_m)
        ]
        if not airborne:
            return
        log.error("link process: the ground station is gone; landing %s", ", ".join(airborne))
        link.land(airborne, land_s)
        deadline = time.monotonic() + land_s + 2.0
        while time.monotonic() < deadline:
            time.sleep(0.1)
            snap = link.read(time.monotonic())
            up = [z > landed_z_m for n, z in zip(snap.names, snap.pos_m[:, 2]) if n in airborne]
            if not any(up):
                break
        link.stop(airborne)  # motors off on the floor, as the mission does after a landing
    except Exception as exc:  # noqa: BLE001 - closing the links must still happen
        log.error("link process: landing after the ground station died: %s: %s", type(exc).__name__, exc)


def _picklable(exc: BaseException) -> bool:
    import pickle

    try:
        pickle.dumps(exc)
        return True
    except Exception:  # noqa: BLE001
        return False


# --- the ground station's side -------------------------------------------------------------------


class LinkProcess:
    """`SwarmLink` whose cflib links live in a child process (module docstring)."""

    def __init__(self, uris: Mapping[str, str], ctx):
        cfg = ctx.config
        self.names = tuple(uris)
        for name, uri in uris.items():
            if name not in cfg.uavs:
                raise LinkError(f"uavs.{name}: {uri!r} has no entry in the config (initial position needed)")
        self._uris = dict(uris)
        self._ctx = ctx
        n = len(self.names)
        self._spec = {
            "names": self.names,
            "uris": [uris[k] for k in self.names],
            "poses": {k: (tuple(cfg.uavs[k].initial_pos_m), cfg.uavs[k].initial_yaw_deg) for k in self.names},
            "land_duration_s": cfg.mission.land_duration_s,
            "landed_z_m": cfg.detection.landed_z_m,
            "log_level": logging.getLogger().getEffectiveLevel(),
        }
        self._size = _Layout.size(n)
        self._shm: shared_memory.SharedMemory | None = None
        self._lay: _Layout | None = None
        self._proc = None
        self._calls = self._commands = self._doorbell = None
        self._log_listener = None
        self._call_lock = threading.Lock()
        self._cmd_lock = threading.Lock()
        self._batch_no = 0
        self._last_state = np.full((n, 7), math.nan)
        self._last_state[:, 6] = -math.inf
        self._last_status = self._last_state.copy()
        self._last_status[:, 1:3] = (-1, 0)
        self._index = {k: i for i, k in enumerate(self.names)}
        self._stamps = self._last_state[:, 6].copy()
        self._dead_logged = False
        self._closed = False

    # --- the child's life ------------------------------------------------------------------------

    def _start(self) -> None:
        mpc = mp.get_context("spawn")
        self._shm = shared_memory.SharedMemory(create=True, size=self._size)
        lay = self._lay = _Layout(self._shm.buf, len(self.names))
        lay.state[:] = self._last_state
        lay.status[:] = self._last_status
        lay.state_seq[:] = lay.status_seq[:] = lay.sp_seq[:] = lay.sp_batch[:] = 0
        self._calls, calls_child = mpc.Pipe()
        commands_child, self._commands = mpc.Pipe(duplex=False)
        doorbell_child, self._doorbell = mpc.Pipe(duplex=False)
        os.set_blocking(self._doorbell.fileno(), False)
        log_queue = mpc.Queue()
        self._log_listener = logging.handlers.QueueListener(log_queue, _Relay(), respect_handler_level=False)
        self._log_listener.start()
        self._proc = mpc.Process(
            target=_child_main,
            name="gs-linkproc",
            daemon=True,
            args=(self._spec, self._shm.name, calls_child, commands_child, doorbell_child, log_queue),
        )
        with main_not_reimported():
            self._proc.start()
        for end in (calls_child, commands_child, doorbell_child):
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
        lay = self._lay
        if lay is None:
            st, ss = self._last_state, self._last_status
        else:
            st = self._last_state = _read_rows(lay.state_seq, lay.state, self._last_state)
            ss = self._last_status = _read_rows(lay.status_seq, lay.status, self._last_status)
            if not self._dead_logged and self._proc.exitcode is not None and not self._closed:
                self._dead_logged = True
                log.error(
                    "link process died (exit code %s): every estimate goes stale from now on", self._proc.exitcode
                )
        snap = snapshot_from_mailboxes(t_s, self.names, st, ss)
        self._stamps = snap.stamp_s
        return snap

    def send(self, batch: SetpointBatch) -> None:
        lay = self._lay
        if lay is None or self._closed:
            return
        idx = [self._index[n] for n in batch.names]
        with self._cmd_lock:
            self._batch_no += 1
            lay.sp_seq[0] += 1
            lay.sp_mask[:] = False
            lay.sp_mask[idx] = True
            sp = lay.sp
            sp[idx, 0:3] = batch.pos_m
            sp[idx, 3:6] = batch.vel_m_s
            sp[idx, 6:9] = batch.acc_m_s2
            sp[idx, 9] = batch.yaw_deg
            sp[idx, 10] = self._stamps[idx]
            lay.sp_kind[0] = _KIND_CODE[batch.kind]
            lay.sp_batch[0] = self._batch_no
            lay.sp_seq[0] += 1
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
        lay = self._lay
        if lay is None or self._closed:
            return
        lay.estop[[self._index[n] for n in names]] = True
        self._ring()

    def inject_fault(self, name: str, mode: FailMode) -> None:
        if mode is FailMode.LAND:
            self._command("fault_land", name)
        else:
            inject_mock_fault(self._ctx, name, self._uris[name], mode)

    def preflight_info(self, names: Iterable[str]) -> dict[str, dict]:
        return self._call("preflight_info", list(names))

    def bench_probe(self, names: Iterable[str], duration_s: float, **kw) -> dict[str, dict]:
        """CflibSwarmLink.bench_probe in the child; waited for as long as the probe can take."""
        bound = inspect.signature(CflibSwarmLink.bench_probe).bind(self, names, duration_s, **kw)
        bound.apply_defaults()
        a = bound.arguments
        wait_s = duration_s + a["answer_timeout_s"] + a["start_timeout_s"] + CALL_TIMEOUT_S
        return self._call("bench_probe", list(names), duration_s, timeout_s=wait_s, **kw)

    def health(self) -> dict[str, dict[str, float]]:
        if self._proc is None or self._closed or not self._proc.is_alive():
            now = self._ctx.clock.now()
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
            if self._proc is not None:
                self._proc.join(5.0)
                if self._proc.is_alive():
                    self._proc.kill()
                    self._proc.join(2.0)
            for conn in (self._calls, self._commands, self._doorbell):
                if conn is not None:
                    conn.close()
            if self._log_listener is not None:
                self._log_listener.stop()
            if self._shm is not None:
                self._lay = None
                self._shm.close()
                self._shm.unlink()
                self._shm = None


class _Relay(logging.Handler):
    """Log records from the child, handed to this process's logger of the same name."""

    def emit(self, record: logging.LogRecord) -> None:
        logger = logging.getLogger(record.name)
        if logger.isEnabledFor(record.levelno):
            logger.handle(record)


def open_link_process(uris: dict[str, str], ctx) -> LinkProcess:
    """`radio.link_process: true`: the cflib driver in a child process (same URIs, same resolution)."""
    return LinkProcess(resolve_uris(uris, ctx), ctx)
