"""What the cflib driver is given (drivers/cflib/settings.py), the mock's fault injector
(drivers/sim/crazyflie/mock_faults.py) and the `mock://` resolution of groundstation/apps/hardware.py:
the driver itself knows nothing of the simulated Crazyflies."""

import pickle
from unittest import mock as um

import pytest

from groundstation.apps.hardware import resolve_mock_uris
from groundstation.config import load_config
from groundstation.core.errors import ConfigError, LinkError, NotSupportedError
from groundstation.core.types import FailMode
from gs_drivers.cflib.settings import LinkSettings, UavStart, inject_hardware_fault
from gs_drivers.sim.crazyflie.mock import MockServer
from gs_drivers.sim.crazyflie.mock_faults import MockFaults


def _mock(uris):
    m = um.Mock(spec=MockServer)
    m.uris = uris
    return m


def test_link_settings_carry_each_start_and_the_landing_and_survive_pickling():
    cfg = load_config(uavs=2, overrides=["radio.start_method=fork"])
    s = LinkSettings.from_config(cfg, {"cf1": "udp://127.0.0.1:1", "cf2": "udp://127.0.0.1:2"})
    assert s.starts["cf2"] == UavStart(tuple(cfg.uavs["cf2"].initial_pos_m), cfg.uavs["cf2"].initial_yaw_deg)
    assert (s.land_duration_s, s.landed_z_m) == (cfg.mission.land_duration_s, cfg.detection.landed_z_m)
    assert s.start_method == "fork"
    assert pickle.loads(pickle.dumps(s)) == s  # what the link process's child gets


def test_a_uri_for_a_uav_the_config_does_not_have_is_a_link_error():
    with pytest.raises(LinkError, match="cf9"):
        LinkSettings.from_config(load_config(uavs=1), {"cf9": "radio://0/80/2M"})


def test_the_start_method_is_spawn_by_default_and_checked_by_name():
    assert load_config(uavs=1).radio.start_method == "spawn"
    assert load_config(uavs=1, overrides=["radio.start_method=null"]).radio.start_method is None
    with pytest.raises(ConfigError, match="radio.start_method.*'vfork' is not one of"):
        load_config(uavs=1, overrides=["radio.start_method=vfork"])


def test_motor_and_link_faults_without_a_fault_injector_are_not_supported():
    with pytest.raises(NotSupportedError, match="can only be made to land"):
        inject_hardware_fault(None, "cf1", "radio://0/80/2M", FailMode.MOTORS)


def test_the_mock_fault_injector_sets_the_simulated_crazyflies_fault_flag():
    m = _mock({"cf1": "udp://127.0.0.1:19850", "cf2": "udp://127.0.0.1:19851"})
    faults = MockFaults(m)
    inject_hardware_fault(faults, "cf2", "udp://127.0.0.1:19851", FailMode.MOTORS)
    faults.inject_fault("cf1", "udp://127.0.0.1:19850", FailMode.LINK)
    assert m.set_fault.call_args_list == [um.call("cf2", "motor_failure", True), um.call("cf1", "silent", True)]


def test_the_mock_fault_injector_refuses_a_uav_it_does_not_serve_on_that_uri():
    m = _mock({"cf1": "udp://127.0.0.1:19850"})
    with pytest.raises(NotSupportedError, match="needs the simulated Crazyflie"):
        MockFaults(m).inject_fault("cf1", "radio://0/80/2M/E7E7E7E701", FailMode.MOTORS)
    with pytest.raises(NotSupportedError):
        MockFaults(m).inject_fault("cf2", "udp://127.0.0.1:19850", FailMode.LINK)
    m.set_fault.assert_not_called()


def test_mock_uris_resolve_to_the_udp_uri_the_mock_serves_and_others_stay():
    m = _mock({"cf1": "udp://127.0.0.1:19850", "cf2": "udp://127.0.0.1:19851"})
    uris = {"cf1": "mock://", "cf2": "mock://cf1", "cf3": "radio://0/80/2M/E7E7E7E703"}
    assert resolve_mock_uris(uris, m) == {
        "cf1": "udp://127.0.0.1:19850",
        "cf2": "udp://127.0.0.1:19850",
        "cf3": "radio://0/80/2M/E7E7E7E703",
    }


def test_a_mock_uri_with_no_mock_serving_it_is_a_link_error():
    with pytest.raises(LinkError, match="needs a running mock serving 'cf7'"):
        resolve_mock_uris({"cf1": "mock://cf7"}, _mock({"cf1": "udp://127.0.0.1:19850"}))
    with pytest.raises(LinkError):
        resolve_mock_uris({"cf1": "mock://cf1"}, None)
