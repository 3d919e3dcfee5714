"""The summary's safety numbers read their thresholds from the run's config, not from copies."""

import dataclasses

import numpy as np

from groundstation.analysis.metrics import summarize
from groundstation.config import load_config
from groundstation.record.synthetic import synthetic_records
from groundstation.record.trace import TickRecord, Trace


def _two_uavs_hovering_low(z_m: float):
    trace = Trace(("cf1", "cf2"))
    for r in synthetic_records(n_uav=2, n_ticks=40, fail_at_tick=1000):
        if isinstance(r, TickRecord):
            trace.put(r)
    a = trace.arrays()
    pos = np.zeros_like(a.true_pos_m)
    pos[:, 1, 0] = 0.1  # 0.1 m apart: closer than the collision distance (0.15 m)
    pos[..., 2] = z_m
    return dataclasses.replace(a, true_pos_m=pos)


def test_a_close_pair_counts_as_a_collision_only_above_the_configured_landed_height():
    a = _two_uavs_hovering_low(0.08)
    default = load_config()
    assert default.detection.landed_z_m < 0.08
    assert [c["pair"] for c in summarize(a, default)["collisions"]] == [["cf1", "cf2"]]
    higher = load_config(overrides=["detection.landed_z_m=0.1"])
    assert summarize(a, higher)["collisions"] == []
    assert summarize(a, higher)["min_separation_m"]["distance_m"] is None
