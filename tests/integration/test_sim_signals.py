"""`gs sim` ends with everything it started, whatever signal stops it: its figure processes
(started first, importing matplotlib while the mission flies) must not outlive it."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import psutil
import pytest

pytestmark = pytest.mark.integration


def _figure_children(proc: psutil.Process) -> list[psutil.Process]:
    out = []
    for c in proc.children(recursive=True):
        try:
            if "groundstation.analysis.figure_process" in " ".join(c.cmdline()):
                out.append(c)
        except psutil.NoSuchProcess:
            pass
    return out


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM, signal.SIGHUP], ids=lambda s: s.name)
def test_a_signal_to_gs_sim_ends_its_figure_processes_with_it(tmp_path, sig):
    # an hour of virtual time: still flying when the signal comes
    cmd = [sys.executable, "-m", "groundstation.apps.cli", "sim", "--uavs", "3", "--duration", "3600"]
    proc = subprocess.Popen(
        [*cmd, "--quiet", "--out", str(tmp_path / "run")],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
        start_new_session=True,  # SIGHUP goes to the whole group, as a closed terminal sends it
    )
    try:
        me = psutil.Process(proc.pid)
        deadline = time.monotonic() + 30
        children: list[psutil.Process] = []
        while not children and time.monotonic() < deadline and proc.poll() is None:
            children = _figure_children(me)
            time.sleep(0.05)
        assert children, f"no figure process under gs sim (exit {proc.poll()})"
        time.sleep(0.5)  # the mission is under way
        assert proc.poll() is None, "gs sim ended before the signal"
        (os.killpg if sig == signal.SIGHUP else os.kill)(proc.pid, sig)
        code = proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    err = proc.stderr.read()
    assert "Traceback" not in err, err
    assert code == 128 + sig, err
    _, alive = psutil.wait_procs(children, timeout=10)
    assert alive == [], f"figure processes outlived gs sim: {[p.pid for p in alive]}"
