"""The contract with real cflib 0.1.34 over udp://, for each emulated firmware protocol (issue 13 item 3).

gs mock emulating 2026.08 (protocol 12) and 2025.12 (protocol 10) on a CF 2.1 Brushless, which
needs arming: cflib connects, reads the protocol, reads and writes a parameter, logs, arms (through
the supervisor port at 12, the platform port at 10), takes off and lands with the high-level
commander and stops with an emergency stop (supervisor port at 12, localization port at 10).
"""

from __future__ import annotations

import warnings

import pytest

from gs_drivers.sim.crazyflie.mock import start_mock
from tests.integration._mock_helpers import mock_config, open_raw_cf, wait_until

pytestmark = pytest.mark.integration


@pytest.mark.parametrize(("firmware", "protocol"), [("2026.08", 12), ("2025.12", 10)])
def test_cflib_flies_the_emulated_firmware(firmware, protocol):
    from cflib.crazyflie.log import LogConfig

    cfg = mock_config(1, [f"sim.firmware='{firmware}'", "sim.platform=cf21bl"])
    mock = start_mock(cfg, base_port=0)
    cf = None
    try:
        cf = open_raw_cf(mock.uris["cf1"])
        assert cf.platform.get_protocol_version() == protocol
        cf.param.set_value("hlCommander.groupmask", 0)
        assert wait_until(lambda: cf.param.get_value("hlCommander.groupmask") == "0", 2.0)
        got = []
        lc = LogConfig("z", period_in_ms=20)
        lc.add_variable("stateEstimate.z")
        lc.data_received_cb.add_callback(lambda ts, data, conf: got.append(data["stateEstimate.z"]))
        cf.log.add_config(lc)
        lc.start()
        assert wait_until(lambda: len(got) >= 5, 2.0)

        assert not mock.stats("cf1")["can_fly"]  # a Brushless waits for arming
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # cflib warns about the legacy path below protocol 12
            cf.supervisor.send_arming_request(True)
        assert wait_until(lambda: mock.stats("cf1")["can_fly"], 1.0)
        assert mock.stats("cf1")["armed"]

        cf.high_level_commander.takeoff(0.3, 1.0)
        assert wait_until(lambda: got[-1] > 0.25, 3.0)
        cf.high_level_commander.land(0.0, 1.0)
        assert wait_until(lambda: got[-1] < 0.05, 3.0)

        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            cf.supervisor.send_emergency_stop()
        assert wait_until(lambda: mock.stats("cf1")["locked"], 1.0)
        assert wait_until(lambda: mock.stats("cf1")["supervisor_state"] in ("EXCEPT_FREE_FALL", "LOCKED"), 0.5)
    finally:
        if cf is not None:
            cf.close_link()
        mock.stop()
