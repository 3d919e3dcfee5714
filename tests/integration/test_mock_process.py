"""The simulated fleet served from a child process (start_mock(process=True)) behaves like the
in-process one through the same methods, and gs fly uses it from mock.process_min_uavs UAVs on."""

import numpy as np
import pytest

from groundstation.config import load_config
from groundstation.core.errors import ConfigError, NotSupportedError
from gs_drivers.sim.crazyflie.mock import MockProcess, start_mock

pytestmark = pytest.mark.integration


def test_a_fleet_in_a_child_process_answers_faults_stats_and_true_positions_like_the_in_process_one():
    cfg = load_config(uavs=3)
    with start_mock(cfg, base_port=0, process=True) as mock:
        assert isinstance(mock, MockProcess)
        assert mock.names == ("cf1", "cf2", "cf3") and all(u.startswith("udp://127.0.0.1:") for u in mock.uris.values())
        np.testing.assert_allclose(mock.true_positions(), [cfg.uavs[n].initial_pos_m for n in mock.names], atol=1e-9)
        mock.set_fault("cf2", "loss", 0.25)
        assert mock.faults("cf2")["loss"] == 0.25 and mock.faults("cf1")["loss"] == 0.0
        assert mock.stats("cf1")["setpoints"] == 0
        mock.arm_events()
        with pytest.raises(ConfigError, match="not one of"):
            mock.set_fault("cf9", "loss", 0.1)
        with pytest.raises(NotSupportedError):
            mock.server  # noqa: B018 - the CrtpServer lives in the child


def test_cflib_connects_to_uavs_served_from_a_child_process():
    from groundstation.core.clock import RealClock
    from groundstation.core.interfaces import RunContext
    from gs_drivers.cflib.factory import open_cflib_swarm

    cfg = load_config(uavs=2)
    with start_mock(cfg, base_port=0, process=True) as mock:
        link = open_cflib_swarm(mock.uris, RunContext(cfg, RealClock()))
        try:
            assert link.connect(10.0) == {"cf1": None, "cf2": None}
            snap = link.read(0.0)
            np.testing.assert_allclose(snap.pos_m, [cfg.uavs[n].initial_pos_m for n in mock.names], atol=0.05)
        finally:
            link.close()
