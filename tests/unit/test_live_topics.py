"""The live stream (record/live_topics.py) is the log: the same channels, schemas and message
bytes, one tick at a time, as the MCAP writer puts in the file."""

from __future__ import annotations

from collections import defaultdict

import numpy as np

from groundstation.config import load_config
from groundstation.record.layout import TICK_TOPIC
from groundstation.record.live_topics import LiveEncoder, live_channels, log_messages
from groundstation.record.reader import read_log
from groundstation.record.synthetic import names_for, synthetic_records
from groundstation.record.tick_codec import decode_blocks
from groundstation.record.trace import TickRecord
from groundstation.record.writer import open_recorder


def _log(tmp_path, names, items):
    cfg = load_config(overrides=["recording.viewer_rate_hz=20"])  # every tick, as live
    with open_recorder(tmp_path / "log.mcap", cfg, names) as rec:
        for item in items:
            (rec.put if isinstance(item, TickRecord) else rec.event)(item)
    return tmp_path / "log.mcap"


def test_every_live_message_is_byte_for_byte_the_logs_and_on_the_logs_channels(tmp_path):
    names = names_for(3)
    items = list(synthetic_records(3, 60, fail_at_tick=30))
    path = _log(tmp_path, names, items)
    chans, msgs = log_messages(path)
    assert [(t, n, e, d) for t, n, e, d, _ in chans] == live_channels(names)  # same topics, order, schemas
    logged = defaultdict(list)
    for topic, log_ns, data in msgs:
        logged[topic].append((log_ns, data))
    offset = int(read_log(path)[2]["recording"]["epoch_offset_ns"])
    enc = LiveEncoder(names, 20.0, offset_ns=offset)
    live = defaultdict(list)
    want = set(enc.topics)
    for item in items:  # one at a time, as the live view gets them (log time: no clock, as the writer)
        if isinstance(item, TickRecord):
            got = enc.ticks([item], [item.t_s + item.lateness_s], want)
        else:
            got = enc.event(item, item.t_s, want)
        for topic, log_ns, data in got:
            live[topic].append((log_ns, data))
    live[TICK_TOPIC] += [(t, d) for topic, t, d in enc.flush_block(want)]
    for topic in set(logged) - {TICK_TOPIC}:
        assert live[topic] == logged[topic], topic
    # /gs/tick: blocks of 1 s of ticks (the log's flush interval), decoding to the log's columns
    a = decode_blocks([d for _, d in logged[TICK_TOPIC]], len(names))
    b = decode_blocks([d for _, d in live[TICK_TOPIC]], len(names))
    assert len(live[TICK_TOPIC]) == 3 and a.keys() == b.keys()
    for k in a:
        assert np.array_equal(a[k], b[k], equal_nan=a[k].dtype.kind == "f"), k


def test_only_the_topics_asked_for_are_encoded_and_nothing_is_when_no_one_listens():
    names = names_for(2)
    recs = [r for r in synthetic_records(2, 10) if isinstance(r, TickRecord)]
    enc = LiveEncoder(names, 20.0)
    assert enc.ticks(recs[:1], [recs[0].t_s], set()) == []
    got = enc.ticks(recs[1:2], [recs[1].t_s], {"/cf2/pose", "/tf"})
    assert [t for t, _, _ in got] == ["/cf2/pose", "/tf"]
