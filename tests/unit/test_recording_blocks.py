"""gs-log/2: the vectorised viewer encoding writes exactly protobuf's bytes, every topic decodes
with its schema as Foxglove decodes it, and logs written by the gs-log/1 writer still read."""

import sys
from pathlib import Path

import numpy as np
import pytest

from groundstation.config import load_config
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


@pytest.mark.parametrize("n", [1, 2, 5, 12])
def test_the_viewer_messages_are_byte_for_byte_what_protobuf_writes(n):
    names = names_for(n)
    recs = [r for r in synthetic_records(n, 90, fail_at_tick=40) if isinstance(r, TickRecord)]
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
    assert len(got) == len(want)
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
    ch = ViewerChannels.from_ids(
        {t: i + 3 for i, (t, _) in enumerate(viewer_channels(names_for(2), classes()))}, names_for(2)
    )
    a = np.array([5, 3, 5, 9, 3, 5])
    b = np.array([9, 9, 12, 5])
    got = np.concatenate([ch.seqs(a), ch.seqs(b)])
    counts: dict = {}
    want = []
    for c in np.concatenate([a, b]).tolist():
        counts[c] = counts.get(c, 0) + 1
        want.append(counts[c])
    assert got.tolist() == want


def test_each_channels_schema_is_the_file_descriptor_set_mcap_protobuf_builds():
    from foxglove_schemas_protobuf.Log_pb2 import Log
    from mcap_protobuf.schema import build_file_descriptor_set

    from groundstation.record.writer import file_descriptor_set

    gs = classes()
    msgs = [gs.TickBlock, gs.Event, gs.Transition, Log, *(c for _, c in viewer_channels(names_for(2), gs))]
    for cls in msgs:
        assert file_descriptor_set(cls) == build_file_descriptor_set(cls).SerializeToString(), cls.DESCRIPTOR.full_name
