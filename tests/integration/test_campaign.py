"""A small Monte Carlo campaign end to end: process pool, files, reproduction from the seed, Dask."""

from __future__ import annotations

import csv
import io
import json
import math

import pytest

from groundstation.analysis.metrics import summarize
from groundstation.apps import campaign as c
from groundstation.apps.cli import run_sim

pytestmark = pytest.mark.integration

RUNS, SEED, DURATION_S = 6, 11, 8.0  # 8 s of tracking: the whole run is ~0.3 s of CPU


@pytest.fixture(scope="module")
def campaign(tmp_path_factory):
    out = tmp_path_factory.mktemp("campaign")
    progress = io.StringIO()
    report = c.run_campaign(RUNS, seed=SEED, jobs=2, out_dir=out, duration_s=DURATION_S, progress=progress)
    return out, report, progress.getvalue()


def _rows(path):
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def test_a_campaign_on_two_processes_writes_one_row_per_run_and_the_report(campaign):
    out, report, progress = campaign
    rows = _rows(out / "runs.csv")
    assert [int(r["index"]) for r in rows] == list(range(RUNS))
    assert list(rows[0]) == c.COLUMNS
    for col in (
        "collisions",
        "min_separation_m",
        "tracking_error_rms_m",
        "converged_at_s",
        "reconfiguration_s",
        "failure_detected",
        "completed",
        "seed",
        "n_uavs",
        "loss",
        "latency_ms",
    ):
        assert col in rows[0]
    assert all(r["error"] == "" for r in rows)
    assert all(float(r["min_separation_m"]) > 0 for r in rows)
    assert (out / "report.md").read_text().startswith(f"# Monte Carlo campaign: {RUNS} runs, seed {SEED}")
    js = json.loads((out / "report.json").read_text())
    assert js["runs"] == RUNS and js["collisions"]["runs_with_collision"] == report["collisions"]["runs_with_collision"]
    assert js["worst_runs"][0]["reproduce"]["by_seed"].startswith(f"gs sim --monte-carlo-run {SEED}:")
    assert (out / "figures" / "min_separation.png").stat().st_size > 10_000
    assert f"{RUNS}/{RUNS}" in progress


def test_a_run_reproduced_alone_from_its_seed_gives_the_same_min_separation(campaign):
    out, report, _ = campaign
    worst = report["worst_runs"][0]
    cfg = c.monte_carlo_run_config(f"{SEED}:{worst['index']}", DURATION_S)
    _, trace = run_sim(cfg)
    s = summarize(trace.arrays(), cfg)
    row = _rows(out / "runs.csv")[worst["index"]]
    assert s["min_separation_m"]["distance_m"] == float(row["min_separation_m"])
    assert len(s["collisions"]) == int(row["collisions"])


def test_the_report_rebuilds_identically_from_runs_csv(campaign):
    out, report, _ = campaign
    again = c.rebuild_report(out)
    for key in ("collisions", "min_separation_m", "failures", "reconfiguration_s", "worst_runs"):
        assert again[key] == report[key], key


def test_the_dask_executor_on_a_local_cluster_gives_identical_rows(campaign, tmp_path):
    pytest.importorskip("distributed")
    out, _, _ = campaign
    c.run_campaign(RUNS, seed=SEED, jobs=2, out_dir=tmp_path, duration_s=DURATION_S, executor="dask", progress=None)
    a, b = _rows(out / "runs.csv"), _rows(tmp_path / "runs.csv")
    for ra, rb in zip(a, b, strict=True):
        for k in ("wall_s", "cpu_s"):
            ra.pop(k), rb.pop(k)
        assert ra == rb


def test_a_break_map_writes_its_grid_and_heat_map(tmp_path):
    panels = ((("mock.faults.latency_ms", (0, 300)), ("controller.k2", (1.0,))),)
    bm = c.run_break_map(
        tmp_path, panels=panels, seeds=1, seed=SEED, jobs=1, executor="serial", progress=None, duration_s=DURATION_S
    )
    cells = bm["panels"][0]["cells"]
    assert [[cell["x"] for cell in line] for line in cells] == [[0, 300]]
    assert all(
        cell["runs"] == 1 and cell["errors"] == 0 and math.isfinite(cell["min_separation_m"]) for cell in cells[0]
    )
    assert json.loads((tmp_path / "break_map.json").read_text())["panels"][0]["y_key"] == "controller.k2"
    assert (tmp_path / "figures" / "break_map.png").stat().st_size > 10_000
    rows = _rows(tmp_path / "break_map.csv")
    assert [r["x"] for r in rows] == ["0", "300"]
