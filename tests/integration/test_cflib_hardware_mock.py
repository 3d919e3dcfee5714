"""The cflib driver's hardware behaviour over real cflib on `gs mock` (udp on loopback): the onboard
controller written at connect and read back, the high-level answers the mock sends, the land handover."""

from __future__ import annotations

import time

import pytest

from groundstation.core.clock import RealClock
from groundstation.core.interfaces import RunContext
from gs_drivers.cflib.factory import open_cflib_swarm
from gs_drivers.cflib.highlevel import HL_TAKEOFF_2
from gs_drivers.sim.crazyflie.mock import start_mock
from tests.integration._mock_helpers import CONNECT_TIMEOUT_S, mock_config, mock_shared, wait_until

pytestmark = pytest.mark.integration


def _connected(onboard: str, n_uavs: int = 1):
    cfg = mock_config(n_uavs, ["radio.link_process=false", f"controller.onboard={onboard}"])
    mock = start_mock(cfg, base_port=0)
    link = open_cflib_swarm(mock.uris, RunContext(cfg, RealClock(), mock_shared(mock)))
    return cfg, mock, link, link.connect(CONNECT_TIMEOUT_S)


@pytest.mark.parametrize(("onboard", "code"), [("mellinger", 2)])  # the mock boots with 1 (PID): 2 is written
def test_the_onboard_controller_is_written_at_connect_and_read_back(onboard, code):
    cfg, mock, link, errors = _connected(onboard)
    try:
        assert errors == {"cf1": None}
        # the mock's own parameter store (what its firmware model runs), not cflib's cache
        assert mock.server.uavs[0].param("stabilizer.controller") == code
    finally:
        link.close()
        mock.stop()


@pytest.mark.slow
def test_takeoff_is_answered_and_the_land_handover_never_drops_the_uav():
    cfg, mock, link, errors = _connected("mellinger")
    try:
        assert errors == {"cf1": None}
        u = link._by_name["cf1"]
        assert wait_until(lambda: link.preflight_info(["cf1"])["cf1"]["can_fly"], 3.0)
        link.takeoff(["cf1"], 0.5, 2.0)
        assert wait_until(lambda: HL_TAKEOFF_2 in u.hl_last_answer, 2.0)
        assert u.hl_last_answer[HL_TAKEOFF_2] == 0
        assert wait_until(lambda: link.read(time.monotonic()).pos_m[0, 2] > 0.45, 6.0)
        link.land(["cf1"], 2.0)
        zs = []
        t_end = time.monotonic() + 3.0
        while time.monotonic() < t_end:
            zs.append(float(mock.true_positions()[0, 2]))
            time.sleep(0.02)
        drops = [a - b for a, b in zip(zs, zs[1:])]
        assert zs[-1] < 0.1  # landed
        assert max(drops) < 0.05  # 20 ms samples: a land at 0.25 m/s moves 5 mm; a motors-off gap would fall faster
    finally:
        link.close()
        mock.stop()
