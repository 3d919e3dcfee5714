"""The MCAP flight-log writer: `McapRecorder`, a `Recorder` (see layout for what the file holds).

Blocks: the recorder collects the ticks (and events) of one flush interval and writes them as one
block: `/gs/tick` as one `gs.TickBlock` (the ticks column-wise), the events and transitions, in
one chunk; the viewer topics of the same ticks, encoded all at once with numpy
(viewer_topics), in a second chunk (so `gs replay` never decompresses them). A block closes when
`recording.flush_interval_s` of wall time has passed since the last one (what bounds the loss on a
crash), or near `chunk_size_bytes`; in virtual time (`gs sim`) that is mostly the size.

Threads and crash safety: `put`/`event` only enqueue (a few microseconds); a writer thread
encodes and writes each block and flushes it to the OS, at least every `flush_interval_s`, so a
SIGKILLed run loses at most that much. A full queue drops records (counted, logged) rather than
block the 20 Hz loop. `threaded=False` (gs sim, benchmarks, tools) writes on the caller's thread
on the same schedule.
"""

from __future__ import annotations

import atexit
import datetime
import json
import logging
import math
import queue
import struct
import threading
import time
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import yaml
from foxglove_schemas_protobuf.Log_pb2 import Log

from groundstation import __version__
from groundstation.core.errors import RecordingError
from groundstation.core.records import MODE_CODES, MODES_BY_CODE, Event, TickRecord
from groundstation.record.layout import EVENT_LOG_TOPIC, EVENT_TOPIC, FORMAT, LIBRARY, TICK_TOPIC, TRANSITION_TOPIC
from groundstation.record.logproto import classes as _gs_classes
from groundstation.record.mcapfile import MESSAGE_HEAD_SIZE, OP_MESSAGE, McapFile
from groundstation.record.schema import TICK_FIELDS
from groundstation.record.tick_codec import block_columns, encode_block
from groundstation.record.viewer_topics import ViewerChannels, event_log, viewer_channels, viewer_records

log = logging.getLogger(__name__)

_COMPRESSION = {"zstd": "zstd", "lz4": "lz4", "none": ""}
# zstd level 2: on byte-plane tick blocks as small as level 3 within ~2 %, and at 100 UAVs
# ~0.1 ms of CPU per tick cheaper (tools/bench_logging.py --recording)
_ZSTD_LEVEL = 2
_VIEWER_ZSTD_LEVEL = 1  # the viewer chunks: < 1 % larger than at level 2, a quarter cheaper
_STOP = object()
_U64_MAX = 2**64 - 1
_HEAD = struct.Struct("<BQHIQQ")


def file_descriptor_set(cls) -> bytes:
    """A protobuf message class's schema as MCAP stores it: the serialized FileDescriptorSet of its
    file and every file it depends on, dependencies first (depth first, each once). The bytes of
    mcap_protobuf's `build_file_descriptor_set`, without importing the mcap package (~25 ms of
    gs sim's start)."""
    from google.protobuf.descriptor_pb2 import FileDescriptorSet

    out = FileDescriptorSet()
    seen: set[str] = set()

    def add(fd) -> None:
        for dep in fd.dependencies:
            if dep.name not in seen:
                seen.add(dep.name)
                add(dep)
        fd.CopyToProto(out.file.add())

    add(cls.DESCRIPTOR.file)
    return out.SerializeToString()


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

    def ns_array(self, t_s) -> np.ndarray:
        """`ns` of every element (uint64 array of the same shape)."""
        t = np.asarray(t_s, np.float64)
        if not 0 <= self.offset_ns < 4e18:  # a clock far from the epoch: one at a time
            return np.array([self.ns(x) for x in t.ravel().tolist()], np.uint64).reshape(t.shape)
        with np.errstate(over="ignore", invalid="ignore"):
            ns = t * 1e9
            ok = np.abs(ns) < 4e18  # False for NaN/inf too
        out = self.offset_ns + np.rint(np.where(ok, ns, 0.0)).astype(np.int64)
        out = np.maximum(out, 0).astype(np.uint64)
        if not ok.all():
            for idx in zip(*np.nonzero(~ok)):
                out[idx] = self.ns(float(t[idx]))
        return out


def _tick_bytes(n: int) -> int:
    """A tick's bytes in a block (its array and number columns), for the chunk size limit."""
    return (
        sum(int(np.prod(f.dims(n), dtype=np.int64)) * (8 if f.kind in ("f64", "u64") else 1) for f in TICK_FIELDS) + 16
    )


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
        self._block_max_ticks = max(1, rc.chunk_size_bytes // _tick_bytes(len(self.names)))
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
        self._prev_modes: np.ndarray | None = None
        self._pending: list = []  # (kind, obj, t_rec) of the open block
        self._pending_ticks = 0
        self._gs = _gs_classes()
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
            self._mcap = McapFile(
                self._file, library=LIBRARY, compression=_COMPRESSION[rc.compression], level=_ZSTD_LEVEL
            )
            self._register_channels()
            self._write_header_records(config)
            self._mcap.flush()
        except (OSError, ValueError) as exc:
            self._file.close()
            raise RecordingError(f"{self.path}: cannot start the log: {exc}") from exc

    def _register_channels(self) -> None:
        w = self._mcap

        def channel(topic: str, cls) -> int:
            sid = w.schema(cls.DESCRIPTOR.full_name, "protobuf", file_descriptor_set(cls))
            return w.channel(topic, sid, "protobuf")

        g = self._gs
        topics = [(TICK_TOPIC, g.TickBlock), (EVENT_TOPIC, g.Event), (TRANSITION_TOPIC, g.Transition)]
        topics.append((EVENT_LOG_TOPIC, Log))
        if self._viewer:
            topics += viewer_channels(self.names, g)
        self._ch: dict[str, int] = {topic: channel(topic, cls) for topic, cls in topics}
        self._seq = dict.fromkeys(self._ch.values(), 0)
        self._viewer_ch = ViewerChannels.from_ids(self._ch, self.names) if self._viewer else None

    def _write_header_records(self, config) -> None:
        now_ns = time.time_ns()
        cfg = config.to_dict()
        self._mcap.metadata(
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
            self._mcap.metadata(f"uav/{n}", {k: json.dumps(u[k]) for k in ("uri", "type", "initial_pos_m") if k in u})
        dumper = getattr(yaml, "CSafeDumper", yaml.SafeDumper)  # libyaml: ~10x faster at 100 UAVs, same YAML
        data = yaml.dump(cfg, Dumper=dumper, sort_keys=False).encode()
        self._mcap.attachment("config.yaml", "application/yaml", data, now_ns, now_ns)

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
        else:
            self._guarded(self._write_block)
        try:
            self._mcap.metadata(
                "recording",
                {
                    "ticks": str(self.written_ticks),
                    "events": str(self.written_events),
                    "dropped": str(self.dropped),
                    "epoch_offset_ns": str(self._clock.offset_ns if self._clock else ""),
                    "error": repr(self._error) if self._error else "",
                },
            )
            self._mcap.finish()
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
        if not self._threaded:  # inline: collect now, write blocks on the same schedule
            if self._error is None:
                self._guarded(self._write, item)
                if time.monotonic() >= self._next_flush:
                    self._guarded(self._write_block)
            return
        try:
            self._queue.put_nowait(item)
        except queue.Full:
            self.dropped += 1
            if self.dropped == 1:
                log.error("%s: recording queue full, dropping records", self.path)

    def _guarded(self, fn, *args) -> None:
        if self._error is not None:
            return
        try:
            fn(*args)
        except Exception as exc:  # noqa: BLE001 - keep the file finishable; close() reports it
            log.exception("%s: cannot write the log; recording stops here", self.path)
            self._error = exc

    # -- writer thread
    def _run(self) -> None:
        while True:
            try:
                item = self._queue.get(timeout=max(0.0, self._next_flush - time.monotonic()))
            except queue.Empty:
                item = None
            if item is _STOP:
                break
            if item is not None:
                self._guarded(self._write, item)
            if time.monotonic() >= self._next_flush:
                self._guarded(self._write_block)
        self._guarded(self._write_block)

    # -- blocks
    def _write(self, item) -> None:
        """Take one record into the open block (writing the block first if the record starts a new one)."""
        kind, obj, _ = item
        if kind == "tick":
            if self._pending_ticks >= self._block_max_ticks:
                self._write_block()
            self._pending_ticks += 1
        self._pending.append(item)

    def _write_block(self) -> None:
        """Encode and write the open block (see the module docstring), then flush it to the OS."""
        self._next_flush = time.monotonic() + self._flush_interval_s
        items, self._pending = self._pending, []
        self._pending_ticks = 0
        if not items:
            return
        clk = self._ensure_clock(items[0][2])
        ticks = [(i, obj) for i, (kind, obj, _) in enumerate(items) if kind == "tick"]
        recs = [r for _, r in ticks]
        try:
            cols = block_columns(recs, self.names) if recs else None
        except RecordingError:
            good = self._good_prefix(recs)
            self._write_items(items[: ticks[good][0]], clk)  # everything before the malformed record
            raise
        self._write_items(items, clk, cols)

    def _good_prefix(self, recs) -> int:
        for k, r in enumerate(recs):
            try:
                block_columns([r], self.names)
            except RecordingError:
                return k
        return len(recs)

    def _write_items(self, items, clk: _Clock, cols=None) -> None:
        recs = [obj for kind, obj, _ in items if kind == "tick"]
        if recs and cols is None:
            cols = block_columns(recs, self.names)
        t_rec = np.array([t for kind, _, t in items if kind == "tick"], np.float64)
        msgs: list[bytes] = []  # chunk 1: /gs/*, /events
        chans: list[int] = []
        logs: list[int] = []
        if recs:
            log_ns = clk.ns_array(t_rec)
            pub_ns = clk.ns_array(cols["t_s"])
            block = encode_block(cols, len(self.names), self._gs.TickBlock).SerializeToString()
            self._message(msgs, chans, logs, TICK_TOPIC, block, int(log_ns[0]), int(pub_ns[0]))
            trans = self._transitions(cols, pub_ns)
        k = 0
        for kind, obj, t in items:
            if kind == "tick":
                for uav, a, b in trans.get(k, ()):
                    m = self._gs.Transition(t_s=obj.t_s, uav=uav, from_state=a, to_state=b)
                    m.timestamp.FromNanoseconds(int(pub_ns[k]))
                    self._message(
                        msgs, chans, logs, TRANSITION_TOPIC, m.SerializeToString(), int(log_ns[k]), int(pub_ns[k])
                    )
                k += 1
            else:
                self._event(msgs, chans, logs, obj, clk.ns(t), clk)
        data = b"".join(msgs)
        offsets = np.zeros(len(msgs) + 1, np.int64)
        np.cumsum([len(m) for m in msgs], out=offsets[1:])
        self._mcap.chunk(data, offsets, chans, logs)
        if recs and self._viewer:
            sel = self._viewer_ticks(cols["t_s"])
            if len(sel):
                vcols = {
                    name: (v[sel] if isinstance(v, np.ndarray) else [v[i] for i in sel]) for name, v in cols.items()
                }
                with np.errstate(over="ignore", invalid="ignore"):  # inf/NaN estimates stay as they are
                    vdata, voff, vch, vlog = viewer_records(
                        vcols, self.names, self._viewer_ch, log_ns[sel], pub_ns[sel], clk.ns_array
                    )
                self._mcap.chunk(vdata, voff, vch, vlog, level=_VIEWER_ZSTD_LEVEL)
        self._mcap.flush()
        self.written_ticks += len(recs)
        self.written_events += len(items) - len(recs)

    def _viewer_ticks(self, t_s: np.ndarray) -> np.ndarray:
        sel = []
        for k, t in enumerate(t_s.tolist()):
            if t >= self._viewer_next_s - 1e-9:
                self._viewer_next_s = max(self._viewer_next_s, t) + self._viewer_period_s
                sel.append(k)
        return np.array(sel, np.intp)

    def _message(self, msgs, chans, logs, topic: str, data: bytes, log_ns: int, pub_ns: int) -> None:
        cid = self._ch[topic]
        self._seq[cid] += 1
        msgs.append(
            _HEAD.pack(OP_MESSAGE, MESSAGE_HEAD_SIZE - 9 + len(data), cid, self._seq[cid], log_ns, pub_ns) + data
        )
        chans.append(cid)
        logs.append(log_ns)

    def _event(self, msgs, chans, logs, e: Event, log_ns: int, clk: _Clock) -> None:
        pub = clk.ns(e.t_s)
        m = self._gs.Event(t_s=e.t_s, kind=e.kind, uav=e.uav or "", message=e.message, level=e.level)
        m.timestamp.FromNanoseconds(pub)
        self._message(msgs, chans, logs, EVENT_TOPIC, m.SerializeToString(), log_ns, pub)
        self._message(msgs, chans, logs, EVENT_LOG_TOPIC, event_log(e, pub).SerializeToString(), log_ns, pub)

    def _transitions(self, cols, pub_ns) -> dict[int, list]:
        """Tick row -> its (uav, from, to) phase and mode changes (the first tick: from "")."""
        out: dict[int, list] = {}
        modes = cols["mode"]
        for k, phase in enumerate(cols["phase"]):
            if phase != self._prev_phase:
                out.setdefault(k, []).append(("", self._prev_phase or "", phase))
                self._prev_phase = phase
        first = self._prev_modes is None
        if first:
            out.setdefault(0, []).extend((n, "", MODES_BY_CODE[c].value) for n, c in zip(self.names, modes[0].tolist()))
        stacked = modes if first else np.vstack([self._prev_modes[None, :], modes])
        rows, uav = np.nonzero(stacked[1:] != stacked[:-1])
        for r, i in zip(rows.tolist(), uav.tolist()):  # stacked row r+1 is tick row r+1 (first) or r
            a, b = int(stacked[r, i]), int(stacked[r + 1, i])
            out.setdefault(r + 1 if first else r, []).append(
                (self.names[i], MODES_BY_CODE[a].value, MODES_BY_CODE[b].value)
            )
        self._prev_modes = modes[-1].copy()
        return out

    def _ensure_clock(self, t_s: float) -> _Clock:
        if self._clock is None:
            self._clock = _Clock(time.time_ns() - (int(round(t_s * 1e9)) if np.isfinite(t_s * 1e9) else 0))
        return self._clock


def open_recorder(path: str | Path, config, names: Iterable[str], *, clock=None, threaded: bool = True) -> McapRecorder:
    """Start writing `path` (parents created). `config`: the run's Config; `names`: the UAVs in
    snapshot order; `clock`: the mission's Clock, for log times (optional, see layout);
    `threaded=False` writes inside put/event (gs sim, benchmarks and tools, not the 20 Hz loop)."""
    return McapRecorder(Path(path), config, tuple(names), clock, threaded)
