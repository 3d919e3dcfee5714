"""The tick's field table (groundstation.record.schema) generates the protobuf message, the
writer's encoding, the reader's decoding and TraceArrays: a field added once appears in all four."""

import dataclasses

import numpy as np
import pytest

from groundstation.core.errors import RecordingError
from groundstation.record.logproto import MESSAGES, build_classes, classes, proto_text, tick_message_spec
from groundstation.record.schema import TICK_FIELDS, TickField, columns_from_records, trace_columns
from groundstation.record.synthetic import names_for, synthetic_records
from groundstation.record.tick_codec import TickEncoder, decode_tick_columns
from groundstation.record.trace import TickRecord, Trace, TraceArrays, trace_arrays_from_columns

NAMES = names_for(3)
RECORDS = [r for r in synthetic_records(3, 120) if isinstance(r, TickRecord)]


def assert_columns_equal(a: dict, b: dict):
    assert a.keys() == b.keys()
    for k in a:
        assert a[k].dtype == b[k].dtype and a[k].shape == b[k].shape, k
        assert np.array_equal(a[k], b[k], equal_nan=a[k].dtype.kind == "f"), k


def test_the_message_the_trace_arrays_and_the_decoder_have_exactly_the_tables_fields():
    table = [(f.name, f.number) for f in TICK_FIELDS]
    assert [(name, number) for name, number, _, _ in MESSAGES["TickArrays"]] == table
    assert [(f.name, f.number) for f in classes().TickArrays.DESCRIPTOR.fields] == table
    trace_attrs = [f.name for f in dataclasses.fields(TraceArrays)]
    assert trace_attrs == ["names", *(f.name for f in TICK_FIELDS if f.trace), "residual", "events"]
    payloads = [TickEncoder(NAMES)(r).SerializeToString() for r in RECORDS]
    assert list(decode_tick_columns(payloads, len(NAMES), TICK_FIELDS)) == [f.name for f in TICK_FIELDS]


def test_every_field_encoded_and_decoded_equals_the_records_stacked_directly():
    payloads = [TickEncoder(NAMES)(r).SerializeToString() for r in RECORDS]
    assert_columns_equal(
        decode_tick_columns(payloads, len(NAMES), TICK_FIELDS), columns_from_records(RECORDS, NAMES, TICK_FIELDS)
    )


def test_protobuf_numbers_and_names_are_unique():
    assert len({f.number for f in TICK_FIELDS}) == len({f.name for f in TICK_FIELDS}) == len(TICK_FIELDS)


def test_a_field_added_to_the_table_appears_in_the_message_encoder_decoder_and_trace_arrays():
    extra = TickField(
        "battery_mv", 46, "f64", "n", lambda v: np.asarray(v.record.snapshot.battery_v) * 1e3, "battery", trace=True
    )
    fields = (*TICK_FIELDS, extra)
    messages = {**MESSAGES, "TickArrays": tick_message_spec(fields)}
    assert "  bytes battery_mv = 46;  // (N,) battery\n" in proto_text(messages)
    cls = build_classes(messages).TickArrays
    assert cls.DESCRIPTOR.fields_by_name["battery_mv"].number == 46
    want = np.array([np.asarray(r.snapshot.battery_v) * 1e3 for r in RECORDS])
    encode = TickEncoder(NAMES, cls, fields)
    msgs = [encode(r) for r in RECORDS]
    assert np.frombuffer(msgs[7].battery_mv, "<f8").tolist() == want[7].tolist()
    cols = decode_tick_columns([m.SerializeToString() for m in msgs], len(NAMES), trace_columns(fields), cls)
    assert np.array_equal(cols["battery_mv"], want)
    trace = Trace(NAMES, 1.5, 0.5, fields=fields)
    for r in RECORDS:
        trace.put(r)
    got = trace.arrays()
    assert np.array_equal(got.battery_mv, want)
    decoded = trace_arrays_from_columns(NAMES, cols, k1=1.5, k2=0.5, fields=fields)
    for f in dataclasses.fields(got):  # the log's route and the trace's agree on every attribute
        x, y = getattr(got, f.name), getattr(decoded, f.name)
        if isinstance(x, np.ndarray):
            assert x.dtype == y.dtype and np.array_equal(x, y, equal_nan=x.dtype.kind == "f"), f.name
        else:
            assert x == y, f.name
    assert not hasattr(Trace(NAMES).arrays(), "battery_mv")  # the shipped table is untouched


def test_the_trace_builds_instances_of_the_one_trace_arrays_class():
    assert type(Trace(NAMES).arrays()) is TraceArrays
    trace = Trace(NAMES)
    trace.put(RECORDS[0])
    assert type(trace.arrays()) is TraceArrays


def test_an_empty_trace_has_every_array_with_zero_ticks_and_its_dtype():
    a = Trace(NAMES).arrays()
    assert a.est_pos_m.shape == (0, 3, 3) and a.stamp_s.shape == (0, 3) and a.target_pos_m.shape == (0, 3)
    assert a.mode.dtype == np.int64 and a.active.dtype == bool and a.target_valid.dtype == bool
    assert a.phase.shape == (0,) and a.phase.dtype.kind == "U" and a.residual.shape == (0, 3, 3)


def test_a_record_with_a_wrongly_shaped_array_is_refused_naming_where_it_came_from():
    r = RECORDS[10]
    bad_terms = dataclasses.replace(r.terms, pd_m_s2=np.zeros((2, 3)))
    with pytest.raises(RecordingError, match=r"tick 10: terms.pd_m_s2 has shape \(2, 3\), expected \(3, 3\)"):
        TickEncoder(NAMES)(dataclasses.replace(r, terms=bad_terms))
    with pytest.raises(RecordingError, match=r"modes has shape \(2,\)"):
        TickEncoder(NAMES)(dataclasses.replace(r, modes=r.modes[:2]))


@pytest.mark.parametrize(
    "kind, shape", [("str", "n"), ("u64", "n3"), ("mode", ""), ("f32", ""), ("f64", "n2")], ids=str
)
def test_a_table_entry_whose_shape_does_not_fit_its_kind_is_refused(kind, shape):
    with pytest.raises(ValueError, match="tick field x"):
        TickField("x", 99, kind, shape, "t_s")


def test_the_trace_stacks_its_records_once_and_again_after_a_new_record_or_event():
    from groundstation.core.records import Event

    names = names_for(3)
    records = [r for r in synthetic_records(3, 4, fail_at_tick=99) if isinstance(r, TickRecord)]
    trace = Trace(names)
    for r in records[:3]:
        trace.put(r)
    first = trace.arrays()
    assert trace.arrays() is first and len(first.t_s) == 3
    trace.put(records[3])
    assert len(trace.arrays().t_s) == 4
    stacked = trace.arrays()
    trace.event(Event(0.0, "phase", None, "track"))
    assert trace.arrays() is not stacked and len(trace.arrays().events) == 1
