"""The link process's shared block (drivers/cflib/shm.py): rows and setpoints are only ever read
whole, on any CPU, because every read and write holds its block's lock; a busy lock never blocks
the tick (it keeps its previous read) nor the child (a row is carried over)."""

import multiprocessing as mp
import threading

import numpy as np
import pytest

from gs_drivers.cflib.shm import SP_LEN, Layout, RowWriter, SharedBlock, read_rows


def _lay(n):
    return Layout(bytearray(Layout.size(n)), n)


def test_rows_written_under_their_lock_read_back_whole():
    lay, lock = _lay(3), threading.Lock()
    last = np.zeros((3, 7))
    w = RowWriter(lock, lay.state)
    for i in range(3):
        assert w.write(i, tuple(float(10 * i + k) for k in range(7)))
    out = read_rows(lock, lay.state, last)
    assert np.array_equal(out, np.arange(7)[None, :] + 10 * np.arange(3)[:, None])
    assert not lock.locked()


def test_a_block_whose_lock_is_held_keeps_its_previous_rows_and_the_other_block_is_fresh():
    lay, state_lock, status_lock = _lay(2), threading.Lock(), threading.Lock()
    last = np.full((2, 7), -1.0)
    RowWriter(status_lock, lay.status).write(1, (5.0,) * 7)
    state_lock.acquire()  # a writer stopped half-way through a state row
    lay.state[0, :3] = 9.0
    out = read_rows(state_lock, lay.state, last, wait_s=0.001)
    assert out is last  # not the half-written 9, 9, 9, 0, ...
    assert np.array_equal(read_rows(status_lock, lay.status, last)[1], np.full(7, 5.0))


def test_a_row_that_finds_the_lock_busy_is_carried_over_to_the_next_write():
    lay, lock = _lay(2), threading.Lock()
    w = RowWriter(lock, lay.state, wait_s=0.001)
    lock.acquire()  # the reader holds the block (or died holding it): the writer must not wait on it
    assert not w.write(0, (1.0,) * 7)
    assert np.all(lay.state[0] == 0.0)
    lock.release()
    assert w.write(1, (2.0,) * 7)
    assert np.array_equal(lay.state[:, 0], [1.0, 2.0])  # row 0 went with row 1


def test_the_layout_fits_its_size_and_its_arrays_do_not_overlap():
    for n in (1, 7, 100, 1000):
        size = Layout.size(n)
        buf = np.zeros(size, np.uint8)
        lay = Layout(buf.data, n)
        arrays = [lay.state, lay.status, lay.estop]
        arrays += [a for s in lay.slots for a in (s.batch, s.kind, s.mask, s.sp)]
        base = buf.ctypes.data
        spans = sorted((a.ctypes.data - base, a.ctypes.data - base + a.nbytes) for a in arrays)
        assert spans[0][0] == 0 and spans[-1][1] <= size
        assert all(end <= nxt for (_, end), (nxt, _) in zip(spans, spans[1:]))
        assert all((a.ctypes.data - base) % 8 == 0 for a in arrays)


def test_the_child_gets_the_newest_batch_and_the_tick_writes_beside_a_slot_the_child_holds():
    block = SharedBlock.create(3, mp.get_context("spawn"))
    try:
        assert block.newest_setpoints(0) is None
        for k in (1, 2):
            assert block.write_setpoints(k, 0, [0, 2], np.full((2, SP_LEN), float(k)))
        got = block.newest_setpoints(0)
        assert got[0] == 2 and list(got[2]) == [True, False, True] and np.all(got[3][[0, 2]] == 2.0)
        assert block.newest_setpoints(2) is None  # nothing newer than what was handed over
        held = [j for j, s in enumerate(block.lay.slots) if s.batch[0] == 2][0]
        block.handle.slot_locks[held].acquire()  # the child, mid-copy of batch 2
        try:
            assert block.write_setpoints(3, 1, [1], np.full((1, SP_LEN), 3.0))  # never waits
        finally:
            block.handle.slot_locks[held].release()
        got = block.newest_setpoints(2)
        assert got[0] == 3 and got[1] == 1 and list(got[2]) == [False, True, False]
    finally:
        block.close()


def _hammer_rows(handle, started, stop, n_writes):
    """A child process writing rows whose 7 values are all k, k = 1, 2, ... as fast as it can."""
    block = SharedBlock.attach(handle)
    state, _ = block.row_writers()
    started.set()
    k = 0
    while not stop.is_set() and k < n_writes:
        k += 1
        for i in range(handle.n):
            state.write(i, (float(k),) * 7)
    block.close()


def _hammer_setpoints(handle, stop, n_reads, out):
    """A child process reading setpoint batches; counts the torn ones (values not all the batch's number)."""
    block = SharedBlock.attach(handle)
    torn = seen = 0
    last = 0
    for _ in range(n_reads):
        got = block.newest_setpoints(0)
        if got is None:
            continue
        batch_no, _, mask, sp = got
        seen += 1
        torn += int(not np.all(sp[mask] == float(batch_no)) or batch_no < last)
        last = batch_no
    out.put((seen, torn))
    block.close()


@pytest.mark.parametrize("method", ["spawn", "fork"])
def test_a_reader_never_sees_a_torn_row_while_another_process_hammers_the_block(method):
    ctx = mp.get_context(method)
    n = 64  # 3.5 kB of rows: a copy far longer than one store
    block = SharedBlock.create(n, ctx)
    block.lay.state[:] = 0.0  # before the writer starts: no lock needed yet
    started, stop = ctx.Event(), ctx.Event()
    writer = ctx.Process(target=_hammer_rows, args=(block.handle, started, stop, 5000), daemon=True)
    writer.start()
    try:
        last = np.zeros((n, 7))
        seen, k_last = set(), 0.0
        assert started.wait(30.0)
        for _ in range(3000):
            rows = block.read_state(last)
            assert np.all(rows == rows[:, :1]), rows  # every row whole: its 7 values equal
            k = rows[:, 0].min()
            assert k >= k_last  # and never older than a previous read
            k_last = k
            seen.update(np.unique(rows[:, 0]).tolist())
            last = rows
            if not writer.is_alive():
                break
        assert len(seen) > 10  # the writer really wrote while we read
    finally:
        stop.set()
        writer.join(10)
        block.close()


def test_the_child_never_sees_a_torn_setpoint_batch_while_the_tick_hammers_the_slots():
    ctx = mp.get_context("spawn")
    n = 64
    block = SharedBlock.create(n, ctx)
    stop, out = ctx.Event(), ctx.Queue()
    reader = ctx.Process(target=_hammer_setpoints, args=(block.handle, stop, 3000, out), daemon=True)
    reader.start()
    try:
        k = 0
        while reader.is_alive() and k < 200000:
            k += 1
            assert block.write_setpoints(k, 0, list(range(n)), np.full((n, SP_LEN), float(k)))
        seen, torn = out.get(timeout=30)
        assert torn == 0 and seen > 100
    finally:
        stop.set()
        reader.join(10)
        block.close()
