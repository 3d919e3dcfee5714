"""The link process's shared rows: a row caught mid-write is never read torn (drivers/cflib/linkproc.py)."""

import numpy as np

from gs_drivers.cflib.linkproc import _Layout, _read_rows, _write_row


def test_rows_written_under_their_counter_read_back_whole():
    lay = _Layout(bytearray(_Layout.size(3)), 3)
    last = np.zeros((3, 7))
    for i in range(3):
        _write_row(lay.state_seq, lay.state, i, tuple(float(10 * i + k) for k in range(7)))
    out = _read_rows(lay.state_seq, lay.state, last)
    assert np.array_equal(out, np.arange(7)[None, :] + 10 * np.arange(3)[:, None])
    assert list(lay.state_seq) == [2, 2, 2]


def test_a_row_still_being_written_keeps_its_previous_value_and_the_others_are_fresh():
    lay = _Layout(bytearray(_Layout.size(2)), 2)
    last = np.full((2, 7), -1.0)
    _write_row(lay.state_seq, lay.state, 1, (5.0,) * 7)
    lay.state_seq[0] += 1  # a writer stopped half-way through row 0
    lay.state[0, :3] = 9.0
    out = _read_rows(lay.state_seq, lay.state, last)
    assert np.array_equal(out[0], last[0])  # not the half-written 9, 9, 9, 0, ...
    assert np.array_equal(out[1], np.full(7, 5.0))


def test_the_layout_fits_its_size_and_its_arrays_do_not_overlap():
    for n in (1, 7, 100, 1000):
        size = _Layout.size(n)
        buf = np.zeros(size, np.uint8)
        lay = _Layout(buf.data, n)
        arrays = [
            lay.state_seq,
            lay.status_seq,
            lay.state,
            lay.status,
            lay.sp_seq,
            lay.sp_batch,
            lay.sp_kind,
            lay.sp_mask,
            lay.sp,
            lay.estop,
        ]
        base = buf.ctypes.data
        spans = sorted((a.ctypes.data - base, a.ctypes.data - base + a.nbytes) for a in arrays)
        assert spans[0][0] == 0 and spans[-1][1] <= size
        assert all(end <= nxt for (_, end), (nxt, _) in zip(spans, spans[1:]))
        assert all((a.ctypes.data - base) % 8 == 0 for a in arrays)
