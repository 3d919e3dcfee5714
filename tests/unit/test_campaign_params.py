"""The Monte Carlo draw: reproducible from (seed, index), inside its ranges, and always a valid Config."""

from __future__ import annotations

import io
import math
import re
import shlex

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from groundstation.apps import campaign as c
from groundstation.apps.campaign.params import _unicycle_inside
from groundstation.config import load_config
from groundstation.core.errors import ConfigError
from groundstation.core.profiles import resolve_profile

CFG = load_config()
DRAWS = [c.draw_run(7, i, 30.0, _cfg=CFG) for i in range(40)]


def test_a_run_is_the_same_whenever_and_wherever_it_is_drawn():
    again = [c.draw_run(7, i, 30.0) for i in (39, 3, 0)]
    assert again == [DRAWS[39], DRAWS[3], DRAWS[0]]
    assert c.draw_run(8, 3, 30.0) != DRAWS[3]
    assert c.draw_run(7, 4, 30.0) != DRAWS[3]


def test_the_fleet_and_the_faults_do_not_depend_on_the_tracking_duration():
    short, long = c.draw_run(7, 5, 20.0), c.draw_run(7, 5, 90.0)
    for key in (
        "starts_m",
        "sim_seed",
        "loss",
        "latency_ms",
        "est_noise_pos_m",
        "est_drift_m_sqrt_s",
        "fail_uav",
        "fail_mode",
    ):
        assert getattr(short, key) == getattr(long, key), key
    assert short.fail_at_s / 20.0 == pytest.approx(long.fail_at_s / 90.0, abs=1e-3)


@pytest.mark.parametrize("p", DRAWS, ids=lambda p: f"run{p.index}")
def test_every_drawn_parameter_lies_in_its_range(p):
    lo, hi = c.RANGES["n_uavs"]
    assert lo <= p.n_uavs <= hi
    assert 0.0 <= p.loss <= 0.10
    assert 0.0 <= p.latency_ms <= 50.0
    assert 0.0 <= p.est_noise_pos_m <= 0.01
    assert 0.0 <= p.est_drift_m_sqrt_s <= 0.01
    assert p.fail_uav in p.names
    assert p.fail_mode in ("land", "motors", "link")
    assert 0.2 * p.duration_s - 0.01 <= p.fail_at_s <= 0.7 * p.duration_s + 0.01
    r_lo, r_hi = c.RANGES["start_radius_m"]
    for x, y in p.starts_m:
        assert r_lo - 1e-3 <= math.hypot(x, y) <= r_hi + 1e-3


@pytest.mark.parametrize("p", DRAWS, ids=lambda p: f"run{p.index}")
def test_starting_positions_are_at_least_0_3_m_apart(p):
    pts = np.array(p.starts_m)
    d = np.linalg.norm(pts[:, None] - pts[None], axis=2)
    assert d[np.triu_indices(len(pts), 1)].min() >= 0.3


def test_the_target_path_is_within_the_turtlebot3_limits_and_covers_the_flight():
    for p in DRAWS:
        prof = np.array(p.profile)
        assert np.all((prof[:, 0] >= 0) & (prof[:, 0] <= 0.22))
        assert np.all(np.abs(prof[:, 1]) <= 2.84)
        assert np.all(prof[:, 2] > 0)
        assert prof[:, 2].sum() >= p.duration_s
    assert len({p.profile for p in DRAWS}) == len(DRAWS)


def test_the_target_path_stays_inside_the_fence_with_room_for_the_formation():
    fz, m = CFG.safety.fence, c.RANGES["path_margin_m"]
    lo, hi = (fz.min_m[0] + m, fz.min_m[1] + m), (fz.max_m[0] - m, fz.max_m[1] - m)
    for p in DRAWS:
        assert _unicycle_inside(p.profile, 0.0, 0.0, math.radians(p.target_start_yaw_deg), lo, hi)


@pytest.mark.parametrize("p", DRAWS[:10], ids=lambda p: f"run{p.index}")
def test_the_overrides_round_trip_into_a_valid_config_of_exactly_the_draw(p):
    cfg = load_config(overrides=p.overrides())
    assert list(cfg.uavs) == p.names
    for name, (x, y) in zip(p.names, p.starts_m):
        assert cfg.uavs[name].initial_pos_m == (x, y, 0.0)
    assert resolve_profile(cfg.target).tolist() == [list(r) for r in p.profile]
    assert cfg.mock.faults.loss == p.loss and cfg.mock.faults.latency_ms == p.latency_ms
    assert cfg.sim.est_noise_pos_m == p.est_noise_pos_m
    assert cfg.sim.est_drift_m_sqrt_s == p.est_drift_m_sqrt_s
    assert cfg.sim.seed == p.sim_seed
    assert (cfg.failure.uav, cfg.failure.at_s, cfg.failure.mode.value) == (p.fail_uav, p.fail_at_s, p.fail_mode)
    assert cfg.mission.duration_s == p.duration_s
    assert c.monte_carlo_run_config(f"7:{p.index}", 30.0) == cfg


def test_the_explicit_command_line_parses_back_to_the_same_overrides():
    p = DRAWS[2]
    cmds = c.reproduce_commands(p)
    argv = shlex.split(cmds["explicit"])
    assert argv[:2] == ["gs", "sim"]
    sets = [argv[k + 1] for k, a in enumerate(argv) if a == "--set"]
    assert sets == p.overrides()
    assert shlex.split(cmds["by_seed"]) == ["gs", "sim", "--monte-carlo-run", "7:2", "--duration", "30"]


def test_a_base_scenario_and_its_overrides_come_first_in_the_commands():
    base = {"scenario": "lab-s1", "overrides": ["controller.k2=0.8"]}
    p = c.draw_run(3, 1, 30.0, base)
    argv = shlex.split(c.reproduce_commands(p, base)["explicit"])
    assert argv[2:6] == ["--scenario", "lab-s1", "--set", "controller.k2=0.8"]
    cfg = c.monte_carlo_run_config("3:1", 30.0, base)
    assert cfg.controller.k2 == 0.8 and cfg.name == load_config("lab-s1").name
    assert c.run_overrides(3, 1, 30.0, base)[0] == "controller.k2=0.8"


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**32), index=st.integers(0, 10**6))
def test_any_seed_and_index_gives_a_valid_config(seed, index):
    p = c.draw_run(seed, index, 40.0, _cfg=CFG)
    cfg = load_config(overrides=p.overrides())
    assert len(cfg.uavs) == p.n_uavs


@pytest.mark.parametrize("spec", ["1", "a:b", "1:2:3", "-1:2", "1:-2", ""])
def test_a_malformed_run_spec_is_a_config_error_naming_it(spec):
    with pytest.raises(ConfigError, match="SEED:INDEX"):
        c.parse_run_spec(spec)


def test_an_unknown_executor_or_base_key_is_a_config_error():
    with pytest.raises(ConfigError, match="executor"):
        c.execute([], 1, "ray")
    with pytest.raises(ConfigError, match="unknown key 'scenrio'"):
        c.Base.of({"scenrio": "lab-s1"})


class TickingClock:
    """A clock that advances one second each time it is read: a campaign where every run takes ~1 s."""

    def __init__(self):
        self.t = 0.0

    def __call__(self):
        self.t += 1.0
        return self.t


def _redraws(text: str) -> list[str]:
    """The bar states tqdm wrote (each redraw starts with a carriage return)."""
    return [s for s in re.split(r"[\r\n]", text) if s.strip()]


def test_the_progress_bar_on_a_plain_stream_is_rate_limited_and_ends_with_the_total(monkeypatch):
    import tqdm.std

    monkeypatch.setattr(tqdm.std, "time", TickingClock())
    buf = io.StringIO()
    bar = c.TextProgress(500, buf, "runs", line_interval_s=3600)
    for _ in range(500):
        bar.update(1, "collisions 0")
    bar.close()
    lines = _redraws(buf.getvalue())
    assert 1 <= len(lines) <= 2  # ~1,000 s of runs: the opening state and the final one, nothing between
    assert "500/500" in lines[-1] and "collisions 0" in lines[-1]
    assert buf.getvalue().endswith("\n")


def test_the_progress_bar_on_a_plain_stream_redraws_once_per_line_interval(monkeypatch):
    import tqdm.std

    monkeypatch.setattr(tqdm.std, "time", TickingClock())
    buf = io.StringIO()
    bar = c.TextProgress(500, buf, "runs", interval_s=0.0, line_interval_s=100)
    for _ in range(500):
        bar.update()
    bar.close()
    lines = _redraws(buf.getvalue())
    # tqdm reads the clock up to twice per update: 500 updates span 500 to 1,000 s, so 5 to 10 redraws
    # in between (an unlimited bar, or one using interval_s on a plain stream, would make ~500).
    assert 5 + 2 <= len(lines) <= 10 + 2
    assert "500/500" in lines[-1]


def test_no_stream_means_no_progress_output(capsys):
    bar = c.TextProgress(3, None)
    bar.update(3)
    bar.close()
    assert capsys.readouterr() == ("", "")


def test_runs_build_from_the_snapshot_taken_at_start_not_from_files_edited_later(tmp_path, monkeypatch):
    # Regression: an engineer added a key to config/default.yaml while a 1,000-run campaign ran; the
    # workers (older config.py) then refused every later run. Workers now build from a snapshot.
    import dataclasses
    import shutil

    from groundstation.config import config_dir

    shutil.copytree(config_dir(), tmp_path / "config")
    monkeypatch.setenv("GS_CONFIG_DIR", str(tmp_path / "config"))
    p = DRAWS[1]
    snap = c.Base().snapshot()
    (tmp_path / "config" / "default.yaml").write_text("version: 1\nnot_a_key: 1\n")
    cfg = c.config_from_snapshot(snap, p.overrides())
    monkeypatch.delenv("GS_CONFIG_DIR")
    assert dataclasses.replace(cfg, sources=()) == dataclasses.replace(load_config(overrides=p.overrides()), sources=())
