"""Protobuf wire encoding of many messages at once, with numpy: a `Layout` is one row of bytes (a
protobuf message, or a few MCAP Message records each holding one) as a fixed sequence of
segments, and `Layout.encode` writes R rows in a few dozen whole-array operations, however many
fields the row has.

Segments: constant bytes, tagged doubles and varints, strings from a table, the length prefix of a
sub-message, an MCAP Message record's head, and holes (bytes encoded elsewhere, e.g. a repeated
field's elements, that the caller splices in; their lengths count in the prefixes around them).
Each segment is a fixed-width slot of an (R, W) byte table with a used length per row, computed as
arrays: 0 leaves it out (a scalar equal to its default, an absent sub-message or record), a
varint uses 1..10 bytes, a sub-message's length is the sum of its segments' lengths (innermost
first). The rows' used bytes, in slot order, are the messages.

The output is what protobuf's own serializer writes for the same values (proto3: a scalar equal
to its default is left out, a double only where its bits are zero, so -0.0 is written; fields in
number order; a set sub-message is written even when empty); tests compare it byte for byte with
the real message classes, for odd values too. Pure numpy (no compiled kernel: `gs sim` loads no
numba at start).
"""

from __future__ import annotations

import contextlib
import functools
import struct
from dataclasses import dataclass

import numpy as np

from groundstation.record.mcapfile import MESSAGE_HEAD, MESSAGE_HEAD_SIZE, OP_MESSAGE

_VARINT, _I64, _LEN = 0, 1, 2
_LIMITS = np.array([1 << (7 * i) for i in range(1, 10)], dtype=np.uint64)
_SHIFTS = np.arange(0, 70, 7, dtype=np.uint64)
_CONT = np.arange(1, 11, dtype=np.int32)
_EXACT = np.uint64(1 << 53)
_NS_PER_S = np.uint64(1_000_000_000)
_CONST, _DOUBLE, _UINT, _STRING, _PREFIX, _HEAD, _HOLE = range(7)
_MAX_SLOT = 255  # bytes: a constant's slots are at most this long (the keep mask's lengths: uint8)


def tag(number: int, wire_type: int) -> bytes:
    return varint_bytes(number << 3 | wire_type)


def varint_bytes(v: int) -> bytes:
    out = bytearray()
    while True:
        b = v & 0x7F
        v >>= 7
        if v:
            out.append(b | 0x80)
        else:
            out.append(b)
            return bytes(out)


# -- one field's bytes, for the parts that are the same in every message


def field_double(number: int, v: float) -> bytes:
    b = struct.pack("<d", v)
    return tag(number, _I64) + b if b != bytes(8) else b""


def field_uint(number: int, v: int) -> bytes:
    return tag(number, _VARINT) + varint_bytes(v) if v else b""


def field_bytes(number: int, body: bytes) -> bytes:
    """A string, bytes or sub-message field (a sub-message is written even when empty)."""
    return tag(number, _LEN) + varint_bytes(len(body)) + body


def field_string(number: int, s: bytes) -> bytes:
    return field_bytes(number, s) if s else b""


def varint_lengths(v: np.ndarray) -> np.ndarray:
    """Bytes of each varint of `v` (uint64, any shape), 1..10: ceil(bit length / 7), the bit
    length from the float's exponent (exact below 2**53; larger values looked up)."""
    v = np.asarray(v, np.uint64)
    out = np.frexp(v.astype(np.float64))[1]
    out += 6
    out //= 7
    np.maximum(out, 1, out=out)
    big = v >= _EXACT
    if big.any():
        out[big] = np.searchsorted(_LIMITS, v[big], side="right") + 1
    return out


def _varint_table(v: np.ndarray, vl: np.ndarray, w: int) -> np.ndarray:
    """(R, F, w) the varint bytes of (R, F) values `v` of lengths `vl` (bytes past them: don't care)."""
    vb = ((v[:, :, None] >> _SHIFTS[:w]) & np.uint64(0x7F)).astype(np.uint8)
    vb |= (_CONT[:w] < vl[:, :, None]).view(np.uint8) << 7  # continuation bit: all but the last byte
    return vb


@functools.lru_cache(maxsize=256)
def _string_table(number: int, table: tuple[bytes, ...]) -> tuple[np.ndarray, np.ndarray]:
    """Each string's encoded field (tag, length, bytes; empty: left out), padded: (table, lengths)."""
    enc = [field_string(number, s) for s in table]
    w = max((len(e) for e in enc), default=0)
    tab = np.zeros((len(enc), max(w, 1)), np.uint8)
    for i, e in enumerate(enc):
        tab[i, : len(e)] = np.frombuffer(e, np.uint8)
    tab.flags.writeable = False
    return tab, np.array([len(e) for e in enc], np.int64)


@dataclass
class _Seg:
    kind: int
    width: int = 0  # bytes in the table (a slot)
    tag: bytes = b""  # the slot's first bytes (in the template)
    src: object = None  # value key (see Layout); STRING: (number, key)
    present: tuple = ()  # presence keys of the enclosing groups (all must be true)
    end: int = 0  # PREFIX/HEAD: one past the last segment of their content
    depth: int = 0


@dataclass
class Encoded:
    """R rows encoded: `data` their bytes back to back (holes not filled), `starts` (R+1,) each
    row's offset in it, `at` (R, S+1) the bytes of each row before each segment and in all,
    holes filled."""

    data: np.ndarray
    starts: np.ndarray
    at: np.ndarray

    def before(self, segs) -> np.ndarray:
        """(R, len(segs)) bytes of each row before segments `segs`, holes filled."""
        return self.at[:, segs]

    @property
    def filled(self) -> np.ndarray:
        """(R,) each row's length with its holes filled."""
        return self.at[:, -1]


@dataclass
class _Compiled:
    n_seg: int
    width: int  # of the table
    widths: np.ndarray  # (S,) each segment's slot
    template: np.ndarray
    off_in_seg: np.ndarray  # (W,) each table column's place in its slot
    base_lens: np.ndarray
    hole_seg: np.ndarray
    dbl_runs: list  # adjacent double slots of one source: (first table column, first segment, count, name, part)
    uint_runs: list
    n_uint: int
    uint_groups: list  # per varint width w: (w, value columns, segments, tag lengths, table positions)
    small: tuple  # sub-messages shorter than 128 bytes: (segments, content start, end, length byte positions)
    wide_levels: list  # the others, per depth, deepest first: [(seg, start, end, tag length, combo, w, positions)]
    strings: list  # (seg, first column, width)
    holes: list  # (seg, key)
    combos: list  # presence key tuples; index 0 is () (always)
    seg_combo: np.ndarray
    heads: np.ndarray  # HEAD segments in order
    head_start: np.ndarray
    head_end: np.ndarray
    head_at: list  # their first table columns


class Layout:
    """One row's segments, in order; build with the field methods and the `message` / `record`
    contexts, then `encode` many rows. Value keys: a name (an (R,) array in `values`), (name, j)
    (column j of an (R, c) array), (name, "s") / (name, "ns") (the seconds / nanoseconds of
    epoch ns); a STRING's value is (table of bytes, (R,) index)."""

    def __init__(self):
        self._segs: list[_Seg] = []
        self._present: list[str] = []  # presence keys of the open groups
        self._cache: dict = {}

    # -- fields
    def const(self, b: bytes) -> Layout:
        for a in range(0, len(b), _MAX_SLOT):
            piece = b[a : a + _MAX_SLOT]
            self._add(_Seg(_CONST, len(piece), piece))
        return self

    def double(self, number: int, key) -> Layout:
        """A double field; left out where its bits are zero (+0.0), as protobuf does."""
        return self._add(_Seg(_DOUBLE, 9, tag(number, _I64), key))

    def uint(self, number: int, key, width: int = 10) -> Layout:
        """A varint field (uint32/uint64/enum/bool, values >= 0) of at most `width` bytes; left out where 0."""
        t = tag(number, _VARINT)
        return self._add(_Seg(_UINT, len(t) + width, t, key))

    def string(self, number: int, key) -> Layout:
        """A string field: table[index] (an empty string is left out)."""
        return self._add(_Seg(_STRING, 0, b"", (number, key)))

    def vec(self, number: int, key, present: str | None = None) -> Layout:
        """A sub-message of three doubles (Vector3, Point3, Vec3) from an (R, 3) array."""
        with self.message(number, present):
            for j in range(3):
                self.double(j + 1, (key, j))
        return self

    def timestamp(self, number: int, key) -> Layout:
        """A google.protobuf.Timestamp from epoch nanoseconds (uint64), always present."""
        with self.message(number):
            self.uint(1, (key, "s"), width=5).uint(2, (key, "ns"), width=5)  # seconds < 2**35, nanos < 2**30
        return self

    def hole(self, key) -> Layout:
        """Bytes the caller splices in (`values[key]`: their length in each row)."""
        return self._add(_Seg(_HOLE, 0, b"", key))

    @contextlib.contextmanager
    def message(self, number: int, present: str | None = None):
        """A sub-message field: the fields added inside (written even when empty, unless the
        bool array `values[present]` is False)."""
        with self._group(_Seg(_PREFIX, 0, tag(number, _LEN)), present):
            yield self

    @contextlib.contextmanager
    def record(self, present: str | None = None):
        """An MCAP Message record holding the fields added inside (its head: `encode`'s heads)."""
        if self._open_groups():
            raise ValueError("MCAP records do not nest")
        with self._group(_Seg(_HEAD, MESSAGE_HEAD_SIZE), present):
            yield self

    def _open_groups(self) -> int:
        return sum(1 for s in self._segs if s.kind in (_PREFIX, _HEAD) and not s.end)

    @contextlib.contextmanager
    def _group(self, seg: _Seg, present):
        seg.depth = self._open_groups()
        self._add(seg)
        if present is not None:
            self._present.append(present)
            seg.present = tuple(self._present)
        try:
            yield
        finally:
            if present is not None:
                self._present.pop()
            seg.end = len(self._segs)

    def _add(self, seg: _Seg) -> Layout:
        if not seg.present:
            seg.present = tuple(self._present)
        if seg.kind not in (_PREFIX, _HEAD):
            seg.depth = self._open_groups()
        self._segs.append(seg)
        self._cache.clear()
        return self

    @property
    def records(self) -> list[int]:
        """Indices of the record heads, in order (for `Encoded.before`)."""
        return [i for i, s in enumerate(self._segs) if s.kind == _HEAD]

    @property
    def holes(self) -> list[int]:
        return [i for i, s in enumerate(self._segs) if s.kind == _HOLE]

    # -- compiling (once per set of string widths)
    def _compile(self, string_widths: tuple[int, ...]) -> _Compiled:
        segs = self._segs
        n = len(segs)
        kinds = np.array([s.kind for s in segs])
        sw = iter(string_widths)
        width = [next(sw) if s.kind == _STRING else s.width for s in segs]
        # a prefix's varint: as wide as its content can be long (5 bytes if it holds a hole)
        for i in reversed(range(n)):
            s = segs[i]
            if s.kind == _PREFIX:
                holes = any(x.kind == _HOLE for x in segs[i + 1 : s.end])
                bound = 1 << 35 if holes else sum(width[i + 1 : s.end])
                width[i] = len(s.tag) + int(varint_lengths(np.array([bound], np.uint64))[0])
        # the keep mask compares each column's place in its slot with the slot's used length
        mask_dtype = np.uint8 if max(width, default=0) <= _MAX_SLOT else np.uint32  # a long string
        starts = np.zeros(n + 1, np.int64)
        np.cumsum(width, out=starts[1:])
        template = np.zeros(int(starts[-1]), np.uint8)
        for s, a in zip(segs, starts[:-1].tolist()):
            if s.kind == _HEAD:
                template[a] = OP_MESSAGE
            elif s.tag:
                template[a : a + len(s.tag)] = np.frombuffer(s.tag, np.uint8)
        seg_of_col = np.repeat(np.arange(n), width)
        off_in_seg = (np.arange(len(template)) - starts[seg_of_col]).astype(mask_dtype)

        def runs(kind):
            """The segments of `kind` and their values as runs of matrix columns: (columns, name,
            part), part a slice of an (R, c) array's columns, None (an (R,) array) or "s"/"ns"."""
            idx = np.flatnonzero(kinds == kind)
            out: list = []
            for col, i in enumerate(idx.tolist()):
                name, part = segs[i].src if isinstance(segs[i].src, tuple) else (segs[i].src, None)
                if isinstance(part, int):
                    last = out[-1] if out else None
                    if last and last[1] == name and isinstance(last[2], slice) and last[2].stop == part:
                        out[-1] = (slice(last[0].start, col + 1), name, slice(last[2].start, part + 1))
                        continue
                    part = slice(part, part + 1)
                out.append((slice(col, col + 1), name, part))
            return idx, out

        dbl_seg, runs_d = runs(_DOUBLE)
        dbl_runs: list = []
        for cols, name, part in runs_d:  # split where the slots are not adjacent
            sg = dbl_seg[cols].tolist()
            j0 = 0
            for j in range(1, len(sg) + 1):
                if j == len(sg) or sg[j] != sg[j - 1] + 1:
                    sub = part if part is None else slice(part.start + j0, part.start + j)
                    dbl_runs.append((int(starts[sg[j0]]), sg[j0], j - j0, name, sub))
                    j0 = j
        uint_seg, uint_runs = runs(_UINT)
        combos: list = [()]
        seg_combo = np.zeros(n, np.intp)
        for i, s in enumerate(segs):
            if s.present:
                if s.present not in combos:
                    combos.append(s.present)
                seg_combo[i] = combos.index(s.present)
        tl = {i: len(segs[i].tag) for i in range(n)}
        uint_groups = []
        uint_w = np.array([width[i] - tl[i] for i in uint_seg.tolist()], np.int64)
        for w in sorted(set(uint_w.tolist())):
            cols = np.flatnonzero(uint_w == w)
            sg = uint_seg[cols]
            t = np.array([tl[i] for i in sg.tolist()], np.int32)
            pos = ((starts[sg] + t)[:, None] + np.arange(w)).ravel().astype(np.intp)
            uint_groups.append((w, cols, sg, t, pos))
        prefix_seg = np.flatnonzero(kinds == _PREFIX).tolist()
        small = [i for i in prefix_seg if width[i] == tl[i] + 1]
        wide = [i for i in prefix_seg if width[i] > tl[i] + 1]
        wide_levels = []
        for d in sorted({segs[i].depth for i in wide}, reverse=True):
            level = []
            for i in (i for i in wide if segs[i].depth == d):
                w = width[i] - tl[i]
                pos = (starts[i] + tl[i] + np.arange(w)).astype(np.intp)
                level.append((i, i + 1, segs[i].end, tl[i], int(seg_combo[i]), w, pos))
            wide_levels.append(level)
        small_at = (
            np.array(small, np.intp),
            np.array(small, np.intp) + 1,
            np.array([segs[i].end for i in small], np.intp),
            np.array([starts[i] + tl[i] for i in small], np.intp),
        )
        heads = np.flatnonzero(kinds == _HEAD)
        return _Compiled(
            n_seg=n,
            width=len(template),
            widths=np.array(width, np.intp),
            template=template,
            off_in_seg=off_in_seg,
            base_lens=np.array(
                [
                    s.width if s.kind in (_CONST, _HEAD) else len(s.tag) + 1 if i in small else 0
                    for i, s in enumerate(segs)
                ],
                np.int32,
            ),
            hole_seg=np.flatnonzero(kinds == _HOLE),
            dbl_runs=dbl_runs,
            uint_runs=uint_runs,
            n_uint=len(uint_seg),
            uint_groups=uint_groups,
            small=small_at,
            wide_levels=wide_levels,
            strings=[(i, int(starts[i]), width[i]) for i in np.flatnonzero(kinds == _STRING).tolist()],
            holes=[(i, segs[i].src) for i in np.flatnonzero(kinds == _HOLE).tolist()],
            combos=combos,
            seg_combo=seg_combo,
            heads=heads,
            head_start=heads + 1,
            head_end=np.array([segs[i].end for i in heads.tolist()], np.intp),
            head_at=starts[heads].tolist(),
        )

    # -- encoding
    def encode(self, r: int, values: dict, heads=None) -> Encoded:
        """R rows. `values`: the arrays the keys name (see the class docstring), presence bools
        and hole lengths; `heads`: (channel, seq, log_ns, pub_ns), each broadcastable to (R, H)
        for the H records of a row (their lengths are computed)."""
        string_values = [values[key] for _, key in self._string_fields]
        tabs = [_string_table(number, tuple(t)) for (number, _), (t, _) in zip(self._string_fields, string_values)]
        sw = tuple(int(t.shape[1]) for t, _ in tabs)
        c = self._cache.get(sw)
        if c is None:
            c = self._cache[sw] = self._compile(sw)
        derived: dict = {}

        def value(name, part) -> np.ndarray:
            """An (R, m) block of a value matrix."""
            if isinstance(part, slice):
                return values[name][:, part]
            if part is None:
                return np.asarray(values[name])[:, None]
            got = derived.get((name, part))
            if got is None:
                ns = np.asarray(values[name], np.uint64)
                got = derived[(name, part)] = (ns // _NS_PER_S if part == "s" else ns % _NS_PER_S)[:, None]
            return got

        lens = np.empty((r, c.n_seg), np.int32)
        lens[:] = c.base_lens
        table = np.empty((r, c.width), np.uint8)
        table[:] = c.template
        # doubles: 9 bytes (tag, value) or none
        for a, s0, m, name, part in c.dbl_runs:
            v = values[name] if part is None else values[name][:, part]
            v = np.ascontiguousarray(v, "<f8").reshape(r, m)
            lens[:, s0 : s0 + m] = (v.view(np.uint64) != 0) * 9
            table[:, a : a + 9 * m].reshape(r, m, 9)[:, :, 1:] = v.view(np.uint8).reshape(r, m, 8)
        # varints (the values now, the sub-messages' lengths below)
        if c.n_uint:
            vmat = np.empty((r, c.n_uint), np.uint64)
            for cols, name, part in c.uint_runs:
                vmat[:, cols] = value(name, part)
            for w, cols, sg, tl, pos in c.uint_groups:
                u = vmat[:, cols]
                if w == 1:  # < 128: the byte is the value
                    if (u >= 128).any():
                        raise ValueError("a varint value is wider than its field's slot")
                    lens[:, sg] = (u != 0) * (tl + 1)
                    table[:, pos] = u
                    continue
                vl = varint_lengths(u)
                if (vl > w).any():
                    raise ValueError("a varint value is wider than its field's slot")
                lens[:, sg] = np.where(u != 0, vl + tl, 0)
                table[:, pos] = _varint_table(u, vl, w).reshape(r, len(cols) * w)
        for (seg, a, w), (tab, tl), (_, idx) in zip(c.strings, tabs, string_values):
            idx = np.asarray(idx, np.intp)
            lens[:, seg] = tl[idx]
            table[:, a : a + w] = tab[idx]
        for seg, key in c.holes:
            lens[:, seg] = values[key]
        pm = None
        if len(c.combos) > 1:  # absent groups: every segment in them unused
            pm = np.empty((r, len(c.combos)), bool)
            pm[:, 0] = True
            for j, keys in enumerate(c.combos[1:], 1):
                pm[:, j] = values[keys[0]] if len(keys) == 1 else np.logical_and.reduce([values[k] for k in keys])
            lens *= pm[:, c.seg_combo]
        cs = np.zeros((r, c.n_seg + 1), np.int32)
        for level in c.wide_levels:  # sub-messages of 128 bytes or more (holding a hole), innermost first
            np.cumsum(lens, axis=1, out=cs[:, 1:])
            for seg, a, b, tl, combo, w, pos in level:
                v = (cs[:, b] - cs[:, a]).astype(np.uint64)
                vl = varint_lengths(v)
                lens[:, seg] = (vl + tl) if pm is None else (vl + tl) * pm[:, combo]
                table[:, pos] = _varint_table(v[:, None], vl[:, None], w).reshape(r, w)
        np.cumsum(lens, axis=1, out=cs[:, 1:])
        seg, a, b, pos = c.small
        if len(seg):  # the others: one length byte each
            table[:, pos] = cs[:, b] - cs[:, a]
        if len(c.heads):
            channel, seq, log_ns, pub_ns = heads
            h = np.empty((r, len(c.heads)), MESSAGE_HEAD)
            h["op"] = OP_MESSAGE
            h["length"] = cs[:, c.head_end] - cs[:, c.head_start] + (MESSAGE_HEAD_SIZE - 9)
            h["channel"], h["seq"], h["log_ns"], h["pub_ns"] = channel, seq, log_ns, pub_ns
            hb = h.view(np.uint8).reshape(r, len(c.heads), MESSAGE_HEAD_SIZE)
            for j, a in enumerate(c.head_at):
                table[:, a : a + MESSAGE_HEAD_SIZE] = hb[:, j]
        # the used bytes of each slot, in order (a hole has no columns in the table)
        used = np.repeat(lens.astype(c.off_in_seg.dtype), c.widths, axis=1)
        keep = np.less(c.off_in_seg, used, out=used.view(bool) if used.dtype == np.uint8 else None)
        data = table[keep]
        starts = np.zeros(r + 1, np.int64)
        row = cs[:, -1] - lens[:, c.hole_seg].sum(axis=1) if len(c.hole_seg) else cs[:, -1]
        np.cumsum(row, out=starts[1:])
        return Encoded(data, starts, cs)

    @property
    def _string_fields(self) -> list:
        return [s.src for s in self._segs if s.kind == _STRING]
