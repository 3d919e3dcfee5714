"""The Monte Carlo campaign (`gs sim --monte-carlo N`): N drawn runs flown in parallel, one report.

Writes DIR/runs.csv, DIR/report.md, DIR/report.json and DIR/figures/min_separation.png; the report
can be rebuilt later from runs.csv alone (`rebuild_report`).
"""

from __future__ import annotations

import json
import logging
import os
import sys
import time
from collections.abc import Mapping
from pathlib import Path
from typing import TextIO

from groundstation.apps.campaign.execute import execute, make_task
from groundstation.apps.campaign.params import COLUMNS, DEFAULT_DURATION_S, Base, draw_run
from groundstation.apps.campaign.plots import plot_min_separation
from groundstation.apps.campaign.report import campaign_report, git_commit, read_csv, report_markdown, write_csv
from groundstation.config import Config
from groundstation.core.errors import ConfigError

log = logging.getLogger(__name__)


def _write_report(out: Path, rows: list[dict], report: dict, cfg0: Config) -> dict:
    """report.json, report.md and the separation figure, for a campaign run or rebuilt from its CSV."""
    (out / "figures").mkdir(parents=True, exist_ok=True)
    plot_min_separation(
        rows, out / "figures" / "min_separation.png", cfg0.safety.collision_distance_m, cfg0.safety.min_separation_m
    )
    (out / "report.json").write_text(json.dumps(report, indent=2, default=str) + "\n")
    (out / "report.md").write_text(report_markdown(report))
    return report


def _base_meta(b: Base) -> dict:
    return {"scenario": b.scenario, "file": b.file, "overrides": list(b.overrides)}


def rebuild_report(out_dir: str | Path, base: Base | Mapping | None = None, worst: int = 10) -> dict:
    """Rewrite report.md/json and the figure from DIR/runs.csv (keeps report.json's run metadata)."""
    out = Path(out_dir)
    rows = read_csv(out / "runs.csv")
    old = json.loads((out / "report.json").read_text()) if (out / "report.json").is_file() else {}
    b = Base.of(base if base is not None else old.get("base"))
    cfg0 = b.config()
    params = [draw_run(r["seed"], r["index"], r["duration_s"], b, _cfg=cfg0) for r in rows]
    meta = {k: old.get(k) for k in ("runs", "seed", "duration_s", "jobs", "executor", "wall_s", "commit")}
    meta.update(runs=len(rows), seed=rows[0]["seed"], duration_s=rows[0]["duration_s"], base=_base_meta(b))
    report = campaign_report(rows, params, b, cfg0, meta, worst)
    return _write_report(out, rows, report, cfg0)


def run_campaign(
    runs: int,
    seed: int = 1,
    jobs: int | None = None,
    out_dir: str | Path = "campaign",
    base: Base | Mapping | None = None,
    executor: str = "process",
    progress: TextIO | None = sys.stderr,
    duration_s: float = DEFAULT_DURATION_S,
    worst: int = 10,
) -> dict:
    """Fly `runs` randomized runs (indices 0..runs-1 of campaign `seed`) and write DIR/runs.csv,
    DIR/report.md, DIR/report.json and DIR/figures/min_separation.png. Returns the report dict."""
    if runs < 1:
        raise ConfigError(f"--monte-carlo: {runs!r} must be >= 1 run")
    b = Base.of(base)
    out = Path(out_dir)
    cfg0 = b.config()
    params = [draw_run(seed, i, duration_s, b, _cfg=cfg0) for i in range(runs)]
    snap = b.snapshot()
    tasks = [make_task(p, b, quiet=executor != "serial", snapshot=snap) for p in params]
    jobs = int(jobs or os.cpu_count() or 1)
    log.info(
        "campaign: %d runs, seed %d, %g s tracking, %d jobs on %s -> %s", runs, seed, duration_s, jobs, executor, out
    )
    wall0 = time.perf_counter()
    rows = execute(tasks, jobs, executor, progress, "monte-carlo")
    wall = time.perf_counter() - wall0
    write_csv(out / "runs.csv", rows, COLUMNS)
    meta = {
        "runs": runs,
        "seed": seed,
        "duration_s": duration_s,
        "jobs": jobs,
        "executor": executor,
        "wall_s": round(wall, 1),
        "commit": git_commit(),
        "base": _base_meta(b),
    }
    return _write_report(out, rows, campaign_report(rows, params, b, cfg0, meta, worst), cfg0)
