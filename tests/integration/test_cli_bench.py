"""`gs bench` from the command line: exit 0 on a clean mock, 1 naming the UAV and the threshold."""

import json
import subprocess
import sys

import pytest

pytestmark = pytest.mark.integration


def bench(tmp_path, *sets):
    argv = [
        sys.executable,
        "-m",
        "groundstation.apps.cli",
        "bench",
        "--uavs",
        "2",
        "--duration",
        "2",
        "--out",
        str(tmp_path),
        "--set",
        "mock.base_port=0",
    ]
    for s in sets:
        argv += ["--set", s]
    return subprocess.run(argv, capture_output=True, text=True, timeout=90)


def test_gs_bench_passes_on_a_clean_mock_and_writes_bench_json(tmp_path):
    p = bench(tmp_path)
    assert p.returncode == 0, p.stdout + p.stderr
    assert "every UAV passed" in p.stdout
    report = json.loads((tmp_path / "bench.json").read_text())
    assert set(report["uavs"]) == {"cf1", "cf2"}


def test_gs_bench_fails_with_30_ms_extra_latency_naming_the_uav_and_the_connect_stage(tmp_path):
    # With the firmware's full tables cflib makes about 500 request/reply round trips per connect
    # (1,400 with a cold TOC cache): at 60 ms each the connect cannot finish, and the bench says
    # where it stopped. (test_bench shows the latency threshold failing on a link that slows after
    # connecting.) A 3 s connect timeout keeps the test short.
    p = bench(tmp_path, "mock.faults.latency_ms=30", "mission.connect_timeout_s=3")
    assert p.returncode == 1
    assert "FAIL cf1:" in p.stdout and "TOC and param download" in p.stdout


@pytest.mark.slow  # two CLI runs (~10 s); tests/unit/test_cflib_hardware.py checks the same message by default
@pytest.mark.parametrize("link_process", ["true", "false"])
def test_without_a_crazyradio_the_lab_bench_says_so_once_and_what_to_check(tmp_path, link_process):
    from gs_drivers.cflib.radios import list_dongles

    if list_dongles():
        pytest.skip("a Crazyradio is plugged in here")
    argv = [sys.executable, "-m", "groundstation.apps.cli", "bench", "--config", "config/lab-example.yaml"]
    argv += ["--duration", "1", "--out", str(tmp_path), "--set", f"radio.link_process={link_process}"]
    r = subprocess.run(argv, capture_output=True, text=True, timeout=90)
    out = r.stdout + r.stderr
    assert r.returncode != 0
    assert out.count("no Crazyradio found") == 1, out
    assert "udev" in out and "cf1, cf2, cf3, cf4" in out
    assert "Traceback" not in out and "FAIL cf" not in out
