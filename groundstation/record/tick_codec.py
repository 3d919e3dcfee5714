"""The log's tick messages, to and from TickRecords, generated from the tick's field table
(schema); arrays travel as raw little-endian bytes (see logproto).

* `gs.TickBlock` (gs-log/2, written today): the ticks of one flush interval column-wise, one
  message: `block_columns` stacks the records, `encode_block` packs the columns, and
  `decode_blocks` reads any number of blocks back into columns.
* `gs.TickArrays` (gs-log/1, one message per tick): `TickEncoder` (kept for tests and tools)
  and `decode_tick_columns`, so logs written before gs-log/2 still read."""

from __future__ import annotations

import functools
import math
import threading
from collections.abc import Mapping, Sequence
from itertools import chain
from operator import attrgetter

import numpy as np

from groundstation.core.errors import RecordingError
from groundstation.core.records import MODE_CODES
from groundstation.record.logproto import classes
from groundstation.record.schema import TICK_FIELDS, TickField, TickView, check_shapes, shape_checks, trace_columns
from groundstation.record.wire import tag, varint_bytes

DECODE_BLOCK_TICKS = 256  # ticks decoded per block into the preallocated arrays


def _f64_bytes(v) -> bytes:
    return np.ascontiguousarray(v, dtype="<f8").tobytes()


def _u8_bytes(v) -> bytes:
    return np.ascontiguousarray(v, dtype=np.uint8).tobytes()


_SCALAR = {"f64": float, "u64": int, "u32": int, "bool": bool, "str": lambda v: v}


def _to_proto(f: TickField):
    """How one tick's value becomes the protobuf field's value."""
    if f.shape:
        return _f64_bytes if f.kind == "f64" else _u8_bytes
    return _SCALAR[f.kind]


class TickEncoder:
    """TickRecord -> `gs.TickArrays` for one log's UAV names (in snapshot order)."""

    def __init__(self, names: Sequence[str], msg_cls=None, fields: Sequence[TickField] = TICK_FIELDS):
        self.names = tuple(names)
        self._index = {x: i for i, x in enumerate(self.names)}
        self._cls = msg_cls or classes().TickArrays
        self._fields = tuple(fields)
        self._steps = tuple((f.name, f.take, _to_proto(f)) for f in self._fields)
        self._checks = shape_checks(self._fields, len(self.names))

    def __call__(self, r):
        """The message for one record; RecordingError (before anything is built) if it is malformed."""
        view = TickView(r, self.names, self._index)
        values = [take(view) for _, take, _ in self._steps]
        check_shapes(values, self._checks, r.tick)
        return self._cls(**{name: conv(v) for (name, _, conv), v in zip(self._steps, values) if v is not None})


def tick_arrays_from_record(r, names: tuple[str, ...], msg_cls=None):
    """Encode one TickRecord as `gs.TickArrays` (the replay's source of truth)."""
    return TickEncoder(names, msg_cls)(r)


def _fill_bytes(f: TickField, n: int) -> bytes:
    """What an empty array field reads as (b"": none, the field is always written)."""
    fill = f.fill(n)
    if fill is None:
        return b""
    return _f64_bytes(fill) if f.kind == "f64" else _u8_bytes(fill)


def decode_tick_columns(
    payloads: list[bytes | None], n: int, fields: Sequence[TickField] | None = None, msg_cls=None
) -> dict[str, np.ndarray]:
    """Decode `gs.TickArrays` messages into columns (K, *shape), as `columns_from_records` stacks
    records; `fields` default: what a TraceArrays needs. Consumes `payloads`: each entry is
    released once decoded, and the columns are preallocated and filled block by block, so the
    peak is about the raw payloads plus the columns (not several copies of either)."""
    fields = trace_columns() if fields is None else tuple(fields)
    cls = msg_cls or classes().TickArrays
    k_all = len(payloads)
    out = {f.name: np.empty((k_all, *f.dims(n)), f.dtype) for f in fields if f.kind != "str"}
    blobs = [(f.name, _fill_bytes(f, n), f) for f in fields if f.shape]
    scalars = [(f.name, out[f.name]) for f in fields if not f.shape and f.kind != "str"]
    strs = {f.name: [] for f in fields if f.kind == "str"}
    for k0 in range(0, k_all, DECODE_BLOCK_TICKS):
        k1 = min(k0 + DECODE_BLOCK_TICKS, k_all)
        buf = {name: bytearray() for name, _, _ in blobs}
        for k in range(k0, k1):
            m = cls.FromString(payloads[k])
            payloads[k] = None
            if m.n_uav != n:
                raise RecordingError(f"tick {m.tick}: {m.n_uav} UAVs, the log's session says {n}")
            for name, fill, _ in blobs:
                buf[name] += getattr(m, name) or fill
            for name, col in scalars:
                col[k] = getattr(m, name)
            for name, lst in strs.items():
                lst.append(getattr(m, name))
        for name, _, f in blobs:
            wire = "<f8" if f.kind == "f64" else np.uint8
            out[name][k0:k1] = np.frombuffer(buf[name], wire).reshape((k1 - k0, *f.dims(n)))
    out.update({name: np.asarray(lst, dtype=str) for name, lst in strs.items()})
    return {f.name: out[f.name] for f in fields}


# -- gs-log/2: blocks of ticks, column-wise

_WIRE = {"f64": "<f8", "u64": "<u8", "u32": "<u4", "bool": np.uint8, "mode": np.uint8}


def block_wire(f: TickField):
    """numpy dtype of a field's column in a `gs.TickBlock` (None: a repeated string)."""
    return None if f.kind == "str" else _WIRE[f.kind]


def _path_values(f: TickField, records, heads: dict) -> list | None:
    """A record-path field's values, read directly (None: not a path field)."""
    path = getattr(f.take, "path", None)
    if path is None:
        return None
    head, _, tail = path.partition(".")
    if head not in heads:
        heads[head] = [getattr(r, head) for r in records]
    objs = heads[head]
    if not tail:
        return objs
    get = attrgetter(tail)
    return [None if o is None else get(o) for o in objs]


_SP_KEYS = {
    "sp_sent": "sent",
    "sp_pos_m": "pos_m",
    "sp_vel_m_s": "vel_m_s",
    "sp_acc_m_s2": "acc_m_s2",
    "sp_yaw_deg": "yaw_deg",
}
_SP_SHAPES = {"pos_m": (3,), "vel_m_s": (3,), "acc_m_s2": (3,), "yaw_deg": ()}


def _setpoint_columns(records, names: tuple[str, ...], index: dict) -> dict[str, np.ndarray]:
    """The sp_* columns of all records at once (NaN/False where no setpoint was sent to a UAV),
    scattered onto `names` by name, as `TickView.setpoints` does one record at a time."""
    k, n = len(records), len(names)
    sent = np.zeros((k, n), np.uint8)
    out = {key: np.full((k, n, *shape), np.nan) for key, shape in _SP_SHAPES.items()}
    groups: dict = {}  # setpoint names -> (rows, batches) of the records sending to them
    for row, r in enumerate(records):
        sp = r.setpoints
        if sp is not None and len(sp.names):
            g = groups.get(sp.names)
            if g is None:
                g = groups[sp.names] = ([], [])
            g[0].append(row)
            g[1].append(sp)
    for sp_names, (rows, batches) in groups.items():
        if sp_names == names:
            at = (np.array(rows, np.intp),)
        else:
            idx = np.fromiter((index[x] for x in sp_names), np.intp, len(sp_names))
            at = (np.array(rows, np.intp)[:, None], idx[None, :])
        m = len(sp_names)
        sent[at] = 1
        for key, shape in _SP_SHAPES.items():
            vals = [getattr(sp, key) for sp in batches]
            try:
                col = np.array(vals, np.float64)
            except (ValueError, TypeError):
                col = None
            if col is None or col.shape[1:] != (m, *shape):
                for row, v in zip(rows, vals):
                    if np.shape(v) != (m, *shape):
                        raise RecordingError(
                            f"tick {records[row].tick}: setpoints.{key} (by name) has shape {np.shape(v)},"
                            f" expected {(n, *shape)}"
                        )
            out[key][at] = col
    return {"sp_sent": sent, **{f"sp_{key}": col for key, col in out.items()}}


# enum members are singletons: their ids, sorted, and each one's code (MODE_CODES)
_MODE_IDS = np.array(sorted(id(m) for m in MODE_CODES), np.uint64)
_MODE_CODE_OF_ID = np.array(
    [MODE_CODES[next(m for m in MODE_CODES if id(m) == i)] for i in _MODE_IDS.tolist()], np.uint8
)


def _mode_column(records, n: int) -> np.ndarray:
    """(K, N) mode codes (MODE_CODES) of every record's modes."""
    modes = [r.modes for r in records]
    for r, m in zip(records, modes):
        if len(m) != n:
            raise RecordingError(f"tick {r.tick}: modes has shape ({len(m)},), expected ({n},)")
    ids = np.fromiter(map(id, chain.from_iterable(modes)), np.uint64, len(records) * n)
    at = np.minimum(np.searchsorted(_MODE_IDS, ids), len(_MODE_IDS) - 1)
    if not np.array_equal(_MODE_IDS[at], ids):  # not the enum members themselves: look each one up
        return np.array([MODE_CODES[m] for m in chain.from_iterable(modes)], np.uint8).reshape(len(records), n)
    return _MODE_CODE_OF_ID[at].reshape(len(records), n)


def _lyapunov_values(records) -> list:
    return [math.nan if r.terms is None else r.terms.lyapunov for r in records]


# fields whose `take` is not a record path, read for all records at once (the same values as
# their `take`, tests/unit/test_recording_blocks.py compares); anything else goes through TickView
_MANY = {
    "tick": lambda recs, n: [int(r.tick) for r in recs],
    "n_uav": lambda recs, n: [n] * len(recs),
    "active": lambda recs, n: [np.asarray(r.active, bool) for r in recs],
    "has_terms": lambda recs, n: [r.terms is not None for r in recs],
    "lyapunov": lambda recs, n: _lyapunov_values(recs),
    "sp_kind": lambda recs, n: ["" if r.setpoints is None else r.setpoints.kind.value for r in recs],
    "mode": lambda recs, n: _mode_column(recs, n),
}


def block_columns(records, names: tuple[str, ...], fields: Sequence[TickField] = TICK_FIELDS) -> dict[str, np.ndarray]:
    """Stack records into columns (K, *shape), as `columns_from_records` (NaN/0 where a value is
    not available, the logged dtypes), field by field; RecordingError names a malformed record."""
    n = len(names)
    index = {x: i for i, x in enumerate(names)}
    heads: dict = {}
    sp = None
    views = None
    out = {}
    for f in fields:
        vals = _path_values(f, records, heads)
        if vals is None and f.name in _SP_KEYS:
            sp = sp or _setpoint_columns(records, names, index)
            out[f.name] = sp[f.name]
            continue
        if vals is None and f.name in _MANY:
            vals = _MANY[f.name](records, n)
            if isinstance(vals, np.ndarray):
                out[f.name] = vals
                continue
        if vals is None:
            views = views or [TickView(r, names, index) for r in records]
            vals = [f.take(v) for v in views]
        if f.kind == "str":
            out[f.name] = vals
            continue
        dims = f.dims(n)
        if f.shape:
            fill = f.fill(n)
            if fill is not None and any(v is None for v in vals):
                vals = [fill if v is None else v for v in vals]
            try:
                col = np.array(vals, dtype=f.dtype)
            except (ValueError, TypeError):
                col = None
            if col is None or col.shape[1:] != dims or len(col) != len(records):
                for r, v in zip(records, vals):
                    if np.shape(v) != dims:
                        raise RecordingError(f"tick {r.tick}: {f.source} has shape {np.shape(v)}, expected {dims}")
            out[f.name] = col
        else:
            out[f.name] = np.array(vals, dtype=f.dtype)
    return out


# `gs.TickBlock.layout`: how a float64 column's bytes are laid out
LAYOUT_VALUES = 0  # the values row-major, (n_ticks, *shape), as gs-log/2 was first written
# byte planes: for each of the value's 8 bytes (least significant first) that byte of every
# element, time-contiguous, i.e. the (n_ticks, M, 8) byte array stored transposed as (8, M,
# n_ticks). Neighbouring values in time share their sign, exponent and high mantissa bytes, so
# zstd finds long runs: ~10-25 % smaller chunks, and level 2 compresses as well as level 3 did.
LAYOUT_BYTE_PLANES = 1


def _byte_planes(c: np.ndarray, k: int) -> bytes:
    b = np.ascontiguousarray(c, dtype="<f8").view(np.uint8).reshape(k, -1, 8)
    return b.transpose(2, 1, 0).tobytes()


def _block_values(cols: dict[str, np.ndarray], n_uav: int, fields: Sequence[TickField]) -> dict:
    k = len(cols["tick"])
    kw = {"n_ticks": k, "n_uav": n_uav, "layout": LAYOUT_BYTE_PLANES}
    for f in fields:
        if f.name == "n_uav":
            continue
        c = cols[f.name]
        if f.kind == "str":
            kw[f.name] = c
        elif f.kind == "f64":
            kw[f.name] = _byte_planes(c, k)
        else:
            kw[f.name] = np.ascontiguousarray(c, dtype=block_wire(f)).tobytes()
    return kw


def encode_block(cols: dict[str, np.ndarray], n_uav: int, msg_cls=None, fields: Sequence[TickField] = TICK_FIELDS):
    """The `gs.TickBlock` holding `block_columns`' output (float64 columns as byte planes)."""
    cls = msg_cls or classes().TickBlock
    return cls(**_block_values(cols, n_uav, fields))


def encode_block_bytes(
    cols: dict[str, np.ndarray], n_uav: int, msg_cls=None, fields: Sequence[TickField] = TICK_FIELDS
) -> list[bytes]:
    """`encode_block(...).SerializeToString()` as pieces to join, written here field by field in
    number order (the same bytes; tests compare), without copying the columns into a message
    and out again."""
    kw = _block_values(cols, n_uav, fields)
    out: list[bytes] = []
    for name, key, kind in _wire_fields(msg_cls or classes().TickBlock):
        v = kw.get(name)
        if kind == "varint":
            if v:
                out += [key, varint_bytes(int(v))]
        elif kind == "repeated":
            for x in v or ():
                b = x.encode()
                out += [key, varint_bytes(len(b)), b]
        elif v:
            out += [key, varint_bytes(len(v)), v]
    return out


@functools.lru_cache(maxsize=8)
def _wire_fields(cls) -> tuple[tuple[str, bytes, str], ...]:
    """(name, tag bytes, varint | bytes | repeated) of a message's fields, in number order."""
    out = []
    for f in sorted(cls.DESCRIPTOR.fields, key=lambda f: f.number):
        if f.type in (f.TYPE_BYTES, f.TYPE_STRING):
            kind = "repeated" if f.is_repeated else "bytes"
            out.append((f.name, tag(f.number, 2), kind))
        elif f.type in (f.TYPE_UINT32, f.TYPE_UINT64) and not f.is_repeated:
            out.append((f.name, tag(f.number, 0), "varint"))
        else:
            raise TypeError(f"{cls.DESCRIPTOR.full_name}.{f.name}: no hand-written encoding for its type")
    return tuple(out)


def decode_blocks(
    payloads: list[bytes | None], n: int, fields: Sequence[TickField] | None = None, msg_cls=None, *, lazy: bool = False
):
    """Decode `gs.TickBlock` messages into columns (K, *shape), as `decode_tick_columns` does
    for per-tick messages (consumes `payloads`). float64 columns are preallocated and each
    block's bytes copied (byte planes: transposed back) straight into them. `lazy`: a mapping
    that decodes each float64 column when it is first looked up (`gs replay` reads about a third
    of them), holding the parsed blocks until then; a float column of the wrong length raises
    RecordingError then."""
    fields = trace_columns() if fields is None else tuple(fields)
    fields = tuple(f for f in fields if f.name != "n_uav")
    cls = msg_cls or classes().TickBlock
    msgs = []
    k_all = 0
    for i, raw in enumerate(payloads):
        m = cls.FromString(raw)
        payloads[i] = None
        if m.n_uav != n:
            raise RecordingError(f"tick block {i}: {m.n_uav} UAVs, the log's session says {n}")
        if m.layout not in (LAYOUT_VALUES, LAYOUT_BYTE_PLANES):
            raise RecordingError(f"tick block {i}: unknown layout {m.layout}")
        msgs.append(m)
        k_all += m.n_ticks
    out = {}
    parts = {f.name: [getattr(m, f.name) for m in msgs] for f in fields if f.kind != "f64"}
    for f in fields:
        if f.kind == "f64":
            continue
        if f.kind == "str":
            out[f.name] = np.asarray([x for p in parts[f.name] for x in p], dtype=str)
            continue
        col = np.frombuffer(b"".join(parts[f.name]), block_wire(f))
        want = k_all * int(np.prod(f.dims(n), dtype=np.int64))
        if len(col) != want:
            raise RecordingError(f"tick blocks: field {f.name} holds {len(col)} values, expected {want}")
        out[f.name] = col.reshape((k_all, *f.dims(n))).astype(f.dtype, copy=False)
    if any(len(v) != k_all for v in out.values()):
        raise RecordingError("tick blocks: a string field does not hold one value per tick")
    floats = {f.name: f for f in fields if f.kind == "f64"}
    if lazy:
        return _BlockColumns(msgs, k_all, n, floats, out, tuple(f.name for f in fields))
    for f in floats.values():
        out[f.name] = _decode_float_column(msgs, f, k_all, n)
    return {f.name: out[f.name] for f in fields}


def _decode_float_column(msgs, f: TickField, k_all: int, n: int) -> np.ndarray:
    """One float64 column of every block, copied (byte planes: transposed back) into one array."""
    out = np.empty((k_all, *f.dims(n)), np.float64)
    w = int(np.prod(f.dims(n), dtype=np.int64))
    k0 = 0
    for m in msgs:
        k = m.n_ticks
        v = getattr(m, f.name)
        if len(v) != 8 * k * w:
            raise RecordingError(f"tick blocks: field {f.name} holds {len(v) // 8} values, expected {k * w}")
        dest = out[k0 : k0 + k].reshape(k, w)
        if (
            m.layout == LAYOUT_BYTE_PLANES and k
        ):  # one plane at a time: a contiguous read each, ~1.7x faster than one transpose
            src, dest_b = np.frombuffer(v, np.uint8).reshape(8, w, k), dest.view(np.uint8).reshape(k, w, 8)
            for p in range(8):
                dest_b[:, :, p] = src[p].T
        elif k:
            dest[:] = np.frombuffer(v, "<f8").reshape(k, w)
        k0 += k
    return out


class _BlockColumns(Mapping):
    """decode_blocks(lazy=True): the columns, float64 ones decoded when first looked up (then
    kept; the parsed blocks are released once every one is decoded)."""

    def __init__(self, msgs: list, k_all: int, n: int, floats: dict, done: dict, order: tuple[str, ...]):
        self._msgs, self._k_all, self._n = msgs, k_all, n
        self._floats, self._done, self._order = dict(floats), done, order
        self._lock = threading.Lock()

    def __getitem__(self, name: str) -> np.ndarray:
        with self._lock:
            if name not in self._done:
                f = self._floats.pop(name)  # KeyError: not a column
                self._done[name] = _decode_float_column(self._msgs, f, self._k_all, self._n)
                if not self._floats:
                    self._msgs = None
            return self._done[name]

    def __iter__(self):
        return iter(self._order)

    def __len__(self) -> int:
        return len(self._order)
