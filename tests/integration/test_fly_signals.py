"""Ctrl-C, SIGTERM and operator commands during a real-time `gs fly` on the mock: every UAV lands,
the links close and the log is complete."""

import json
import os
import signal
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from groundstation.record.reader import read_log
from tests.integration._mock_helpers import group_gone

pytestmark = pytest.mark.integration


def start_fly(tmp_path, *extra, stdin=subprocess.DEVNULL, new_session=False):
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    return subprocess.Popen(
        [
            sys.executable,
            "-m",
            "groundstation.apps.cli",
            "fly",
            "--uavs",
            "3",
            "--duration",
            "30",
            "--out",
            str(tmp_path),
            "--set",
            "mock.base_port=0",
            *extra,
        ],
        stdin=stdin,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
        start_new_session=new_session,  # its own process group, as a terminal's foreground job
    )


def _members(pgid: int) -> list[str]:
    out = subprocess.run(["ps", "-o", "pid=,args=", "-g", str(pgid)], capture_output=True, text=True)
    return [line.strip() for line in out.stdout.splitlines() if line.strip()]


def wait_for(proc, needle, timeout_s=40.0):
    """Read the process's stderr (status lines and events) until `needle` appears."""
    seen = []
    found = threading.Event()

    def pump():
        for line in proc.stderr:
            seen.append(line)
            if needle in line:
                found.set()

    t = threading.Thread(target=pump, daemon=True)
    t.start()
    assert found.wait(timeout_s), "".join(seen[-20:])
    return seen


@pytest.mark.parametrize(
    "sig,code",
    [
        pytest.param(signal.SIGINT, 130, marks=pytest.mark.slow),  # slow: the very handler SIGTERM runs
        # slow: test_foxglove_live's SIGTERM row flies the same landing (exit 143, every UAV landed,
        # nothing of the group left) with a live view and a stalled client on top
        pytest.param(signal.SIGTERM, 143, marks=pytest.mark.slow),
        (signal.SIGHUP, 129),
    ],
    ids=["SIGINT", "SIGTERM", "SIGHUP"],  # the fault matrix names them so
)
def test_a_stop_signal_during_tracking_lands_every_uav_and_closes_the_log(tmp_path, sig, code):
    # SIGHUP goes to the whole process group, as a closed terminal or a dropped SSH session sends
    # it: the link process and the simulated Crazyflies' process get it too and must fly on until
    # gs has landed everyone.
    group = sig == signal.SIGHUP
    proc = start_fly(tmp_path, "--set", "mock.process_min_uavs=0", new_session=True) if group else start_fly(tmp_path)
    try:
        wait_for(proc, "phase: track")
        time.sleep(1.0)  # a second of tracking
        if group:
            os.killpg(proc.pid, sig)
        else:
            proc.send_signal(sig)
        assert proc.wait(timeout=40) == code
    finally:
        if proc.poll() is None:
            proc.kill()
    if group:  # and nothing of the group outlives gs (the link process, the simulated Crazyflies)
        assert group_gone(proc.pid, 10.0), f"processes of gs's group still run after it exited: {_members(proc.pid)}"
    s = json.loads((tmp_path / "summary.json").read_text())
    assert s["signals"] == [signal.Signals(sig).name]
    assert s["final_modes"] == {"cf1": "landed", "cf2": "landed", "cf3": "landed"}
    assert s["duration_s"] < 10  # tracking stopped at the signal (1 s in), not the 30 s asked: today 1.05 s
    arrays, _, meta = read_log(tmp_path / "log.mcap")
    assert arrays.phase[-1] == "land" and len(arrays.t_s) == s["ticks"]
    assert any(e.kind == "operator" for e in arrays.events)


def test_operator_commands_on_the_console_hold_one_uav_and_land_all(tmp_path):
    proc = start_fly(tmp_path, "--console", stdin=subprocess.PIPE)
    try:
        wait_for(proc, "phase: track")
        proc.stdin.write("hold cf2\n")
        proc.stdin.flush()
        time.sleep(1.0)
        proc.stdin.write("land all\n")
        proc.stdin.flush()
        assert proc.wait(timeout=40) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
    s = json.loads((tmp_path / "summary.json").read_text())
    arrays, _, _ = read_log(tmp_path / "log.mcap")
    ops = [e.message for e in arrays.events if e.kind == "operator"]
    assert ops == ["operator: hold cf2", "operator: land all"]
    assert any("cf2: tracking -> holding" in e.message for e in arrays.events)
    assert all(m == "landed" for m in s["final_modes"].values())


@pytest.mark.slow  # by default: test_fault_matrix.py's SIGKILL row also reads the log to its last flush
def test_a_sigkilled_gs_fly_leaves_a_log_that_reads_up_to_its_last_flush(tmp_path):
    proc = start_fly(tmp_path)
    try:
        wait_for(proc, "phase: track")
        time.sleep(2.5)
        killed_at = time.monotonic()
        proc.kill()
        proc.wait(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
    arrays, _, meta = read_log(tmp_path / "log.mcap")
    track = arrays.phase == "track"
    assert track.sum() >= 20  # at least ~1 s of the 2.5 s of tracking survived the kill
    assert arrays.t_s[-1] - arrays.t_s[np.flatnonzero(track)[0]] >= 1.0
    # t_s is the child's time.monotonic(), the same clock as killed_at: nothing after the kill, and at most
    # recording.flush_interval_s (1 s) lost. Today 0.56 s; the bound (3 s) only breaks if flushing stops.
    assert 0 < killed_at - arrays.t_s[-1] < 3.0
    assert not (tmp_path / "summary.json").exists()
