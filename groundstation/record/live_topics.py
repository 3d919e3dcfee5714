"""The log's topics as a live stream: the same channels, schemas and message bytes as the MCAP
log, one tick (or a few) at a time, for a live viewer (groundstation/apps/foxglove_live.py publishes them).

* `live_channels(names)`: (topic, schema name, schema encoding, schema bytes) of every topic the
  log has, in the log's order; the schema bytes are the FileDescriptorSet the writer embeds.
* `LiveEncoder`: records and events -> (topic, log time ns, payload) messages. The viewer topics
  are `viewer_records`' bytes (the log's own encoder) without their MCAP heads, every tick (at
  most `viewer_rate_hz`), from the few columns they need; `/gs/tick` is a `gs.TickBlock` of the
  ticks of one block interval (the log's `recording.flush_interval_s`, 1 s) as in the log, so
  it arrives up to that late; `/gs/transition`, `/gs/event` and `/events` as the writer builds
  them. Only the topics asked for are encoded (a block is sent if `/gs/tick` is subscribed to
  when it closes).
* `log_messages(path)`: a log's channels and its messages in log-time order (for `gs replay
  --foxglove`), also from a log cut short by a crash (up to its last complete chunk).
"""

from __future__ import annotations

import math
import time
from collections.abc import Iterable, Iterator, Sequence
from pathlib import Path

import numpy as np
from foxglove_schemas_protobuf.Log_pb2 import Log
from mcap_protobuf.schema import build_file_descriptor_set

from groundstation.core.errors import RecordingError
from groundstation.core.records import Event, TickRecord
from groundstation.record.layout import EVENT_LOG_TOPIC, EVENT_TOPIC, TICK_TOPIC, TRANSITION_TOPIC
from groundstation.record.logproto import classes as gs_classes
from groundstation.record.mcapfile import MESSAGE_HEAD_SIZE
from groundstation.record.schema import TICK_FIELDS
from groundstation.record.tick_codec import block_columns, encode_block
from groundstation.record.viewer_topics import (
    VIEWER_COLUMNS,
    ViewerChannels,
    event_log,
    viewer_channels,
    viewer_records,
)

Message = tuple[str, int, bytes]  # topic, log time [epoch ns], payload
_U64_MAX = 2**64 - 1
# stacking only the columns viewer_records reads is ~10x cheaper than every field
VIEWER_FIELDS = tuple(f for f in TICK_FIELDS if f.name in VIEWER_COLUMNS)


def schema_of(cls) -> tuple[str, str, bytes]:
    """(name, encoding, data) of a protobuf message class's schema, as the log embeds it."""
    return cls.DESCRIPTOR.full_name, "protobuf", build_file_descriptor_set(cls).SerializeToString()


def _topic_classes(names: Sequence[str], gs) -> list[tuple[str, type]]:
    topics = [(TICK_TOPIC, gs.TickBlock), (EVENT_TOPIC, gs.Event), (TRANSITION_TOPIC, gs.Transition)]
    return topics + [(EVENT_LOG_TOPIC, Log)] + viewer_channels(names, gs)


def live_channels(names: Sequence[str]) -> list[tuple[str, str, str, bytes]]:
    """(topic, schema name, schema encoding, schema data) of every topic of a log of `names`."""
    return [(topic, *schema_of(cls)) for topic, cls in _topic_classes(names, gs_classes())]


class LiveEncoder:
    """TickRecords and Events -> the log's messages (see the module docstring). `viewer_rate_hz`:
    the viewer topics at most this often (mission time); `offset_ns`: epoch ns of clock time 0
    (None: fixed at the first record, as the writer does)."""

    def __init__(self, names: Sequence[str], viewer_rate_hz: float, offset_ns: int | None = None, block_s: float = 1.0):
        self.names = tuple(names)
        self.block_s = block_s
        self._block: list[tuple[TickRecord, int]] = []  # the open /gs/tick block: (record, log ns)
        self._gs = gs_classes()
        self.topics = [t for t, _ in _topic_classes(self.names, self._gs)]
        self._ids = {t: i for i, t in enumerate(self.topics)}
        self.viewer_topics = frozenset(t for t, _ in viewer_channels(self.names, self._gs))
        self._vch = ViewerChannels.from_ids(self._ids, self.names)
        self._period_s = 1.0 / viewer_rate_hz
        self._next_s = -math.inf
        self.offset_ns = offset_ns
        self._phase: str | None = None
        self._modes: tuple | None = None

    # -- clock
    def ns(self, t_s) -> np.ndarray:
        """Clock seconds -> epoch ns (uint64, clamped; a non-finite time maps to the offset)."""
        t = np.asarray(t_s, np.float64)
        if self.offset_ns is None:
            first = t.ravel()[0] if t.size else 0.0
            self.offset_ns = time.time_ns() - (int(round(first * 1e9)) if np.isfinite(first) else 0)
        with np.errstate(over="ignore", invalid="ignore"):
            ok = np.abs(t) < 4e9  # seconds: keeps the sum inside int64
            out = self.offset_ns + np.rint(np.where(ok, t, 0.0) * 1e9).astype(np.int64)
        return np.clip(out, 0, None).astype(np.uint64)

    def _ns1(self, t_s: float) -> int:
        return min(int(self.ns([t_s])[0]), _U64_MAX)

    # -- messages
    def ticks(self, records: Sequence[TickRecord], t_rec: Sequence[float], want: Iterable[str]) -> list[Message]:
        """The messages of consecutive ticks (`t_rec`: when each was recorded, clock s), only on
        the topics in `want`, in the log's order within each kind."""
        want = set(want)
        out: list[Message] = []
        if not records:
            return out
        log_ns = self.ns(np.asarray(t_rec, np.float64))
        pub_ns = self.ns(np.array([r.t_s for r in records], np.float64))
        sel = self._viewer_ticks([r.t_s for r in records])
        transitions = self._transitions(records)  # always: the state must follow every tick
        for r, t in zip(records, log_ns.tolist()):
            if self._block and r.t_s - self._block[0][0].t_s >= self.block_s - 1e-9:
                out += self.flush_block(want)
            self._block.append((r, t))
        if TRANSITION_TOPIC in want:
            for k, uav, a, b in transitions:
                m = self._gs.Transition(t_s=records[k].t_s, uav=uav, from_state=a, to_state=b)
                m.timestamp.FromNanoseconds(int(pub_ns[k]))
                out.append((TRANSITION_TOPIC, int(log_ns[k]), m.SerializeToString()))
        if len(sel) and want & self.viewer_topics:
            vcols = block_columns([records[i] for i in sel.tolist()], self.names, VIEWER_FIELDS)
            with np.errstate(over="ignore", invalid="ignore"):
                data, offs, ch, lg = viewer_records(vcols, self.names, self._vch, log_ns[sel], pub_ns[sel], self.ns)
            raw = data.tobytes()
            for j, (c, t) in enumerate(zip(ch.tolist(), lg.tolist())):
                topic = self.topics[c]
                if topic in want:
                    out.append((topic, int(t), raw[int(offs[j]) + MESSAGE_HEAD_SIZE : int(offs[j + 1])]))
        return out

    def flush_block(self, want: Iterable[str]) -> list[Message]:
        """The open `/gs/tick` block as a message (if `/gs/tick` is wanted); a new block opens."""
        block, self._block = self._block, []
        if not block or TICK_TOPIC not in want:
            return []
        cols = block_columns([r for r, _ in block], self.names)
        data = encode_block(cols, len(self.names), self._gs.TickBlock).SerializeToString()
        return [(TICK_TOPIC, block[0][1], data)]

    def event(self, e: Event, t_rec: float, want: Iterable[str]) -> list[Message]:
        """An event on `/gs/event` (gs.Event) and `/events` (foxglove.Log), as the log has it."""
        want = set(want)
        log_ns, pub = self._ns1(t_rec), self._ns1(e.t_s)
        out: list[Message] = []
        if EVENT_TOPIC in want:
            m = self._gs.Event(t_s=e.t_s, kind=e.kind, uav=e.uav or "", message=e.message, level=e.level)
            m.timestamp.FromNanoseconds(pub)
            out.append((EVENT_TOPIC, log_ns, m.SerializeToString()))
        if EVENT_LOG_TOPIC in want:
            out.append((EVENT_LOG_TOPIC, log_ns, event_log(e, pub).SerializeToString()))
        return out

    def _viewer_ticks(self, t_s: Sequence[float]) -> np.ndarray:
        sel = []
        for k, t in enumerate(t_s):
            if t >= self._next_s - 1e-9:
                self._next_s = max(self._next_s, t) + self._period_s
                sel.append(k)
        return np.array(sel, np.intp)

    def _transitions(self, records) -> list[tuple[int, str, str, str]]:
        """(row, uav, from, to) of the phase and mode changes, as the writer logs them."""
        out = []
        for k, r in enumerate(records):
            if r.phase != self._phase:
                out.append((k, "", self._phase or "", r.phase))
                self._phase = r.phase
            modes = tuple(r.modes)
            if self._modes is None:
                out += [(k, n, "", m.value) for n, m in zip(self.names, modes)]
            elif modes != self._modes:
                out += [(k, n, a.value, b.value) for n, a, b in zip(self.names, self._modes, modes) if a != b]
            self._modes = modes
        return out


# -- a log as a stream ----------------------------------------------------------------------------


def log_messages(path: str | Path) -> tuple[list[tuple[str, str, str, bytes, str]], Iterator[Message]]:
    """A log's channels (topic, schema name, schema encoding, schema data, message encoding), in
    the file's order, and an iterator over its messages in log-time order."""
    from mcap.exceptions import McapError
    from mcap.reader import NonSeekingReader, make_reader

    path = Path(path)
    try:
        f = open(path, "rb")
    except OSError as exc:
        raise RecordingError(f"{path}: cannot open: {exc.strerror}") from None
    try:
        summary = make_reader(f).get_summary()
    except (McapError, ValueError, EOFError, OSError):
        summary = None
    if summary is not None and summary.channels:
        chans = [_channel(summary.schemas.get(c.schema_id), c) for c in summary.channels.values()]

        def ordered() -> Iterator[Message]:
            with f:
                for _, c, m in make_reader(f).iter_messages(log_time_order=True):
                    yield c.topic, m.log_time, m.data

        return chans, ordered()
    # no summary (a run killed before it closed the file): read what is complete, then sort
    f.seek(0)
    seen: dict[int, tuple] = {}
    msgs: list[Message] = []
    try:
        for s, c, m in NonSeekingReader(f).iter_messages():
            seen.setdefault(c.id, _channel(s, c))
            msgs.append((c.topic, m.log_time, m.data))
    except (McapError, ValueError, EOFError, OSError, KeyError):
        pass  # the torn end of the file
    finally:
        f.close()
    if not seen:
        raise RecordingError(f"{path}: no messages could be read (not a gs log?)")
    msgs.sort(key=lambda x: x[1])
    return list(seen.values()), iter(msgs)


def _channel(schema, c) -> tuple[str, str, str, bytes, str]:
    if schema is None:
        return c.topic, "", "", b"", c.message_encoding
    return c.topic, schema.name, schema.encoding, bytes(schema.data), c.message_encoding
