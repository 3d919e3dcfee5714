"""The settled formation's radius, and the fence's auto_grow making room for it."""

import numpy as np
import pytest

from groundstation.config import load_config, ring_radius_m
from groundstation.core.controller import ControlParams
from groundstation.core.formation import settled_radius_m
from groundstation.core.safety import Fence


def _start(cfg):
    return np.array([u.initial_pos_m for u in cfg.uavs.values()], float)


@pytest.mark.parametrize("n", [2, 4, 5])  # 3 generated UAVs start on a line: they stay on it (a wider,
def test_a_small_team_settles_on_the_papers_ring(n):  # exactly symmetric equilibrium; an overestimate)
    cfg = load_config(uavs=n)
    r = settled_radius_m(_start(cfg), ControlParams.from_config(cfg.controller, n), cfg.controller.max_speed_m_s)
    assert r == pytest.approx(ring_radius_m(n, cfg.controller.k1, cfg.controller.k2, cfg.controller.a), abs=0.02)


def test_the_fence_grows_by_the_formation_radius_beyond_one_metre_and_not_for_a_small_team():
    cfg = load_config(uavs=100)
    f, start = cfg.safety.fence, _start(cfg)
    plain = Fence.from_config(f, start, 0.5)
    grown = Fence.from_config(f, start, 0.5, formation_radius_m=4.5)
    assert np.allclose(grown.min_m[:2], plain.min_m[:2] - 3.5) and np.allclose(grown.max_m[:2], plain.max_m[:2] + 3.5)
    assert np.allclose(Fence.from_config(f, start, 0.5, formation_radius_m=0.8).max_m, plain.max_m)
    assert grown.min_m[2] == plain.min_m[2] and grown.max_m[2] == plain.max_m[2]  # z untouched
