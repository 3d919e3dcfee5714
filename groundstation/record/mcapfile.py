"""A small MCAP writer that takes messages a chunk at a time, already encoded as message records
(the MCAP specification's binary format, https://mcap.dev/spec): the recorder builds a whole
flush interval's records with numpy (viewer_topics, wire) and hands them over in one call.

What it writes: header; schemas, channels, metadata and attachments as top-level records when
they are added (so a file cut anywhere still names its channels); each `chunk()` as one Chunk
record (CRC'd, compressed) followed by its Message Index records, written through to the OS at
once; at `finish()` Data End, the summary (schemas, channels, statistics, metadata, chunk and
attachment indexes), summary offsets and the footer. The chunk indexes wait in memory as packed
bytes (about 10 bytes per channel per chunk).
"""

from __future__ import annotations

import struct
import zlib
from collections.abc import Mapping

import numpy as np

MAGIC = b"\x89MCAP0\r\n"
OP_HEADER, OP_FOOTER, OP_SCHEMA, OP_CHANNEL, OP_MESSAGE, OP_CHUNK = 0x01, 0x02, 0x03, 0x04, 0x05, 0x06
OP_MESSAGE_INDEX, OP_CHUNK_INDEX, OP_ATTACHMENT, OP_ATTACHMENT_INDEX = 0x07, 0x08, 0x09, 0x0A
OP_STATISTICS, OP_METADATA, OP_METADATA_INDEX, OP_SUMMARY_OFFSET, OP_DATA_END = 0x0B, 0x0C, 0x0D, 0x0E, 0x0F

# a Message record's fixed part: opcode, record length, channel id, sequence, log time, publish time
MESSAGE_HEAD = np.dtype(
    [("op", "u1"), ("length", "<u8"), ("channel", "<u2"), ("seq", "<u4"), ("log_ns", "<u8"), ("pub_ns", "<u8")]
)
MESSAGE_HEAD_SIZE = MESSAGE_HEAD.itemsize  # 31 bytes; the record's length field counts 22 + data
_MSG_INDEX_ENTRY = np.dtype([("log_ns", "<u8"), ("offset", "<u8")])
# a Message Index record's fixed part (its entries follow) and a chunk index's offset entry
_MSG_INDEX_HEAD = np.dtype([("op", "u1"), ("length", "<u8"), ("channel", "<u2"), ("entries_len", "<u4")])
_CHUNK_INDEX_OFFSET = np.dtype([("channel", "<u2"), ("offset", "<u8")])


def _str(s: str) -> bytes:
    b = s.encode()
    return struct.pack("<I", len(b)) + b


def _bytes(b: bytes) -> bytes:
    return struct.pack("<I", len(b)) + b


def _map_str(m: Mapping[str, str]) -> bytes:
    body = b"".join(_str(k) + _str(v) for k, v in m.items())
    return struct.pack("<I", len(body)) + body


def _record(op: int, body: bytes) -> bytes:
    return struct.pack("<BQ", op, len(body)) + body


def message_heads(channel, seq, log_ns, pub_ns, data_len) -> np.ndarray:
    """(M, 31) bytes: the fixed part of M Message records (their data follows each)."""
    h = np.empty(len(data_len), MESSAGE_HEAD)
    h["op"] = OP_MESSAGE
    h["length"] = np.asarray(data_len, np.uint64) + np.uint64(MESSAGE_HEAD_SIZE - 9)
    h["channel"], h["seq"], h["log_ns"], h["pub_ns"] = channel, seq, log_ns, pub_ns
    return h.view(np.uint8).reshape(len(h), MESSAGE_HEAD_SIZE)


class McapFile:
    """Append-only MCAP output on a binary file; see the module docstring."""

    def __init__(self, file, *, library: str, profile: str = "", compression: str = "zstd", level: int = 3):
        if compression not in ("zstd", "lz4", ""):
            raise ValueError(f"unsupported MCAP chunk compression {compression!r}")
        self._f = file
        self._compression = compression
        self._level = level
        self._compressors = {level: _compressor(compression, level)}
        self._pos = 0
        self._crc = 0
        self._schemas: list[bytes] = []
        self._channels: list[bytes] = []
        self._schema_ids: dict[str, int] = {}
        self._n_channels = 0
        self._counts = np.zeros(0, np.int64)  # messages per channel id
        self._chunk_indexes: list[bytes] = []
        self._attachment_indexes: list[bytes] = []
        self._metadata_indexes: list[bytes] = []
        self._n_messages = 0
        self._t0: int | None = None
        self._t1 = 0
        self._write(MAGIC + _record(OP_HEADER, _str(profile) + _str(library)))

    def _write(self, b: bytes) -> None:
        self._f.write(b)
        self._crc = zlib.crc32(b, self._crc)
        self._pos += len(b)

    def flush(self) -> None:
        self._f.flush()

    # -- definitions
    def schema(self, name: str, encoding: str, data: bytes) -> int:
        if name in self._schema_ids:
            return self._schema_ids[name]
        sid = len(self._schemas) + 1
        rec = _record(OP_SCHEMA, struct.pack("<H", sid) + _str(name) + _str(encoding) + _bytes(data))
        self._schemas.append(rec)
        self._schema_ids[name] = sid
        self._write(rec)
        return sid

    def channel(self, topic: str, schema_id: int, message_encoding: str, metadata: Mapping[str, str] = {}) -> int:
        self._n_channels += 1
        cid = self._n_channels
        body = struct.pack("<HH", cid, schema_id) + _str(topic) + _str(message_encoding) + _map_str(metadata)
        rec = _record(OP_CHANNEL, body)
        self._channels.append(rec)
        self._write(rec)
        return cid

    def metadata(self, name: str, values: Mapping[str, str]) -> None:
        rec = _record(OP_METADATA, _str(name) + _map_str(values))
        self._metadata_indexes.append(_record(OP_METADATA_INDEX, struct.pack("<QQ", self._pos, len(rec)) + _str(name)))
        self._write(rec)

    def attachment(self, name: str, media_type: str, data: bytes, log_ns: int, create_ns: int) -> None:
        body = (
            struct.pack("<QQ", log_ns, create_ns) + _str(name) + _str(media_type) + struct.pack("<Q", len(data)) + data
        )
        rec = _record(OP_ATTACHMENT, body + struct.pack("<I", zlib.crc32(body)))
        idx = struct.pack("<QQQQQ", self._pos, len(rec), log_ns, create_ns, len(data)) + _str(name) + _str(media_type)
        self._attachment_indexes.append(_record(OP_ATTACHMENT_INDEX, idx))
        self._write(rec)

    # -- messages
    def chunk(
        self, records: np.ndarray | bytes, offsets: np.ndarray, channel, log_ns, level: int | None = None
    ) -> None:
        """One chunk of M Message records (`records`: their bytes back to back, offsets (M+1,)
        into it; `channel`, `log_ns`: each record's channel id and log time; `level`: its
        compression level, default the file's)."""
        m = len(offsets) - 1
        if m <= 0:
            return
        data = memoryview(records).cast("B")  # no copy: compressed and checksummed as it is
        channel = np.asarray(channel, np.int64)
        log_ns = np.asarray(log_ns, np.uint64)
        t0, t1 = int(log_ns.min()), int(log_ns.max())
        level = self._level if level is None else level
        if level not in self._compressors:
            self._compressors[level] = _compressor(self._compression, level)
        packed = self._compressors[level](data)
        head = struct.pack("<QQQI", t0, t1, len(data), zlib.crc32(data)) + _str(self._compression)
        chunk_body = head + struct.pack("<Q", len(packed))
        chunk_start = self._pos
        chunk_len = 9 + len(chunk_body) + len(packed)
        self._write(struct.pack("<BQ", OP_CHUNK, len(chunk_body) + len(packed)) + chunk_body)
        self._write(packed)
        # message indexes, one per channel in the chunk (entries in file order), built as arrays
        order = np.argsort(channel, kind="stable")
        ch_sorted = channel[order]
        first = np.flatnonzero(np.r_[True, ch_sorted[1:] != ch_sorted[:-1]])
        ids, counts = ch_sorted[first], np.diff(np.r_[first, m])
        rec_len = _MSG_INDEX_HEAD.itemsize + _MSG_INDEX_ENTRY.itemsize * counts
        rec_at = np.zeros(len(ids) + 1, np.int64)
        np.cumsum(rec_len, out=rec_at[1:])
        heads = np.empty(len(ids), _MSG_INDEX_HEAD)
        heads["op"] = OP_MESSAGE_INDEX
        heads["length"] = rec_len - 9
        heads["channel"] = ids
        heads["entries_len"] = _MSG_INDEX_ENTRY.itemsize * counts
        entries = np.empty(m, _MSG_INDEX_ENTRY)
        entries["log_ns"] = log_ns[order]
        entries["offset"] = np.asarray(offsets[:-1], np.uint64)[order]
        out = np.empty(int(rec_at[-1]), np.uint8)
        first = np.repeat(np.cumsum(counts) - counts, counts)  # each entry's channel's first entry
        entry_at = (
            np.repeat(rec_at[:-1] + _MSG_INDEX_HEAD.itemsize, counts)
            + (np.arange(m) - first) * _MSG_INDEX_ENTRY.itemsize
        )
        out[(rec_at[:-1, None] + np.arange(_MSG_INDEX_HEAD.itemsize)).ravel()] = heads.view(np.uint8)
        out[(entry_at[:, None] + np.arange(_MSG_INDEX_ENTRY.itemsize)).ravel()] = entries.view(np.uint8)
        index_start = self._pos
        self._write(out.tobytes())
        if len(self._counts) <= int(ids[-1]):
            self._counts = np.concatenate([self._counts, np.zeros(int(ids[-1]) + 1 - len(self._counts), np.int64)])
        self._counts[ids] += counts
        idx = np.empty(len(ids), _CHUNK_INDEX_OFFSET)
        idx["channel"] = ids
        idx["offset"] = index_start + rec_at[:-1]
        offsets_map = struct.pack("<I", idx.nbytes) + idx.tobytes()
        body = (
            struct.pack("<QQQQ", t0, t1, chunk_start, chunk_len)
            + offsets_map
            + struct.pack("<Q", self._pos - index_start)
            + _str(self._compression)
            + struct.pack("<QQ", len(packed), len(data))
        )
        self._chunk_indexes.append(_record(OP_CHUNK_INDEX, body))
        self._n_messages += m
        self._t0 = t0 if self._t0 is None else min(self._t0, t0)
        self._t1 = max(self._t1, t1)

    # -- end
    def finish(self) -> None:
        """Data End, summary, footer; the file is complete (the caller closes it)."""
        self._write(_record(OP_DATA_END, struct.pack("<I", self._crc)))
        summary_start = self._pos
        seen = np.flatnonzero(self._counts)
        counts = b"".join(struct.pack("<HQ", c, n) for c, n in zip(seen.tolist(), self._counts[seen].tolist()))
        stats = (
            struct.pack(
                "<QHIIIIQQ",
                self._n_messages,
                len(self._schemas),
                self._n_channels,
                len(self._attachment_indexes),
                len(self._metadata_indexes),
                len(self._chunk_indexes),
                self._t0 or 0,
                self._t1,
            )
            + struct.pack("<I", len(counts))
            + counts
        )
        groups = [
            (OP_SCHEMA, self._schemas),
            (OP_CHANNEL, self._channels),
            (OP_STATISTICS, [_record(OP_STATISTICS, stats)]),
            (OP_METADATA_INDEX, self._metadata_indexes),
            (OP_CHUNK_INDEX, self._chunk_indexes),
            (OP_ATTACHMENT_INDEX, self._attachment_indexes),
        ]
        summary = bytearray()
        offsets = bytearray()
        for op, recs in groups:
            if not recs:
                continue
            start = summary_start + len(summary)
            blob = b"".join(recs)
            summary += blob
            offsets += _record(OP_SUMMARY_OFFSET, struct.pack("<BQQ", op, start, len(blob)))
        summary_offset_start = summary_start + len(summary)
        summary += offsets
        footer_head = struct.pack("<BQQQ", OP_FOOTER, 20, summary_start, summary_offset_start)
        crc = zlib.crc32(footer_head, zlib.crc32(bytes(summary)))
        self._write(bytes(summary) + footer_head + struct.pack("<I", crc) + MAGIC)
        self._f.flush()


def _compressor(compression: str, level: int):
    if compression == "zstd":
        import zstandard

        return zstandard.ZstdCompressor(level=level).compress
    if compression == "lz4":
        import lz4.frame

        return lz4.frame.compress
    return bytes
