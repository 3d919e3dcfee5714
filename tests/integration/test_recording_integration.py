"""Flight logs end to end: a SIGKILLed writer, the real `rerun` CLI, a recorded gs sim replayed,
and the web viewer's binding. Loopback only; every wait has a timeout."""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from groundstation.config import load_config
from groundstation.record.reader import read_log
from groundstation.record.synthetic import names_for, synthetic_records
from groundstation.record.trace import TickRecord, Trace
from groundstation.record.writer import open_recorder

pytestmark = pytest.mark.integration

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture
def rerun_env(tmp_path, monkeypatch):
    """Keep the rerun CLI's analytics files out of $HOME."""
    monkeypatch.setenv("XDG_CONFIG_HOME", str(tmp_path / "xdg_config"))
    monkeypatch.setenv("XDG_DATA_HOME", str(tmp_path / "xdg_data"))
    env = dict(os.environ)
    return env


def test_a_sigkilled_writer_leaves_a_log_read_up_to_the_last_flush(tmp_path):
    path = tmp_path / "log.mcap"
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    child = subprocess.Popen(
        [sys.executable, str(Path(__file__).with_name("log_writer_child.py")), str(path), "3", "100000"],
        stdout=subprocess.PIPE,
        text=True,
        env=env,
    )
    put = 0
    try:
        for line in child.stdout:  # the child prints after every tick; it runs at 20 Hz
            put = int(line)
            if put >= 50:  # 2.5 s: at least two flushes done
                break
        child.send_signal(signal.SIGKILL)
    finally:
        child.kill()
        child.wait(timeout=10)
        child.stdout.close()
    assert child.returncode == -signal.SIGKILL
    arrays, cfg, meta = read_log(path)
    assert meta["read"]["complete"] == "false"
    assert "recording" not in meta  # written only at close
    k = len(arrays.t_s)
    assert put - 20 - 5 <= k <= put + 1  # at most flush_interval_s (1 s = 20 ticks) lost, plus queue lag
    cfg_obj = load_config()
    trace = Trace(names_for(3), cfg_obj.controller.k1, cfg_obj.controller.k2)
    for item in synthetic_records(3, 100000):  # the child's sequence, cut where the log ends
        if isinstance(item, TickRecord):
            if item.tick >= k:
                break
            trace.put(item)
    want = trace.arrays()
    assert np.array_equal(arrays.est_pos_m, want.est_pos_m, equal_nan=True)
    assert np.array_equal(arrays.u_m_s2, want.u_m_s2, equal_nan=True)
    assert cfg == cfg_obj.to_dict()


def test_the_log_converts_with_the_rerun_cli_into_entities_with_poses(tmp_path, rerun_env):
    from rerun.chunk import RrdReader

    cfg = load_config(overrides=["recording.viewer_rate_hz=20"])  # a pose every tick
    path = tmp_path / "log.mcap"
    with open_recorder(path, cfg, names_for(3)) as rec:
        for item in synthetic_records(3, 60):
            (rec.put if isinstance(item, TickRecord) else rec.event)(item)
    rrd = tmp_path / "log.rrd"
    done = subprocess.run(
        [
            str(Path(sys.executable).with_name("rerun")),
            "mcap",
            "convert",
            str(path),
            "-o",
            str(rrd),
            "--application-id",
            "gs",
        ],
        capture_output=True,
        text=True,
        timeout=60,
        env=rerun_env,
    )
    assert done.returncode == 0, done.stderr
    columns: dict[str, set] = {}
    rows: dict[str, int] = {}
    for ch in RrdReader(str(rrd)).stream().to_chunks():
        names = set(ch.to_record_batch().schema.names)
        columns.setdefault(ch.entity_path, set()).update(names)
        if not ch.is_static:
            rows[ch.entity_path] = rows.get(ch.entity_path, 0) + ch.num_rows
    assert "InstancePoses3D:translations" in columns["/cf1/pose"]
    assert "InstancePoses3D:translations" in columns["/target/pose"]
    assert {"Transform3D:translation", "Transform3D:child_frame"} <= columns["/tf"]
    assert "TextLog:text" in columns["/events"]
    assert "gs.UavStatus:message" in columns["/cf2/status"]
    assert rows["/cf2/pose"] == 60 and rows["/cf1/pose"] == 55  # cf1 unheard of for 5 ticks


def test_a_recorded_sim_run_replays_to_the_same_summary(tmp_path):
    from groundstation.analysis.metrics import summarize
    from groundstation.analysis.replay import run_replay
    from groundstation.apps.cli import run_sim

    cfg = load_config("matlab-s2")
    rec = open_recorder(tmp_path / "log.mcap", cfg, tuple(cfg.uavs))
    _, trace = run_sim(cfg, recorders=[rec])
    want = summarize(trace.arrays(), cfg)
    got = run_replay(tmp_path / "log.mcap", tmp_path / "replay", recompute=True)
    assert {k: got[k] for k in want} == want
    assert got["replay"]["recompute"]["reproduced"]
    assert got["replay"]["recompute"]["max_abs_diff_u_m_s2"] == 0.0
    assert (tmp_path / "replay" / "summary.json").is_file()
    figs = {Path(p).name for p in got["replay"]["figures"]}
    assert {
        "xy_tracks.png",
        "centroid.png",
        "pair_distances.png",
        "velocity_errors.png",
        "lyapunov.png",
        "tick_timing.png",
    } <= figs


def test_gs_sim_writes_a_log_that_replays_to_its_summary(tmp_path):
    import json

    from groundstation.analysis.replay import run_replay
    from groundstation.apps.cli import main

    out = tmp_path / "run"
    assert main(["sim", "--scenario", "matlab-s2", "--out", str(out), "--quiet"]) == 0  # completed, no collision
    assert (out / "log.mcap").is_file()
    want = json.loads((out / "summary.json").read_text())
    replayed = run_replay(out / "log.mcap", tmp_path / "replay", figures=False)
    assert replayed["replay"]["complete"] and replayed["replay"]["ticks"] == want["ticks"]
    got = json.loads((tmp_path / "replay" / "summary.json").read_text())
    metric_keys = [k for k in got if k in want and k not in ("replay", "scenario")]
    assert len(metric_keys) > 10
    assert {k: got[k] for k in metric_keys} == {k: want[k] for k in metric_keys}


def _listening(port: int) -> list[str]:
    """Local addresses (hex, as in /proc/net/tcp*) listening on `port`."""
    found = []
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        try:
            lines = Path(table).read_text().splitlines()[1:]
        except OSError:
            continue
        for line in lines:
            local, state = line.split()[1], line.split()[3]
            addr, p = local.split(":")
            if state == "0A" and int(p, 16) == port:  # 0A = LISTEN
                found.append(addr)
    return found


def test_the_web_viewer_binds_to_loopback_only(rerun_env):
    import urllib.request

    from groundstation.apps.liveview import WebViewer

    viewer = WebViewer(timeout_s=20)
    try:
        web, grpc = _listening(viewer.web_port), _listening(viewer.grpc_port)
        assert web and grpc
        assert set(web) == {"0100007F"} and set(grpc) == {"0100007F"}  # 127.0.0.1, nothing else
        with urllib.request.urlopen(f"http://127.0.0.1:{viewer.web_port}/", timeout=10) as r:
            assert r.status == 200
        assert viewer.url.startswith("http://127.0.0.1:")
    finally:
        viewer.close()
    assert viewer.proc.returncode is not None
    assert _listening(viewer.web_port) == [] and _listening(viewer.grpc_port) == []  # nothing left behind


@pytest.mark.parametrize(
    "sig",
    # slow: SIGHUP runs SIGTERM's handler; SIGINT (Ctrl-C) is how a user ends the serving
    ["SIGTERM", pytest.param("SIGHUP", marks=pytest.mark.slow), pytest.param("SIGINT", marks=pytest.mark.slow)],
)
def test_gs_replay_web_ends_its_viewer_processes_and_ports_on_sigterm_and_sighup(tmp_path, rerun_env, sig):
    """`gs replay LOG --rerun --web` serves the viewer from `rerun --serve-web` in its own session;
    a SIGTERM (or a closed terminal's SIGHUP) to gs must end those processes and free their ports
    (before: gs died at once and left both running, ports bound)."""
    import re

    log_path = ROOT / "tests" / "data" / "gs_log_1_3uav_60ticks.mcap"
    env = {**rerun_env, "PYTHONPATH": str(ROOT), "PYTHONUNBUFFERED": "1"}
    cmd = [sys.executable, "-m", "groundstation.apps.cli", "replay", str(log_path), "--rerun", "--web"]
    proc = subprocess.Popen(
        [*cmd, "--out", str(tmp_path / "replay")], stderr=subprocess.PIPE, stdout=subprocess.DEVNULL, text=True, env=env
    )
    try:
        url = None
        deadline = time.monotonic() + 60
        while url is None and time.monotonic() < deadline:
            line = proc.stderr.readline()
            if not line and proc.poll() is not None:
                break
            m = re.search(r"http://127\.0\.0\.1:(\d+)/\?url=rerun%2Bhttp%3A%2F%2F127\.0\.0\.1%3A(\d+)", line)
            url = m and (int(m.group(1)), int(m.group(2)))
        assert url, f"no viewer URL (exit {proc.poll()})"
        web, grpc = url
        assert _listening(web) and _listening(grpc)
        proc.send_signal(getattr(signal, sig))
        # Ctrl-C is how a user ends the serving (a normal end, 0, as in gs mock); SIGTERM and SIGHUP
        # end gs from outside: 128 + n
        assert proc.wait(timeout=30) == (0 if sig == "SIGINT" else 128 + getattr(signal, sig))
    finally:
        if proc.poll() is None:
            proc.kill()
    deadline = time.monotonic() + 10
    while (_listening(web) or _listening(grpc)) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert _listening(web) == [] and _listening(grpc) == [], "the viewer outlived gs"
