"""Encode → MCAP → decode of TickRecords reproduces the in-memory Trace exactly."""

import dataclasses
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from groundstation.config import load_config
from groundstation.core.errors import RecordingError
from groundstation.core.types import SwarmSnapshot, TargetState, UavMode, frozen_array
from groundstation.record.logproto import classes, proto_text
from groundstation.record.reader import log_info, read_log
from groundstation.record.synthetic import names_for, synthetic_records
from groundstation.record.tick_codec import tick_arrays_from_record
from groundstation.record.trace import Event, TickRecord, Trace, TraceArrays
from groundstation.record.writer import open_recorder


@pytest.fixture(scope="module")
def cfg():
    return load_config(overrides=["recording.viewer_rate_hz=20"])  # viewer topics every tick


def record_both(path, cfg, items, names):
    trace = Trace(names, cfg.controller.k1, cfg.controller.k2)
    rec = open_recorder(path, cfg, names)
    for it in items:
        for r in (trace, rec):
            (r.put if isinstance(it, TickRecord) else r.event)(it)
    rec.close()
    return trace.arrays()


def assert_arrays_equal(a, b):
    assert a.names == b.names
    for f in dataclasses.fields(a):
        x, y = getattr(a, f.name), getattr(b, f.name)
        if isinstance(x, np.ndarray):
            assert x.dtype == y.dtype, f.name
            assert x.shape == y.shape, f.name
            if x.dtype.kind == "f":
                assert np.array_equal(x, y, equal_nan=True), f.name
            else:
                assert np.array_equal(x, y), f.name
        else:
            assert x == y, f.name


def test_a_log_reads_back_into_exactly_the_arrays_the_trace_built(tmp_path, cfg):
    names = names_for(4)
    want = record_both(tmp_path / "log.mcap", cfg, synthetic_records(4, 150), names)
    got, config_dict, meta = read_log(tmp_path / "log.mcap")
    assert_arrays_equal(got, want)
    assert type(got) is type(want) is TraceArrays
    assert config_dict == cfg.to_dict()
    assert meta["read"]["complete"] == "true"
    assert meta["session"]["gs_version"]
    assert meta["recording"]["ticks"] == "150"
    assert [e.kind for e in got.events] == ["failure_detected", "landed"]
    assert got.events[1].uav is None


def test_a_log_without_ticks_reads_back_as_an_empty_trace(tmp_path, cfg):
    names = names_for(2)
    ev = Event(1.0, "connect_failed", "cf2", "no answer", "error")
    want = record_both(tmp_path / "e.mcap", cfg, [ev], names)
    got, _, _ = read_log(tmp_path / "e.mcap")
    assert_arrays_equal(got, want)
    assert got.events == (ev,)


def test_the_log_has_foxglove_geometry_and_project_topics(tmp_path, cfg):
    names = names_for(3)
    record_both(tmp_path / "log.mcap", cfg, synthetic_records(3, 40), names)
    info = log_info(tmp_path / "log.mcap")
    assert info["/cf1/pose"]["schema"] == "foxglove.PoseInFrame"
    assert info["/tf"]["schema"] == "foxglove.FrameTransforms"
    assert info["/events"]["schema"] == "foxglove.Log"
    assert info["/formation/scene"]["schema"] == "foxglove.SceneUpdate"
    assert info["/gs/tick"]["schema"] == "gs.TickBlock"  # one message per block of ticks (1 s of wall time)
    assert 1 <= info["/gs/tick"]["messages"] <= 40
    assert info["/cf2/status"]["schema"] == "gs.UavStatus"
    assert info["/swarm/status"]["messages"] == 40
    assert info["/gs/transition"]["messages"] >= 4  # initial modes and phase, then changes


def test_viewer_topics_are_written_at_most_at_their_rate_while_every_tick_is_kept(tmp_path):
    cfg10 = load_config(overrides=["recording.viewer_rate_hz=5"])
    names = names_for(2)
    record_both(tmp_path / "log.mcap", cfg10, synthetic_records(2, 40), names)  # 2 s at 20 Hz
    info = log_info(tmp_path / "log.mcap")
    assert read_log(tmp_path / "log.mcap")[0].t_s.shape == (40,)
    assert info["/swarm/status"]["messages"] == 10


def test_log_times_are_recording_times_and_publish_times_measurement_times(tmp_path, cfg):
    from mcap.reader import make_reader
    from mcap_protobuf.decoder import DecoderFactory

    names = names_for(2)
    recs = [r for r in synthetic_records(2, 30) if isinstance(r, TickRecord)]

    class FakeClock:
        t = 0.0

        def now(self):
            return self.t

    clock = FakeClock()
    rec = open_recorder(tmp_path / "t.mcap", cfg, names, clock=clock)
    for r in recs:
        clock.t = r.t_s + 0.010  # recorded 10 ms after the deadline
        rec.put(r)
    rec.close()
    with open(tmp_path / "t.mcap", "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        rows = list(reader.iter_decoded_messages(topics=["/gs/tick", "/cf2/pose"]))
    ticks = [(m, d) for _, c, m, d in rows if c.topic == "/gs/tick"]
    poses = [(m, d) for _, c, m, d in rows if c.topic == "/cf2/pose"]
    m0, d0 = ticks[0]  # a block: its first tick's times
    assert m0.log_time - m0.publish_time == pytest.approx(10_000_000, abs=2)
    assert sum(d.n_ticks for _, d in ticks) == 30
    if len(ticks) > 1:
        assert ticks[1][0].publish_time - m0.publish_time == pytest.approx(d0.n_ticks * 50_000_000, abs=2)
    pm, pd = poses[0]
    stamp_ns = pd.timestamp.seconds * 10**9 + pd.timestamp.nanos
    assert stamp_ns == pm.publish_time
    delay = recs[0].t_s - recs[0].snapshot.stamp_s[1]
    assert (m0.publish_time - pm.publish_time) == pytest.approx(delay * 1e9, abs=2)


def test_reading_something_that_is_not_a_log_raises_recording_error(tmp_path):
    p = tmp_path / "x.mcap"
    p.write_bytes(b"hello world, not mcap")
    with pytest.raises(RecordingError, match="not an MCAP"):
        read_log(p)
    with pytest.raises(RecordingError, match="cannot open"):
        read_log(tmp_path / "missing.mcap")


def test_put_after_close_raises_recording_error(tmp_path, cfg):
    rec = open_recorder(tmp_path / "c.mcap", cfg, names_for(1))
    rec.close()
    rec.close()  # idempotent
    with pytest.raises(RecordingError, match="after close"):
        rec.event(Event(0.0, "x", None, "y"))


def test_the_shipped_proto_file_matches_the_runtime_spec():
    shipped = Path(__file__).resolve().parents[2] / "groundstation" / "record" / "logproto" / "gs_log.proto"
    assert shipped.read_text() == proto_text()


def test_every_uav_mode_has_a_protobuf_enum_value():
    from groundstation.record.logproto import UAV_MODES

    assert {m.name for m in UavMode} <= set(UAV_MODES)


finite = st.floats(allow_nan=False, allow_infinity=False, width=64, min_value=-1e6, max_value=1e6)
anyfloat = st.floats(width=64)


@st.composite
def tick_records(draw):
    n = draw(st.integers(1, 4))
    names = names_for(n)
    arr = lambda shape, el=anyfloat: np.array(
        draw(st.lists(el, min_size=int(np.prod(shape)), max_size=int(np.prod(shape))))
    ).reshape(shape)
    flags = lambda: np.array(draw(st.lists(st.booleans(), min_size=n, max_size=n)), bool)
    snap = SwarmSnapshot(
        draw(finite),
        names,
        frozen_array(arr((n, 3))),
        frozen_array(arr((n, 3))),
        frozen_array(arr((n,))),
        frozen_array(arr((n,))),
        frozen_array(flags(), bool),
        frozen_array(flags(), bool),
        frozen_array(flags(), bool),
    )
    tgt = TargetState(
        draw(finite), arr((3,)), arr((3,)), arr((3,)), draw(anyfloat), draw(st.booleans()), draw(st.text(max_size=5))
    )
    r = TickRecord(
        tick=draw(st.integers(0, 2**40)),
        t_s=draw(finite),
        t_track_s=draw(anyfloat),
        phase=draw(st.sampled_from(["connect", "track", "land"])),
        snapshot=snap,
        modes=tuple(draw(st.lists(st.sampled_from(list(UavMode)), min_size=n, max_size=n))),
        active=flags(),
        target=tgt,
        true_pos_m=draw(st.one_of(st.none(), st.just(arr((n, 3))))),
        ctrl_pos_m=arr((n, 3)),
        ctrl_vel_m_s=arr((n, 3)),
        lateness_s=draw(anyfloat),
        work_s=draw(anyfloat),
    )
    return names, r


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(tick_records())
def test_any_tick_record_round_trips_through_the_tick_message_bit_for_bit(rec):
    names, r = rec
    m = tick_arrays_from_record(r, names)
    back = classes().TickArrays.FromString(m.SerializeToString())
    assert back.tick == r.tick and back.phase == r.phase
    assert np.frombuffer(back.est_pos_m, "<f8").reshape(-1, 3).tobytes() == np.asarray(r.snapshot.pos_m).tobytes()
    assert np.frombuffer(back.stamp_s, "<f8").tobytes() == np.asarray(r.snapshot.stamp_s).tobytes()
    assert (back.t_s == r.t_s) and (np.isnan(r.lateness_s) or back.lateness_s == r.lateness_s)
    assert back.true_pos_m == (b"" if r.true_pos_m is None else r.true_pos_m.astype("<f8").tobytes())
    assert back.target_reason == r.target.reason


@settings(max_examples=10, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.lists(tick_records(), min_size=1, max_size=4))
def test_any_sequence_of_tick_records_reads_back_equal_to_the_trace(tmp_path_factory, cfg, recs):
    n = len(recs[0][0])
    items = [r for names, r in recs if len(names) == n]
    path = tmp_path_factory.mktemp("hyp") / "h.mcap"
    want = record_both(path, cfg, items, names_for(n))
    got, _, _ = read_log(path)
    assert_arrays_equal(got, want)


def test_the_file_passes_the_mcap_readers_checks_and_its_indexes_find_every_message(tmp_path):
    from mcap.reader import NonSeekingReader, make_reader

    cfg = load_config(overrides=["recording.viewer_rate_hz=20", "recording.chunk_size_bytes=20000"])
    names = names_for(5)
    rec = open_recorder(tmp_path / "log.mcap", cfg, names, threaded=False)  # written on this thread
    for r in synthetic_records(5, 200):
        (rec.put if isinstance(r, TickRecord) else rec.event)(r)
    rec.close()
    with open(tmp_path / "log.mcap", "rb") as f:  # every record, CRCs checked (chunks, data section)
        streamed = list(NonSeekingReader(f, validate_crcs=True).iter_messages())
    with open(tmp_path / "log.mcap", "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        counts = summary.statistics.channel_message_counts
        assert summary.statistics.message_count == len(streamed) == sum(counts.values())
        assert len(summary.chunk_indexes) == summary.statistics.chunk_count > 10
        assert {m.name for m in reader.iter_metadata()} >= {"session", "recording", "uav/cf1"}
        assert [a.name for a in reader.iter_attachments()] == ["config.yaml"]
        by_topic = {c.topic: cid for cid, c in summary.channels.items()}
        # topic-filtered reads go through each chunk index's message-index offsets
        for topic in ("/cf2/pose", "/cf5/status", "/gs/tick", "/tf", "/formation/scene", "/gs/transition"):
            got = list(reader.iter_messages(topics=[topic]))
            assert len(got) == counts[by_topic[topic]] > 0, topic
            seqs = [m.sequence for _, _, m in got]
            assert seqs == list(range(1, len(got) + 1)), topic
        times = [m.log_time for _, _, m in reader.iter_messages(log_time_order=True)]
        assert times == sorted(times) and len(times) == len(streamed)


def test_a_logs_float_columns_are_decoded_only_when_first_read_and_equal_the_traces(tmp_path, cfg):
    import pickle

    names = names_for(3)
    want = record_both(tmp_path / "log.mcap", cfg, synthetic_records(3, 80), names)
    got, _, _ = read_log(tmp_path / "log.mcap")
    assert "u_m_s2" not in vars(got) and "residual" not in vars(got)  # not decoded yet
    assert "active" in vars(got) and "phase" in vars(got)  # the cheap ones are
    np.testing.assert_array_equal(got.u_m_s2, want.u_m_s2)
    assert "u_m_s2" in vars(got) and got.u_m_s2 is got.u_m_s2  # decoded once, then kept
    np.testing.assert_array_equal(got.residual, want.residual)
    again = pickle.loads(pickle.dumps(got))  # reads every field
    assert "_lazy" not in vars(again)
    assert_arrays_equal(again, want)
    assert_arrays_equal(dataclasses.replace(got), want)
    with pytest.raises(AttributeError):
        got.no_such_field  # noqa: B018
