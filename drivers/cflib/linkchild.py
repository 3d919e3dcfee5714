"""The link process's child: a CflibSwarmLink, its sender thread and its call loop.

`child_main` is the child's target (drivers/cflib/linkproc.py starts it): the sender thread hands
the tick's setpoint batches and commands to cflib in the order the tick issued them (`Sender`);
the main thread answers calls (connect, health, bench_probe, ...) until `close`, or until the
ground station's end of the pipe closes: then it lands what flies before closing the links.
"""

from __future__ import annotations

import logging
import logging.handlers
import math
import multiprocessing.connection
import os
import signal
import threading
import time

import numpy as np

from groundstation.core.errors import LinkError
from groundstation.core.types import FailMode, SetpointBatch, SetpointKind
from gs_drivers.cflib.arrivals import ArrivalBell
from gs_drivers.cflib.link import CflibSwarmLink
from gs_drivers.cflib.settings import LinkSettings
from gs_drivers.cflib.shm import BlockHandle, RowWriter, SharedBlock

log = logging.getLogger(__name__)

KINDS = tuple(SetpointKind)
KIND_CODE = {k: i for i, k in enumerate(KINDS)}


class Mirror:
    """CflibSwarmLink's mirror: each new mailbox row into the shared block."""

    def __init__(self, state: RowWriter, status: RowWriter, bell: ArrivalBell | None = None):
        self._state, self._status = state, status
        self._bell = bell

    def state(self, i: int, row) -> None:
        self._state.write(i, row)
        if self._bell is not None:
            self._bell.ring()  # after the row: the tick's wake-up never comes before its estimate

    def status(self, i: int, row) -> None:
        self._status.write(i, row)

    def off(self) -> None:
        """Stop writing (the ground station is gone: nobody reads, and it may have died holding a lock)."""
        self._state.enabled = self._status.enabled = False


def child_main(
    settings: LinkSettings, uris: dict, handle: BlockHandle, pipes: tuple, log_queue, log_level: int, inherited_fds
) -> None:
    """The link process (module docstring). `pipes`: the child's ends (calls, commands, doorbell, arrivals);
    `inherited_fds`: the ground station's ends, open here only under `fork`, closed first so that
    the child sees the pipes close when the ground station dies."""
    from groundstation.core.clock import RealClock

    for fd in inherited_fds:
        try:
            os.close(fd)
        except OSError:
            pass
    _own_signals_and_logging(log_queue, log_level)
    calls, commands, doorbell, arrivals = pipes
    block = SharedBlock.attach(handle)
    mirror = Mirror(*block.row_writers(), ArrivalBell(arrivals))
    link = CflibSwarmLink(uris, settings, RealClock(), mirror=mirror)
    sender = Sender(link, block, commands, doorbell)
    sender.start()
    calls.send(("ok", os.getpid()))
    orphaned = False
    try:
        orphaned = _serve_calls(link, calls)
    finally:
        sender.stop()
        if orphaned:
            mirror.off()
            land_airborne(link, settings.land_duration_s, settings.landed_z_m)
        link.close()
        try:
            calls.send(("ok", None))
        except OSError:
            pass
        block.close()


def _own_signals_and_logging(log_queue, log_level: int) -> None:
    # Ctrl-C and a terminal's hang-up reach the whole process group: the ground station lands the
    # swarm on them, and this process must keep the links up meanwhile (the parent closes it, or
    # its pipe's end does).
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGHUP, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)  # under fork: not the ground station's handler
    root = logging.getLogger()
    root.handlers[:] = [logging.handlers.QueueHandler(log_queue)]
    root.setLevel(log_level)


def _serve_calls(link: CflibSwarmLink, calls) -> bool:
    """Answer calls until `close`; True if the ground station went away instead."""
    from groundstation.core.realtime import settle_heap

    while True:
        try:
            method, args, kwargs = calls.recv()
        except (EOFError, OSError):  # the ground station is gone: land what flies, then close
            return True
        if method == "close":
            return False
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


class Sender:
    """The child's sender thread: setpoints and commands to cflib in the order the tick issued them."""

    def __init__(self, link: CflibSwarmLink, block: SharedBlock, commands, doorbell):
        self._link = link
        self._block = block
        self._names = link.names
        self._commands = commands
        self._doorbell = doorbell
        self._stop = threading.Event()
        self._sent_batch = 0
        self._estopped = np.zeros(len(link.names), bool)
        self._thread = threading.Thread(target=self._run, name="gs-linkproc-sender", daemon=True)

    def start(self) -> None:
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(2.0)

    def _run(self) -> None:
        doorbell, ring = self._doorbell, self._doorbell.fileno()
        while not self._stop.is_set():
            ready = multiprocessing.connection.wait([doorbell, self._commands], timeout=0.5)
            if doorbell in ready:
                try:
                    if not os.read(ring, 4096):
                        break  # the ground station's end closed
                except BlockingIOError:
                    pass
                except OSError:
                    break
            self.serve_once()

    def peek_batch(self):
        """The newest setpoint batch not yet handed to cflib: (number, batch, stamps, sent_s), or None."""
        got = self._block.newest_setpoints(self._sent_batch)
        if got is None:
            return None
        batch_no, kind, mask, sp = got
        names = self._names
        idx = np.flatnonzero(mask)
        rows = sp[idx]
        stamps = np.full(len(names), math.nan)
        stamps[idx] = rows[:, 10]
        batch = SetpointBatch(
            tuple(names[i] for i in idx), KINDS[kind], rows[:, 0:3], rows[:, 3:6], rows[:, 6:9], rows[:, 9].copy()
        )
        sent_s = float(rows[0, 11]) if len(rows) else math.nan
        return batch_no, batch, stamps, sent_s

    def hand_over(self, got) -> None:
        batch_no, batch, stamps, sent_s = got
        self._sent_batch = batch_no
        self._link.note_state_stamps(stamps, sent_s)
        try:
            self._link.send(batch)
        except LinkError as exc:
            log.error("link process: setpoints: %s", exc)

    def run_command(self, op: str, args) -> None:
        try:
            if op == "fault_land":
                self._link.inject_fault(args[0], FailMode.LAND)
            else:
                getattr(self._link, op)(*args)
        except Exception as exc:  # noqa: BLE001 - logged, the others still fly
            log.error("link process: %s%r: %s: %s", op, args, type(exc).__name__, exc)

    def serve_once(self) -> None:
        """Commands and setpoints in the order the tick issued them. A command is tagged with the
        last batch written before it: that batch goes first (if it is still the newest; a newer one
        was written after the command, so it waits). A batch is handed over only when no command is
        pending, checked after reading it: the tick sends a command before it writes the next batch,
        so a batch newer than a command is never handed over before it."""
        commands = self._commands
        while not self._stop.is_set():
            self._emergency_stops()  # before anything else
            while commands.poll():
                try:
                    op, after_batch, args = commands.recv()
                except (EOFError, OSError):
                    self._stop.set()
                    return
                got = self.peek_batch()
                if got is not None and got[0] <= after_batch:
                    self.hand_over(got)
                self.run_command(op, args)
            got = self.peek_batch()
            if got is None:
                return
            if commands.poll():
                continue  # a command came before this batch
            self.hand_over(got)
            return

    def _emergency_stops(self) -> None:
        new_stop = self._block.lay.estop & ~self._estopped
        if new_stop.any():
            self._estopped[:] |= new_stop
            self._link.emergency_stop([self._names[i] for i in np.flatnonzero(new_stop)])


def land_airborne(link, land_s: float, landed_z_m: float) -> None:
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
