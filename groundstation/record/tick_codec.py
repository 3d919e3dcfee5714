"""`gs.TickArrays`, the log's per-tick message, to and from TickRecords: the encoder the writer
runs once per tick and the block decoder behind `read_log`, both generated from the tick's field
table (schema). Arrays travel as raw little-endian bytes (see logproto)."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from groundstation.core.errors import RecordingError
from groundstation.record.logproto import classes
from groundstation.record.schema import TICK_FIELDS, TickField, TickView, check_shapes, shape_checks, trace_columns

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
