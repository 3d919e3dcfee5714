"""The viewer messages as gs built them one protobuf object at a time before gs-log/2 (the code of
groundstation/record/viewer_topics.py until then): the reference the vectorised encoder is checked
against, byte for byte."""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np
from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
from foxglove_schemas_protobuf.LinePrimitive_pb2 import LinePrimitive
from foxglove_schemas_protobuf.Log_pb2 import Log
from foxglove_schemas_protobuf.PoseInFrame_pb2 import PoseInFrame
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate

from groundstation.core.records import Event, TickRecord
from groundstation.core.types import UavMode
from groundstation.record.layout import WORLD
from groundstation.record.logproto import UAV_MODES

Add = Callable[[str, object, int], None]  # (topic, message, publish time in epoch ns)
ToNs = Callable[[float], int]  # clock seconds -> epoch ns

_LOG_LEVEL = {"info": Log.INFO, "warning": Log.WARNING, "error": Log.ERROR}
_GS_MODE = {m: UAV_MODES.index(m.name) if m.name in UAV_MODES else 0 for m in UavMode}
_NAN3 = (np.nan,) * 3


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


def _set_vec3(msg, v) -> None:
    msg.x, msg.y, msg.z = float(v[0]), float(v[1]), float(v[2])


def _finite_or(t: float, fallback: float) -> float:
    return t if np.isfinite(t) else fallback


def _pose(p, t_ns: int) -> PoseInFrame:
    pose = PoseInFrame(frame_id=WORLD)
    pose.timestamp.FromNanoseconds(t_ns)
    _set_vec3(pose.pose.position, p)
    pose.pose.orientation.w = 1.0
    return pose


def _add_transform(tf: FrameTransforms, child: str, p, t_ns: int) -> None:
    t = tf.transforms.add(parent_frame_id=WORLD, child_frame_id=child)
    t.timestamp.FromNanoseconds(t_ns)
    _set_vec3(t.translation, p)
    t.rotation.w = 1.0


def write_viewer(add: Add, gs, r: TickRecord, names: Sequence[str], pub_ns: int, to_ns: ToNs) -> None:
    """All viewer messages of one tick (`pub_ns`: its deadline; `to_ns`: the file's clock)."""
    active = np.asarray(r.active, bool)
    tf = FrameTransforms()
    _write_uavs(add, gs, r, names, active, tf, to_ns)
    tg = r.target
    if np.all(np.isfinite(tg.pos_m)):
        t_meas = to_ns(_finite_or(tg.t_s - tg.age_s, r.t_s))
        add("/target/pose", _pose(tg.pos_m, t_meas), t_meas)
        _add_transform(tf, "target", tg.pos_m, t_meas)
    if len(tf.transforms):
        add("/tf", tf, pub_ns)
    pts, centre, min_d = _formation(r.snapshot.pos_m, active)
    add("/swarm/status", _swarm_status(gs, r, active, centre, min_d, pub_ns), pub_ns)
    if len(pts):
        add("/formation/centre", _pose(centre, pub_ns), pub_ns)
        add("/formation/scene", _formation_scene(pts, tg.pos_m, pub_ns), pub_ns)


def _write_uavs(add: Add, gs, r: TickRecord, names, active, tf: FrameTransforms, to_ns: ToNs) -> None:
    s = r.snapshot
    sp_idx = {n: k for k, n in enumerate(r.setpoints.names)} if r.setpoints is not None else {}
    for i, name in enumerate(names):
        meas = to_ns(_finite_or(float(s.stamp_s[i]), r.t_s))
        add(f"/{name}/status", _uav_status(gs, r, i, name, bool(active[i]), sp_idx.get(name), meas), meas)
        p = s.pos_m[i]
        if np.all(np.isfinite(p)):
            add(f"/{name}/pose", _pose(p, meas), meas)
            _add_transform(tf, name, p, meas)


def _uav_status(gs, r: TickRecord, i: int, name: str, active: bool, sp_k: int | None, meas_ns: int):
    """UAV i's `gs.UavStatus` (`sp_k`: its row in the tick's setpoints, None: none sent)."""
    s = r.snapshot
    st = gs.UavStatus(
        uav=name,
        mode=_GS_MODE[r.modes[i]],
        active=active,
        battery_v=float(s.battery_v[i]),
        link_age_s=float(s.t_s - s.stamp_s[i]),
        is_flying=bool(s.is_flying[i]),
    )
    st.timestamp.FromNanoseconds(meas_ns)
    _set_vec3(st.position_m, s.pos_m[i])
    _set_vec3(st.velocity_m_s, s.vel_m_s[i])
    _set_vec3(st.setpoint_pos_m, r.setpoints.pos_m[sp_k] if sp_k is not None else _NAN3)
    _set_vec3(st.setpoint_vel_m_s, r.setpoints.vel_m_s[sp_k] if sp_k is not None else _NAN3)
    if r.terms is not None:
        _set_vec3(st.u_m_s2, r.terms.u_m_s2[i])
        st.error_m = float(np.linalg.norm(r.terms.e_m[i])) if active else float("nan")
        st.accel_limited = bool(r.terms.accel_limited[i])
    else:
        st.error_m = float("nan")
    return st


def _formation(pos_m: np.ndarray, active: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """The active UAVs' finite positions, their centre (NaN: none) and smallest pairwise distance."""
    pts = pos_m[active] if active.any() else np.zeros((0, 3))
    pts = pts[np.all(np.isfinite(pts), axis=1)]
    centre = pts.mean(axis=0) if len(pts) else np.full(3, np.nan)
    if len(pts) > 1:
        d = np.linalg.norm(pts[:, None, :] - pts[None, :, :], axis=2)
        return pts, centre, float(d[np.triu_indices(len(pts), 1)].min())
    return pts, centre, float("nan")


def _swarm_status(gs, r: TickRecord, active, centre, min_d: float, pub_ns: int):
    tg = r.target
    sw = gs.SwarmStatus(
        tick=int(r.tick),
        phase=r.phase,
        n_active=int(active.sum()),
        lyapunov=float(r.terms.lyapunov) if r.terms is not None else float("nan"),
        centroid_error_xy_m=float(np.linalg.norm(centre[:2] - np.asarray(tg.pos_m)[:2])),
        min_distance_m=min_d,
        target_age_s=float(tg.age_s),
        target_valid=bool(tg.valid),
        lateness_ms=r.lateness_s * 1e3,
        work_ms=r.work_s * 1e3,
    )
    sw.timestamp.FromNanoseconds(pub_ns)
    _set_vec3(sw.centroid_m, centre)
    return sw


def _formation_scene(pts: np.ndarray, target_pos_m, pub_ns: int) -> SceneUpdate:
    """The formation outline (a loop through the active UAVs) and the target as a sphere."""
    scene = SceneUpdate()
    ent = scene.entities.add(frame_id=WORLD, id="formation")
    ent.timestamp.FromNanoseconds(pub_ns)
    line = ent.lines.add(type=LinePrimitive.LINE_LOOP, thickness=0.01)
    line.pose.orientation.w = 1.0
    line.color.g, line.color.a = 0.8, 1.0
    for p in pts:
        q = line.points.add()
        q.x, q.y, q.z = float(p[0]), float(p[1]), float(p[2])
    if np.all(np.isfinite(target_pos_m)):
        sph = ent.spheres.add()
        _set_vec3(sph.pose.position, target_pos_m)
        sph.pose.orientation.w = 1.0
        sph.size.x = sph.size.y = sph.size.z = 0.2
        sph.color.r, sph.color.a = 0.9, 0.8
    return scene
