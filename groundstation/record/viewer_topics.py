"""The viewer topics written beside the ticks: Foxglove geometry (poses, transforms, the formation
scene, the event log) and the per-UAV and swarm status messages, for Foxglove's panels and Rerun's
views. Each tick's full data is in `/gs/tick`; these are for looking at, at `viewer_rate_hz`.

`viewer_records` encodes all viewer messages of a batch of ticks at once, straight into MCAP
Message records, in the order the file has always had them within a tick (per UAV status then
pose, the target, `/tf`, `/swarm/status`, the formation): four wire.Layouts, each encoding all
its rows of the batch in a few dozen whole-array numpy operations (one row per UAV and tick: its
status and pose records; one per tick: the target, `/tf`, swarm and formation records; one per
transform of `/tf` and one per point of the outline, spliced into their ticks' records). The
bytes are those protobuf's own serializer writes for the same messages (tests compare them).
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
from foxglove_schemas_protobuf.LinePrimitive_pb2 import LinePrimitive
from foxglove_schemas_protobuf.Log_pb2 import Log
from foxglove_schemas_protobuf.PoseInFrame_pb2 import PoseInFrame
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate

from groundstation.core.records import MODES_BY_CODE, Event
from groundstation.record.layout import WORLD
from groundstation.record.logproto import UAV_MODES
from groundstation.record.wire import Layout, field_bytes, field_double, field_string, field_uint

ToNs = Callable[[np.ndarray], np.ndarray]  # clock seconds -> epoch ns (vectorised)

_LOG_LEVEL = {"info": Log.INFO, "warning": Log.WARNING, "error": Log.ERROR}
# logged mode code (MODE_CODES) -> gs.UavMode enum number
_GS_MODE = np.array([UAV_MODES.index(m.name) if m.name in UAV_MODES else 0 for m in MODES_BY_CODE], np.uint64)
_LINE_LOOP = LinePrimitive.LINE_LOOP
# the tick columns viewer_records reads
VIEWER_COLUMNS = frozenset(
    "accel_limited active battery_v e_m est_pos_m est_vel_m_s has_terms is_flying lateness_s lyapunov mode phase"
    " snapshot_t_s sp_pos_m sp_vel_m_s stamp_s t_s target_age_s target_pos_m target_t_s target_valid tick u_m_s2 work_s".split()
)
_W = b"world"
assert WORLD == _W.decode()


def viewer_channels(names: Sequence[str], gs) -> list[tuple[str, type]]:
    """(topic, message class) of every viewer topic, in registration order (`gs`: logproto classes)."""
    out = [("/swarm/status", gs.SwarmStatus)]
    for n in names:
        out += [(f"/{n}/pose", PoseInFrame), (f"/{n}/status", gs.UavStatus)]
    out += [("/target/pose", PoseInFrame), ("/formation/centre", PoseInFrame)]
    return out + [("/tf", FrameTransforms), ("/formation/scene", SceneUpdate)]


def event_log(e: Event, pub_ns: int) -> Log:
    """An event as a `foxglove.Log` line (topic `/events`)."""
    lg = Log(level=_LOG_LEVEL.get(e.level, Log.UNKNOWN), message=f"{e.kind}: {e.message}", name=e.uav or "gs")
    lg.timestamp.FromNanoseconds(pub_ns)
    return lg


@dataclass
class ViewerChannels:
    """Channel ids of the viewer topics and each one's last sequence number. A tick's records
    have 2N+5 slots, each its own channel: (status, pose) per UAV, then the target, `/tf`, the
    swarm status, the formation centre and scene."""

    swarm: int
    pose: np.ndarray  # (N,) per UAV
    status: np.ndarray
    target: int
    centre: int
    tf: int
    scene: int
    _last: np.ndarray | None = None  # (2N+5,) per slot, the last sequence number written

    @classmethod
    def from_ids(cls, ids: dict[str, int], names: Sequence[str]) -> ViewerChannels:
        return cls(
            ids["/swarm/status"],
            np.array([ids[f"/{n}/pose"] for n in names], np.int64),
            np.array([ids[f"/{n}/status"] for n in names], np.int64),
            ids["/target/pose"],
            ids["/formation/centre"],
            ids["/tf"],
            ids["/formation/scene"],
        )

    @functools.cached_property
    def slots(self) -> np.ndarray:
        """(2N+5,) the channel id of each slot."""
        per_uav = np.stack([self.status, self.pose], axis=1).ravel()
        return np.concatenate([per_uav, [self.target, self.tf, self.swarm, self.centre, self.scene]]).astype(np.int64)

    def seqs(self, present: np.ndarray) -> np.ndarray:
        """(K, 2N+5) sequence numbers of K ticks' records (`present`: which slots have one; where
        not, the value is meaningless), continuing each channel's count."""
        if self._last is None:
            self._last = np.zeros(present.shape[1], np.int64)
        out = np.cumsum(present, axis=0, dtype=np.int64)
        out += self._last
        if len(out):
            self._last = out[-1].copy()
        return out


@functools.lru_cache(maxsize=16)
def _encoded(names: tuple[str, ...]) -> tuple[bytes, ...]:
    return tuple(x.encode() for x in names)


def _finite_or(t: np.ndarray, fallback: np.ndarray) -> np.ndarray:
    return np.where(np.isfinite(t), t, fallback)


def _pose(lay: Layout, t_key, p_key) -> None:
    """The fields of a foxglove.PoseInFrame (frame world, identity orientation)."""
    lay.timestamp(1, t_key).const(_FRAME_2)
    with lay.message(3):
        lay.vec(1, p_key).const(_QUAT_2)


def _uav_layout() -> Layout:
    """One row per UAV and tick: its gs.UavStatus record, then its pose record (if finite)."""
    lay = Layout()
    with lay.record():
        lay.timestamp(1, "meas").string(2, "uav").uint(3, "mode", width=1).uint(4, "active", width=1)
        lay.double(5, "battery_v").double(6, "link_age_s")
        for number, key in ((7, "pos"), (8, "vel"), (9, "sp_pos"), (10, "sp_vel")):
            lay.vec(number, key)
        lay.vec(11, "u", present="has_terms")
        lay.double(12, "error_m").uint(13, "is_flying", width=1).uint(14, "accel_limited", width=1)
    with lay.record(present="finite"):
        _pose(lay, "meas", "pos")
    return lay


def _tick_layout() -> Layout:
    """One row per tick: the target's pose, /tf (its transforms go in the hole), the swarm
    status, the formation centre and scene (the outline's points go in the hole)."""
    lay = Layout()
    with lay.record(present="target_ok"):
        _pose(lay, "target_ns", "target")
    with lay.record(present="tf"):
        lay.hole("tf_len")
    with lay.record():
        lay.timestamp(1, "pub").uint(2, "tick").string(3, "phase").uint(4, "n_active")
        lay.double(5, "lyapunov").vec(6, "centre").double(7, "centre_err").double(8, "min_d")
        lay.double(9, "target_age_s").uint(10, "target_valid", width=1)
        lay.double(11, "lateness_ms").double(12, "work_ms")
    with lay.record(present="formation"):
        _pose(lay, "pub", "centre")
    with lay.record(present="formation"):
        with lay.message(2):  # SceneUpdate.entities: one entity
            lay.timestamp(1, "pub").const(_FRAME_2 + _FORMATION_ID)
            with lay.message(9, present="target_ok"):  # a sphere at the target
                with lay.message(1):
                    lay.vec(1, "target").const(_QUAT_2)
                lay.const(_SPHERE_TAIL)
            with lay.message(11):  # the outline: a loop through the active UAVs
                lay.const(_LINE_HEAD).hole("points_len").const(_LINE_COLOR)
    return lay


def _transform_layout() -> Layout:
    """One FrameTransforms.transforms element (world -> a UAV or the target)."""
    lay = Layout()
    with lay.message(1):
        lay.timestamp(1, "t").const(field_string(2, _W)).string(3, "child").vec(4, "p").const(_QUAT_5)
    return lay


def _point_layout() -> Layout:
    """One LinePrimitive.points element."""
    return Layout().vec(5, "p")


def viewer_records(
    cols: dict, names: Sequence[str], ch: ViewerChannels, log_ns: np.ndarray, pub_ns: np.ndarray, to_ns: ToNs
):
    """All viewer messages of K ticks as MCAP Message records in file order (tick by tick, in
    each tick the order above): (bytes, (M+1,) offsets, channel ids (M,), log times (M,)).
    `cols`: the K ticks' columns (tick_codec.block_columns); `log_ns`, `pub_ns`: each tick's log
    time and deadline in epoch ns; `to_ns`: the file's clock, vectorised."""
    k, n = len(log_ns), len(names)
    log_ns = np.asarray(log_ns, np.uint64)
    pub_ns = np.asarray(pub_ns, np.uint64)
    pos = cols["est_pos_m"]
    active = cols["active"].astype(bool)
    t_s = cols["t_s"]
    meas = to_ns(_finite_or(cols["stamp_s"], t_s[:, None]))  # (K, N)
    finite = np.all(np.isfinite(pos), axis=2)
    tg = cols["target_pos_m"]
    tg_ok = np.all(np.isfinite(tg), axis=1)
    t_meas = to_ns(_finite_or(cols["target_t_s"] - cols["target_age_s"], t_s))
    pts_ok = active & finite
    cnt = pts_ok.sum(axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        centre = np.where(pts_ok[..., None], pos, 0.0).sum(axis=1) / cnt[:, None]
    centre[cnt == 0] = np.nan

    # every record's slot (K, 2N+5): presence, sequence number, publish time
    present = np.ones((k, 2 * n + 5), bool)
    present[:, 1 : 2 * n : 2] = finite
    present[:, 2 * n] = tg_ok
    present[:, 2 * n + 1] = finite.any(axis=1) | tg_ok
    present[:, 2 * n + 3] = present[:, 2 * n + 4] = cnt > 0
    seq = ch.seqs(present)
    chan = ch.slots
    pub = np.empty((k, 2 * n + 5), np.uint64)
    pub[:, : 2 * n] = np.repeat(meas, 2, axis=1)
    pub[:, 2 * n] = t_meas
    pub[:, 2 * n + 1 :] = pub_ns[:, None]

    # per UAV and tick
    kn = k * n
    has = np.repeat(cols["has_terms"].astype(bool), n)
    e = cols["e_m"].reshape(kn, 3)
    err = np.sqrt(e[:, 0] * e[:, 0] + e[:, 1] * e[:, 1] + e[:, 2] * e[:, 2])  # as np.linalg.norm of one row
    uav = _UAV.encode(
        kn,
        {
            "meas": meas.ravel(),
            "uav": (_encoded(tuple(names)), np.tile(np.arange(n), k)),
            "mode": _GS_MODE[cols["mode"].ravel()],
            "active": active.ravel(),
            "battery_v": cols["battery_v"].ravel(),
            "link_age_s": (cols["snapshot_t_s"][:, None] - cols["stamp_s"]).ravel(),
            "pos": pos.reshape(kn, 3),
            "vel": cols["est_vel_m_s"].reshape(kn, 3),
            "sp_pos": cols["sp_pos_m"].reshape(kn, 3),
            "sp_vel": cols["sp_vel_m_s"].reshape(kn, 3),
            "has_terms": has,
            "u": cols["u_m_s2"].reshape(kn, 3),
            "error_m": np.where(has & active.ravel(), err, np.nan),
            "is_flying": cols["is_flying"].ravel(),
            "accel_limited": np.where(has, cols["accel_limited"].ravel(), 0),
            "finite": finite.ravel(),
        },
        (
            np.broadcast_to(chan[: 2 * n].reshape(1, n, 2), (k, n, 2)).reshape(kn, 2),
            seq[:, : 2 * n].reshape(kn, 2),
            np.repeat(log_ns, n)[:, None],
            pub[:, : 2 * n].reshape(kn, 2),
        ),
    )
    # the transforms of /tf: world -> each UAV with a finite estimate, then the target
    sel = np.concatenate([finite, tg_ok[:, None]], axis=1)
    tk, ti = np.nonzero(sel)  # tick-major, UAVs in order then the target
    tf = _TRANSFORM.encode(
        len(tk),
        {
            "t": np.concatenate([meas, t_meas[:, None]], axis=1)[tk, ti],
            "child": (_encoded((*names, "target")), ti),
            "p": np.concatenate([pos, tg[:, None, :]], axis=1)[tk, ti],
        },
    )
    tf_at = _group_starts(tf.starts, tk, k)
    # the outline's points: the active UAVs with a finite estimate
    pk, pi = np.nonzero(pts_ok)
    points = _POINT.encode(len(pk), {"p": pos[pk, pi]})
    pt_at = _group_starts(points.starts, pk, k)
    # per tick
    phases = list(dict.fromkeys(cols["phase"]))
    d = centre[:, :2] - tg[:, :2]
    tick = _TICK.encode(
        k,
        {
            "target_ok": tg_ok,
            "target_ns": t_meas,
            "target": tg,
            "tf": present[:, 2 * n + 1],
            "tf_len": np.diff(tf_at),
            "pub": pub_ns,
            "tick": cols["tick"],
            "phase": ([p.encode() for p in phases], [phases.index(p) for p in cols["phase"]]),
            "n_active": active.sum(axis=1),
            "lyapunov": cols["lyapunov"],
            "centre": centre,
            "centre_err": np.sqrt(d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1]),
            "min_d": _min_distance(pos, pts_ok),
            "target_age_s": cols["target_age_s"],
            "target_valid": cols["target_valid"],
            "lateness_ms": cols["lateness_s"] * 1e3,
            "work_ms": cols["work_s"] * 1e3,
            "formation": cnt > 0,
            "points_len": np.diff(pt_at),
        },
        (chan[None, 2 * n :], seq[:, 2 * n :], log_ns[:, None], pub[:, 2 * n :]),
    )

    # file order, tick by tick: its UAV rows, then its tick row with the transforms and points in
    # their holes
    u_at = uav.starts[::n] if n else np.zeros(k + 1, np.int64)
    t_cut = tick.starts[:-1, None] + tick.before(_TICK.holes) - np.array([0, 1]) * np.diff(tf_at)[:, None]
    t_rows = tick.starts
    views = [memoryview(x.data) for x in (uav, tick, tf, points)]
    uv, tv, fv, pv = views
    pieces = []
    for j, (u0, u1, t0, c0, c1, t1, f0, f1, p0, p1) in enumerate(
        zip(
            u_at[:-1].tolist(),
            u_at[1:].tolist(),
            t_rows[:-1].tolist(),
            t_cut[:, 0].tolist(),
            t_cut[:, 1].tolist(),
            t_rows[1:].tolist(),
            tf_at[:-1].tolist(),
            tf_at[1:].tolist(),
            pt_at[:-1].tolist(),
            pt_at[1:].tolist(),
        )
    ):
        pieces += [uv[u0:u1], tv[t0:c0], fv[f0:f1], tv[c0:c1], pv[p0:p1], tv[c1:t1]]
    data = np.frombuffer(b"".join(pieces), np.uint8)
    # each record's offset: its tick's start, then its row's and its place in the row
    u_len = np.diff(u_at)
    tick_len = u_len + tick.filled
    tick_at = np.zeros(k + 1, np.int64)
    np.cumsum(tick_len, out=tick_at[1:])
    at = np.empty((k, 2 * n + 5), np.int64)
    row_in_tick = (uav.starts[:-1] - np.repeat(u_at[:-1], n))[:, None]
    at[:, : 2 * n] = (row_in_tick + uav.before(_UAV.records)).reshape(k, 2 * n)
    at[:, 2 * n :] = u_len[:, None] + tick.before(_TICK.records)
    at += tick_at[:-1, None]
    offsets = np.append(at[present], len(data))
    return (
        data,
        offsets,
        np.broadcast_to(chan, present.shape)[present],
        np.broadcast_to(log_ns[:, None], present.shape)[present],
    )


def _group_starts(starts: np.ndarray, group: np.ndarray, n_groups: int) -> np.ndarray:
    """(n_groups+1,) offsets of consecutive row groups (`group`: each row's, non-decreasing)."""
    counts = np.bincount(group, minlength=n_groups)
    bounds = np.zeros(n_groups + 1, np.int64)
    np.cumsum(counts, out=bounds[1:])
    return starts[bounds]


_BATCH = 1 << 15  # entries of a (ticks, N, N) batch


def _min_distance(pos: np.ndarray, ok: np.ndarray) -> np.ndarray:
    """Per tick, the smallest pairwise distance among the `ok` UAVs (NaN: fewer than two);
    sqrt of the smallest squared distance, summed as np.linalg.norm sums (same value). Every
    pair of a few ticks at once, as (ticks, N, N) differences (batches small enough to stay in
    the cache: larger ones cost more than they save, in page faults and evictions)."""
    k, n = ok.shape
    if n < 2:
        return np.full(k, np.nan)
    upper = np.triu(np.ones((n, n), bool), 1)  # [i, j]: j > i, each pair once
    best = np.empty(k)
    x, y, z = (np.ascontiguousarray(pos[:, :, c]) for c in range(3))
    step = max(1, _BATCH // (n * n))
    for a in range(0, k, step):
        b = a + step
        d = x[a:b, None, :] - x[a:b, :, None]  # [t, i, j] = x_j - x_i
        d2 = d * d
        np.subtract(y[a:b, None, :], y[a:b, :, None], out=d)
        d2 += d * d
        np.subtract(z[a:b, None, :], z[a:b, :, None], out=d)
        d2 += d * d
        d2[~(ok[a:b, None, :] & ok[a:b, :, None] & upper)] = np.inf
        best[a:b] = d2.reshape(len(d2), -1).min(axis=1)
    out = np.sqrt(best)
    out[ok.sum(axis=1) < 2] = np.nan
    return out


# the fields that are the same in every message, encoded once
_QUAT_2 = field_bytes(2, field_double(4, 1.0))  # pose.orientation: identity
_QUAT_5 = field_bytes(5, field_double(4, 1.0))  # transform.rotation: identity
_FRAME_2 = field_string(2, _W)  # frame_id "world"
_FORMATION_ID = field_string(3, b"formation")
# the outline: type LINE_LOOP, pose (identity), thickness; after its points, the colour (g 0.8, a 1)
_LINE_HEAD = field_uint(1, _LINE_LOOP) + field_bytes(2, _QUAT_2) + field_double(3, 0.01)
_LINE_COLOR = field_bytes(6, field_double(2, 0.8) + field_double(4, 1.0))
# the target's sphere after its pose: size 0.2 in x, y, z, colour (r 0.9, a 0.8)
_SPHERE_TAIL = field_bytes(2, b"".join(field_double(j, 0.2) for j in (1, 2, 3))) + field_bytes(
    3, field_double(1, 0.9) + field_double(4, 0.8)
)

_UAV, _TICK, _TRANSFORM, _POINT = _uav_layout(), _tick_layout(), _transform_layout(), _point_layout()
