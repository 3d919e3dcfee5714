"""The link process's shared memory: state and status rows (child → ground station), setpoint slots
(ground station → child) and emergency-stop flags, correct on any CPU.

Why locks: a reader in one process may see another process's plain stores in any order on a weakly
ordered CPU (ARM: Apple Silicon, Raspberry Pi), so a sequence counter written with numpy stores
(a seqlock) only works under x86-64's store order. Here every block of data is written and read
only while holding that block's multiprocessing Lock (a POSIX semaphore, or a Windows one);
taking and releasing it are full memory barriers on every CPU, so whatever a reader copies under
the lock is exactly what one writer left there. Nothing depends on the order of plain stores.

The tick never blocks on the child:
* rows: one lock per block (`state`, `status`); the child's cflib threads write a row under it,
  the tick copies the block under it, waiting at most READ_WAIT_S (the child holds it for one row's
  copy, microseconds; macOS has no timed semaphore wait and Python polls in millisecond steps
  there, so a busy lock costs the tick about a millisecond more). If the lock stays busy (a child
  preempted or killed mid-write) the tick keeps the rows of its previous read: estimates one sample
  older, with their own older stamps, so ages stay true. A child's write that finds the lock busy
  beyond WRITE_WAIT_S is kept and written with that block's next row (latest value wins), so the
  child is never stuck behind a dead reader.
* setpoints: two slots, each with its own lock and batch number. The tick writes into the slot
  not holding the newest batch (so the newest stays readable while it writes) and takes it with
  acquire(block=False); the child holds at most one slot at a time, but may move from one to the
  other between the tick's two tries, so if both were busy the tick waits for the older slot for at
  most SLOT_WAIT_S (the child holds one only for a copy). The child takes the newest batch it can
  lock; the tick rings the doorbell after every write, so a batch the child could not lock is read
  at the next ring.
* emergency stop: one flag byte per UAV, written without a lock (the signal handler may interrupt
  the tick while it holds any lock). A flag carries no other data, so no store order matters: the
  child reads it after the doorbell, whose pipe write and read go through the kernel, and polls it
  at least every half second anyway.
"""

from __future__ import annotations

import logging
import threading
from dataclasses import dataclass
from multiprocessing import shared_memory

import numpy as np

from gs_drivers.cflib.mailboxes import ROW_LEN, empty_rows

log = logging.getLogger(__name__)

READ_WAIT_S = 0.0005  # the tick's longest wait for a block lock before keeping its previous rows
WRITE_WAIT_S = 0.002  # the child's longest wait for a block lock before carrying its row over
SLOT_WAIT_S = 0.005  # the child's longest wait for a setpoint slot the tick is writing
SP_LEN = 12  # pos 3, vel 3, acc 3, yaw_deg, state stamp_s, sent_s (the tick's send, for latency_stats)
N_SLOTS = 2


class Layout:
    """The arrays of the shared block over `buf`: rows, setpoint slots, emergency-stop flags."""

    def __init__(self, buf, n: int):
        f8, i8 = np.dtype(float), np.dtype(np.int64)
        off = 0

        def take(dtype, shape):
            nonlocal off
            a = np.ndarray(shape, dtype, buf, off)
            off += -(-a.nbytes // 8) * 8  # the next array 8-byte aligned
            return a

        self.state = take(f8, (n, ROW_LEN))  # x, y, z, vx, vy, vz, stamp_s (the `Uav.state` mailbox)
        self.status = take(f8, (n, ROW_LEN))  # vbat, pm.state, supervisor.info, var x/y/z, stamp_s
        self.slots = tuple(
            Slot(take(i8, (1,)), take(i8, (1,)), take(np.dtype(bool), (n,)), take(f8, (n, SP_LEN)))
            for _ in range(N_SLOTS)
        )
        self.estop = take(np.dtype(bool), (n,))  # set from any thread or signal handler, no lock
        self.nbytes = off

    @classmethod
    def size(cls, n: int) -> int:
        return cls(bytearray(8 * ((2 * ROW_LEN + N_SLOTS * (SP_LEN + 1) + 1) * n + 8)), n).nbytes


@dataclass
class Slot:
    """One setpoint slot: batch number (from 1; 0: empty), kind code, which UAVs, their values."""

    batch: np.ndarray
    kind: np.ndarray
    mask: np.ndarray
    sp: np.ndarray


def read_rows(lock, rows: np.ndarray, last: np.ndarray, wait_s: float = READ_WAIT_S) -> np.ndarray:
    """A copy of every row taken under `lock`; `last` if the lock stays busy for `wait_s`."""
    if not lock.acquire(True, wait_s):
        return last
    try:
        return rows.copy()
    finally:
        lock.release()


class RowWriter:
    """The child's writer of one block: any cflib thread may call `write`; a row that finds the block's
    lock busy is carried over and written with the next one (module docstring)."""

    def __init__(self, lock, rows: np.ndarray, wait_s: float = WRITE_WAIT_S):
        self._lock = lock
        self._rows = rows
        self._wait_s = wait_s
        self._pending: dict[int, tuple] = {}
        self._mutex = threading.Lock()  # this process's writers, one at a time (always taken first)
        self.enabled = True

    def write(self, i: int, row) -> bool:
        """Whether the row (and every carried-over one) reached shared memory."""
        if not self.enabled:
            return False
        with self._mutex:
            self._pending[i] = row
            if not self._lock.acquire(True, self._wait_s):
                return False
            try:
                for j, r in self._pending.items():
                    self._rows[j] = r
            finally:
                self._lock.release()
            self._pending.clear()
            return True


@dataclass(frozen=True)
class BlockHandle:
    """What the child needs to attach to the block (picklable; the locks go as Process arguments)."""

    name: str
    n: int
    state_lock: object
    status_lock: object
    slot_locks: tuple


class SharedBlock:
    """The shared block and its locks: `create` in the ground station, `attach` in the child."""

    def __init__(self, shm: shared_memory.SharedMemory, handle: BlockHandle, owner: bool):
        self._shm = shm
        self.handle = handle
        self.lay = Layout(shm.buf, handle.n)
        self._owner = owner
        self._newest = 0  # the slot holding the newest batch (the ground station is the only writer)

    @classmethod
    def create(cls, n: int, mpc) -> SharedBlock:
        shm = shared_memory.SharedMemory(create=True, size=Layout.size(n))
        locks = tuple(mpc.Lock() for _ in range(N_SLOTS))
        block = cls(shm, BlockHandle(shm.name, n, mpc.Lock(), mpc.Lock(), locks), owner=True)
        lay = block.lay
        lay.state[:], lay.status[:] = empty_rows(n)
        for s in lay.slots:
            s.batch[:] = 0
        lay.estop[:] = False
        return block

    @classmethod
    def attach(cls, handle: BlockHandle) -> SharedBlock:
        return cls(shared_memory.SharedMemory(name=handle.name), handle, owner=False)

    # --- rows --------------------------------------------------------------------------------------

    def read_state(self, last: np.ndarray) -> np.ndarray:
        return read_rows(self.handle.state_lock, self.lay.state, last)

    def read_status(self, last: np.ndarray) -> np.ndarray:
        return read_rows(self.handle.status_lock, self.lay.status, last)

    def row_writers(self) -> tuple[RowWriter, RowWriter]:
        """(state, status) writers for the child's cflib threads."""
        return RowWriter(self.handle.state_lock, self.lay.state), RowWriter(self.handle.status_lock, self.lay.status)

    # --- setpoints -----------------------------------------------------------------------------------

    def write_setpoints(self, batch_no: int, kind: int, idx: list[int], values: np.ndarray) -> bool:
        """The tick's batch into a free slot; `values`: (len(idx), SP_LEN). Waits at most SLOT_WAIT_S,
        and only when the child's reading moved from one slot to the other between the tick's tries.
        False if a slot stayed busy that long (a child preempted or killed while copying)."""
        order = [(self._newest + k) % N_SLOTS for k in range(1, N_SLOTS + 1)]  # the newest one last
        # First every slot without waiting. The child holds one slot at a time, but between two of
        # these tries it may let go of one and take the other, so both can be found busy: then the
        # slot not holding the newest batch is waited for, as long as the child may hold it for a copy.
        tries = [(j, False) for j in order] + [(order[0], True)]
        for j, wait in tries:
            lock = self.handle.slot_locks[j]
            if lock.acquire(True, SLOT_WAIT_S) if wait else lock.acquire(False):
                try:
                    s = self.lay.slots[j]
                    s.mask[:] = False
                    s.mask[idx] = True
                    s.sp[idx] = values
                    s.kind[0] = kind
                    s.batch[0] = batch_no
                finally:
                    lock.release()
                self._newest = j
                return True
        return False

    def newest_setpoints(self, after: int, wait_s: float = SLOT_WAIT_S):
        """The child's copy of the newest batch numbered above `after`: (number, kind, mask, sp), or
        None. A slot the tick holds past `wait_s` is skipped (it rings again when done)."""
        best = None
        for j, s in enumerate(self.lay.slots):
            lock = self.handle.slot_locks[j]
            if not lock.acquire(True, wait_s):
                continue
            try:
                batch_no = int(s.batch[0])
                if batch_no > after and (best is None or batch_no > best[0]):
                    best = (batch_no, int(s.kind[0]), s.mask.copy(), s.sp.copy())
            finally:
                lock.release()
        return best

    # --- emergency stop and life ------------------------------------------------------------------

    def set_estop(self, idx: list[int]) -> None:
        """No lock: safe from a signal handler (module docstring)."""
        self.lay.estop[idx] = True

    def close(self) -> None:
        """Detach (and, in the ground station, remove the block). The child's numpy views may still be
        alive in cflib's callbacks: then the mapping goes with the process."""
        self.lay = None
        try:
            self._shm.close()
        except BufferError:
            pass
        if self._owner:
            self._shm.unlink()
