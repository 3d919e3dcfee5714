"""`gs bench` and the pre-flight facts over real cflib, on simulated Crazyflies on loopback.

Every server binds 127.0.0.1 on free ports; every wait has a deadline.
"""

from __future__ import annotations

import dataclasses
import json
import threading
import time
import types

import numpy as np
import pytest

from groundstation.apps.bench import run_bench
from groundstation.core.clock import RealClock
from groundstation.core.interfaces import RunContext
from gs_drivers.cflib.factory import open_cflib_swarm
from gs_drivers.sim.crazyflie.mock import start_mock
from tests.integration._mock_helpers import CONNECT_TIMEOUT_S, mock_config, mock_shared, wait_until

pytestmark = pytest.mark.integration

BENCH_S = 1.5


def _bench(tmp_path, overrides=(), n_uavs=2):
    import io

    cfg = mock_config(n_uavs, ["mock.base_port=0", *overrides])
    out = io.StringIO()
    code = run_bench(cfg, BENCH_S, tmp_path, stream=out)
    report = json.loads((tmp_path / "bench.json").read_text())
    return code, report, out.getvalue()


def _with_uris(cfg, uris):
    """The config with these URIs, as a lab config would have them."""
    uavs = {n: dataclasses.replace(u, uri=uris[n]) for n, u in cfg.uavs.items()}
    return dataclasses.replace(cfg, uavs=types.MappingProxyType(uavs))


@pytest.fixture
def mock_link():
    opened = []

    def make(n_uavs=2, overrides=()):
        cfg = mock_config(n_uavs, overrides)
        mock = start_mock(cfg, base_port=0)
        ctx = RunContext(cfg, RealClock(), mock_shared(mock))
        link = open_cflib_swarm(mock.uris, ctx)
        opened.append((link, mock))
        assert all(e is None for e in link.connect(CONNECT_TIMEOUT_S).values())
        return link, mock

    yield make
    for link, mock in opened:
        link.close()
        mock.stop()


def test_the_bench_passes_on_a_clean_mock_and_writes_every_measure(tmp_path):
    code, report, text = _bench(tmp_path)
    assert code == 0, text
    assert report["passed"] and report["failures"] == []
    for name in ("cf1", "cf2"):
        m = report["uavs"][name]["metrics"]
        # today: latency median 0.7-0.9 ms, round trip 4.1-4.7 ms (bounds 11x and 5x)
        assert m["latency_ms_median"] < 10 and m["echo_ratio"] >= 0.9
        assert m["roundtrip_ms_median"] < 25 and m["setpoint_seen_ratio"] >= 0.9
        assert m["ctrltarget_mismatches"] == 0 and m["log_rate_ratio"] >= 0.9
        assert m["flow_deck"] is True and m["can_fly"] is True and 3.9 < m["battery_v"] < 4.3
        assert all(c["ok"] for c in report["uavs"][name]["preflight"])
    assert "cf1" in text and "pass" in text


def test_twenty_percent_loss_fails_the_bench_naming_each_uav_and_the_loss_threshold(tmp_path):
    code, report, text = _bench(tmp_path, ["mock.faults.loss=0.2"])
    assert code == 1
    for name in ("cf1", "cf2"):
        missed = {m["threshold"] for m in report["uavs"][name]["misses"]}
        assert "bench.min_echo_ratio" in missed
    assert "cf1: echo answered ratio (packet loss)" in text and "(bench.min_echo_ratio)" in text


def test_thirty_ms_of_extra_latency_fails_the_bench_naming_the_uav_and_the_latency_threshold(tmp_path, monkeypatch):
    # The latency starts once cf2 is connected: 30 ms each way from the start would keep cflib's
    # connect (about 500 request/reply round trips with the firmware's full tables) from finishing
    # within the connect timeout (test_cli_bench shows that failure).
    import groundstation.apps.bench as bench_app
    import gs_drivers.sim.crazyflie.mock as mock_module

    mocks, start, wait = [], mock_module.start_mock, bench_app._wait_preflight
    monkeypatch.setattr(mock_module, "start_mock", lambda *a, **k: mocks.append(start(*a, **k)) or mocks[-1])

    def slow_once_connected(*a, **k):
        mocks[0].set_fault("cf2", "latency_ms", 30)
        return wait(*a, **k)

    monkeypatch.setattr(bench_app, "_wait_preflight", slow_once_connected)
    code, report, text = _bench(tmp_path)
    assert code == 1
    assert report["uavs"]["cf1"]["passed"], report["uavs"]["cf1"]["misses"]
    missed = {m["threshold"] for m in report["uavs"]["cf2"]["misses"]}
    assert {"bench.max_latency_ms", "bench.max_roundtrip_ms"} <= missed
    assert report["uavs"]["cf2"]["metrics"]["latency_ms_median"] > 60  # 30 ms each way
    assert "cf2: echo latency median" in text and "(bench.max_latency_ms)" in text


def test_the_bench_through_configured_udp_uris_never_turns_the_motors_on(tmp_path):
    cfg = mock_config(2, ["mock.base_port=0"])
    with start_mock(cfg, base_port=0) as mock:
        lab = _with_uris(cfg, mock.uris)  # given URIs: run_bench starts no simulator of its own
        result = {}
        runner = threading.Thread(
            target=lambda: result.setdefault("code", run_bench(lab, BENCH_S, tmp_path, quiet=True))
        )
        runner.start()
        motors_seen = set()
        while runner.is_alive():
            for name in mock.names:
                if mock.stats(name)["motors_on"]:
                    motors_seen.add(name)
            runner.join(0.005)
        stats = {n: mock.stats(n) for n in mock.names}
    assert result["code"] == 0
    assert motors_seen == set()
    for name, s in stats.items():
        assert s["setpoints"] >= BENCH_S * cfg.bench.setpoint_rate_hz * 0.9  # the round-trip setpoints did arrive
        assert not s["locked"]  # nothing latched: the UAV can fly after the bench
    report = json.loads((tmp_path / "bench.json").read_text())
    assert report["uavs"]["cf1"]["uri"] == mock.uris["cf1"]
    assert report["uavs"]["cf1"]["metrics"]["max_thrust"] == 0.0


def test_a_missing_flow_deck_fails_the_bench_on_the_flow_deck_check(tmp_path):
    code, report, text = _bench(tmp_path, ["mock.uavs={cf1: {faults: {flow_deck_missing: true}}}"])
    assert code == 1
    assert report["uavs"]["cf2"]["passed"]
    # Without a Flow deck nothing observes the position: its variances (varX/Y/Z) never converge either.
    assert [m["threshold"] for m in report["uavs"]["cf1"]["misses"]] == [
        "preflight.Flow deck",
        "preflight.estimator converged",
    ]
    assert "cf1: pre-flight check 'Flow deck' failed" in text


def test_preflight_info_over_cflib_reports_a_missing_flow_deck(mock_link):
    link, _ = mock_link(2, ["mock.uavs={cf2: {faults: {flow_deck_missing: true}}}"])
    info = link.preflight_info(link.names)
    assert info["cf1"]["flow_deck"] is True
    assert info["cf2"]["flow_deck"] is False
    assert info["cf1"]["connected"] and info["cf1"]["protocol_version"] == 12


def test_preflight_info_shows_the_estimator_settling_after_the_connect_reset(mock_link):
    link, _ = mock_link(1)
    assert wait_until(lambda: link.preflight_info(["cf1"])["cf1"]["kalman_var_m2"] is not None, 2.0)
    first = max(link.preflight_info(["cf1"])["cf1"]["kalman_var_m2"])
    limit = mock_config(1).preflight.max_kalman_var_m2
    # Issue 13 item 2 (changed on purpose): kalman.varPX/PY/PZ are body-velocity variances; the
    # firmware starts them at 1e-4, already below cflib's 1e-3 limit, and they settle on the floor
    # (x, y to ~6e-5, z to ~1.6e-4: firmware.kalman_var) within about a second, below the limit.
    assert first < limit
    time.sleep(1.0)
    settled = max(link.preflight_info(["cf1"])["cf1"]["kalman_var_m2"])
    time.sleep(0.3)
    info = link.preflight_info(["cf1"])["cf1"]
    assert settled < limit and abs(max(info["kalman_var_m2"]) - settled) < 0.1 * settled  # settled: within 10 %
    assert info["can_fly"] is True and 3.9 < info["battery_v"] < 4.3 and info["estimate_age_s"] < 0.5


def test_an_estimate_nan_fault_shows_up_as_nan_in_the_snapshot(mock_link):
    link, mock = mock_link(2)
    assert np.isfinite(link.read(time.monotonic()).pos_m).all()
    mock.set_fault("cf2", "estimate_nan", True)
    assert wait_until(lambda: np.isnan(link.read(time.monotonic()).pos_m[1]).all(), 2.0)
    snap = link.read(time.monotonic())
    assert np.isfinite(snap.pos_m[0]).all() and np.isnan(snap.vel_m_s[1]).all()
    assert snap.age_s[1] < 0.5  # still arriving, just NaN


def test_the_snapshot_carries_battery_and_supervisor_flags_from_the_status_block(mock_link):
    link, mock = mock_link(1)
    assert wait_until(lambda: np.isfinite(link.read(time.monotonic()).battery_v[0]), 2.0)
    snap = link.read(time.monotonic())
    assert 3.9 < snap.battery_v[0] < 4.3
    assert not snap.is_flying[0] and not snap.is_locked[0]
    link.emergency_stop(["cf1"])
    assert wait_until(lambda: link.read(time.monotonic()).is_locked[0], 2.0)
