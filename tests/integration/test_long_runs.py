"""The long runs behind the README's headline claims, marked `slow` (`pytest -m slow`; the default
run deselects them): the full 1,000-run Monte Carlo campaign's verdict (1,058 s on 2 processes on the faithful model, 804 s before, when
the README measured it), and a 10-minute `gs fly` on the mock (10 min 20 s)."""

import csv
import gzip
import json
from pathlib import Path

import pytest

from groundstation.apps import campaign as c
from groundstation.apps.cli import main
from groundstation.record.reader import read_log

pytestmark = [pytest.mark.integration, pytest.mark.slow]

ROOT = Path(__file__).resolve().parents[2]
CAMPAIGN = ROOT / "docs" / "campaign"  # the README's campaign of record: report.json, runs.csv.gz


def test_the_full_campaign_of_1000_runs_has_no_collision_and_detects_every_failure(tmp_path):
    want = json.loads((CAMPAIGN / "report.json").read_text())
    rep = c.run_campaign(
        want["runs"], seed=want["seed"], jobs=2, out_dir=tmp_path, duration_s=want["duration_s"], progress=None
    )
    assert rep["runs"] == 1000 and rep["errors"] == []
    assert rep["collisions"]["runs_with_collision"] == 0
    f = rep["failures"]
    assert f["injected"] == f["detected"] == 1000 and f["not_reconverged"] == 0
    assert f["spurious_runs"] <= want["failures"]["spurious_runs"]  # 1 in the README's campaign
    # Each run depends only on (seed, index): the same rows as the campaign the README reports.
    with gzip.open(CAMPAIGN / "runs.csv.gz", "rt", newline="") as fh:
        recorded = {int(r["index"]): r for r in csv.DictReader(fh)}
    got = {int(r["index"]): r for r in csv.DictReader((tmp_path / "runs.csv").open(newline=""))}
    for i, row in got.items():
        assert float(row["min_separation_m"]) == pytest.approx(float(recorded[i]["min_separation_m"]), abs=1e-9), i


def test_a_ten_minute_gs_fly_on_the_mock_tracks_to_the_end_and_lands_every_uav(tmp_path):
    duration_s = 600
    # A simulated pack lasts about 7 minutes (sim.battery_drain_v_per_min 0.1): batteries that last, as in
    # tools/bench.py's memory row; this checks the behaviour of the long flight, the bench its memory.
    argv = ["--set", "mock.base_port=0", "--set", "sim.battery_drain_v_per_min=0.01", "--duration", str(duration_s)]
    code = main(["fly", "--quiet", "--out", str(tmp_path), *argv])
    s = json.loads((tmp_path / "summary.json").read_text())
    assert code == 0 and s["completed"] and s["aborted_reason"] is None
    assert s["collisions"] == [] and s["failures"] == []
    assert set(s["final_modes"].values()) == {"landed"}
    assert s["ticks"] >= 0.95 * duration_s * 20  # missed deadlines are skipped, not burst: 11,984-11,991 today
    # Wall-clock figures, bounded only against a real regression (a tick loop that falls behind): on
    # 2026-12-17, the 2-core machine loaded by other runs, 32 late ticks of 11,984, p99 61 ms.
    assert s["late_ticks"] <= 0.02 * s["ticks"]
    assert s["state_to_setpoint_ms_p99"] < 400
    arrays, _, meta = read_log(tmp_path / "log.mcap")
    assert meta["read"]["complete"] == "true" and len(arrays.t_s) == s["ticks"]
