"""summary.json does not depend on how the pair distances are chunked (one pass serves the
separation and the pair rate; the rate's tick differences span chunk boundaries)."""

import functools
import json

from groundstation.analysis import metrics
from groundstation.config import load_config
from groundstation.record.synthetic import names_for, synthetic_records
from groundstation.record.trace import TickRecord, Trace


def test_the_summary_is_the_same_with_pair_distances_in_chunks_of_a_few_ticks(monkeypatch):
    trace = Trace(names_for(6))
    for item in synthetic_records(6, 400):
        (trace.put if isinstance(item, TickRecord) else trace.event)(item)
    a = trace.arrays()
    cfg = load_config(uavs=6)
    whole = json.dumps(metrics.summarize(a, cfg), sort_keys=True, default=str)
    monkeypatch.setattr(metrics, "_chunks", functools.partial(metrics._chunks, budget=7 * 15))  # 7 ticks a chunk
    chunked = json.dumps(metrics.summarize(a, cfg), sort_keys=True, default=str)
    assert chunked == whole
