"""The fault matrix (issue 8 §2): each fault injected into a real-time `gs fly` on the mock (real
cflib over loopback UDP to the simulated Crazyflies, the real rosbridge client against the
simulated Turtlebot3), and what came of it: the operator's message, the log's events, the
detection time and the outcome. With GS_WRITE_FAULT_MATRIX=1 the tests write docs/fault-matrix.md
(one row per fault, fixed order; a plain test run leaves the tree clean); rows already proven by
other tests are referenced, not re-flown.

Timed faults are `mock.events` / `target.sim_server.events`, counted from tracking start.
Detection bounds are the issue's (0.5 s for a silent link) or the configured thresholds plus a
margin for a loaded 2-core machine; the measured values go into the table.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

from groundstation.apps.cli import main
from groundstation.record.reader import read_log
from tests.integration._mock_helpers import mock_config, wait_until

pytestmark = pytest.mark.integration

REPO = Path(__file__).resolve().parents[2]
MATRIX = REPO / "docs" / "fault-matrix.md"
TICK_S = 0.05

# Table order (and the rows other tests prove, with what they assert).
ORDER = [
    "link silent mid-track",
    "link refused at connect",
    "link refused mid-track",
    "one UAV never connects",
    "two UAVs fail at once",
    "UAV fails during takeoff",
    "UAV fails during landing",
    "battery critical",
    "motors fail (UAV drops)",
    "estimator NaN",
    "estimator drift",
    "odometry stall (hold)",
    "odometry loss (land all)",
    "odometry clock jump",
    "gs gets SIGINT",
    "gs gets SIGTERM",
    "gs gets SIGHUP (terminal closed)",
    "gs gets SIGKILL",
    "gs gets SIGKILL, cflib in gs's process",
]
REFERENCED = {
    "gs gets SIGINT": dict(
        detection="next tick (signal handler)",
        outcome="every UAV lands; exit 130; links and log closed",
        sees="`gs: SIGINT: landing every UAV (again to kill the motors)`",
        log="`operator: land all`, then `<uav>: tracking -> landing`; last phase `land`; summary `signals: [SIGINT]`",
        test="test_fly_signals.py::test_a_stop_signal_during_tracking_lands_every_uav_and_closes_the_log[SIGINT]",
    ),
    "gs gets SIGTERM": dict(
        detection="next tick (signal handler)",
        outcome="every UAV lands; exit 143; links and log closed",
        sees="`gs: SIGTERM: landing every UAV (again to kill the motors)`",
        log="as SIGINT, summary `signals: [SIGTERM]`",
        test="test_fly_signals.py::test_a_stop_signal_during_tracking_lands_every_uav_and_closes_the_log[SIGTERM]",
    ),
    "gs gets SIGHUP (terminal closed)": dict(
        injected=(
            "SIGHUP to gs's whole process group (a closed terminal, a dropped SSH session), "
            "the Crazyflies served by a child process"
        ),
        detection="next tick (signal handler)",
        outcome=(
            "every UAV lands; exit 129; links and log closed; the link process and the simulated Crazyflies "
            "ignore the hang-up, fly on until gs has landed everyone, and end with it"
        ),
        sees="nothing (the terminal is gone: gs points its terminal fds at /dev/null)",
        log="as SIGINT, summary `signals: [SIGHUP]`",
        test="test_fly_signals.py::test_a_stop_signal_during_tracking_lands_every_uav_and_closes_the_log[SIGHUP]",
    ),
}
HEADER = (
    "| fault | injected | detection time | outcome | operator sees | log says | test |\n|---|---|---|---|---|---|---|\n"
)


def _cell(text) -> str:
    return str(text).replace("|", "\\|").replace("\n", " ")


def _old_rows() -> dict[str, str]:
    """The committed table's rows by fault, so a partial run (-k) keeps the rows it did not re-run."""
    if not MATRIX.exists():
        return {}
    rows = {}
    for line in MATRIX.read_text().splitlines():
        if line.startswith("| ") and not line.startswith("| fault ") and "|---" not in line:
            rows[line[2:].split(" | ", 1)[0]] = line
    return rows


@pytest.fixture(scope="session")
def matrix():
    """Collects one row per fault; writes docs/fault-matrix.md in ORDER at the end of the session
    (with GS_WRITE_FAULT_MATRIX=1)."""
    rows: dict[str, str] = {}
    yield rows
    old = _old_rows()
    for fault, r in REFERENCED.items():
        rows.setdefault(
            fault,
            "| "
            + " | ".join(
                _cell(c)
                for c in (
                    fault,
                    r.get("injected", "(see test)"),
                    r["detection"],
                    r["outcome"],
                    r["sees"],
                    r["log"],
                    r["test"] + " (referenced)",
                )
            )
            + " |",
        )
    body = "".join((rows.get(f) or old.get(f) or f"| {f} | not run | | | | | |") + "\n" for f in ORDER)
    if os.environ.get("GS_WRITE_FAULT_MATRIX") != "1":
        return
    MATRIX.parent.mkdir(parents=True, exist_ok=True)
    MATRIX.write_text(
        "# Fault matrix\n\n"
        'Generated by `pytest -m "slow or not slow" tests/integration/test_fault_matrix.py` (do not edit by hand): every fault\n'
        "injected into a real-time `gs fly` on the mock (real cflib over loopback UDP, the rosbridge client\n"
        "over a real websocket). Times are seconds; the detection time runs from the fault to the event\n"
        "that reports it, measured on this run (20 Hz ticks, so ±0.05 s). Faults are timed from tracking\n"
        "start (`mock.events`, `target.sim_server.events`).\n\n" + HEADER + body
    )


def add_row(matrix, request, fault, injected, detection, outcome, sees, log):
    matrix[fault] = (
        "| "
        + " | ".join(
            _cell(c)
            for c in (fault, injected, detection, outcome, sees, log, f"test_fault_matrix.py::{request.node.name}")
        )
        + " |"
    )


class Run:
    """A finished `gs fly`: exit code, summary.json, the log's arrays and its events in tracking time."""

    def __init__(self, code, out: Path):
        self.code = code
        self.s = json.loads((out / "summary.json").read_text())
        self.a, _, self.meta = read_log(out / "log.mcap")
        k = np.flatnonzero(np.isfinite(self.a.t_track_s))
        self.t0 = float(self.a.t_s[k[0]] - self.a.t_track_s[k[0]]) if len(k) else float("nan")
        self.events = [(e.t_s - self.t0, e) for e in self.a.events]

    def first(self, kind, uav=None, contains=""):
        for t, e in self.events:
            if e.kind == kind and (uav is None or e.uav == uav) and contains in e.message:
                return t, e
        return None, None

    def failure(self, uav):
        (f,) = [f for f in self.s["failures"] if f["uav"] == uav]
        return f

    def mode_changes(self, needle):
        return [e for _, e in self.events if e.kind == "mode" and needle in e.message]


# Rows that vary a fault another row or test already covers run with `pytest -m slow`, to keep the
# default run under 10 minutes; regenerating the matrix runs every row:
# GS_WRITE_FAULT_MATRIX=1 pytest -m "slow or not slow" tests/integration/test_fault_matrix.py
SLOW_ROW = pytest.mark.slow


def fly(tmp_path, *argv, uavs=3, duration=6.0) -> Run:
    out = tmp_path / "run"
    code = main(
        [
            "fly",
            "--quiet",
            "--out",
            str(out),
            "--set",
            "mock.base_port=0",
            "--uavs",
            str(uavs),
            "--duration",
            str(duration),
            *argv,
        ]
    )
    return Run(code, out)


def events_arg(*events) -> list[str]:
    return ["--set", "mock.events=" + json.dumps([dict(zip(("t_s", "uav", "fault", "value"), e)) for e in events])]


def target_events_arg(*events) -> list[str]:
    return [
        "--set",
        "target.sim_server.events=" + json.dumps([dict(zip(("t_s", "fault", "value"), e)) for e in events]),
    ]


def fly_config(tmp_path, uris: dict, initial: dict, extra: dict | None = None) -> Path:
    """A config file that points gs fly at Crazyflies somebody else serves (udp:// URIs)."""
    f = tmp_path / "fly.yaml"
    doc = {
        "version": 1,
        "uavs": {n: {"uri": uris[n], "initial_pos_m": list(initial[n])} for n in uris},
        **(extra or {}),
    }
    f.write_text(yaml.safe_dump(doc))
    return f


# --- the UAV links -------------------------------------------------------------------------------


def test_a_link_that_goes_silent_mid_track_is_detected_within_half_a_second_and_the_survivors_reform(
    tmp_path, matrix, request
):
    # The survivors keep away from the silent UAV for safety.lost_obstacle_s (2.6 s: it may still
    # hover) before they close the gap, then need metrics.hold_s (2 s) steady: ~5 s after the fault.
    r = fly(tmp_path, *events_arg((2.0, "cf3", "silent", True)), duration=12.0)
    f = r.failure("cf3")
    detect = f["t_detected_s"] - 2.0
    assert 0 < detect <= 0.5
    assert "link lost" in f["reason"]
    assert f["t_reconverged_s"] is not None and f["t_reconverged_s"] < 10.0
    assert r.s["active_final"] == ["cf1", "cf2"] and r.s["collisions"] == []
    assert r.s["final_modes"] == {"cf1": "landed", "cf2": "landed", "cf3": "failed"}
    _, ev = r.first("failure_detected", "cf3")
    assert r.code == 0
    add_row(
        matrix,
        request,
        "link silent mid-track",
        "`mock.events` silent at 2 s (3 UAVs)",
        f"{detect:.2f}",
        f"cf3 failed, landing handed to the firmware; cf1, cf2 re-formed {f['t_reconverged_s'] - 2.0:.1f} s after "
        "the fault and landed; exit 0",
        ev.message,
        "`failure_detected` cf3, `cf3: tracking -> failed (...)`",
    )


@SLOW_ROW  # by default: test_cflib_mock.py and test_swarmlink_contract.py refuse a UAV at connect
def test_a_link_refused_at_connect_fails_that_uav_before_takeoff_and_the_others_fly(tmp_path, matrix, request):
    r = fly(tmp_path, "--set", "mock.uavs={cf3: {faults: {refuse: true}}}", duration=4.0)
    assert "cf3" in r.s["connect_errors"]
    assert r.s["final_modes"] == {"cf1": "landed", "cf2": "landed", "cf3": "failed"}
    assert np.nanmax(r.a.true_pos_m[:, 2, 2]) < 0.01  # cf3 never left the floor
    t, ev = r.first("connect_failed", "cf3")
    assert ev is not None and r.s["completed"] and r.code == 0
    add_row(
        matrix,
        request,
        "link refused at connect",
        "`mock.uavs.cf3.faults.refuse` (port closed)",
        "at connect",
        "cf3 failed before takeoff; cf1, cf2 flew the mission; exit 0",
        ev.message,
        "`connect_failed` cf3; summary `connect_errors`",
    )


@SLOW_ROW
def test_a_link_refused_mid_track_is_detected_as_a_lost_link(tmp_path, matrix, request):
    r = fly(tmp_path, *events_arg((2.0, "cf3", "refuse", True)), duration=5.0)
    f = r.failure("cf3")
    detect = f["t_detected_s"] - 2.0
    assert 0 < detect <= 1.0
    assert r.s["active_final"] == ["cf1", "cf2"] and r.s["collisions"] == [] and r.code == 0
    _, ev = r.first("failure_detected", "cf3")
    add_row(
        matrix,
        request,
        "link refused mid-track",
        "`mock.events` refuse at 2 s",
        f"{detect:.2f}",
        "cf3 failed; cf1, cf2 re-formed and landed; exit 0",
        ev.message,
        "`failure_detected` cf3",
    )


def test_a_uav_that_never_answers_fails_at_the_connect_timeout_and_the_others_fly(tmp_path, matrix, request):
    # a 10 s connect timeout (the default 30 s is sized for a cold cache on one radio) keeps the row short
    r = fly(tmp_path, "--set", "mock.uavs={cf3: {faults: {silent: true}}}", "--set", "mission.connect_timeout_s=10",
            duration=4.0)  # fmt: skip
    _, ev = r.first("connect_failed", "cf3")
    others = {n: m for n, m in r.s["final_modes"].items() if n != "cf3"}
    ok = all(m == "landed" for m in others.values())
    add_row(
        matrix,
        request,
        "one UAV never connects",
        "`mock.uavs.cf3.faults.silent` from the start",
        "`mission.connect_timeout_s` (10 s here; 30 s by default)",
        "cf3 failed, never took off; cf1, cf2 flew; exit 0"
        if ok
        else f"cf1, cf2 also failed to connect ({r.s['connect_errors'].get('cf1')}); nothing flew; exit {r.code}",
        ev.message if ev else "n/a",
        "`connect_failed` for cf3; summary `connect_errors`",
    )
    assert "cf3" in r.s["connect_errors"]
    assert ok and r.code == 0
    assert np.nanmax(r.a.true_pos_m[:, 2, 2]) < 0.01


@SLOW_ROW
def test_two_uavs_failing_in_the_same_tick_are_both_detected_and_the_two_others_reform(tmp_path, matrix, request):
    r = fly(
        tmp_path, *events_arg((2.0, "cf3", "silent", True), (2.0, "cf4", "motor_failure", True)), uavs=4, duration=8.0
    )
    f3, f4 = r.failure("cf3"), r.failure("cf4")
    d3, d4 = f3["t_detected_s"] - 2.0, f4["t_detected_s"] - 2.0
    assert 0 < d3 <= 0.5 and 0 < d4 <= 0.5
    assert r.s["active_final"] == ["cf1", "cf2"] and r.s["collisions"] == [] and r.code == 0
    assert r.s["final_modes"]["cf1"] == r.s["final_modes"]["cf2"] == "landed"
    add_row(
        matrix,
        request,
        "two UAVs fail at once",
        "4 UAVs; at 2 s cf3 silent + cf4 motors",
        f"cf3 {d3:.2f}, cf4 {d4:.2f}",
        "both failed; cf1, cf2 re-formed (two-UAV ring) and landed; no collision; exit 0",
        f"{r.first('failure_detected', 'cf3')[1].message}; {r.first('failure_detected', 'cf4')[1].message}",
        "two `failure_detected` events",
    )


def test_a_uav_whose_motors_fail_during_takeoff_is_failed_and_the_others_track(tmp_path, matrix, request):
    from gs_drivers.sim.crazyflie.mock import start_mock

    cfg = mock_config(3)
    with start_mock(cfg, base_port=0) as mock:
        conf = fly_config(tmp_path, mock.uris, {n: cfg.uavs[n].initial_pos_m for n in mock.names})
        fault_t = []

        def saboteur():  # 1 s into cf3's high-level takeoff, its motors fail
            if wait_until(lambda: mock.stats("cf3")["source"] == "HIGH_LEVEL" and mock.stats("cf3")["motors_on"], 40.0):
                time.sleep(1.0)
                mock.set_fault("cf3", "motor_failure", True)
                fault_t.append(time.monotonic())

        th = threading.Thread(target=saboteur, daemon=True)
        th.start()
        out = tmp_path / "run"
        code = main(["fly", "--quiet", "--config", str(conf), "--out", str(out), "--duration", "3"])
        th.join(5)
        r = Run(code, out)
    assert fault_t
    f = r.failure("cf3")
    assert r.mode_changes("cf3: taking_off -> failed")
    t_detected, ev = r.first("failure_detected", "cf3")
    assert f["reason"] == ev.message and f["t_detected_s"] == pytest.approx(t_detected)  # the summary has it
    assert f["t_detected_s"] < 0  # before tracking began: during the takeoff
    detect = ev.t_s - fault_t[0]
    assert 0 < detect <= 3.0  # at the latest when the takeoff ends (takeoff_duration_s 2.5 s); today 0.35 s
    assert r.s["final_modes"] == {"cf1": "landed", "cf2": "landed", "cf3": "failed"}
    assert r.s["active_final"] == ["cf1", "cf2"] and r.code == 0
    add_row(
        matrix,
        request,
        "UAV fails during takeoff",
        "cf3's motors fail 1 s into the takeoff",
        f"{detect:.2f}",
        "cf3 failed (never tracked); cf1, cf2 tracked and landed; exit 0",
        ev.message,
        "`failure_detected` cf3, `cf3: taking_off -> failed (...)`",
    )


@SLOW_ROW
def test_a_uav_whose_link_goes_silent_during_landing_is_failed_and_still_comes_down(tmp_path, matrix, request):
    r = fly(tmp_path, *events_arg((4.0 + 1.0, "cf3", "silent", True)), duration=4.0)
    f = r.failure("cf3")
    assert r.mode_changes("cf3: landing -> failed")
    detect = f["t_detected_s"] - 5.0
    assert 0 < detect <= 0.5
    assert r.s["final_modes"] == {"cf1": "landed", "cf2": "landed", "cf3": "failed"}
    assert r.a.true_pos_m[-1, 2, 2] < 0.05  # the firmware's high-level landing finished without us
    _, ev = r.first("failure_detected", "cf3")
    assert r.s["completed"] and r.code == 0
    add_row(
        matrix,
        request,
        "UAV fails during landing",
        "cf3 silent 1 s into the landing",
        f"{detect:.2f}",
        "cf3 failed; its firmware finished the landing on its own (true z "
        f"{r.a.true_pos_m[-1, 2, 2]:.2f} m); the others landed; exit 0",
        ev.message,
        "`failure_detected` cf3, `cf3: landing -> failed (...)`",
    )


@SLOW_ROW  # by default: test_safety.py::test_a_battery_critical_mid_track_lands_that_uav_after_the_debounce
def test_a_critical_battery_lands_that_uav_after_the_debounce(tmp_path, matrix, request):
    r = fly(
        tmp_path,
        *events_arg((1.0, "cf1", "battery_drain_v_per_min", 30.0), (2.9, "cf1", "battery_drain_v_per_min", 0.0)),
        duration=7.0,
    )
    f = r.failure("cf1")
    assert "battery" in f["reason"]
    low = np.flatnonzero(r.a.battery_v[:, 0] < 3.3)[0]
    detect = f["t_detected_s"] - float(r.a.t_track_s[low])
    assert 2.0 - 0.1 <= detect <= 2.0 + 0.5  # safety.battery_debounce_s
    assert r.s["active_final"] == ["cf2", "cf3"] and r.s["collisions"] == [] and r.code == 0
    assert r.a.true_pos_m[-1, 0, 2] < 0.05  # it landed
    _, ev = r.first("failure_detected", "cf1")
    add_row(
        matrix,
        request,
        "battery critical",
        "cf1 drains 0.5 V/s from 1 s to 2.9 s (to ~3.2 V)",
        f"{detect:.2f} after it read < 3.3 V (debounce 2 s)",
        "cf1 landed and left the formation; cf2, cf3 re-formed; exit 0",
        ev.message,
        "`failure_detected` cf1",
    )


def test_a_motor_failure_drops_the_uav_and_is_detected_within_half_a_second(tmp_path, matrix, request):
    r = fly(tmp_path, *events_arg((2.0, "cf2", "motor_failure", True)), duration=6.0)
    f = r.failure("cf2")
    detect = f["t_detected_s"] - 2.0
    assert 0 < detect <= 0.5
    assert r.a.true_pos_m[-1, 1, 2] < 0.05  # it fell
    assert r.s["active_final"] == ["cf1", "cf3"] and r.s["collisions"] == [] and r.code == 0
    _, ev = r.first("failure_detected", "cf2")
    add_row(
        matrix,
        request,
        "motors fail (UAV drops)",
        "`mock.events` motor_failure cf2 at 2 s (also `--fail-mode motors`: test_fly_mock.py)",
        f"{detect:.2f}",
        "cf2 fell and is failed; cf1, cf3 re-formed and landed; exit 0",
        ev.message,
        "`failure_detected` cf2",
    )


@pytest.fixture(scope="module")
def estimator_run(tmp_path_factory):
    """One flight for both estimator faults: cf2's estimate turns NaN, cf3's drifts 0.05 m/s."""
    return fly(
        tmp_path_factory.mktemp("estimator"),
        *events_arg((2.0, "cf2", "estimate_nan", True), (2.0, "cf3", "drift_m_s", 0.05)),
        duration=6.0,
    )


def test_a_nan_estimate_fails_that_uav_at_once_and_its_motors_are_stopped(estimator_run, matrix, request):
    r = estimator_run
    f = r.failure("cf2")
    assert "not finite" in f["reason"]
    detect = f["t_detected_s"] - 2.0
    assert 0 < detect <= 0.3
    assert r.a.true_pos_m[-1, 1, 2] < 0.05  # handed to the firmware's lander, it came down
    assert r.s["active_final"] == ["cf1", "cf3"] and r.s["collisions"] == [] and r.code == 0
    _, ev = r.first("failure_detected", "cf2")
    add_row(
        matrix,
        request,
        "estimator NaN",
        "cf2's stateEstimate turns NaN at 2 s",
        f"{detect:.2f}",
        "cf2 failed and handed to the firmware's high-level lander (it came down); the others re-formed; "
        "exit 0 (motors are cut when such a landing is overdue: test_safety.py::"
        "test_a_nan_estimate_fails_that_uav_and_its_motors_are_stopped_when_its_landing_cannot_be_seen)",
        ev.message,
        "`failure_detected` cf2",
    )


def test_a_slowly_drifting_estimate_is_not_detectable_onboard_and_stays_bounded(estimator_run, matrix, request):
    r = estimator_run
    assert "cf3" not in [f["uav"] for f in r.s["failures"]]  # the estimate itself is consistent
    k = np.flatnonzero(np.isfinite(r.a.t_track_s) & (r.a.t_track_s <= 6.0))
    err = np.linalg.norm(r.a.true_pos_m[k, 2, :2] - r.a.est_pos_m[k, 2, :2], axis=1)
    grown = err[-1] - err[np.searchsorted(r.a.t_track_s[k], 2.0)]
    assert 0.1 < grown < 0.4  # 0.05 m/s for 4 s: the true UAV moved away from where it thinks it is
    # The true pair can come as much closer than the estimated one as the estimate drifted (up to
    # ~0.2 m here): measured 0.29-0.35 m in real-time runs. The property is no collision (0.15 m).
    assert r.s["collisions"] == [] and r.s["min_separation_m"]["distance_m"] > 0.15 + 0.05
    add_row(
        matrix,
        request,
        "estimator drift",
        "cf3's estimate drifts 0.05 m/s in x-y from 2 s",
        "not detected (no external reference); caught only by the fence or the estimate-jump check",
        f"true-vs-estimate error grew {grown:.2f} m in 4 s; no collision on the true positions "
        f"(min {r.s['min_separation_m']['distance_m']:.2f} m); exit 0",
        "nothing",
        "nothing (ground truth only in a simulated log)",
    )


# --- the target ------------------------------------------------------------------------------------


@SLOW_ROW
def test_a_short_odometry_stall_holds_the_formation_then_it_tracks_again(tmp_path, matrix, request):
    r = fly(tmp_path, *target_events_arg((2.0, "stall", 1.5)), duration=6.0)
    t_stale, stale = r.first("target_stale")
    t_fresh, fresh = r.first("target_fresh")
    assert stale is not None and fresh is not None and t_fresh > t_stale
    assert r.first("target_lost")[1] is None
    assert len(r.mode_changes("-> holding (target stale)")) == 3
    assert len(r.mode_changes("-> tracking (target back)")) == 3
    assert r.s["final_modes"] == {"cf1": "landed", "cf2": "landed", "cf3": "landed"} and r.code == 0
    detect = t_stale - 2.0
    assert 0.4 <= detect <= 1.0  # target.stale_hold_s 0.5 s
    add_row(
        matrix,
        request,
        "odometry stall (hold)",
        "no /odom for 1.5 s from 2 s",
        f"{detect:.2f} (`target.stale_hold_s` 0.5)",
        f"every UAV held in place, tracked again "
        f"{t_fresh - 2.0:.2f} s after the stall began; all landed at the end; exit 0 "
        "(a stall past `target.stale_land_s` lands: test_fly_mock.py::test_stale_odometry_in_gs_fly_holds_the_formation_then_lands_it)",
        stale.message,
        "`target_stale`, three `-> holding (target stale)`, `target_fresh`",
    )


@SLOW_ROW  # by default: test_fly_mock.py::test_stale_odometry_in_gs_fly_holds_the_formation_then_lands_it
def test_losing_the_odometry_connection_holds_then_lands_every_uav(tmp_path, matrix, request):
    r = fly(tmp_path, *target_events_arg((2.0, "disconnect", 10.0)), duration=8.0)
    t_stale, stale = r.first("target_stale")
    t_lost, lost = r.first("target_lost")
    assert stale is not None and lost is not None
    assert 0.4 <= t_stale - 2.0 <= 1.0
    assert t_lost - t_stale == pytest.approx(3.0 - 0.5, abs=0.2)  # stale_land_s - stale_hold_s
    assert r.s["final_modes"] == {"cf1": "landed", "cf2": "landed", "cf3": "landed"}
    assert r.s["duration_s"] < 6.5 and r.s["collisions"] == []
    health = r.s.get("target_health", {})
    add_row(
        matrix,
        request,
        "odometry loss (land all)",
        "rosbridge drops the client and refuses it for 10 s at 2 s",
        f"hold {t_stale - 2.0:.2f}, land {t_lost - 2.0:.2f}",
        "held, then every UAV landed (mission ended early, all landed); "
        f"client reconnects: {health.get('reconnects', 'n/a')}; exit {r.code}",
        lost.message,
        "`target_stale`, `target_lost`, `phase: land (target lost)`",
    )


@SLOW_ROW
def test_an_odometry_clock_jump_is_absorbed_without_a_hold_or_a_failure(tmp_path, matrix, request):
    r = fly(tmp_path, *target_events_arg((2.0, "clock_jump", 5.0)), duration=6.0)
    assert r.s["failures"] == [] and r.first("target_lost")[1] is None
    assert r.s["final_modes"] == {"cf1": "landed", "cf2": "landed", "cf3": "landed"} and r.code == 0
    t_stale, stale = r.first("target_stale")
    health = r.s.get("target_health", {})
    err = r.s["target_estimate_error"]["pos_rms_m"]
    assert err < 0.1
    add_row(
        matrix,
        request,
        "odometry clock jump",
        "robot stamps jump +5 s at 2 s",
        "next message (clock sync reset)" if stale is None else f"{t_stale - 2.0:.2f} (a hold)",
        f"tracking continued, target estimate rms error {err:.3f} m; "
        + ("no hold" if stale is None else "a short hold")
        + "; exit 0",
        "nothing" if stale is None else stale.message,
        f"target health: {json.dumps({k: health[k] for k in ('status', 'drops') if k in health})}",
    )


# --- the ground station itself --------------------------------------------------------------------------


def _kill_gs_fly_mid_track(tmp_path, link_process: bool):
    """gs fly on 3 Crazyflies served by another process (tests/integration/mock_child.py, which
    outlives the killed ground station), SIGKILLed 2.5 s into tracking; returns the mock's events
    until every UAV's motors are off, the kill time, the URIs and the run's output folder."""
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    child = subprocess.Popen(
        [sys.executable, str(Path(__file__).with_name("mock_child.py")), "3", "90"],
        cwd=REPO,
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL,
        text=True,
        env=env,
    )
    fly_proc = None
    lines: list[dict] = []
    got = threading.Condition()
    try:
        head = json.loads(child.stdout.readline())

        def pump():
            for line in child.stdout:
                with got:
                    lines.append(json.loads(line))
                    got.notify_all()

        threading.Thread(target=pump, daemon=True).start()
        conf = fly_config(tmp_path, head["uris"], head["initial_pos_m"], {"radio": {"link_process": link_process}})
        out = tmp_path / "run"
        fly_proc = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "groundstation.apps.cli",
                "fly",
                "--config",
                str(conf),
                "--duration",
                "30",
                "--out",
                str(out),
            ],
            cwd=REPO,
            stdin=subprocess.DEVNULL,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
            text=True,
            env=env,
        )
        from tests.integration.test_fly_signals import wait_for

        wait_for(fly_proc, "phase: track", timeout_s=60)
        time.sleep(2.5)
        fly_proc.send_signal(signal.SIGKILL)
        killed_at = time.monotonic()
        fly_proc.wait(timeout=10)

        def all_off():
            off = {e["uav"] for e in lines if e["event"] == "motors_off" and e["t"] > killed_at - 0.1}
            return off == set(head["uris"])

        with got:
            assert got.wait_for(all_off, timeout=15), lines
        time.sleep(1.0)  # let them fall, if they do
        child.stdin.close()
        assert child.wait(timeout=10) == 0
    finally:
        for p in (fly_proc, child):
            if p is not None and p.poll() is None:
                p.kill()
                p.wait(timeout=5)
    return lines, killed_at, head["uris"], out


def _by_uav(lines, event):
    return {e["uav"]: e for e in lines if e["event"] == event}


def _log_cut_at_last_flush(out: Path, killed_at: float):
    """The log reads up to its last flush (recording.flush_interval_s 1 s); no summary.json."""
    arrays, _, meta = read_log(out / "log.mcap")
    track = np.flatnonzero(arrays.phase == "track")
    assert len(track) >= 20 and not (out / "summary.json").exists()
    t_last = arrays.t_s[-1]
    assert killed_at - t_last <= 1.0 + 0.5  # at most one flush interval lost (plus margin)
    return t_last, track


def test_a_sigkilled_gs_fly_has_its_flying_uavs_landed_by_the_link_process_and_a_readable_log(
    tmp_path, matrix, request
):
    """The link process (radio.link_process, the default) outlives the ground station: it lands
    every flying UAV in place, waits for touch-down, stops the motors and closes its links."""
    lines, killed_at, uris, out = _kill_gs_fly_mid_track(tmp_path, link_process=True)
    land, off, final = _by_uav(lines, "land"), _by_uav(lines, "motors_off"), _by_uav(lines, "final")
    assert not _by_uav(lines, "leveled") and not _by_uav(lines, "cutoff")  # never left to the watchdog
    land_after = [land[n]["t"] - killed_at for n in uris]
    off_after = [off[n]["t"] - killed_at for n in uris]
    for n in uris:
        assert land[n]["z_m"] > 0.3  # told to land while still at formation height
        assert off[n]["z_m"] < 0.05  # motors off only on the floor: nothing dropped
        assert not final[n]["motors_on"] and final[n]["z_m"] < 0.02
    assert all(0 <= a <= 1.0 for a in land_after), land_after
    t_last, track = _log_cut_at_last_flush(out, killed_at)
    add_row(
        matrix,
        request,
        "gs gets SIGKILL",
        "SIGKILL to `gs fly` 2.5 s into tracking; the Crazyflies are served by another process",
        f"the link process sees its pipe close: land sent {min(land_after):.2f}-{max(land_after):.2f} s after the kill",
        f"every UAV landed in place, motors off on the floor {min(off_after):.1f}-{max(off_after):.1f} s after "
        f"the kill; the log reads up to {killed_at - t_last:.2f} s before the kill ({len(track)} tracking "
        "ticks), no summary.json",
        "nothing (gs is dead); `gs replay` reads the log as cut short",
        "log ends at the last flush (≤ `recording.flush_interval_s` 1 s); also "
        "test_fly_signals.py::test_a_sigkilled_gs_fly_leaves_a_log_that_reads_up_to_its_last_flush",
    )


@SLOW_ROW
def test_a_sigkilled_gs_fly_with_cflib_in_process_leaves_the_uavs_to_the_firmware_watchdog(tmp_path, matrix, request):
    """radio.link_process: false: nothing outlives the ground station but the Crazyflies; the
    watchdog levels them 0.5 s after the last setpoint and cuts their motors at 2 s."""
    lines, killed_at, uris, out = _kill_gs_fly_mid_track(tmp_path, link_process=False)
    level, cut, final = _by_uav(lines, "leveled"), _by_uav(lines, "cutoff"), _by_uav(lines, "final")
    level_age = [level[n]["t"] - level[n]["last_setpoint_t"] for n in uris]
    cut_age = [cut[n]["t"] - cut[n]["last_setpoint_t"] for n in uris]
    for n in uris:
        assert level[n]["last_setpoint_t"] <= killed_at + 0.01  # the last setpoint came from the killed gs
        assert level[n]["z_m"] > 0.3  # still in the air when it leveled: height kept
        assert not final[n]["motors_on"] and final[n]["z_m"] < 0.02  # on the floor, motors off
    assert all(0.5 <= a <= 0.5 + 0.25 for a in level_age), level_age
    assert all(2.0 <= a <= 2.0 + 0.25 for a in cut_age), cut_age
    t_last, track = _log_cut_at_last_flush(out, killed_at)
    add_row(
        matrix,
        request,
        "gs gets SIGKILL, cflib in gs's process",
        "as above, `radio.link_process: false`",
        f"firmware watchdog: leveled {min(level_age):.2f}-{max(level_age):.2f} s, motors cut "
        f"{min(cut_age):.2f}-{max(cut_age):.2f} s after the last setpoint",
        "every UAV leveled (height kept), then dropped with motors off and locked; the log reads up to "
        f"{killed_at - t_last:.2f} s before the kill ({len(track)} tracking ticks), no summary.json",
        "nothing (gs is dead)",
        "as above",
    )
