"""The campaign report from rows (no run flown): its statistics, worst runs, markdown and CSV round trip."""

from __future__ import annotations

import subprocess
from pathlib import Path

import pytest

from groundstation.apps import campaign as c
from groundstation.apps.campaign.report import git_commit
from groundstation.config import load_config

CFG = load_config()
PARAMS = [c.draw_run(5, i, 20.0, _cfg=CFG) for i in range(6)]


def _row(p, sep, collisions=0, detected=True, error=None):
    out = {k: None for k in c.OUTCOME_COLUMNS} | p.row()
    if error:
        return out | {"error": error, "completed": False, "wall_s": 0.1}
    return out | {
        "collisions": collisions,
        "min_separation_m": sep,
        "min_separation_pair": "cf1-cf2",
        "min_separation_t_s": 3.0,
        "centroid_error_rms_m": 0.05,
        "tracking_error_rms_m": 0.1,
        "tracking_error_p95_m": 0.2,
        "converged_at_s": 4.0,
        "failure_detected": detected,
        "detection_s": 0.5 if detected else None,
        "reconfiguration_s": 2.0 if detected else None,
        "spurious_failures": 0,
        "completed": True,
        "wall_s": 1.0,
    }


ROWS = [
    _row(PARAMS[0], 0.40),
    _row(PARAMS[1], 0.05, collisions=1),
    _row(PARAMS[2], 0.30, detected=False),
    _row(PARAMS[3], None, error="LinkError: boom"),
    _row(PARAMS[4], 0.20),
    _row(PARAMS[5], 0.50),
]
META = {
    "runs": 6,
    "seed": 5,
    "duration_s": 20.0,
    "jobs": 1,
    "executor": "serial",
    "wall_s": 1.0,
    "commit": None,
    "base": {"scenario": None, "file": None, "overrides": []},
}


@pytest.fixture(scope="module")
def report():
    return c.campaign_report(ROWS, PARAMS, c.Base(), CFG, META, worst=3)


def test_the_report_counts_collisions_errors_and_failures_from_the_rows(report):
    assert report["collisions"] == {"runs_with_collision": 1, "pairs": 1, "indices": [1]}
    assert report["errors"] == [{"index": 3, "error": "LinkError: boom"}]
    assert report["failures"]["injected"] == 5 and report["failures"]["detected"] == 4
    assert report["min_separation_m"]["min"] == 0.05 and report["min_separation_m"]["n"] == 5
    assert sum(m["runs"] for m in report["by_fail_mode"].values()) == 5
    assert sum(m["runs"] for m in report["by_n_uavs"].values()) == 5
    assert list(report)[: len(META)] == list(META)


def test_the_worst_runs_are_the_smallest_separations_each_with_its_reproduce_commands(report):
    assert [w["index"] for w in report["worst_runs"]] == [1, 4, 2]
    assert report["worst_runs"][0]["reproduce"] == c.reproduce_commands(PARAMS[1])


def test_the_markdown_has_the_summary_the_breakdowns_the_worst_runs_and_the_errors(report):
    md = c.report_markdown(report)
    assert md.startswith("# Monte Carlo campaign: 6 runs, seed 5\n")
    assert "**Collisions (a pair closer than" in md and "1 runs of 6**" in md
    assert "| failure mode | runs |" in md and "| UAVs | runs |" in md
    worst = md.index("## Worst runs")
    assert md.index("| 5:1 |", worst) < md.index("| 5:4 |", worst) < md.index("| 5:2 |", worst)
    assert md.rstrip().endswith("- 3: LinkError: boom")


def test_runs_csv_reads_back_into_the_same_typed_rows(tmp_path):
    path = c.write_csv(tmp_path / "runs.csv", ROWS, c.COLUMNS)
    back = c.read_csv(path)
    assert back == [{k: r.get(k) for k in c.COLUMNS} for r in ROWS]


def test_the_commit_recorded_is_this_repository_s_head():
    root = Path(c.__file__).resolve().parents[3]
    head = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=root, capture_output=True, text=True)
    if head.returncode != 0:
        pytest.skip("not a git checkout")
    assert git_commit().split("+")[0] == head.stdout.strip()


def test_every_name_the_package_exports_exists():
    for name in c.__all__:
        assert getattr(c, name) is not None, name
