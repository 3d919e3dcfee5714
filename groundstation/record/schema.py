"""The tick's fields, written once: `TICK_FIELDS` generates the protobuf message `gs.TickArrays`
(logproto), the writer's per-tick encoding and the reader's decoding (tick_codec), and
`TraceArrays` with the in-memory `Trace`'s columns (trace).

A field added here appears in all four. Protobuf numbers are fixed for ever: a new field takes
the next free number, a removed one leaves its number unused. Pure (numpy only).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass

import numpy as np

from groundstation.core.errors import RecordingError
from groundstation.core.records import MODE_CODES, TickRecord

# Per-tick shapes, N = number of UAVs: "" a scalar, "n" one value per UAV, "n3" per UAV xyz, "3" xyz.
SHAPE_TEXT = {"n": "(N,)", "n3": "(N, 3)", "3": "(3,)"}

# Kinds. Scalars are plain protobuf fields; arrays are `bytes`, little-endian, row-major:
# f64 float64 (empty: NaN), bool 0/1 uint8 (empty: False), mode uint8 codes into MODE_CODES (always written).
PROTO_SCALARS = {"f64": "double", "u64": "uint64", "u32": "uint32", "bool": "bool", "str": "string"}
ARRAY_KINDS = ("f64", "bool", "mode")


class TickView:
    """One TickRecord as the `take` functions see it: the record, the UAV names in snapshot
    order, and its setpoints scattered onto them (computed once per record)."""

    __slots__ = ("record", "names", "setpoints")

    def __init__(self, record: TickRecord, names: tuple[str, ...], index: dict[str, int]):
        self.record = record
        self.names = names
        # sent, pos_m, vel_m_s, acc_m_s2, yaw_deg as (N, ...) arrays; None: no setpoint this tick
        self.setpoints = _scatter_setpoints(record, index, len(names), names)


def _scatter_setpoints(
    r: TickRecord, index: dict[str, int], n: int, names: tuple[str, ...] = ()
) -> dict[str, np.ndarray] | None:
    sp = r.setpoints
    if sp is None or not len(sp.names):
        return None
    if len(sp.names) == n and (
        sp.names == names or all(index.get(x) == i for i, x in enumerate(sp.names))
    ):  # all, in order
        keys = ("pos_m", "vel_m_s", "acc_m_s2", "yaw_deg")
        return {"sent": np.ones(n, bool), **{k: np.asarray(getattr(sp, k), np.float64) for k in keys}}
    idx = np.fromiter((index[x] for x in sp.names), np.intp, len(sp.names))
    out = {"sent": np.zeros(n, bool), "yaw_deg": np.full(n, np.nan)}
    out["sent"][idx] = True
    for key in ("pos_m", "vel_m_s", "acc_m_s2"):
        out[key] = np.full((n, 3), np.nan)
        out[key][idx] = getattr(sp, key)
    out["yaw_deg"][idx] = sp.yaw_deg
    return out


Take = Callable[[TickView], object]


def _path(path: str) -> Take:
    """`a` or `a.b` of the record; None where `a` is None."""
    head, _, tail = path.partition(".")

    def take(v: TickView):
        obj = getattr(v.record, head)
        return obj if not tail or obj is None else getattr(obj, tail)

    take.path = path  # block_columns reads such fields straight from the records
    return take


def _setpoint(key: str) -> Take:
    def take(v: TickView):
        return None if v.setpoints is None else v.setpoints[key]

    take.source = f"setpoints.{key} (by name)"
    return take


_last_modes: tuple = (None, None)  # (modes tuple, its codes), replaced in one assignment (thread-safe)


def _mode_codes(v: TickView) -> np.ndarray:
    """MODE_CODES of the record's modes (uint8, read-only). The mission hands the same tuple until a
    mode changes, so the last tuple's codes are kept: without it, a dict look-up per UAV per record
    (2.4 M of them for 100 UAVs x 6000 ticks, stacked and written)."""
    global _last_modes
    modes = v.record.modes
    last, codes = _last_modes
    if modes is not last:
        codes = np.array([MODE_CODES[m] for m in modes], np.uint8)
        codes.setflags(write=False)
        _last_modes = (modes, codes)
    return codes


def _lyapunov(v: TickView) -> float:
    return math.nan if v.record.terms is None else v.record.terms.lyapunov


_DIMS = {"": lambda n: (), "n": lambda n: (n,), "n3": lambda n: (n, 3), "3": lambda n: (3,)}
_DTYPES = {"f64": np.float64, "u64": np.uint64, "u32": np.uint32, "mode": np.uint8}


@dataclass(frozen=True)
class TickField:
    """One field of the tick: protobuf `gs.TickArrays.<name>` and, if `trace`, `TraceArrays.<name>`."""

    name: str
    number: int  # protobuf field number
    kind: str  # a key of PROTO_SCALARS, or "mode"
    shape: str  # "" a scalar | "n" | "n3" | "3" (see SHAPE_TEXT)
    take: Take | str  # the value from a TickView (None: not available); a str is a record path
    note: str = ""  # its comment in gs_log.proto, after the shape
    trace: bool = False  # also a TraceArrays attribute, shape (K, *shape)
    source: str = ""  # what `take` reads from the record, for messages and docs (default: a path take, or name)

    def __post_init__(self):
        if self.kind not in PROTO_SCALARS and self.kind != "mode":
            raise ValueError(f"tick field {self.name}: unknown kind {self.kind!r}")
        if self.shape not in ("", *SHAPE_TEXT) or (self.shape and self.kind not in ARRAY_KINDS):
            raise ValueError(f"tick field {self.name}: shape {self.shape!r} does not fit kind {self.kind!r}")
        if self.kind == "mode" and not self.shape:
            raise ValueError(f"tick field {self.name}: mode codes are an array")
        if not self.source:
            source = self.take if isinstance(self.take, str) else getattr(self.take, "source", self.name)
            object.__setattr__(self, "source", source)
        if isinstance(self.take, str):
            object.__setattr__(self, "take", _path(self.take))

    @property
    def proto_type(self) -> str:
        return "bytes" if self.shape else PROTO_SCALARS[self.kind]

    @property
    def comment(self) -> str:
        return " ".join(x for x in (SHAPE_TEXT.get(self.shape, ""), self.note) if x)

    def dims(self, n: int) -> tuple[int, ...]:
        """One tick's shape with n UAVs."""
        return _DIMS[self.shape](n)

    @property
    def dtype(self):
        """numpy dtype of the field's column (arrays: of their bytes); None for strings."""
        if self.kind == "bool":
            return np.uint8 if self.shape else np.bool_
        return _DTYPES.get(self.kind)

    def fill(self, n: int) -> np.ndarray | None:
        """The value of an array that is not available (empty in the log); None: always written."""
        if not self.shape or self.kind == "mode":
            return None
        return np.full(self.dims(n), np.nan if self.kind == "f64" else 0, self.dtype)


F = TickField
# fmt: off
TICK_FIELDS: tuple[TickField, ...] = (
    F("tick", 1, "u64", "", lambda v: int(v.record.tick), "tick number k"),
    F("t_s", 2, "f64", "", "t_s", "clock time of the tick's deadline", trace=True),
    F("t_track_s", 3, "f64", "", "t_track_s", "seconds since tracking started", trace=True),
    F("phase", 4, "str", "", "phase", "mission phase", trace=True),
    F("n_uav", 5, "u32", "", lambda v: len(v.names), "N"),
    F("snapshot_t_s", 6, "f64", "", "snapshot.t_s", "time the snapshot was frozen"),
    F("est_pos_m", 7, "f64", "n3", "snapshot.pos_m", "estimates, world frame", trace=True),
    F("est_vel_m_s", 8, "f64", "n3", "snapshot.vel_m_s", trace=True),
    F("stamp_s", 9, "f64", "n", "snapshot.stamp_s", "clock time each estimate arrived; -inf never", trace=True),
    F("battery_v", 10, "f64", "n", "snapshot.battery_v", trace=True),
    F("is_flying", 11, "bool", "n", "snapshot.is_flying", "0/1"),
    F("is_locked", 12, "bool", "n", "snapshot.is_locked", "0/1"),
    F("is_tumbled", 13, "bool", "n", "snapshot.is_tumbled", "0/1"),
    F("mode", 14, "mode", "n", _mode_codes,
      "codes into the session metadata's mode_codes", trace=True, source="modes"),
    F("active", 15, "bool", "n", lambda v: np.asarray(v.record.active, bool), "0/1: in the controller's sum",
      trace=True),
    F("true_pos_m", 16, "f64", "n3", "true_pos_m", "ground truth; empty: none", trace=True),
    F("ctrl_pos_m", 17, "f64", "n3", "ctrl_pos_m", "controller input state; empty: none", trace=True),
    F("ctrl_vel_m_s", 18, "f64", "n3", "ctrl_vel_m_s", trace=True),
    F("has_terms", 19, "bool", "", lambda v: v.record.terms is not None, "false: the controller did not run this tick"),
    F("u_m_s2", 20, "f64", "n3", "terms.u_m_s2", "commanded acceleration", trace=True),
    F("pd_m_s2", 21, "f64", "n3", "terms.pd_m_s2", trace=True),
    F("ff_m_s2", 22, "f64", "n3", "terms.feedforward_m_s2", trace=True),
    F("avoid_m_s2", 23, "f64", "n3", "terms.avoidance_m_s2", trace=True),
    F("h", 24, "f64", "n3", "terms.h", "h_i = sum of grad V_ij"),
    F("e_m", 25, "f64", "n3", "terms.e_m", "position error to the point above the target"),
    F("lyapunov", 26, "f64", "", _lyapunov, "H over the active UAVs", trace=True, source="terms.lyapunov"),
    F("accel_limited", 27, "bool", "n", "terms.accel_limited", "0/1"),
    F("sp_kind", 28, "str", "", lambda v: "" if v.record.setpoints is None else v.record.setpoints.kind.value,
      "setpoint kind; empty: no setpoints this tick"),
    F("sp_sent", 29, "bool", "n", _setpoint("sent"), "0/1: a setpoint was sent to this UAV"),
    F("sp_pos_m", 30, "f64", "n3", _setpoint("pos_m"), "NaN where none was sent", trace=True),
    F("sp_vel_m_s", 31, "f64", "n3", _setpoint("vel_m_s"), trace=True),
    F("sp_acc_m_s2", 32, "f64", "n3", _setpoint("acc_m_s2"), trace=True),
    F("sp_yaw_deg", 33, "f64", "n", _setpoint("yaw_deg")),
    F("target_t_s", 34, "f64", "", "target.t_s", "time the target estimate was asked for"),
    F("target_pos_m", 35, "f64", "3", "target.pos_m", "world", trace=True),
    F("target_vel_m_s", 36, "f64", "3", "target.vel_m_s", trace=True),
    F("target_acc_m_s2", 37, "f64", "3", "target.acc_m_s2", trace=True),
    F("target_age_s", 38, "f64", "", "target.age_s", "age of the newest measurement behind it", trace=True),
    F("target_valid", 39, "bool", "", "target.valid", trace=True),
    F("target_reason", 40, "str", "", "target.reason"),
    F("target_true_pos_m", 41, "f64", "3", "target_true.pos_m", "ground truth; empty: none", trace=True),
    F("target_true_vel_m_s", 42, "f64", "3", "target_true.vel_m_s", trace=True),
    F("target_true_acc_m_s2", 43, "f64", "3", "target_true.acc_m_s2", trace=True),
    F("lateness_s", 44, "f64", "", "lateness_s", "how late the tick started", trace=True),
    F("work_s", 45, "f64", "", "work_s", "time the previous tick's work took", trace=True),
)
# fmt: on
del F

# TraceArrays.residual = k1 e + k2 h is derived from these two logged fields
RESIDUAL_INPUTS = ("e_m", "h")


def trace_columns(fields: Sequence[TickField] = TICK_FIELDS) -> tuple[TickField, ...]:
    """The fields a TraceArrays is built from: its own, plus the residual's inputs."""
    return tuple(f for f in fields if f.trace or f.name in RESIDUAL_INPUTS)


def shape_checks(fields: Sequence[TickField], n: int) -> tuple[tuple[int, str, tuple[int, ...]], ...]:
    """(position in `fields`, source, expected shape) of every array field, for `check_shapes`."""
    return tuple((i, f.source, f.dims(n)) for i, f in enumerate(fields) if f.shape)


def check_shapes(values: Sequence, checks: Sequence[tuple[int, str, tuple[int, ...]]], tick: int) -> None:
    """Refuse a malformed record (`values` taken from it, one per field) before any of it is written."""
    for i, source, want in checks:
        v = values[i]
        if v is not None and (v.shape if isinstance(v, np.ndarray) else np.shape(v)) != want:
            raise RecordingError(f"tick {tick}: {source} has shape {np.shape(v)}, expected {want}")


def columns_from_records(
    records: Sequence[TickRecord], names: tuple[str, ...], fields: Iterable[TickField]
) -> dict[str, np.ndarray]:
    """Stack the records' fields into columns (K, *shape) as the reader decodes them from a log:
    arrays in their logged dtype, NaN/0 where a value is not available, strings as str arrays."""
    fields = tuple(fields)
    n, k_all = len(names), len(records)
    index = {x: i for i, x in enumerate(names)}
    cols = {f.name: np.empty((k_all, *f.dims(n)), f.dtype) for f in fields if f.kind != "str"}
    filled = [(cols[f.name], f.take, f.fill(n)) for f in fields if f.kind != "str"]
    strs = [(f.name, f.take, []) for f in fields if f.kind == "str"]
    for k, r in enumerate(records):
        view = TickView(r, names, index)
        for col, take, fill in filled:
            v = take(view)
            col[k] = fill if v is None else v
        for _, take, lst in strs:
            lst.append(take(view))
    cols.update({name: np.asarray(lst, dtype=str) for name, _, lst in strs})
    return {f.name: cols[f.name] for f in fields}
