"""gs-log/2: the vectorised viewer encoding writes exactly protobuf's bytes, every topic decodes
with its schema as Foxglove decodes it, and logs written by the gs-log/1 writer still read."""

import dataclasses
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from groundstation.config import load_config
from groundstation.core.types import frozen_array
from groundstation.record.logproto import classes
from groundstation.record.reader import read_log
from groundstation.record.synthetic import names_for, synthetic_records
from groundstation.record.tick_codec import block_columns
from groundstation.record.trace import TickRecord, Trace
from groundstation.record.viewer_topics import ViewerChannels, viewer_channels, viewer_records
from groundstation.record.writer import _Clock, open_recorder

sys.path.insert(0, str(Path(__file__).parent))
import viewer_reference  # noqa: E402

FIXTURE = Path(__file__).resolve().parents[1] / "data" / "gs_log_1_3uav_60ticks.mcap"


def _viewer_bytes_against_the_reference(recs, names):
    """viewer_records' records of `recs` in one block, and the old per-message encoder's."""
    gs = classes()
    ids = {t: i + 10 for i, (t, _) in enumerate(viewer_channels(names, gs))}
    clk = _Clock(1_700_000_000_000_000_000)
    cols = block_columns(recs, names)
    pub = clk.ns_array(cols["t_s"])
    log = pub + 7
    data, offs, chan, logn = viewer_records(cols, names, ViewerChannels.from_ids(ids, names), log, pub, clk.ns_array)
    got = []
    for j in range(len(chan)):
        rec = data[offs[j] : offs[j + 1]].tobytes()
        assert rec[0] == 0x05 and int.from_bytes(rec[1:9], "little") == len(rec) - 9
        cid, seq = int.from_bytes(rec[9:11], "little"), int.from_bytes(rec[11:15], "little")
        assert cid == chan[j] and int.from_bytes(rec[15:23], "little") == logn[j]
        got.append((cid, seq, int.from_bytes(rec[23:31], "little"), rec[31:]))
    want, seqs = [], {}
    for k, r in enumerate(recs):

        def add(topic, m, t_ns, k=k):
            cid = ids[topic]
            seqs[cid] = seqs.get(cid, 0) + 1
            want.append((cid, seqs[cid], t_ns, m.SerializeToString()))

        viewer_reference.write_viewer(add, gs, r, names, int(pub[k]), clk.ns)
    return got, want


@pytest.mark.parametrize("n", [1, 2, 5, 12, 100])
def test_the_viewer_messages_are_byte_for_byte_what_protobuf_writes(n):
    names = names_for(n)
    recs = [r for r in synthetic_records(n, 90 if n < 100 else 12, fail_at_tick=40) if isinstance(r, TickRecord)]
    got, want = _viewer_bytes_against_the_reference(recs, names)
    assert len(got) == len(want)
    assert got == want


_ODD = [np.nan, -0.0, 0.0, np.inf, -np.inf, 1e308, -1e308, 5e-324, -1e-300, 123.456, 2.0**53]


def _perturbed(r, rng, odd):
    """Record `r` with odd float values scattered into what the viewer topics show, random
    active/flying/limited flags, and no terms or setpoints now and then."""
    n = len(r.snapshot.names)

    def sprinkle(a):
        a = np.array(a, float)
        flat = a.reshape(-1)
        for _ in range(int(rng.integers(0, 4)) if flat.size else 0):
            flat[rng.integers(len(flat))] = odd[rng.integers(len(odd))]
        return frozen_array(a)

    snap = dataclasses.replace(
        r.snapshot,
        pos_m=sprinkle(r.snapshot.pos_m),
        vel_m_s=sprinkle(r.snapshot.vel_m_s),
        stamp_s=sprinkle(r.snapshot.stamp_s),
        battery_v=sprinkle(r.snapshot.battery_v),
        is_flying=frozen_array(rng.random(n) < 0.5, bool),
    )
    terms = r.terms
    if terms is not None:
        terms = dataclasses.replace(
            terms,
            u_m_s2=sprinkle(terms.u_m_s2),
            e_m=sprinkle(terms.e_m),
            lyapunov=float(sprinkle([terms.lyapunov])[0]),
            accel_limited=rng.random(n) < 0.5,
        )
    if rng.random() < 0.2:
        terms = None
    target = dataclasses.replace(
        r.target, pos_m=sprinkle(r.target.pos_m), age_s=float(sprinkle([r.target.age_s])[0]), valid=rng.random() < 0.7
    )
    sp = r.setpoints
    if sp is not None:
        sp = dataclasses.replace(sp, pos_m=sprinkle(sp.pos_m), vel_m_s=sprinkle(sp.vel_m_s))
    return dataclasses.replace(
        r,
        snapshot=snap,
        terms=terms,
        target=target,
        setpoints=sp if rng.random() < 0.9 else None,
        active=rng.random(n) < 0.8,
        lateness_s=float(sprinkle([r.lateness_s])[0]),
        work_s=float(sprinkle([r.work_s])[0]),
        phase=["takeoff", "track", "", "landing"][int(rng.integers(4))],
    )


@pytest.mark.filterwarnings("ignore::RuntimeWarning")  # inf and huge values: overflow, inf - inf, as intended
@settings(max_examples=15, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    n=st.sampled_from([1, 2, 3, 7, 40]),
    ticks=st.integers(1, 4),
    seed=st.integers(0, 2**32 - 1),
    odd=st.lists(st.sampled_from(_ODD), min_size=1, max_size=4),
)
def test_the_viewer_messages_match_protobuf_for_odd_values_flags_and_failed_uavs(n, ticks, seed, odd):
    names = names_for(n)
    rng = np.random.default_rng(seed)
    start = int(rng.integers(0, 60))  # from before the first estimates (UAV 1 unheard) to after a failure
    recs = [r for r in synthetic_records(n, start + ticks, fail_at_tick=30) if isinstance(r, TickRecord)][start:]
    recs = [_perturbed(r, rng, odd) for r in recs]
    got, want = _viewer_bytes_against_the_reference(recs, names)
    assert got == want


def test_every_message_of_every_topic_decodes_with_its_schema(tmp_path):
    from mcap.reader import make_reader
    from mcap_protobuf.decoder import DecoderFactory

    cfg = load_config(overrides=["recording.viewer_rate_hz=20"])
    names = names_for(3)
    with open_recorder(tmp_path / "log.mcap", cfg, names) as rec:
        for item in synthetic_records(3, 60):
            (rec.put if isinstance(item, TickRecord) else rec.event)(item)
    seen: dict[str, int] = {}
    with open(tmp_path / "log.mcap", "rb") as f:
        for schema, channel, _, msg in make_reader(f, decoder_factories=[DecoderFactory()]).iter_decoded_messages():
            assert type(msg).DESCRIPTOR.full_name == schema.name
            seen[channel.topic] = seen.get(channel.topic, 0) + 1
    assert seen["/cf2/status"] == seen["/swarm/status"] == seen["/tf"] == 60
    assert seen["/cf1/pose"] == 55  # unheard of for 5 ticks
    assert seen["/formation/scene"] == seen["/formation/centre"] == 60
    assert seen["/events"] == seen["/gs/event"] == 2


def test_a_gs_log_1_file_written_by_the_old_writer_still_reads_back_exactly():
    # tests/data/gs_log_1_3uav_60ticks.mcap: written by gs before gs-log/2 (tools/make_gs_log_1_fixture.py)
    got, config_dict, meta = read_log(FIXTURE)
    assert meta["session"]["format"] == "gs-log/1" and meta["read"]["complete"] == "true"
    cfg = load_config()
    trace = Trace(names_for(3), cfg.controller.k1, cfg.controller.k2)
    for item in synthetic_records(3, 60):
        (trace.put if isinstance(item, TickRecord) else trace.event)(item)
    want = trace.arrays()
    for name in ("t_s", "est_pos_m", "u_m_s2", "sp_pos_m", "residual", "target_pos_m", "lateness_s", "mode"):
        assert np.array_equal(getattr(got, name), getattr(want, name), equal_nan=True), name
    assert [e.kind for e in got.events] == [e.kind for e in want.events]
    assert config_dict["recording"]["flush_interval_s"] == 1.0


@pytest.mark.parametrize("truth", [True, False])
def test_block_columns_stack_exactly_what_the_field_table_takes_record_by_record(truth):
    from groundstation.record.schema import TICK_FIELDS, columns_from_records

    names = names_for(4)
    recs = [r for r in synthetic_records(4, 120, fail_at_tick=30, truth=truth) if isinstance(r, TickRecord)]
    assert any(r.setpoints is not None and r.setpoints.names != names for r in recs)  # some by name
    assert any(r.terms is None for r in recs)
    got = block_columns(recs, names)
    want = columns_from_records(recs, names, TICK_FIELDS)
    for f in TICK_FIELDS:
        g = np.asarray(got[f.name], dtype=str) if f.kind == "str" else got[f.name]
        assert g.dtype == want[f.name].dtype and g.shape == want[f.name].shape, f.name
        assert np.array_equal(g, want[f.name], equal_nan=f.kind == "f64"), f.name


def test_tick_blocks_in_either_layout_decode_to_the_same_columns():
    from groundstation.record.schema import TICK_FIELDS
    from groundstation.record.tick_codec import LAYOUT_BYTE_PLANES, block_wire, decode_blocks, encode_block

    names = names_for(3)
    recs = [r for r in synthetic_records(3, 50) if isinstance(r, TickRecord)]
    cols = block_columns(recs, names)
    planes = encode_block(cols, 3)
    assert planes.layout == LAYOUT_BYTE_PLANES
    kw = {"n_ticks": len(recs), "n_uav": 3}  # layout 0: values row-major (gs-log/2 as first written)
    for f in TICK_FIELDS:
        if f.name != "n_uav":
            c = cols[f.name]
            kw[f.name] = c if f.kind == "str" else np.ascontiguousarray(c, dtype=block_wire(f)).tobytes()
    values = classes().TickBlock(**kw)
    fields = [f for f in TICK_FIELDS if f.name != "n_uav"]
    half = len(recs) // 2
    a = decode_blocks(
        [
            encode_block({k: v[:half] for k, v in cols.items()}, 3).SerializeToString(),
            encode_block({k: v[half:] for k, v in cols.items()}, 3).SerializeToString(),
        ],
        3,
        fields,
    )
    b = decode_blocks([values.SerializeToString()], 3, fields)
    for f in fields:
        want = np.asarray(cols[f.name], dtype=str) if f.kind == "str" else cols[f.name]
        assert np.array_equal(a[f.name], want, equal_nan=f.kind == "f64"), f.name
        assert np.array_equal(b[f.name], want, equal_nan=f.kind == "f64"), f.name


def test_viewer_sequence_numbers_count_on_per_channel_across_blocks():
    names = names_for(2)
    ch = ViewerChannels.from_ids({t: i + 3 for i, (t, _) in enumerate(viewer_channels(names, classes()))}, names)
    assert sorted(ch.slots.tolist()) == list(range(3, 3 + 2 * 2 + 5))  # every slot its own channel
    rng = np.random.default_rng(1)
    blocks = [rng.random((k, 2 * 2 + 5)) < 0.6 for k in (4, 1, 0, 7)]
    counts = np.zeros(2 * 2 + 5, np.int64)
    for present in blocks:
        got = ch.seqs(present)
        for row, seq in zip(present, got):
            counts += row
            assert seq[row].tolist() == counts[row].tolist()


@pytest.mark.parametrize("n, ticks", [(1, 1), (3, 50), (100, 4)])
def test_the_hand_written_tick_block_is_the_bytes_protobuf_writes(n, ticks):
    from groundstation.record.tick_codec import encode_block, encode_block_bytes

    names = names_for(n)
    recs = [r for r in synthetic_records(n, 30 + ticks, fail_at_tick=31) if isinstance(r, TickRecord)][30:]
    recs[0] = dataclasses.replace(recs[0], phase="", tick=0, lateness_s=0.0)  # defaults: left out or empty
    cols = block_columns(recs, names)
    assert b"".join(encode_block_bytes(cols, n)) == encode_block(cols, n).SerializeToString()


def test_every_message_index_entry_points_at_its_message_in_the_chunk_before_it(tmp_path):
    import struct

    import zstandard
    from mcap.records import Chunk, ChunkIndex, MessageIndex
    from mcap.stream_reader import StreamReader

    def message_at(raw, offset):  # opcode, length, channel, sequence, log time, publish time, data
        op, length, channel, seq, log_ns, _ = struct.unpack_from("<BQHIQQ", raw, offset)
        assert op == 0x05
        return offset + 9 + length, (channel, seq, log_ns)

    cfg = load_config(overrides=["recording.viewer_rate_hz=20"])
    names = names_for(3)
    with open_recorder(tmp_path / "log.mcap", cfg, names, threaded=False) as rec:
        for item in synthetic_records(3, 40):
            (rec.put if isinstance(item, TickRecord) else rec.event)(item)
    raw, in_chunk, indexed, n_chunks, chunk_indexes = b"", {}, 0, 0, []
    with open(tmp_path / "log.mcap", "rb") as f:
        for record in StreamReader(f, emit_chunks=True, validate_crcs=True).records:
            if isinstance(record, Chunk):
                assert indexed == sum(len(v) for v in in_chunk.values())  # the last chunk: all indexed
                raw = zstandard.ZstdDecompressor().decompress(record.data, record.uncompressed_size)
                in_chunk, indexed, at = {}, 0, 0
                while at < len(raw):
                    nxt, (channel, seq, log_ns) = message_at(raw, at)
                    in_chunk.setdefault(channel, []).append((log_ns, at, seq))
                    at = nxt
                n_chunks += 1
            elif isinstance(record, MessageIndex):
                want = in_chunk[record.channel_id]
                assert [(t, o) for t, o, _ in want] == list(record.records)  # file order, each at its record
                assert [s for *_, s in want] == sorted(s for *_, s in want)
                indexed += len(record.records)
            elif isinstance(record, ChunkIndex):
                chunk_indexes.append(record)
    assert indexed == sum(len(v) for v in in_chunk.values())
    assert n_chunks == len(chunk_indexes) > 1


def test_a_string_longer_than_a_small_slot_is_encoded_whole():
    from groundstation.record.wire import Layout, field_double, field_string

    names = (b"x" * 300, b"", b"cf2")
    lay = Layout().string(1, "name").double(2, "v")
    out = lay.encode(3, {"name": (names, [0, 1, 2]), "v": np.array([1.5, 0.0, -0.0])})
    want = [field_string(1, s) + field_double(2, v) for s, v in zip(names, (1.5, 0.0, -0.0))]
    assert out.data.tobytes() == b"".join(want)
    assert np.diff(out.starts).tolist() == [len(w) for w in want]


def test_each_channels_schema_is_the_file_descriptor_set_mcap_protobuf_builds():
    from foxglove_schemas_protobuf.Log_pb2 import Log
    from mcap_protobuf.schema import build_file_descriptor_set

    from groundstation.record.writer import file_descriptor_set

    gs = classes()
    msgs = [gs.TickBlock, gs.Event, gs.Transition, Log, *(c for _, c in viewer_channels(names_for(2), gs))]
    for cls in msgs:
        assert file_descriptor_set(cls) == build_file_descriptor_set(cls).SerializeToString(), cls.DESCRIPTOR.full_name
