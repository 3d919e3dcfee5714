"""Bitcraze's cfclient, unchanged, offscreen against the simulated Crazyflie.

tools/bitcraze_cfclient_driver.py starts cfclient's main window (QT_QPA_PLATFORM=offscreen),
selects the mock's URI and presses connect, lets it load the TOCs and run its tabs' log blocks,
then grabs the window. Shown: it connected (and stayed so), every log variable its tabs ask for is
in the TOC, no exception in a Qt slot or a cflib callback, its battery (1 s) and pose blocks streamed
for the whole run, the screenshot was written.
"""

from __future__ import annotations

import pytest

pytestmark = pytest.mark.bitcraze

RUN_S = 10.0


def test_cfclient_connects_loads_the_tocs_and_logs_without_an_exception(tools, tools_mock, tmp_path):
    shot = tmp_path / "cfclient.png"
    s = tools.run_cfclient(tools_mock.uris["cf1"], RUN_S, shot)
    assert s["connected"] and s["fully_connected_s"] is not None and not s["lost"] and not s["failed"], s
    assert s["missing_log_vars"] == [], s["missing_log_vars"]
    assert s["tracebacks"] == [], s["tracebacks"]
    assert s["log_packets"].get("Battery", 0) >= 0.7 * RUN_S  # 1 Hz, less the connect and a slow machine
    assert s["log_packets"].get("Pose", 0) >= 0.5 * RUN_S * 10  # at least 10 Hz
    started = {n for n, b in s["log_blocks"].items() if b["started"]}  # the plotter's configs wait for a click
    assert {"Battery", "Pose", "Motors"} <= started, s["log_blocks"]
    assert shot.is_file() and shot.stat().st_size > 10_000


def test_cfclient_arms_takes_off_and_lands_from_its_flight_tab(tools, tools_mock, tmp_path):
    # The flight tab's Arm, then Take off (high-level takeoff 0.5 m above the estimate, in 1 s),
    # then Land, pressed as a user would; a disabled button ignores the press, so an unarmable or
    # "cannot fly" Crazyflie shows up here. The true height: above 0.4 m (0.5 m less a margin for
    # the 20 Hz sampling and a slow machine), below 0.1 m 2.5 s after Land.
    s = tools.run_cfclient(tools_mock.uris["cf1"], 4.0, tmp_path / "cfclient.png", tools_mock, fly=True)
    assert s["connected"] and s["tracebacks"] == [], s
    arm = s["pressed"]["armButton"]
    assert arm["enabled"] or arm["text"] == "Auto armed", s["pressed"]  # a Crazyflie 2.1 arms itself
    assert s["pressed"]["commanderTakeOffButton"]["enabled"], s["pressed"]
    assert s["max_z_m"] > 0.4 and s["final_z_m"] < 0.1, (s["max_z_m"], s["final_z_m"], s["pressed"])
    assert (tmp_path / "cfclient-flight.png").is_file()
