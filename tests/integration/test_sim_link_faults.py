"""The in-process sim:// link models link loss and latency (used by the Monte Carlo campaign)."""

import numpy as np
import pytest

from groundstation.apps.backends import RunContext, open_swarm
from groundstation.config import load_config
from groundstation.core.clock import VirtualClock
from groundstation.core.types import SetpointBatch, SetpointKind

pytestmark = pytest.mark.integration


def link_with(*overrides):
    cfg = load_config("lab-s1", overrides=list(overrides))
    clock = VirtualClock()
    link = open_swarm({n: f"sim://{n}" for n in cfg.uav_names}, RunContext(cfg, clock))
    link.connect(1.0)
    return cfg, clock, link


def batch(link, x):
    p = np.array([[x, 0.0, 0.5]] * len(link.names))
    z = np.zeros_like(p)
    return SetpointBatch(link.names, SetpointKind.FULL_STATE, p, z, z)


def test_setpoints_arrive_one_latency_later_and_state_is_seen_one_latency_late():
    cfg, clock, link = link_with("mock.faults.latency_ms=40")
    f = link.world.fleet
    clock.sleep_until(1.0)
    link.send(batch(link, 0.3))
    assert np.all(f.sp_time == -np.inf)
    clock.sleep_until(1.039)
    assert np.all(f.sp_time == -np.inf)
    clock.sleep_until(1.05)
    assert np.allclose(f.sp_time, 1.04)
    # State: a jump of the true position shows up in the snapshot 40 ms later.
    for t in np.arange(1.1, 1.3, 0.01):
        clock.sleep_until(t)
        link.read(t)
    f.pos[0, 0] += 1.0
    t_jump = clock.now()
    seen = None
    for t in np.arange(t_jump + 0.01, t_jump + 0.1, 0.01):
        clock.sleep_until(t)
        s = link.read(t)
        if seen is None and s.pos_m[0, 0] > 0.0:
            seen = t - t_jump
    assert seen == pytest.approx(0.04, abs=0.011)


def test_packet_loss_drops_about_that_share_of_setpoints_and_state_samples():
    cfg, clock, link = link_with("mock.faults.loss=0.3")
    fresh = 0
    for k in range(1, 401):
        t = k * 0.05
        clock.sleep_until(t)
        s = link.read(t)
        fresh += int(np.sum(s.stamp_s == t))
        link.send(batch(link, 0.0))
    share = 1 - fresh / (400 * len(link.names))
    assert share == pytest.approx(0.3, abs=0.05)
    assert link.sent.sum() / (400 * len(link.names)) == pytest.approx(0.7, abs=0.05)
