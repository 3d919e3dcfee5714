"""The in-memory trace of a run: `Trace` (a `Recorder`) stacks every `TickRecord` into `TraceArrays`.

Metrics and figures read `TraceArrays` at the end of a run; a log read back by `gs replay`
becomes the same `TraceArrays`, so a replay computes the same metrics. Both are built by
`trace_arrays_from_columns`, and the class itself from the tick's field table (schema).
"""

from __future__ import annotations

import dataclasses
import functools
import threading
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from groundstation.core.records import MODE_CODES, MODES_BY_CODE, PHASES, Event, Recorder, TickRecord
from groundstation.record.schema import TICK_FIELDS, TickField, columns_from_records, trace_columns

__all__ = [
    "MODE_CODES",
    "MODES_BY_CODE",
    "PHASES",
    "Event",
    "Recorder",
    "TickRecord",
    "Trace",
    "TraceArrays",
    "trace_arrays_class",
    "trace_arrays_from_columns",
]

_SHAPE_DOC = {"": "(K,)", "n": "(K, N)", "n3": "(K, N, 3)", "3": "(K, 3)"}
_IDENTITY_MODES = np.arange(len(MODE_CODES), dtype=np.int64)  # MODE_CODES -> MODE_CODES


def _has_truth(self) -> bool:
    return bool(np.isfinite(self.true_pos_m).any())


def _best_pos_m(self) -> np.ndarray:
    """True positions where known, else the estimates (for safety metrics)."""
    return self.true_pos_m if self.has_truth else self.est_pos_m


_LAZY_LOCK = threading.Lock()


def _lazy_field(self, name: str):
    """A field built by `_with_lazy` without its value: computed now, once (then a plain attribute)."""
    lazy = self.__dict__.get("_lazy")
    if lazy is None:
        raise AttributeError(f"{type(self).__name__!r} object has no attribute {name!r}")
    with _LAZY_LOCK:
        if name in self.__dict__:
            return self.__dict__[name]
        make = lazy.get(name)
        if make is None:
            raise AttributeError(f"{type(self).__name__!r} object has no attribute {name!r}")
        value = make()
        object.__setattr__(self, name, value)
        del lazy[name]
    return value


def _with_lazy(cls, lazy: Mapping[str, Callable[[], object]], **values):
    """An instance whose fields in `lazy` are computed by their function when first read (and
    then kept); the others given in `values`. Equal to one built with every value at once:
    anything that reads every field (==, repr, dataclasses.replace, pickle) computes them."""
    obj = cls.__new__(cls)
    for k, v in values.items():
        object.__setattr__(obj, k, v)
    object.__setattr__(obj, "_lazy", dict(lazy))
    return obj


def _getstate(self) -> dict:
    for f in dataclasses.fields(self):
        getattr(self, f.name)
    return {k: v for k, v in self.__dict__.items() if k != "_lazy"}


def trace_arrays_class(fields: Sequence[TickField] = TICK_FIELDS) -> type:
    """The frozen dataclass `TraceArrays` for a field table: `names`, one (K, ...) array per trace
    field, `residual` (K, N, 3) = k1 e + k2 h, `events`. One class per table."""
    return _trace_arrays_class(tuple(fields))


@functools.cache
def _trace_arrays_class(fields: tuple[TickField, ...]) -> type:
    attrs = [("names", tuple[str, ...])]
    attrs += [(f.name, np.ndarray) for f in fields if f.trace]
    attrs += [("residual", np.ndarray), ("events", tuple[Event, ...], field(default=()))]
    doc = ["A whole run as arrays: K ticks × N UAVs. NaN where a value does not exist.", ""]
    doc += [f"{f.name} {_SHAPE_DOC[f.shape]} <- TickRecord.{f.source}" for f in fields if f.trace]
    doc += ["residual (K, N, 3) = k1 e + k2 h", "", "mode: int codes into MODES_BY_CODE; active, target_valid: bool."]
    namespace = {
        "has_truth": property(_has_truth),
        "best_pos_m": property(_best_pos_m),
        "__doc__": "\n".join(doc),
        "__getattr__": _lazy_field,
        "__getstate__": _getstate,
        "_with_lazy": classmethod(_with_lazy),
    }
    cls = dataclasses.make_dataclass("TraceArrays", attrs, frozen=True, namespace=namespace)
    cls.__module__ = __name__
    return cls


TraceArrays = trace_arrays_class()


def trace_arrays_from_columns(
    names: tuple[str, ...],
    cols: Mapping[str, np.ndarray],
    *,
    k1: float,
    k2: float,
    events: Sequence[Event] = (),
    mode_remap: np.ndarray = _IDENTITY_MODES,
    fields: Sequence[TickField] = TICK_FIELDS,
    lazy: bool = False,
):
    """TraceArrays from the columns of `trace_columns(fields)` (stacked records or a decoded
    log). `mode_remap`: logged mode code -> MODE_CODES code (the log's own table). `lazy`: the
    float64 fields (and `residual`) are looked up in `cols` only when first read (for a lazy
    mapping of columns, tick_codec.decode_blocks(lazy=True): a replay reads about a third)."""

    def column(f: TickField):
        c = cols[f.name]
        if f.kind == "mode":
            c = mode_remap[c]
        elif f.kind == "bool" and f.shape:
            c = c.astype(bool)
        return c

    make = {f.name: functools.partial(column, f) for f in fields if f.trace}
    make["residual"] = lambda: k1 * cols["e_m"] + k2 * cols["h"]
    cls = trace_arrays_class(fields)
    later = {f.name for f in fields if f.trace and f.kind == "f64"} | {"residual"} if lazy else set()
    values = {k: m() for k, m in make.items() if k not in later}
    if not later:
        return cls(names=names, **values, events=tuple(events))
    return cls._with_lazy({k: make[k] for k in later}, names=names, events=tuple(events), **values)


@dataclass
class Trace:
    """An in-memory `Recorder` that keeps every tick, for metrics and figures at the end."""

    names: tuple[str, ...]
    k1: float = 1.0
    k2: float = 1.0
    _rows: list = field(default_factory=list)
    events: list = field(default_factory=list)
    fields: tuple[TickField, ...] = field(default=TICK_FIELDS, repr=False)
    _arrays: object = field(default=None, repr=False, compare=False)  # arrays() until the next put/event

    def put(self, r: TickRecord) -> None:
        self._rows.append(r)  # records are immutable: keep them, stack at the end (off the tick)
        self._arrays = None

    def event(self, e: Event) -> None:
        self.events.append(e)
        self._arrays = None

    def close(self) -> None:
        pass

    def arrays(self):
        """The run so far as a TraceArrays (of `trace_arrays_class(self.fields)`). Stacked once and
        kept until the next record or event: `gs sim` asks for it several times at the end of a run
        (a 100-UAV, 300 s run stacks 6000 records in seconds). Treat its arrays as read-only."""
        if self._arrays is None:
            names = tuple(self.names)
            cols = columns_from_records(self._rows, names, trace_columns(self.fields))
            self._arrays = trace_arrays_from_columns(
                self.names, cols, k1=self.k1, k2=self.k2, events=self.events, fields=self.fields
            )
        return self._arrays
