"""The MCAP flight-log writer: `McapRecorder`, a `Recorder` (see layout for what the file holds).

Threads and crash safety: `put`/`event` only enqueue (a few microseconds); a writer thread encodes
and writes, and closes the open chunk (`Writer.flush`) at least every `recording.flush_interval_s`,
so a SIGKILLed run loses at most that much. A full queue drops records (counted, logged) rather
than block the 20 Hz loop.
"""

from __future__ import annotations

import atexit
import datetime
import json
import logging
import math
import queue
import threading
import time
from array import array
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import yaml
from foxglove_schemas_protobuf.Log_pb2 import Log
from mcap.writer import CompressionType, Writer
from mcap_protobuf.schema import build_file_descriptor_set

from groundstation import __version__
from groundstation.core.errors import RecordingError
from groundstation.core.records import MODE_CODES, Event, TickRecord
from groundstation.record.layout import EVENT_LOG_TOPIC, EVENT_TOPIC, FORMAT, LIBRARY, TICK_TOPIC, TRANSITION_TOPIC
from groundstation.record.logproto import classes as _gs_classes
from groundstation.record.tick_codec import TickEncoder
from groundstation.record.viewer_topics import event_log, viewer_channels, write_viewer

log = logging.getLogger(__name__)

_COMPRESSION = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}
_STOP = object()
_U64_MAX = 2**64 - 1
# mcap's Writer keeps every chunk's index until finish() writes the summary, and offers no public
# way to reach them: `_flush` packs them through this private attribute (see PackedOffsets). That
# is why pyproject pins mcap exactly; a release that renames it leaves the indexes unpacked (the
# file is still right, but memory grows ~1 MB a minute at 100 UAVs) and logs a warning.
_CHUNK_INDICES = "_Writer__chunk_indices"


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
        self._encode = TickEncoder(self.names, self._gs.TickArrays)
        self._start_file(config)
        self._threaded = threaded
        self._next_flush = time.monotonic() + self._flush_interval_s
        self._thread = None
        if threaded:
            self._thread = threading.Thread(target=self._run, name=f"mcap-writer:{self.path.name}", daemon=True)
            self._thread.start()
        atexit.register(self.close)
        log.info("recording to %s", self.path)

    # -- setup
    def _start_file(self, config) -> None:
        rc = config.recording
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
        topics = [(TICK_TOPIC, g.TickArrays), (EVENT_TOPIC, g.Event), (TRANSITION_TOPIC, g.Transition)]
        topics.append((EVENT_LOG_TOPIC, Log))
        if self._viewer:
            topics += viewer_channels(self.names, g)
        self._ch: dict[str, int] = {topic: channel(topic, cls) for topic, cls in topics}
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
        indexes = getattr(self._writer, _CHUNK_INDICES, None)  # private: see _CHUNK_INDICES
        if indexes is None:
            if self._packed_chunks == 0:
                log.warning("%s: this mcap keeps no %s; chunk indexes stay unpacked", self.path, _CHUNK_INDICES)
                self._packed_chunks = -1  # warned once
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
        self._add(EVENT_LOG_TOPIC, event_log(e, pub), log_ns, pub)

    def _write_tick(self, r: TickRecord, log_ns: int, clk: _Clock) -> None:
        pub = clk.ns(r.t_s)
        self._add(TICK_TOPIC, self._encode(r), log_ns, pub)
        self._write_transitions(r, log_ns, pub)
        if self._viewer and r.t_s >= self._viewer_next_s - 1e-9:
            self._viewer_next_s = max(self._viewer_next_s, r.t_s) + self._viewer_period_s
            write_viewer(lambda topic, m, t_ns: self._add(topic, m, log_ns, t_ns), self._gs, r, self.names, pub, clk.ns)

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
            self._add(TRANSITION_TOPIC, m, log_ns, pub)


def open_recorder(path: str | Path, config, names: Iterable[str], *, clock=None, threaded: bool = True) -> McapRecorder:
    """Start writing `path` (parents created). `config`: the run's Config; `names`: the UAVs in
    snapshot order; `clock`: the mission's Clock, for log times (optional, see layout);
    `threaded=False` writes inside put/event (benchmarks and tools, not the 20 Hz loop)."""
    return McapRecorder(Path(path), config, tuple(names), clock, threaded)
