"""Protobuf wire encoding of many messages at once, with numpy: `Rows` builds K messages of one
type field by field, each field a column, and returns their bytes as one buffer plus lengths.

The output is what protobuf's own serializer writes for the same values (proto3: a scalar equal
to its default is left out; fields in number order; a set sub-message is written even when
empty); tests compare it byte for byte with the real message classes. How: every field is a
fixed-width slot of a (K, W) byte table with a per-row used length (0 leaves a field out, a
varint uses 1..10 bytes); the rows' used bytes, in slot order, are the messages. Pure numpy.
"""

from __future__ import annotations

import functools

import numpy as np

_VARINT, _I64, _LEN = 0, 1, 2
_LIMITS = np.array([1 << (7 * i) for i in range(1, 10)], dtype=np.uint64)
_SHIFTS = np.arange(0, 70, 7, dtype=np.uint64)
_CONT = np.arange(1, 11)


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


def varints(values) -> tuple[np.ndarray, np.ndarray]:
    """(K, w) bytes and (K,) lengths of the varints of `values` (unsigned, < 2**64)."""
    v = np.asarray(values, dtype=np.uint64)
    if not len(v) or int(v.max()) < 128:  # one byte each (lengths, flags, small counts)
        return v.astype(np.uint8)[:, None], np.ones(len(v), np.int64)
    lens = np.searchsorted(_LIMITS, v, side="right") + 1
    w = int(lens.max())
    out = ((v[:, None] >> _SHIFTS[:w]) & np.uint64(0x7F)).astype(np.uint8)
    out |= (_CONT[:w][None, :] < lens[:, None]).view(np.uint8) << 7  # continuation bit: all but the last byte
    return out, lens


class Rows:
    """K messages under construction; add fields in field-number order, then `build()`."""

    def __init__(self, k: int):
        self.k = k
        self._parts: list[tuple[np.ndarray, np.ndarray | None]] = []  # (K, w) bytes, used length (None: all)

    # -- building blocks
    def raw(self, data: np.ndarray, lens: np.ndarray | None = None) -> Rows:
        """A (K, w) byte slot; `lens`: the bytes used in each row (None: all w)."""
        self._parts.append((data, lens))
        return self

    def const(self, b: bytes, present=None) -> Rows:
        """The same bytes in every row (`present`: per-row bool, False leaves it out)."""
        if b:
            data = np.broadcast_to(np.frombuffer(b, np.uint8), (self.k, len(b)))
            self._parts.append((data, None if present is None else np.where(present, len(b), 0)))
        return self

    def lengths(self) -> np.ndarray:
        total = np.zeros(self.k, np.int64)
        for data, lens in self._parts:
            total += data.shape[1] if lens is None else lens
        return total

    # -- fields
    def double(self, number: int, values) -> Rows:
        """A double field; left out where its bits are zero (+0.0), as protobuf does."""
        v = np.ascontiguousarray(values, dtype="<f8")
        data = np.empty((self.k, 9), np.uint8)
        data[:, 0] = number << 3 | _I64
        data[:, 1:] = v.view(np.uint8).reshape(self.k, 8)
        return self.raw(data, np.where(v.view(np.uint64) != 0, 9, 0))

    def uint(self, number: int, values) -> Rows:
        """A varint field (uint32/uint64/enum/bool); left out where 0."""
        v = np.asarray(values, dtype=np.uint64)
        t = tag(number, _VARINT)
        data, lens = varints(v)
        lens = np.where(v != 0, lens + len(t), 0)
        return self.raw(_prefixed(t, data), lens)

    def string_table(self, number: int, table: list[bytes], index) -> Rows:
        """A string field whose value is table[index[k]] (empty strings left out)."""
        tab, tlens = _string_table(number, tuple(table))
        index = np.asarray(index, np.intp)
        return self.raw(tab[index], tlens[index])

    def message(self, number: int, sub: Rows, present=None) -> Rows:
        """A sub-message field (written even when empty, unless `present` is False)."""
        n = sub.lengths()
        data, lens = varints(n)
        t = tag(number, _LEN)
        pre = _prefixed(t, data)
        pre_lens = lens + len(t)
        if present is None:
            self.raw(pre, pre_lens)
            self._parts += sub._parts
            return self
        present = np.asarray(present, bool)
        self.raw(pre, np.where(present, pre_lens, 0))
        self._parts += [(d, np.where(present, d.shape[1] if ln is None else ln, 0)) for d, ln in sub._parts]
        return self

    def timestamp(self, number: int, ns) -> Rows:
        """A google.protobuf.Timestamp from epoch nanoseconds (>= 0), always present."""
        ns = np.asarray(ns, dtype=np.uint64)
        sub = Rows(self.k).uint(1, ns // np.uint64(1_000_000_000)).uint(2, ns % np.uint64(1_000_000_000))
        return self.message(number, sub)

    def vec(self, number: int, xyz, names=(1, 2, 3), present=None) -> Rows:
        """A sub-message of doubles (Vector3/Point3/Vec3: x, y, z), always present unless `present`."""
        xyz = np.asarray(xyz, np.float64)
        sub = Rows(self.k)
        for j, num in enumerate(names):
            sub.double(num, xyz[:, j])
        return self.message(number, sub, present)

    def ragged(self, number: int | None, data: np.ndarray, offsets: np.ndarray) -> Rows:
        """Row k gets data[offsets[k]:offsets[k+1]] (e.g. its repeated sub-messages, already
        encoded with their tags); `number`: None for bytes that carry their own tags."""
        lens = np.diff(offsets).astype(np.int64)
        w = int(lens.max()) if self.k else 0
        pad = np.zeros((self.k, max(w, 1)), np.uint8)
        if len(data):  # rows back to back in data: a row-major mask of the used bytes takes them in order
            pad[np.arange(pad.shape[1])[None, :] < lens[:, None]] = data[offsets[0] : offsets[-1]]
        return self.raw(pad, lens)

    # -- output
    def build(self) -> tuple[np.ndarray, np.ndarray]:
        """(bytes of all K messages back to back, (K+1,) offsets)."""
        if not self._parts:
            return np.zeros(0, np.uint8), np.zeros(self.k + 1, np.int64)
        width = sum(d.shape[1] for d, _ in self._parts)
        table = np.empty((self.k, width), np.uint8)
        keep = np.empty((self.k, width), bool)
        cols = np.arange(max(d.shape[1] for d, _ in self._parts))
        a = 0
        for d, ln in self._parts:
            b = a + d.shape[1]
            table[:, a:b] = d
            if ln is None:
                keep[:, a:b] = True
            else:
                np.less(cols[: b - a], np.asarray(ln)[:, None], out=keep[:, a:b])
            a = b
        flat = table[keep]
        offsets = np.zeros(self.k + 1, np.int64)
        np.cumsum(self.lengths(), out=offsets[1:])
        return flat, offsets


@functools.lru_cache(maxsize=256)
def _string_table(number: int, table: tuple[bytes, ...]) -> tuple[np.ndarray, np.ndarray]:
    """Each string's encoded field (tag, length, bytes; empty: left out), padded: (table, lengths)."""
    enc = [tag(number, _LEN) + varint_bytes(len(s)) + s if s else b"" for s in table]
    w = max(len(e) for e in enc) if enc else 0
    tab = np.zeros((len(enc), max(w, 1)), np.uint8)
    for i, e in enumerate(enc):
        tab[i, : len(e)] = np.frombuffer(e, np.uint8)
    tab.flags.writeable = False
    return tab, np.array([len(e) for e in enc], np.int64)


def _prefixed(prefix: bytes, data: np.ndarray) -> np.ndarray:
    """(K, len(prefix) + w): `prefix` then each row of `data`."""
    out = np.empty((len(data), len(prefix) + data.shape[1]), np.uint8)
    out[:, : len(prefix)] = np.frombuffer(prefix, np.uint8)
    out[:, len(prefix) :] = data
    return out


def repeated(number: int, rows: Rows, parent, n_parents: int) -> tuple[np.ndarray, np.ndarray]:
    """Encode `rows` (sorted by `parent`) as the repeated sub-message field `number` of their
    parents: (bytes, (n_parents+1,) offsets) for `Rows.ragged`."""
    outer = Rows(rows.k).message(number, rows)
    data, off = outer.build()
    counts = np.bincount(np.asarray(parent, np.intp), minlength=n_parents)
    bounds = np.zeros(n_parents + 1, np.int64)
    np.cumsum(counts, out=bounds[1:])
    return data, off[bounds]


def gather(data: np.ndarray, offsets: np.ndarray, order) -> tuple[np.ndarray, np.ndarray]:
    """The rows of (data, offsets) taken in `order`, back to back: (bytes, offsets)."""
    order = np.asarray(order, np.intp)
    starts = offsets[:-1][order]
    ends = offsets[1:][order]
    out_off = np.zeros(len(order) + 1, np.int64)
    np.cumsum(ends - starts, out=out_off[1:])
    mv = memoryview(np.ascontiguousarray(data))  # one slice per row: far cheaper than a byte index
    out = b"".join([mv[a:b] for a, b in zip(starts.tolist(), ends.tolist())])
    return np.frombuffer(out, np.uint8), out_off
