"""Reading flight logs back: `read_log` (TraceArrays, config, metadata) behind `gs replay`,
`read_controller_terms` for `--recompute`, and `log_info` (topics and counts).

`read_log` walks the file's records itself: it needs only `/gs/tick` and `/gs/event`, which is
far faster than mcap's reader decoding every message. The message indexes after each chunk say
which channels it holds: a chunk without a wanted one is not decompressed, and in one with them
only their messages are read. On a file without a footer (a crashed writer) it stops at the
last complete chunk. Reads gs-log/1 (a `gs.TickArrays` per tick) and gs-log/2 (`gs.TickBlock`s).
"""

from __future__ import annotations

import io
import json
import logging
import mmap
import struct
import zlib
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from mcap.data_stream import ReadDataStream
from mcap.records import Attachment, Metadata

from groundstation.core.errors import RecordingError
from groundstation.core.records import MODE_CODES, Event
from groundstation.core.types import UavMode
from groundstation.record.layout import EVENT_TOPIC, FORMATS, MAGIC, TICK_TOPIC
from groundstation.record.logproto import classes as _gs_classes
from groundstation.record.schema import TICK_FIELDS, trace_columns
from groundstation.record.tick_codec import decode_blocks, decode_tick_columns
from groundstation.record.trace import Trace, TraceArrays, trace_arrays_from_columns

log = logging.getLogger(__name__)

# MCAP record opcodes and layouts (the MCAP specification's binary format)
_OP_HEADER, _OP_FOOTER, _OP_SCHEMA, _OP_CHANNEL, _OP_MESSAGE, _OP_CHUNK = 0x01, 0x02, 0x03, 0x04, 0x05, 0x06
_OP_MESSAGE_INDEX, _OP_ATTACHMENT, _OP_METADATA, _OP_DATA_END = 0x07, 0x09, 0x0C, 0x0F
_INDEX_ENTRY = np.dtype([("log_ns", "<u8"), ("offset", "<u8")])
_REC = struct.Struct("<BQ")
_MSG = struct.Struct("<HIQQ")
_CHUNK_HEAD = struct.Struct("<QQQII")
_TERMS = tuple(f for f in TICK_FIELDS if f.name in ("h", "e_m", "accel_limited", "has_terms"))


@dataclass
class _Scan:
    topics_wanted: frozenset
    channels: dict  # channel id -> topic
    payloads: dict  # topic -> list of bytes
    metadata: dict
    attachments: dict
    complete: bool = False
    bad_chunks: int = 0
    first_publish_ns: dict = field(default_factory=dict)  # topic -> publish time of its first message
    known: set = field(default_factory=set)  # every channel id seen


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
            scan.known.add(cid)
            if topic in wanted:
                channels[cid] = topic
        off = nxt


def _take_indexed(data, index: dict, scan: _Scan) -> None:
    """The wanted channels' messages of a decompressed chunk, found by its message indexes
    (`index`: channel id -> (buffer, start, byte length) of the index entries)."""
    mv = memoryview(data)
    for cid, (buf, start, length) in index.items():
        topic = scan.channels.get(cid)
        if topic is None or not length:
            continue
        entries = np.frombuffer(buf[start : start + length], _INDEX_ENTRY)
        lst = scan.payloads[topic]
        for o in np.sort(entries["offset"]).tolist():
            op, rlen = _REC.unpack_from(mv, o)
            if op != _OP_MESSAGE or o + 9 + rlen > len(data):
                raise RecordingError(f"message index points at byte {o}, not a message")
            if not lst:
                scan.first_publish_ns[topic] = _MSG.unpack_from(mv, o + 9)[3]
            lst.append(bytes(mv[o + 9 + 22 : o + 9 + rlen]))


def _scan_file(path: Path, topics: Iterable[str]) -> _Scan:
    scan = _Scan(frozenset(topics), {}, {t: [] for t in topics}, {}, {})
    try:
        f = open(path, "rb")
    except OSError as exc:
        raise RecordingError(f"{path}: cannot open: {exc.strerror}") from None
    with f:
        size = path.stat().st_size
        if size < len(MAGIC) or f.read(len(MAGIC)) != MAGIC:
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
    off = len(MAGIC)
    chunk = None  # (body, offset, {channel id: index entries}) of a chunk whose message indexes are being read
    while off + 9 <= size:
        op, length = _REC.unpack_from(buf, off)
        body = off + 9
        nxt = body + length
        if nxt > size:
            if chunk is not None:  # its message indexes may be cut: read the whole chunk
                _scan_chunk(buf, chunk[0], chunk[1], scan, path, None)
            log.warning(
                "%s: truncated record at byte %d (no footer: the writer did not finish); "
                "reading up to the last complete chunk",
                path,
                off,
            )
            return
        if op == _OP_MESSAGE_INDEX and chunk is not None:
            cid, n = struct.unpack_from("<HI", buf, body)
            chunk[2][cid] = (buf, body + 6, n)
            off = nxt
            continue
        if chunk is not None:
            _scan_chunk(buf, chunk[0], chunk[1], scan, path, chunk[2])
            chunk = None
        if op == _OP_CHUNK:
            chunk = (body, off, {})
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
    if chunk is not None:
        _scan_chunk(buf, chunk[0], chunk[1], scan, path, None)
    log.warning("%s: no footer (the writer did not finish); read up to the last complete chunk", path)


def _scan_chunk(buf, body: int, off: int, scan: _Scan, path: Path, index: dict | None) -> None:
    """One chunk; `index`: its message indexes (None or {}: unknown, read every record)."""
    if index and scan.known.issuperset(index) and not any(cid in scan.channels for cid in index):
        return  # none of the wanted channels: not even decompressed
    _start, _end, usize, crc, clen = _CHUNK_HEAD.unpack_from(buf, body)
    p = body + _CHUNK_HEAD.size
    compression = bytes(buf[p : p + clen]).decode()
    p += clen
    (rlen,) = struct.unpack_from("<Q", buf, p)
    data = _decompress(compression, buf[p + 8 : p + 8 + rlen], usize)
    if crc and zlib.crc32(data) != crc:
        scan.bad_chunks += 1
        log.warning("%s: chunk at byte %d fails its CRC; skipped", path, off)
    elif index and scan.known.issuperset(index):
        _take_indexed(data, index, scan)
    else:
        _scan_records(data, 0, len(data), scan)


def _decode_ticks(session: dict, payloads: list, n: int, fields, lazy: bool = False) -> dict[str, np.ndarray]:
    """/gs/tick's messages into columns, by the log's format (gs-log/1: per tick, else blocks;
    `lazy`: blocks' float columns decoded when first looked up)."""
    if session.get("format") == "gs-log/1":
        return decode_tick_columns(payloads, n, fields)
    return decode_blocks(payloads, n, fields, lazy=lazy)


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
    {complete: "true"/"false", bad_chunks: "0"}. The float64 fields of a gs-log/2 log (and
    `residual`) are decoded from the parsed blocks when first read: a float column of the wrong
    length raises RecordingError then, not here.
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
    if session is None or session.get("format") not in FORMATS:
        raise RecordingError(
            f"{path}: not a gs flight log this gs reads (metadata 'session' with format one of {', '.join(FORMATS)}"
            f" missing; found {None if session is None else session.get('format')!r})"
        )
    if "config.yaml" not in scan.attachments:
        raise RecordingError(f"{path}: the attachment config.yaml is missing")
    loader = getattr(yaml, "CSafeLoader", yaml.SafeLoader)  # libyaml: ~20x faster, the same data
    config_dict = yaml.load(scan.attachments["config.yaml"].decode(), Loader=loader)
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
    # lazy: a float column is decoded when first read (gs replay's summary and figures read about
    # a third of them; ~0.15-0.6 s and ~180 MB less for a one-hour, 10-UAV log)
    cols = _decode_ticks(session, ticks, len(names), trace_columns(), lazy=True)
    # the file's one clock: publish_time(tick) = offset + t_s (also for a crashed log without "recording")
    metadata["read"]["epoch_offset_ns"] = str(scan.first_publish_ns[TICK_TOPIC] - int(round(cols["t_s"][0] * 1e9)))
    try:
        remap = np.array([MODE_CODES[UavMode(v)] for v in json.loads(session["mode_codes"])], dtype=np.int64)
    except ValueError as exc:
        raise RecordingError(f"{path}: unknown UAV mode in the log: {exc}") from None
    arrays = trace_arrays_from_columns(names, cols, k1=k1, k2=k2, events=events, mode_remap=remap, lazy=True)
    return arrays, config_dict, metadata


def read_controller_terms(path: str | Path) -> dict[str, np.ndarray]:
    """The logged controller terms not in TraceArrays (h, e_m, accel_limited, has_terms), for
    `gs replay --recompute`."""
    path = Path(path)
    scan = _scan_file(path, (TICK_TOPIC,))
    session = scan.metadata.get("session") or {}
    n = len(json.loads(session.get("names", "[]")))
    cols = _decode_ticks(session, scan.payloads[TICK_TOPIC], n, _TERMS)
    cols["accel_limited"] = cols["accel_limited"].astype(bool)
    return {name: cols[name] for name in ("h", "e_m", "accel_limited", "has_terms")}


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


def log_uav_names(path: str | Path) -> tuple[str, ...]:
    """The UAV names of a log in its order (metadata `session`), without decompressing its chunks."""
    path = Path(path)
    session = _scan_file(path, ()).metadata.get("session") or {}
    if "names" not in session:
        raise RecordingError(f"{path}: not a gs flight log (metadata 'session' with the UAV names missing)")
    return tuple(json.loads(session["names"]))
