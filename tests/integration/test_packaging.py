"""A non-editable install works: the wheel, installed into a fresh venv, runs `gs sim` from a folder
that is not the checkout, with the default config and the scenarios shipped inside it, and puts
no generic top-level `drivers` package into site-packages.

The fresh venv gets gs's dependencies from the test run's own environment (a path line in a .pth
file: that adds the folder to sys.path but runs none of its .pth files, so the editable install of
the checkout stays invisible); the slow variant installs them from the package index instead.
"""

import json
import os
import subprocess
import sys
import sysconfig
import venv
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
pytestmark = pytest.mark.integration


def _build_wheel(out: Path) -> Path:
    subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", "-w", str(out), str(ROOT)],
        check=True,
        capture_output=True,
        text=True,
        timeout=300,
    )
    (wheel,) = out.glob("gs-*.whl")
    return wheel


def _fresh_venv(where: Path, share_deps: bool) -> Path:
    venv.EnvBuilder(with_pip=True).create(where)
    py = where / "bin" / "python"
    site = Path(
        subprocess.run(
            [str(py), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
            check=True,
            capture_output=True,
            text=True,
        ).stdout.strip()
    )
    if share_deps:
        (site / "_gs_test_deps.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    return py


def _install_and_run_sim(tmp_path: Path, share_deps: bool) -> None:
    wheel = _build_wheel(tmp_path / "dist")
    py = _fresh_venv(tmp_path / "venv", share_deps)
    pip = [str(py), "-m", "pip", "install", "-q", "--disable-pip-version-check"]
    subprocess.run([*pip, *(["--no-deps"] if share_deps else []), str(wheel)], check=True, timeout=900)
    where = subprocess.run(
        [
            str(py),
            "-c",
            "import groundstation, gs_drivers, sys; print(groundstation.__file__); print(gs_drivers.__file__)",
        ],
        check=True,
        capture_output=True,
        text=True,
        cwd=tmp_path,
    ).stdout.split()
    site = Path(where[0]).parents[1]
    assert all(Path(w).is_relative_to(tmp_path / "venv") for w in where), where  # not the checkout's
    assert not (site / "drivers").exists()
    assert (site / "groundstation" / "defaults" / "default.yaml").is_file()
    assert (site / "groundstation" / "defaults" / "scenarios" / "lab-s2.yaml").is_file()
    run = tmp_path / "elsewhere"
    run.mkdir()
    env = {k: v for k, v in os.environ.items() if k not in ("GS_CONFIG_DIR", "PYTHONPATH")}
    proc = subprocess.run(
        [
            str(tmp_path / "venv" / "bin" / "gs"),
            "sim",
            "--scenario",
            "lab-s2",
            "--quiet",
            "--duration",
            "5",
            "--out",
            "out",
        ],
        cwd=run,
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    summary = json.loads((run / "out" / "summary.json").read_text())
    assert summary["scenario"] == "lab-s2" and summary["completed"] and summary["collisions"] == []
    assert (run / "out" / "log.mcap").stat().st_size > 0


@pytest.mark.slow  # ~50 s (builds and installs the wheel); the default run checks package-data in tests/unit
def test_the_wheel_installed_into_a_fresh_venv_runs_gs_sim_from_another_folder(tmp_path):
    _install_and_run_sim(tmp_path, share_deps=True)


@pytest.mark.slow
def test_the_wheel_with_its_dependencies_from_the_index_runs_gs_sim_from_another_folder(tmp_path):
    _install_and_run_sim(tmp_path, share_deps=False)
