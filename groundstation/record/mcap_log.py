"""Flight logs: the MCAP writer (a `Recorder`) and the reader behind `gs replay`.

The only module (with its `logproto` package) that imports mcap and protobuf.

File layout (protobuf encoding, one schema per topic):

| topic | schema | what |
|---|---|---|
| `/gs/tick` | `gs.TickArrays` | everything one tick produced; `read_log` rebuilds `TraceArrays` from it |
| `/gs/event` | `gs.Event` | mission events, exactly as the mission reported them |
| `/gs/transition` | `gs.Transition` | mission phase and per-UAV mode changes |
| `/swarm/status` | `gs.SwarmStatus` | H, formation centre error, min distance, scheduler lateness/work |
| `/<uav>/status` | `gs.UavStatus` | per-UAV mode, battery, link age, setpoint, command |
| `/<uav>/pose`, `/target/pose`, `/formation/centre` | `foxglove.PoseInFrame` | positions, frame `world` |
| `/tf` | `foxglove.FrameTransforms` | world → each UAV, world → target |
| `/formation/scene` | `foxglove.SceneUpdate` | formation outline and target marker (Foxglove only) |
| `/events` | `foxglove.Log` | the events again, for Foxglove's log panel and Rerun's text log |

The viewer topics (all but `/gs/*`) can be switched off with `recording.viewer_topics: false`.
Metadata `session` (format, gs version, UAV names, mode code table, ...) and `uav/<name>`, the
config as the attachment `config.yaml` (`config.to_dict()` as YAML) are written when the file is
opened, so a crashed run still has them; metadata `recording` (counts, clock offset) at close.

Time: one clock per file, the mission's clock (monotonic for `gs fly`, virtual for `gs sim`),
mapped to Unix-epoch nanoseconds by one offset fixed at the first record. `log_time` is when the
ground station recorded the tick (`clock.now()` in `put`, or the tick's start without a clock);
`publish_time` and the messages' `timestamp` fields are when the data was measured (a UAV
estimate's arrival stamp, the target measurement's time, the tick's deadline). The exact clock
values are also stored as doubles in `gs.*` messages, so reading back loses nothing.

Threads and crash safety: `put`/`event` only enqueue (a few microseconds); a writer thread encodes
and writes, and closes the open chunk (`Writer.flush`) at least every `recording.flush_interval_s`,
so a SIGKILLed run loses at most that much. A full queue drops records (counted, logged) rather
than block the 20 Hz loop. `read_log` walks the file's records itself (it needs only `/gs/tick`,
which is far faster than mcap's reader decoding every message), and on a file without a footer
stops at the last complete chunk.
"""

from __future__ import annotations

import atexit
import datetime
import io
import json
import logging
import math
import mmap
import queue
import struct
import threading
import time
import zlib
from array import array
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
from foxglove_schemas_protobuf.LinePrimitive_pb2 import LinePrimitive
from foxglove_schemas_protobuf.Log_pb2 import Log
from foxglove_schemas_protobuf.PoseInFrame_pb2 import PoseInFrame
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
from mcap.data_stream import ReadDataStream
from mcap.records import Attachment, Metadata
from mcap.writer import CompressionType, Writer
from mcap_protobuf.schema import build_file_descriptor_set

from groundstation import __version__
from groundstation.core.errors import RecordingError
from groundstation.core.types import UavMode
from groundstation.record.logproto import UAV_MODES
from groundstation.record.logproto import classes as _gs_classes
from groundstation.record.trace import MODE_CODES, Event, TickRecord, Trace, TraceArrays

log = logging.getLogger(__name__)

FORMAT = "gs-log/1"
LIBRARY = f"gs {__version__}"
WORLD = "world"
TICK_TOPIC = "/gs/tick"
EVENT_TOPIC = "/gs/event"
_MAGIC = b"\x89MCAP0\r\n"
_COMPRESSION = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}
_LOG_LEVEL = {"info": Log.INFO, "warning": Log.WARNING, "error": Log.ERROR}
_STOP = object()
_U64_MAX = 2**64 - 1
_GS_MODE = {m: UAV_MODES.index(m.name) if m.name in UAV_MODES else 0 for m in UavMode}


# --- small conversions at the boundary ---------------------------------------------------------


def _f64(a) -> bytes:
    return b"" if a is None else np.ascontiguousarray(a, dtype="<f8").tobytes()


def _u8(a) -> bytes:
    return np.ascontiguousarray(a, dtype=np.uint8).tobytes()


def _set_vec3(msg, v) -> None:
    msg.x, msg.y, msg.z = float(v[0]), float(v[1]), float(v[2])


def _finite_or(t: float, fallback: float) -> float:
    return t if np.isfinite(t) else fallback


@dataclass(frozen=True)
class _Clock:
    """Clock seconds → Unix-epoch nanoseconds, one offset for the whole file."""

    offset_ns: int

    def ns(self, t_s: float) -> int:
        """Epoch ns, clamped to MCAP's uint64 (a non-finite time maps to the offset itself)."""
        ns = t_s * 1e9
        if not np.isfinite(ns):
            return min(max(0, self.offset_ns), _U64_MAX)
        return min(max(0, self.offset_ns + int(round(ns))), _U64_MAX)


def _check_shapes(r: TickRecord, n: int) -> None:
    """Refuse a malformed record before any of it is written (the log stays decodable)."""
    s = r.snapshot
    want = {
        "snapshot.pos_m": (s.pos_m, (n, 3)),
        "snapshot.vel_m_s": (s.vel_m_s, (n, 3)),
        "snapshot.stamp_s": (s.stamp_s, (n,)),
        "snapshot.battery_v": (s.battery_v, (n,)),
        "active": (r.active, (n,)),
        "true_pos_m": (r.true_pos_m, (n, 3)),
        "ctrl_pos_m": (r.ctrl_pos_m, (n, 3)),
        "ctrl_vel_m_s": (r.ctrl_vel_m_s, (n, 3)),
        "target.pos_m": (r.target.pos_m, (3,)),
    }
    if r.terms is not None:
        want["terms.u_m_s2"] = (r.terms.u_m_s2, (n, 3))
    for name, (a, shape) in want.items():
        if a is not None and np.shape(a) != shape:
            raise RecordingError(f"tick {r.tick}: {name} has shape {np.shape(a)}, expected {shape}")
    if len(r.modes) != n:
        raise RecordingError(f"tick {r.tick}: {len(r.modes)} modes for {n} UAVs")


def tick_arrays_from_record(r: TickRecord, names: tuple[str, ...], msg_cls=None):
    """Encode one TickRecord as `gs.TickArrays` (the replay's source of truth)."""
    m = (msg_cls or _gs_classes().TickArrays)()
    n = len(names)
    s = r.snapshot
    _check_shapes(r, n)
    m.tick, m.t_s, m.t_track_s, m.phase, m.n_uav = int(r.tick), r.t_s, r.t_track_s, r.phase, n
    m.snapshot_t_s = s.t_s
    m.est_pos_m, m.est_vel_m_s = _f64(s.pos_m), _f64(s.vel_m_s)
    m.stamp_s, m.battery_v = _f64(s.stamp_s), _f64(s.battery_v)
    m.is_flying, m.is_locked, m.is_tumbled = _u8(s.is_flying), _u8(s.is_locked), _u8(s.is_tumbled)
    m.mode = _u8([MODE_CODES[x] for x in r.modes])
    m.active = _u8(np.asarray(r.active, bool))
    m.true_pos_m = _f64(r.true_pos_m)
    m.ctrl_pos_m, m.ctrl_vel_m_s = _f64(r.ctrl_pos_m), _f64(r.ctrl_vel_m_s)
    t = r.terms
    if t is not None:
        m.has_terms = True
        m.u_m_s2, m.pd_m_s2 = _f64(t.u_m_s2), _f64(t.pd_m_s2)
        m.ff_m_s2, m.avoid_m_s2 = _f64(t.feedforward_m_s2), _f64(t.avoidance_m_s2)
        m.h, m.e_m = _f64(t.h), _f64(t.e_m)
        m.lyapunov = float(t.lyapunov)
        m.accel_limited = _u8(t.accel_limited)
    else:
        m.lyapunov = float("nan")
    sp = r.setpoints
    if sp is not None:
        m.sp_kind = sp.kind.value
        if len(sp.names):
            sent = np.zeros(n, bool)
            p, v, a = (np.full((n, 3), np.nan) for _ in range(3))
            yaw = np.full(n, np.nan)
            idx = [names.index(x) for x in sp.names]
            sent[idx] = True
            p[idx], v[idx], a[idx], yaw[idx] = sp.pos_m, sp.vel_m_s, sp.acc_m_s2, sp.yaw_deg
            m.sp_sent = _u8(sent)
            m.sp_pos_m, m.sp_vel_m_s, m.sp_acc_m_s2, m.sp_yaw_deg = _f64(p), _f64(v), _f64(a), _f64(yaw)
    tg = r.target
    m.target_t_s, m.target_age_s, m.target_valid, m.target_reason = tg.t_s, tg.age_s, bool(tg.valid), tg.reason
    m.target_pos_m, m.target_vel_m_s, m.target_acc_m_s2 = _f64(tg.pos_m), _f64(tg.vel_m_s), _f64(tg.acc_m_s2)
    tt = r.target_true
    if tt is not None:
        m.target_true_pos_m, m.target_true_vel_m_s = _f64(tt.pos_m), _f64(tt.vel_m_s)
        m.target_true_acc_m_s2 = _f64(tt.acc_m_s2)
    m.lateness_s, m.work_s = float(r.lateness_s), float(r.work_s)
    return m


# --- writer --------------------------------------------------------------------------------------


class PackedOffsets(Mapping):
    """A chunk index's channel id → message-index offset map, as two packed arrays. The MCAP writer
    keeps every chunk's index until `finish()` writes the summary. With a chunk a second and an
    entry per channel (two per UAV), a dict of Python ints costs ~16 KB a chunk at 100 UAVs
    (~1 MB a minute of flight); packed, an entry is 10 bytes (~2 KB a chunk). Same items in the
    same order, so the file written is the same."""

    __slots__ = ("_ids", "_offsets")

    def __init__(self, offsets: Mapping[int, int]):
        self._ids = array("H", offsets.keys())
        self._offsets = array("Q", offsets.values())

    def __getitem__(self, channel_id: int) -> int:
        for i, off in zip(self._ids, self._offsets):
            if i == channel_id:
                return off
        raise KeyError(channel_id)

    def __iter__(self):
        return iter(self._ids)

    def __len__(self) -> int:
        return len(self._ids)

    def items(self):  # one pass, in order (the writer serialises them); Mapping's would look each up
        return list(zip(self._ids, self._offsets))


class McapRecorder:
    """A `Recorder` writing one MCAP file; see the module docstring. Use `open_recorder`."""

    def __init__(self, path: Path, config, names: Sequence[str], clock=None, threaded: bool = True):
        rc = config.recording
        self.path = Path(path)
        self.names = tuple(names)
        self._clock_src = clock
        self._viewer = rc.viewer_topics
        # Viewer topics at most every `viewer_period_s` of mission time: 3-D views need ~10 Hz, and
        # each tick's full data is in /gs/tick anyway (gs replay --rerun plots it at full rate).
        self._viewer_period_s = 1.0 / rc.viewer_rate_hz
        self._viewer_next_s = -math.inf
        self._flush_interval_s = rc.flush_interval_s
        self._queue: queue.Queue = queue.Queue(maxsize=rc.queue_max_records)
        self._closed = False
        self._error: BaseException | None = None
        self.dropped = 0
        self.written_ticks = 0
        self.written_events = 0
        self._clock: _Clock | None = None
        if clock is not None:
            self._clock = _Clock(time.time_ns() - int(round(clock.now() * 1e9)))
        self._prev_phase: str | None = None
        self._packed_chunks = 0
        self._prev_modes: tuple | None = None
        self._gs = _gs_classes()
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._file = open(self.path, "wb")
        except OSError as exc:
            raise RecordingError(f"{self.path}: cannot open for writing: {exc.strerror}") from None
        try:
            self._writer = Writer(self._file, chunk_size=rc.chunk_size_bytes, compression=_COMPRESSION[rc.compression])
            self._writer.start(profile="", library=LIBRARY)
            self._register_channels()
            self._write_header_records(config)
            self._writer.flush()
        except (OSError, ValueError) as exc:
            self._file.close()
            raise RecordingError(f"{self.path}: cannot start the log: {exc}") from exc
        self._threaded = threaded
        self._next_flush = time.monotonic() + self._flush_interval_s
        self._thread = None
        if threaded:
            self._thread = threading.Thread(target=self._run, name=f"mcap-writer:{self.path.name}", daemon=True)
            self._thread.start()
        atexit.register(self.close)
        log.info("recording to %s", self.path)

    # -- setup
    def _register_channels(self) -> None:
        w = self._writer
        schema_ids: dict[str, int] = {}

        def channel(topic: str, cls) -> int:
            name = cls.DESCRIPTOR.full_name
            if name not in schema_ids:
                schema_ids[name] = w.register_schema(
                    name=name, encoding="protobuf", data=build_file_descriptor_set(cls).SerializeToString()
                )
            return w.register_channel(topic=topic, message_encoding="protobuf", schema_id=schema_ids[name])

        g = self._gs
        self._ch: dict[str, int] = {
            TICK_TOPIC: channel(TICK_TOPIC, g.TickArrays),
            EVENT_TOPIC: channel(EVENT_TOPIC, g.Event),
            "/gs/transition": channel("/gs/transition", g.Transition),
            "/events": channel("/events", Log),
        }
        if self._viewer:
            self._ch["/swarm/status"] = channel("/swarm/status", g.SwarmStatus)
            for n in self.names:
                self._ch[f"/{n}/pose"] = channel(f"/{n}/pose", PoseInFrame)
                self._ch[f"/{n}/status"] = channel(f"/{n}/status", g.UavStatus)
            for topic in ("/target/pose", "/formation/centre"):
                self._ch[topic] = channel(topic, PoseInFrame)
            self._ch["/tf"] = channel("/tf", FrameTransforms)
            self._ch["/formation/scene"] = channel("/formation/scene", SceneUpdate)
        self._seq = dict.fromkeys(self._ch.values(), 0)

    def _write_header_records(self, config) -> None:
        now_ns = time.time_ns()
        cfg = config.to_dict()
        self._writer.add_metadata(
            "session",
            {
                "format": FORMAT,
                "gs_version": __version__,
                "names": json.dumps(list(self.names)),
                "n_uav": str(len(self.names)),
                "mode_codes": json.dumps([m.value for m in MODE_CODES]),
                "config_name": str(cfg.get("name", "")),
                "rate_hz": str(cfg.get("scheduler", {}).get("rate_hz", "")),
                "created_utc": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
            },
        )
        for n in self.names:
            u = (cfg.get("uavs") or {}).get(n) or {}
            self._writer.add_metadata(
                f"uav/{n}", {k: json.dumps(u[k]) for k in ("uri", "type", "initial_pos_m") if k in u}
            )
        self._writer.add_attachment(
            create_time=now_ns,
            log_time=now_ns,
            name="config.yaml",
            media_type="application/yaml",
            data=yaml.safe_dump(cfg, sort_keys=False).encode(),
        )

    # -- Recorder protocol (tick thread)
    def put(self, record: TickRecord) -> None:
        """Enqueue one tick; never blocks. The record must not be changed afterwards."""
        self._enqueue(("tick", record, self._now(record.t_s + record.lateness_s)))

    def event(self, event: Event) -> None:
        self._enqueue(("event", event, self._now(event.t_s)))

    def close(self) -> None:
        """Write what is queued, finish the file (summary, footer). Raises RecordingError if writing
        failed during the run (the file then holds everything up to the failure)."""
        if self._closed:
            return
        self._closed = True
        atexit.unregister(self.close)
        if self._thread is not None:
            self._queue.put(_STOP)
            self._thread.join()
        try:
            self._writer.add_metadata(
                "recording",
                {
                    "ticks": str(self.written_ticks),
                    "events": str(self.written_events),
                    "dropped": str(self.dropped),
                    "epoch_offset_ns": str(self._clock.offset_ns if self._clock else ""),
                    "error": repr(self._error) if self._error else "",
                },
            )
            self._writer.finish()
        except (OSError, ValueError) as exc:
            self._error = self._error or exc
        finally:
            self._file.close()
        if self.dropped:
            log.warning("%s: %d records were dropped (writer too slow)", self.path, self.dropped)
        if self._error is not None:
            raise RecordingError(f"{self.path}: writing failed: {self._error}") from self._error
        log.info("log written: %s (%d ticks, %d events)", self.path, self.written_ticks, self.written_events)

    def __enter__(self) -> McapRecorder:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def _now(self, fallback_t_s: float) -> float:
        return self._clock_src.now() if self._clock_src is not None else fallback_t_s

    def _enqueue(self, item) -> None:
        if self._closed:
            raise RecordingError(f"{self.path}: put after close")
        if not self._threaded:  # inline (benchmarks, tools): write now, flush on the same schedule
            if self._error is None:
                self._write(item)
                if time.monotonic() >= self._next_flush:
                    self._flush()
                    self._next_flush = time.monotonic() + self._flush_interval_s
            return
        try:
            self._queue.put_nowait(item)
        except queue.Full:
            self.dropped += 1
            if self.dropped == 1:
                log.error("%s: recording queue full, dropping records", self.path)

    # -- writer thread
    def _run(self) -> None:
        next_flush = time.monotonic() + self._flush_interval_s
        dirty = False
        while True:
            try:
                item = self._queue.get(timeout=max(0.0, next_flush - time.monotonic()))
            except queue.Empty:
                item = None
            if item is _STOP:
                break
            if item is not None and self._error is None:
                try:
                    self._write(item)
                    dirty = True
                except Exception as exc:  # noqa: BLE001 - the thread must live on to finish the file
                    log.exception("%s: cannot write a %s record; recording stops here", self.path, item[0])
                    self._error = exc
            if time.monotonic() >= next_flush:
                if dirty and self._error is None:
                    try:
                        self._flush()
                    except OSError as exc:
                        log.exception("%s: flush failed", self.path)
                        self._error = exc
                    dirty = False
                next_flush = time.monotonic() + self._flush_interval_s

    def _flush(self) -> None:
        """Close the chunk, write it out, and pack the chunk indexes the writer keeps until finish."""
        self._writer.flush()
        indexes = getattr(self._writer, "_Writer__chunk_indices", None)  # mcap keeps these for the summary
        if indexes is None:
            return
        for ci in indexes[self._packed_chunks :]:
            ci.message_index_offsets = PackedOffsets(ci.message_index_offsets)
        self._packed_chunks = len(indexes)

    def _add(self, topic: str, msg, log_ns: int, pub_ns: int) -> None:
        cid = self._ch[topic]
        self._seq[cid] += 1
        self._writer.add_message(
            cid, log_time=log_ns, data=msg.SerializeToString(), publish_time=pub_ns, sequence=self._seq[cid]
        )

    def _ensure_clock(self, t_s: float) -> _Clock:
        if self._clock is None:
            self._clock = _Clock(time.time_ns() - (int(round(t_s * 1e9)) if np.isfinite(t_s * 1e9) else 0))
        return self._clock

    def _write(self, item) -> None:
        kind, obj, t_rec = item
        clk = self._ensure_clock(t_rec)
        if kind == "tick":
            self._write_tick(obj, clk.ns(t_rec), clk)
            self.written_ticks += 1
        else:
            self._write_event(obj, clk.ns(t_rec), clk)
            self.written_events += 1

    def _write_event(self, e: Event, log_ns: int, clk: _Clock) -> None:
        pub = clk.ns(e.t_s)
        m = self._gs.Event(t_s=e.t_s, kind=e.kind, uav=e.uav or "", message=e.message, level=e.level)
        m.timestamp.FromNanoseconds(pub)
        self._add(EVENT_TOPIC, m, log_ns, pub)
        lg = Log(level=_LOG_LEVEL.get(e.level, Log.UNKNOWN), message=f"{e.kind}: {e.message}", name=e.uav or "gs")
        lg.timestamp.FromNanoseconds(pub)
        self._add("/events", lg, log_ns, pub)

    def _write_tick(self, r: TickRecord, log_ns: int, clk: _Clock) -> None:
        pub = clk.ns(r.t_s)
        self._add(TICK_TOPIC, tick_arrays_from_record(r, self.names, self._gs.TickArrays), log_ns, pub)
        self._write_transitions(r, log_ns, pub)
        if self._viewer and r.t_s >= self._viewer_next_s - 1e-9:
            self._viewer_next_s = max(self._viewer_next_s, r.t_s) + self._viewer_period_s
            self._write_viewer(r, log_ns, pub, clk)

    def _write_transitions(self, r: TickRecord, log_ns: int, pub: int) -> None:
        modes = tuple(m.value for m in r.modes)
        changes = []
        if r.phase != self._prev_phase:
            changes.append(("", self._prev_phase or "", r.phase))
        if self._prev_modes is not None:
            changes += [(n, a, b) for n, a, b in zip(self.names, self._prev_modes, modes) if a != b]
        else:
            changes += [(n, "", b) for n, b in zip(self.names, modes)]
        self._prev_phase, self._prev_modes = r.phase, modes
        for uav, a, b in changes:
            m = self._gs.Transition(t_s=r.t_s, uav=uav, from_state=a, to_state=b)
            m.timestamp.FromNanoseconds(pub)
            self._add("/gs/transition", m, log_ns, pub)

    def _write_viewer(self, r: TickRecord, log_ns: int, pub: int, clk: _Clock) -> None:
        g = self._gs
        s = r.snapshot
        active = np.asarray(r.active, bool)
        tf = FrameTransforms()
        sp_idx = {}
        if r.setpoints is not None:
            sp_idx = {n: k for k, n in enumerate(r.setpoints.names)}
        for i, name in enumerate(self.names):
            p = s.pos_m[i]
            meas = clk.ns(_finite_or(float(s.stamp_s[i]), r.t_s))
            st = g.UavStatus(
                uav=name,
                mode=_GS_MODE[r.modes[i]],
                active=bool(active[i]),
                battery_v=float(s.battery_v[i]),
                link_age_s=float(s.t_s - s.stamp_s[i]),
                is_flying=bool(s.is_flying[i]),
            )
            st.timestamp.FromNanoseconds(meas)
            _set_vec3(st.position_m, p)
            _set_vec3(st.velocity_m_s, s.vel_m_s[i])
            k = sp_idx.get(name)
            if k is not None:
                _set_vec3(st.setpoint_pos_m, r.setpoints.pos_m[k])
                _set_vec3(st.setpoint_vel_m_s, r.setpoints.vel_m_s[k])
            else:
                _set_vec3(st.setpoint_pos_m, (np.nan,) * 3)
                _set_vec3(st.setpoint_vel_m_s, (np.nan,) * 3)
            if r.terms is not None:
                _set_vec3(st.u_m_s2, r.terms.u_m_s2[i])
                st.error_m = float(np.linalg.norm(r.terms.e_m[i])) if active[i] else float("nan")
                st.accel_limited = bool(r.terms.accel_limited[i])
            else:
                st.error_m = float("nan")
            self._add(f"/{name}/status", st, log_ns, meas)
            if not np.all(np.isfinite(p)):
                continue
            pose = PoseInFrame(frame_id=WORLD)
            pose.timestamp.FromNanoseconds(meas)
            _set_vec3(pose.pose.position, p)
            pose.pose.orientation.w = 1.0
            self._add(f"/{name}/pose", pose, log_ns, meas)
            t = tf.transforms.add(parent_frame_id=WORLD, child_frame_id=name)
            t.timestamp.FromNanoseconds(meas)
            _set_vec3(t.translation, p)
            t.rotation.w = 1.0
        tg = r.target
        if np.all(np.isfinite(tg.pos_m)):
            t_meas = clk.ns(_finite_or(tg.t_s - tg.age_s, r.t_s))
            pose = PoseInFrame(frame_id=WORLD)
            pose.timestamp.FromNanoseconds(t_meas)
            _set_vec3(pose.pose.position, tg.pos_m)
            pose.pose.orientation.w = 1.0
            self._add("/target/pose", pose, log_ns, t_meas)
            t = tf.transforms.add(parent_frame_id=WORLD, child_frame_id="target")
            t.timestamp.FromNanoseconds(t_meas)
            _set_vec3(t.translation, tg.pos_m)
            t.rotation.w = 1.0
        if len(tf.transforms):
            self._add("/tf", tf, log_ns, pub)
        pts = s.pos_m[active] if active.any() else np.zeros((0, 3))
        pts = pts[np.all(np.isfinite(pts), axis=1)]
        centre = pts.mean(axis=0) if len(pts) else np.full(3, np.nan)
        if len(pts) > 1:
            d = np.linalg.norm(pts[:, None, :] - pts[None, :, :], axis=2)
            min_d = float(d[np.triu_indices(len(pts), 1)].min())
        else:
            min_d = float("nan")
        sw = g.SwarmStatus(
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
        sw.timestamp.FromNanoseconds(pub)
        _set_vec3(sw.centroid_m, centre)
        self._add("/swarm/status", sw, log_ns, pub)
        if len(pts):
            pose = PoseInFrame(frame_id=WORLD)
            pose.timestamp.FromNanoseconds(pub)
            _set_vec3(pose.pose.position, centre)
            pose.pose.orientation.w = 1.0
            self._add("/formation/centre", pose, log_ns, pub)
            scene = SceneUpdate()
            ent = scene.entities.add(frame_id=WORLD, id="formation")
            ent.timestamp.FromNanoseconds(pub)
            line = ent.lines.add(type=LinePrimitive.LINE_LOOP, thickness=0.01)
            line.pose.orientation.w = 1.0
            line.color.g, line.color.a = 0.8, 1.0
            for p in pts:
                q = line.points.add()
                q.x, q.y, q.z = float(p[0]), float(p[1]), float(p[2])
            if np.all(np.isfinite(tg.pos_m)):
                sph = ent.spheres.add()
                _set_vec3(sph.pose.position, tg.pos_m)
                sph.pose.orientation.w = 1.0
                sph.size.x = sph.size.y = sph.size.z = 0.2
                sph.color.r, sph.color.a = 0.9, 0.8
            self._add("/formation/scene", scene, log_ns, pub)


def open_recorder(path: str | Path, config, names: Iterable[str], *, clock=None, threaded: bool = True) -> McapRecorder:
    """Start writing `path` (parents created). `config`: the run's Config; `names`: the UAVs in
    snapshot order; `clock`: the mission's Clock, for log times (optional, see module docstring);
    `threaded=False` writes inside put/event (benchmarks and tools, not the 20 Hz loop)."""
    return McapRecorder(Path(path), config, tuple(names), clock, threaded)


# --- reader --------------------------------------------------------------------------------------

_OP_HEADER, _OP_FOOTER, _OP_SCHEMA, _OP_CHANNEL, _OP_MESSAGE, _OP_CHUNK = 0x01, 0x02, 0x03, 0x04, 0x05, 0x06
_OP_ATTACHMENT, _OP_METADATA, _OP_DATA_END = 0x09, 0x0C, 0x0F
_REC = struct.Struct("<BQ")
_MSG = struct.Struct("<HIQQ")
_CHUNK_HEAD = struct.Struct("<QQQII")


@dataclass
class _Scan:
    topics_wanted: frozenset
    channels: dict  # channel id -> topic
    payloads: dict  # topic -> list of bytes
    metadata: dict
    attachments: dict
    complete: bool = False
    bad_chunks: int = 0
    first_publish_ns: dict = None  # topic -> publish time of its first message


def _prefixed_str(buf, off: int) -> tuple[str, int]:
    (n,) = struct.unpack_from("<I", buf, off)
    return bytes(buf[off + 4 : off + 4 + n]).decode(), off + 4 + n


def _decompress(compression: str, data, size: int) -> bytes:
    if compression == "zstd":
        import zstandard

        return zstandard.ZstdDecompressor().decompress(data, max_output_size=size)
    if compression == "lz4":
        import lz4.frame

        return lz4.frame.decompress(data)
    if compression == "":
        return bytes(data)
    raise RecordingError(f"unsupported chunk compression {compression!r}")


def _scan_records(buf, start: int, end: int, scan: _Scan) -> None:
    """Messages, channels and schemas in buf[start:end] (a chunk's records, or top-level)."""
    off = start
    channels, wanted, payloads = scan.channels, scan.topics_wanted, scan.payloads
    while off + 9 <= end:
        op, length = _REC.unpack_from(buf, off)
        body = off + 9
        nxt = body + length
        if nxt > end:
            return
        if op == _OP_MESSAGE:
            topic = channels.get(struct.unpack_from("<H", buf, body)[0])
            if topic is not None:
                lst = payloads[topic]
                if not lst:
                    scan.first_publish_ns[topic] = _MSG.unpack_from(buf, body)[3]
                lst.append(bytes(buf[body + 22 : nxt]))
        elif op == _OP_CHANNEL:
            cid, _schema_id = struct.unpack_from("<HH", buf, body)
            topic, _ = _prefixed_str(buf, body + 4)
            if topic in wanted:
                channels[cid] = topic
        off = nxt


def _scan_file(path: Path, topics: Iterable[str]) -> _Scan:
    scan = _Scan(frozenset(topics), {}, {t: [] for t in topics}, {}, {}, first_publish_ns={})
    try:
        f = open(path, "rb")
    except OSError as exc:
        raise RecordingError(f"{path}: cannot open: {exc.strerror}") from None
    with f:
        size = path.stat().st_size
        if size < len(_MAGIC) or f.read(len(_MAGIC)) != _MAGIC:
            raise RecordingError(f"{path}: not an MCAP file")
        error = None
        with mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ) as mm:
            buf = memoryview(mm)
            try:
                _walk(buf, size, scan, path)
            except RecordingError as exc:
                error = str(exc)
            except Exception as exc:  # noqa: BLE001 - corrupt bytes can break any parser; ends here
                # (leaving the except block frees the traceback, whose frames hold views of the map)
                error = f"{path}: corrupt log ({type(exc).__name__}: {exc})"
            finally:
                buf.release()
    if error:
        raise RecordingError(error)
    return scan


def _walk(buf, size: int, scan: _Scan, path: Path) -> None:
    off = len(_MAGIC)
    while off + 9 <= size:
        op, length = _REC.unpack_from(buf, off)
        body = off + 9
        nxt = body + length
        if nxt > size:
            log.warning(
                "%s: truncated record at byte %d (no footer: the writer did not finish); "
                "reading up to the last complete chunk",
                path,
                off,
            )
            return
        if op == _OP_CHUNK:
            _start, _end, usize, crc, clen = _CHUNK_HEAD.unpack_from(buf, body)
            p = body + _CHUNK_HEAD.size
            compression = bytes(buf[p : p + clen]).decode()
            p += clen
            (rlen,) = struct.unpack_from("<Q", buf, p)
            data = _decompress(compression, buf[p + 8 : p + 8 + rlen], usize)
            if crc and zlib.crc32(data) != crc:
                scan.bad_chunks += 1
                log.warning("%s: chunk at byte %d fails its CRC; skipped", path, off)
            else:
                _scan_records(data, 0, len(data), scan)
        elif op in (_OP_MESSAGE, _OP_CHANNEL):
            _scan_records(buf, off, nxt, scan)
        elif op == _OP_METADATA:
            md = Metadata.read(ReadDataStream(io.BytesIO(bytes(buf[body:nxt]))))
            scan.metadata[md.name] = dict(md.metadata)
        elif op == _OP_ATTACHMENT:
            at = Attachment.read(ReadDataStream(io.BytesIO(bytes(buf[body:nxt]))))
            scan.attachments[at.name] = at.data
        elif op in (_OP_DATA_END, _OP_FOOTER):
            scan.complete = True
            return
        off = nxt
    log.warning("%s: no footer (the writer did not finish); read up to the last complete chunk", path)


_TICK_F64 = {  # TraceArrays field -> (TickArrays field, per-tick shape with n = N)
    "est_pos_m": ("est_pos_m", "n3"),
    "est_vel_m_s": ("est_vel_m_s", "n3"),
    "stamp_s": ("stamp_s", "n"),
    "battery_v": ("battery_v", "n"),
    "true_pos_m": ("true_pos_m", "n3"),
    "ctrl_pos_m": ("ctrl_pos_m", "n3"),
    "ctrl_vel_m_s": ("ctrl_vel_m_s", "n3"),
    "u_m_s2": ("u_m_s2", "n3"),
    "pd_m_s2": ("pd_m_s2", "n3"),
    "ff_m_s2": ("ff_m_s2", "n3"),
    "avoid_m_s2": ("avoid_m_s2", "n3"),
    "h": ("h", "n3"),
    "e_m": ("e_m", "n3"),
    "sp_pos_m": ("sp_pos_m", "n3"),
    "sp_vel_m_s": ("sp_vel_m_s", "n3"),
    "sp_acc_m_s2": ("sp_acc_m_s2", "n3"),
    "target_pos_m": ("target_pos_m", "3"),
    "target_vel_m_s": ("target_vel_m_s", "3"),
    "target_acc_m_s2": ("target_acc_m_s2", "3"),
    "target_true_pos_m": ("target_true_pos_m", "3"),
    "target_true_vel_m_s": ("target_true_vel_m_s", "3"),
    "target_true_acc_m_s2": ("target_true_acc_m_s2", "3"),
}
_TICK_SCALARS = ("t_s", "t_track_s", "lyapunov", "target_age_s", "lateness_s", "work_s")


DECODE_BLOCK_TICKS = 256  # ticks decoded per block into the preallocated arrays


def _decode_ticks(payloads: list[bytes | None], n: int) -> dict[str, np.ndarray]:
    """Decode `gs.TickArrays` messages into per-field arrays (K, ...). Consumes `payloads`: each
    entry is released once decoded, and the arrays are preallocated and filled block by block, so
    the peak is about the raw payloads plus the arrays (not several copies of either)."""
    cls = _gs_classes().TickArrays
    dims = {"n3": (n, 3), "n": (n,), "3": (3,)}
    nan_bytes = {k: np.full(d, np.nan).tobytes() for k, d in dims.items()}
    k_all = len(payloads)
    out = {name: np.empty((k_all, *dims[shape])) for name, shape in _TICK_F64.values()}
    out["mode_raw"] = np.empty((k_all, n), np.uint8)
    out["active"] = np.empty((k_all, n), bool)
    for name in _TICK_SCALARS:
        out[name] = np.empty(k_all)
    phases, valid = [], np.empty(k_all, bool)
    for k0 in range(0, k_all, DECODE_BLOCK_TICKS):
        k1 = min(k0 + DECODE_BLOCK_TICKS, k_all)
        f64 = {name: bytearray() for name, _ in _TICK_F64.values()}
        u8 = {"mode": bytearray(), "active": bytearray()}
        for k in range(k0, k1):
            m = cls.FromString(payloads[k])
            payloads[k] = None
            if m.n_uav != n:
                raise RecordingError(f"tick {m.tick}: {m.n_uav} UAVs, the log's session says {n}")
            for name, shape in _TICK_F64.values():
                f64[name] += getattr(m, name) or nan_bytes[shape]
            u8["mode"] += m.mode
            u8["active"] += m.active
            for name in _TICK_SCALARS:
                out[name][k] = getattr(m, name)
            phases.append(m.phase)
            valid[k] = m.target_valid
        for name, shape in _TICK_F64.values():
            out[name][k0:k1] = np.frombuffer(f64[name], "<f8").reshape((k1 - k0, *dims[shape]))
        out["mode_raw"][k0:k1] = np.frombuffer(u8["mode"], np.uint8).reshape(k1 - k0, n)
        out["active"][k0:k1] = np.frombuffer(u8["active"], np.uint8).reshape(k1 - k0, n).astype(bool)
    out["phase"] = np.asarray(phases, dtype=str)
    out["target_valid"] = valid
    return out


def _decode_events(payloads: list[bytes]) -> tuple[Event, ...]:
    cls = _gs_classes().Event
    out = []
    for raw in payloads:
        m = cls.FromString(raw)
        out.append(Event(t_s=m.t_s, kind=m.kind, uav=m.uav or None, message=m.message, level=m.level))
    return tuple(out)


def read_log(path: str | Path) -> tuple[TraceArrays, dict, dict]:
    """Read a log back into `(TraceArrays, config_dict, metadata)`.

    The arrays equal those the run's in-memory `Trace` produced (residual = k1 e + k2 h with the
    logged config's gains). A file without a footer (a crashed writer) is read up to its last
    complete chunk. `metadata`: the file's metadata records by name, plus `read` =
    {complete: "true"/"false", bad_chunks: "0"}.
    """
    path = Path(path)
    try:
        return _read_log(path)
    except RecordingError:
        raise
    except Exception as exc:  # noqa: BLE001 - a corrupt record that passed the scan (no CRC)
        raise RecordingError(f"{path}: corrupt log ({type(exc).__name__}: {exc})") from None


def _read_log(path: Path) -> tuple[TraceArrays, dict, dict]:
    scan = _scan_file(path, (TICK_TOPIC, EVENT_TOPIC))
    session = scan.metadata.get("session")
    if session is None or session.get("format") != FORMAT:
        raise RecordingError(f"{path}: not a gs flight log (metadata 'session' with format {FORMAT} missing)")
    if "config.yaml" not in scan.attachments:
        raise RecordingError(f"{path}: the attachment config.yaml is missing")
    config_dict = yaml.safe_load(scan.attachments["config.yaml"].decode())
    names = tuple(json.loads(session["names"]))
    events = _decode_events(scan.payloads[EVENT_TOPIC])
    ticks = scan.payloads[TICK_TOPIC]
    metadata = {**scan.metadata, "read": {"complete": str(scan.complete).lower(), "bad_chunks": str(scan.bad_chunks)}}
    ctl = config_dict.get("controller", {})
    k1, k2 = float(ctl.get("k1", 1.0)), float(ctl.get("k2", 1.0))
    if not ticks:
        empty = Trace(names, k1=k1, k2=k2)
        for e in events:
            empty.event(e)
        return empty.arrays(), config_dict, metadata
    a = _decode_ticks(ticks, len(names))
    # the file's one clock: publish_time(tick) = offset + t_s (also for a crashed log without "recording")
    metadata["read"]["epoch_offset_ns"] = str(scan.first_publish_ns[TICK_TOPIC] - int(round(a["t_s"][0] * 1e9)))
    logged_modes = json.loads(session["mode_codes"])
    try:
        remap = np.array([MODE_CODES[UavMode(v)] for v in logged_modes], dtype=np.int64)
    except ValueError as exc:
        raise RecordingError(f"{path}: unknown UAV mode in the log: {exc}") from None
    arrays = TraceArrays(
        names=names,
        t_s=a["t_s"],
        t_track_s=a["t_track_s"],
        phase=a["phase"],
        est_pos_m=a["est_pos_m"],
        est_vel_m_s=a["est_vel_m_s"],
        stamp_s=a["stamp_s"],
        battery_v=a["battery_v"],
        true_pos_m=a["true_pos_m"],
        mode=remap[a["mode_raw"]],
        active=a["active"],
        ctrl_pos_m=a["ctrl_pos_m"],
        ctrl_vel_m_s=a["ctrl_vel_m_s"],
        u_m_s2=a["u_m_s2"],
        pd_m_s2=a["pd_m_s2"],
        ff_m_s2=a["ff_m_s2"],
        avoid_m_s2=a["avoid_m_s2"],
        lyapunov=a["lyapunov"],
        residual=k1 * a["e_m"] + k2 * a["h"],
        sp_pos_m=a["sp_pos_m"],
        sp_vel_m_s=a["sp_vel_m_s"],
        sp_acc_m_s2=a["sp_acc_m_s2"],
        target_pos_m=a["target_pos_m"],
        target_vel_m_s=a["target_vel_m_s"],
        target_acc_m_s2=a["target_acc_m_s2"],
        target_valid=a["target_valid"],
        target_age_s=a["target_age_s"],
        target_true_pos_m=a["target_true_pos_m"],
        target_true_vel_m_s=a["target_true_vel_m_s"],
        target_true_acc_m_s2=a["target_true_acc_m_s2"],
        lateness_s=a["lateness_s"],
        work_s=a["work_s"],
        events=events,
    )
    return arrays, config_dict, metadata


def read_controller_terms(path: str | Path) -> dict[str, np.ndarray]:
    """The logged controller terms not in TraceArrays (h, e_m, accel_limited, has_terms), for
    `gs replay --recompute`."""
    path = Path(path)
    scan = _scan_file(path, (TICK_TOPIC,))
    session = scan.metadata.get("session") or {}
    n = len(json.loads(session.get("names", "[]")))
    cls = _gs_classes().TickArrays
    nan3 = np.full((n, 3), np.nan)
    h, e, lim, has = [], [], [], []
    for raw in scan.payloads[TICK_TOPIC]:
        m = cls.FromString(raw)
        has.append(m.has_terms)
        h.append(np.frombuffer(m.h, "<f8").reshape(n, 3) if m.h else nan3)
        e.append(np.frombuffer(m.e_m, "<f8").reshape(n, 3) if m.e_m else nan3)
        lim.append(np.frombuffer(m.accel_limited, np.uint8).astype(bool) if m.accel_limited else np.zeros(n, bool))
    k = len(has)
    return {
        "h": np.array(h).reshape(k, n, 3),
        "e_m": np.array(e).reshape(k, n, 3),
        "accel_limited": np.array(lim).reshape(k, n),
        "has_terms": np.array(has, bool),
    }


def log_info(path: str | Path) -> dict[str, Any]:
    """Topics and message counts of a log (for tests and `gs replay` diagnostics)."""
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    if summary is None:
        raise RecordingError(f"{path}: no summary (unfinished log)")
    counts = summary.statistics.channel_message_counts if summary.statistics else {}
    return {
        ch.topic: {"schema": summary.schemas[ch.schema_id].name, "messages": counts.get(cid, 0)}
        for cid, ch in summary.channels.items()
    }
