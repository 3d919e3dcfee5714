"""The viewer topics written beside the ticks: Foxglove geometry (poses, transforms, the formation
scene, the event log) and the per-UAV and swarm status messages, for Foxglove's panels and Rerun's
views. Each tick's full data is in `/gs/tick`; these are for looking at, at `viewer_rate_hz`.

`viewer_records` encodes all viewer messages of a batch of ticks at once, with numpy (wire.py),
straight into MCAP Message records, in the order the file has always had them within a tick
(per UAV status then pose, the target, `/tf`, `/swarm/status`, the formation). The bytes are
those protobuf's own serializer writes for the same messages (tests compare them).
"""

from __future__ import annotations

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
from groundstation.record.mcapfile import message_heads
from groundstation.record.wire import Rows, gather, repeated

ToNs = Callable[[np.ndarray], np.ndarray]  # clock seconds -> epoch ns (vectorised)

_LOG_LEVEL = {"info": Log.INFO, "warning": Log.WARNING, "error": Log.ERROR}
# logged mode code (MODE_CODES) -> gs.UavMode enum number
_GS_MODE = np.array([UAV_MODES.index(m.name) if m.name in UAV_MODES else 0 for m in MODES_BY_CODE], np.uint64)
_LINE_LOOP = LinePrimitive.LINE_LOOP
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
    """Channel ids of the viewer topics and each one's last sequence number."""

    swarm: int
    pose: np.ndarray  # (N,) per UAV
    status: np.ndarray
    target: int
    centre: int
    tf: int
    scene: int
    _last: np.ndarray | None = None  # channel id -> last sequence number written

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

    def seqs(self, channel: np.ndarray) -> np.ndarray:
        """Sequence numbers for messages on `channel` (in order), continuing each channel's count."""
        channel = np.asarray(channel, np.int64)
        if not len(channel):
            return np.zeros(0, np.int64)
        top = int(channel.max()) + 1
        if self._last is None or len(self._last) < top:
            last = np.zeros(top, np.int64)
            if self._last is not None:
                last[: len(self._last)] = self._last
            self._last = last
        order = np.argsort(channel, kind="stable")
        ch_sorted = channel[order]
        first = np.flatnonzero(np.r_[True, ch_sorted[1:] != ch_sorted[:-1]])
        counts = np.diff(np.r_[first, len(channel)])
        rank = np.arange(len(channel)) - np.repeat(first, counts)  # 0, 1, ... within each channel
        out = np.empty(len(channel), np.int64)
        out[order] = self._last[ch_sorted] + rank + 1
        self._last[ch_sorted[first]] += counts
        return out


def _finite_or(t: np.ndarray, fallback: np.ndarray) -> np.ndarray:
    return np.where(np.isfinite(t), t, fallback)


def viewer_records(
    cols: dict, names: Sequence[str], ch: ViewerChannels, log_ns: np.ndarray, pub_ns: np.ndarray, to_ns: ToNs
):
    """All viewer messages of K ticks as MCAP Message records in file order (tick by tick, in
    each tick the order above): (bytes, (M+1,) offsets, channel ids (M,), log times (M,)).
    `cols`: the K ticks' columns (tick_codec.block_columns); `log_ns`, `pub_ns`: each tick's log
    time and deadline in epoch ns; `to_ns`: the file's clock, vectorised."""
    k, n = len(log_ns), len(names)
    slots = 2 * n + 5
    pos = cols["est_pos_m"]
    active = cols["active"].astype(bool)
    t_s = cols["t_s"]
    meas = to_ns(_finite_or(cols["stamp_s"], t_s[:, None]))  # (K, N)
    finite = np.all(np.isfinite(pos), axis=2)
    groups = []  # (rows, channel, pub, key) per message kind

    # per-UAV status, every UAV every tick (rows tick-major)
    kk = np.repeat(np.arange(k), n)
    ii = np.tile(np.arange(n), k)
    groups.append((_uav_status(cols, names, active, meas, k, n), ch.status[ii], meas.ravel(), kk * slots + 2 * ii))
    # poses where the estimate is finite
    sel = finite.ravel()
    pk, pi = kk[sel], ii[sel]
    groups.append(
        (_pose(pos.reshape(-1, 3)[sel], meas.ravel()[sel]), ch.pose[pi], meas.ravel()[sel], pk * slots + 2 * pi + 1)
    )
    # target
    tg = cols["target_pos_m"]
    tg_ok = np.all(np.isfinite(tg), axis=1)
    t_meas = to_ns(_finite_or(cols["target_t_s"] - cols["target_age_s"], t_s))
    tk = np.flatnonzero(tg_ok)
    groups.append((_pose(tg[tk], t_meas[tk]), np.full(len(tk), ch.target), t_meas[tk], tk * slots + 2 * n))
    # /tf: world -> each UAV with a finite estimate, then the target
    tf_rows = _transforms(names, pos, finite, meas, tg, tg_ok, t_meas)
    tf_k = np.flatnonzero(finite.any(axis=1) | tg_ok)
    tf = Rows(len(tf_k)).ragged(None, *tf_rows(tf_k))
    groups.append((tf, np.full(len(tf_k), ch.tf), pub_ns[tf_k], tf_k * slots + 2 * n + 1))
    # swarm status and the formation
    pts_ok = active & finite
    cnt = pts_ok.sum(axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        centre = np.where(pts_ok[..., None], pos, 0.0).sum(axis=1) / cnt[:, None]
    centre[cnt == 0] = np.nan
    min_d = _min_distance(pos, pts_ok)
    groups.append(
        (
            _swarm_status(cols, active, centre, min_d, tg, pub_ns),
            np.full(k, ch.swarm),
            pub_ns,
            np.arange(k) * slots + 2 * n + 2,
        )
    )
    fk = np.flatnonzero(cnt > 0)
    groups.append((_pose(centre[fk], pub_ns[fk]), np.full(len(fk), ch.centre), pub_ns[fk], fk * slots + 2 * n + 3))
    groups.append(
        (_scene(pos, pts_ok, tg, tg_ok, pub_ns, fk), np.full(len(fk), ch.scene), pub_ns[fk], fk * slots + 2 * n + 4)
    )

    row_tick = np.concatenate([(key // slots) for *_, key in groups])
    channel = np.concatenate([c for _, c, _, _ in groups]).astype(np.int64)
    keys = np.concatenate([key for *_, key in groups])
    order = np.argsort(keys, kind="stable")
    channel_o = channel[order]
    seq_o = ch.seqs(channel_o)
    seq = np.empty_like(seq_o)
    seq[order] = seq_o
    datas, offs, start = [], [], 0
    lo = 0
    for rows, c, pub, key in groups:
        m = len(c)
        lens = rows.lengths()
        rows._parts.insert(0, (message_heads(c, seq[lo : lo + m], log_ns[key // slots], pub, lens), None))
        d, o = rows.build()
        datas.append(d)
        offs.append(o[:-1] + start)
        start += len(d)
        lo += m
    data = np.concatenate(datas) if datas else np.zeros(0, np.uint8)
    offsets = np.append(np.concatenate(offs), start) if offs else np.zeros(1, np.int64)
    data, offsets = gather(data, offsets, order)
    return data, offsets, channel_o, log_ns[row_tick][order]


def _vec(rows: Rows, number: int, xyz, present=None) -> Rows:
    return rows.vec(number, xyz, present=present)


def _uav_status(cols, names, active, meas, k: int, n: int) -> Rows:
    kn = k * n
    rows = Rows(kn).timestamp(1, meas.ravel())
    rows.string_table(2, [x.encode() for x in names], np.tile(np.arange(n), k))
    rows.uint(3, _GS_MODE[cols["mode"].ravel()])
    rows.uint(4, active.ravel())
    rows.double(5, cols["battery_v"].ravel())
    rows.double(6, (cols["snapshot_t_s"][:, None] - cols["stamp_s"]).ravel())
    _vec(rows, 7, cols["est_pos_m"].reshape(kn, 3))
    _vec(rows, 8, cols["est_vel_m_s"].reshape(kn, 3))
    _vec(rows, 9, cols["sp_pos_m"].reshape(kn, 3))
    _vec(rows, 10, cols["sp_vel_m_s"].reshape(kn, 3))
    has = np.repeat(cols["has_terms"].astype(bool), n)
    _vec(rows, 11, cols["u_m_s2"].reshape(kn, 3), present=has)
    e = cols["e_m"].reshape(kn, 3)
    err = np.sqrt(e[:, 0] * e[:, 0] + e[:, 1] * e[:, 1] + e[:, 2] * e[:, 2])  # as np.linalg.norm of one row
    rows.double(12, np.where(has & active.ravel(), err, np.nan))
    rows.uint(13, cols["is_flying"].ravel())
    rows.uint(14, np.where(has, cols["accel_limited"].ravel(), 0))
    return rows


def _pose(p: np.ndarray, t_ns: np.ndarray) -> Rows:
    """foxglove.PoseInFrame rows (frame world, identity orientation)."""
    m = len(t_ns)
    pose = Rows(m).vec(1, p).const(_QUAT_2)
    return Rows(m).timestamp(1, t_ns).const(_FRAME_2).message(3, pose)


def _transforms(names, pos, finite, meas, tg, tg_ok, t_meas):
    """A function of the ticks that have /tf: their transforms, as (bytes, offsets) per tick."""
    k, n = finite.shape
    child = [x.encode() for x in names] + [b"target"]

    def build(tf_k):
        sel = np.zeros((k, n + 1), bool)
        sel[:, :n] = finite
        sel[:, n] = tg_ok
        sel = sel[tf_k]
        rk, ri = np.nonzero(sel)  # tick-major, UAVs in order then the target
        tick = tf_k[rk]
        p = np.concatenate([pos, tg[:, None, :]], axis=1)[tick, ri]
        t = np.concatenate([meas, t_meas[:, None]], axis=1)[tick, ri]
        m = len(rk)
        rows = Rows(m).timestamp(1, t).const(_FRAME_2).string_table(3, child, ri)
        rows.vec(4, p)
        rows.const(_QUAT_5)
        return repeated(1, rows, rk, len(tf_k))

    return build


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


def _swarm_status(cols, active, centre, min_d, tg, pub_ns) -> Rows:
    k = len(pub_ns)
    phases = list(dict.fromkeys(cols["phase"]))
    rows = Rows(k).timestamp(1, pub_ns).uint(2, cols["tick"])
    rows.string_table(3, [p.encode() for p in phases], [phases.index(p) for p in cols["phase"]])
    rows.uint(4, active.sum(axis=1))
    rows.double(5, cols["lyapunov"])
    rows.vec(6, centre)
    d = centre[:, :2] - tg[:, :2]
    rows.double(7, np.sqrt(d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1]))
    rows.double(8, min_d)
    rows.double(9, cols["target_age_s"])
    rows.uint(10, cols["target_valid"])
    rows.double(11, cols["lateness_s"] * 1e3)
    rows.double(12, cols["work_s"] * 1e3)
    return rows


def _color(m: int, r=0.0, g=0.0, b=0.0, a=0.0) -> Rows:
    rows = Rows(m)
    for num, v in ((1, r), (2, g), (3, b), (4, a)):
        if v:
            rows.double(num, np.full(m, v))
    return rows


def _scene(pos, ok, tg, tg_ok, pub_ns, fk) -> Rows:
    """foxglove.SceneUpdate rows for the ticks `fk`: the formation outline (a loop through the
    active UAVs) and the target as a sphere."""
    m = len(fk)
    sel = ok[fk]
    rk, ri = np.nonzero(sel)
    pts = pos[fk[rk], ri]
    points = Rows(len(rk))
    for j, num in enumerate((1, 2, 3)):
        points.double(num, pts[:, j])
    line = Rows(m).const(_LINE_HEAD)
    line.ragged(None, *repeated(5, points, rk, m))
    line.const(_LINE_COLOR)
    has_t = tg_ok[fk]
    sph_pose = Rows(m).vec(1, np.where(has_t[:, None], tg[fk], 0.0)).const(_QUAT_2)
    sph = Rows(m).message(1, sph_pose).const(_SPHERE_TAIL)
    ent = Rows(m).timestamp(1, pub_ns[fk]).const(_FRAME_2).const(_FORMATION_ID)
    ent.message(9, sph, present=has_t)
    ent.message(11, line)
    return Rows(m).message(2, ent)


def _size(m: int) -> Rows:
    rows = Rows(m)
    for num in (1, 2, 3):
        rows.double(num, np.full(m, 0.2))
    return rows


def _fixed(fill: Callable[[Rows], Rows]) -> bytes:
    """The bytes of fields that are the same in every message, encoded once."""
    data, _ = fill(Rows(1)).build()
    return data.tobytes()


def _unit_quaternion(number: int) -> bytes:
    return _fixed(lambda r: r.message(number, Rows(1).double(4, np.ones(1))))


_QUAT_2, _QUAT_5 = _unit_quaternion(2), _unit_quaternion(5)  # pose.orientation, transform.rotation
_FRAME_2 = _fixed(lambda r: r.string_table(2, [_W], [0]))  # frame_id "world"
_FORMATION_ID = _fixed(lambda r: r.string_table(3, [b"formation"], [0]))
# the outline: type LINE_LOOP, pose (identity), thickness; after its points, the colour
_LINE_HEAD = _fixed(lambda r: r.uint(1, [_LINE_LOOP]).message(2, Rows(1).const(_QUAT_2)).double(3, [0.01]))
_LINE_COLOR = _fixed(lambda r: r.message(6, _color(1, g=0.8, a=1.0)))
_SPHERE_TAIL = _fixed(lambda r: r.message(2, _size(1)).message(3, _color(1, r=0.9, a=0.8)))  # size, colour
