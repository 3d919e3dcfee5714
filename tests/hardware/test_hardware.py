"""The lab's rig check: real Crazyflies over a Crazyradio, motors off. Runs only with GS_RADIO_URIS.

    GS_RADIO_URIS=radio://0/80/2M/E7E7E7E701,radio://0/80/2M/E7E7E7E702 pytest -m hardware tests/hardware

The rig: one Crazyradio (PA or 2.0) on this machine; each Crazyflie 2.1 with a Flow deck v2,
a charged battery, standing still, upright, on the bench (props may stay on: nothing here spins
a motor; remove them anyway if people lean over the bench). The UAVs are named cf1, cf2, ... in
URI order and get the default config's starting positions. These tests prove the radio path
end to end: cflib connects through gs's driver, the pre-flight facts arrive (protocol version,
Flow deck, battery, converged estimator, supervisor can fly), and `gs bench` meets every
threshold of the `bench:` config section (echo latency and loss, log rate, the setpoint round
trip through `ctrltarget`) without the motors ever turning.
"""

from __future__ import annotations

import dataclasses
import json
import os
import types

import pytest

from groundstation.config import load_config
from groundstation.core.clock import RealClock
from groundstation.core.interfaces import RunContext

pytestmark = pytest.mark.hardware

URIS = [u.strip() for u in os.environ.get("GS_RADIO_URIS", "").split(",") if u.strip()]
if not URIS:
    pytest.skip(
        "hardware tier: set GS_RADIO_URIS to comma-separated radio:// URIs of Crazyflies on the bench",
        allow_module_level=True,
    )


@pytest.fixture(scope="module")
def lab_config():
    cfg = load_config(uavs=len(URIS))
    uavs = {n: dataclasses.replace(u, uri=uri) for (n, u), uri in zip(cfg.uavs.items(), URIS)}
    return dataclasses.replace(cfg, uavs=types.MappingProxyType(uavs))


@pytest.fixture
def link(lab_config):
    from gs_drivers.cflib.factory import open_cflib_swarm

    ctx = RunContext(lab_config, RealClock())
    link = open_cflib_swarm({n: u.uri for n, u in lab_config.uavs.items()}, ctx)
    yield link
    link.close()


def test_every_crazyflie_on_the_bench_connects_and_reports_its_preflight_facts(link, lab_config):
    from groundstation.apps.bench import _wait_preflight
    from groundstation.core.safety import preflight_checks

    errors = link.connect(lab_config.mission.connect_timeout_s)
    assert all(e is None for e in errors.values()), errors
    _wait_preflight(link, link.names, lab_config, RealClock())
    info = link.preflight_info(link.names)
    for name in link.names:
        checks = preflight_checks(info[name], lab_config, lab_config.uav_type(name))
        assert all(c.ok for c in checks), (name, [vars(c) for c in checks])


def test_the_bench_passes_with_the_motors_off(lab_config, tmp_path):
    from groundstation.apps.bench import run_bench

    code = run_bench(lab_config, 5.0, tmp_path)
    report = json.loads((tmp_path / "bench.json").read_text())
    assert code == 0, report["failures"]
    for name, r in report["uavs"].items():
        assert r["metrics"]["max_thrust"] == 0.0 and not r["metrics"]["flying_seen"], name
