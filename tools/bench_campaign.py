"""Campaign benchmark (issue 14): the whole `gs sim --monte-carlo N` process as a user waits for it.

Rows (`campaign_rows(quick)`, for tools/bench.py):
- the default campaign `gs sim --monte-carlo N --seed 1 --jobs 2 --out DIR`: wall of the whole process
  (N = 1000 full; quick runs N = 100 and projects it to 1000, marked so), goal <= 120 s;
- its per-run cost: CPU seconds per run (the runs.csv cpu_s median) and core-seconds per run;
- 10,000 runs projected from the same cost, goal <= 20 minutes;
- Dask: the same N on a LocalCluster of 1 worker and of 2 workers, the speed-up (goal >= 1.8x).

Run alone: `python tools/bench_campaign.py [--quick] [--gs PATH] [--runs N] [--no-dask] [--before DIR
[--before-runs N] [--ab-only]]`; `--gs` picks the `gs` executable (e.g. main's for the before figure);
`--before DIR` (a checkout with its own .venv) adds the interleaved before/after row with the rows'
digests, `--ab-only` runs that row alone.
"""

from __future__ import annotations

import argparse
import csv
import hashlib
import json
import os
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

GOAL_1000_S = 120.0
GOAL_10000_S = 20 * 60.0
GOAL_DASK_RATIO = 1.8


def _gs() -> str:
    here = Path(sys.executable).parent / "gs"
    return str(here) if here.exists() else (shutil.which("gs") or "gs")


def _rows_digest(rows: list[dict]) -> str:
    """A digest of runs.csv without the columns that measure the machine (wall_s, cpu_s): equal
    digests mean every run had the same outcome, to the last digit."""
    keep = [{k: v for k, v in sorted(r.items()) if k not in ("wall_s", "cpu_s")} for r in rows]
    return hashlib.sha256(json.dumps(keep, sort_keys=True).encode()).hexdigest()[:16]


def campaign_wall(runs: int, jobs: int = 2, executor: str = "process", gs: str | None = None) -> dict:
    """Wall clock of the whole `gs sim --monte-carlo` process, and what its runs.csv says they cost."""
    out = Path(tempfile.mkdtemp(prefix="bench_campaign_"))
    try:
        cmd = [gs or _gs(), "sim", "--monte-carlo", str(runs), "--seed", "1", "--jobs", str(jobs), "--out", str(out)]
        if executor != "process":
            cmd += ["--executor", executor]
        ru0 = resource.getrusage(resource.RUSAGE_CHILDREN)
        t0 = time.perf_counter()
        subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        wall = time.perf_counter() - t0
        ru1 = resource.getrusage(resource.RUSAGE_CHILDREN)  # gs and its (reaped) workers
        cpu_total = (ru1.ru_utime - ru0.ru_utime) + (ru1.ru_stime - ru0.ru_stime)
        with open(out / "runs.csv") as fh:
            rows = list(csv.DictReader(fh))
        rep = json.loads((out / "report.json").read_text())
        cpu = [float(r["cpu_s"]) for r in rows if r.get("cpu_s")]
        run_wall = [float(r["wall_s"]) for r in rows if r.get("wall_s")]
        return {
            "runs": runs,
            "jobs": jobs,
            "executor": executor,
            "wall_s": round(wall, 2),
            "campaign_wall_s": rep.get("wall_s"),  # the runs alone, without start-up and the report
            "cpu_s_per_run_median": round(statistics.median(cpu), 3) if cpu else None,
            "cpu_s_per_run_mean": round(statistics.fmean(cpu), 3) if cpu else None,
            "run_wall_s_median": round(statistics.median(run_wall), 3) if run_wall else None,
            "core_s_per_run": round(wall * jobs / runs, 3),
            "process_cpu_s": round(cpu_total, 2),  # every process of the command (start-up and report too)
            "process_cpu_s_per_run": round(cpu_total / runs, 3),
            "collisions": sum(int(r["collisions"] or 0) for r in rows),
            "rows_digest": _rows_digest(rows),
            "load_avg": os.getloadavg()[0],
        }
    finally:
        shutil.rmtree(out, ignore_errors=True)


def _before_after(before_root: Path, runs: int, gs: str | None) -> dict:
    """The same campaign by the earlier checkout and by this one, alternated (B A B A): per-run wall."""
    old = str(Path(before_root) / ".venv" / "bin" / "gs")
    b, a = [], []
    for _ in range(2):
        b.append(campaign_wall(runs, 2, "process", old))
        a.append(campaign_wall(runs, 2, "process", gs))
    wb = statistics.median(x["wall_s"] for x in b)
    wa = statistics.median(x["wall_s"] for x in a)
    same = len({x["rows_digest"] for x in a + b}) == 1
    # CPU a run in its worker: less sensitive than the wall to other work on a shared machine
    cb = statistics.median(x["cpu_s_per_run_median"] for x in b)
    ca = statistics.median(x["cpu_s_per_run_median"] for x in a)
    return dict(
        goal=f"campaign: {runs} runs, whole process, before vs after (median of 2 each, alternated)",
        value=f"{wa:.1f} s (before {wb:.1f} s, {wb / wa:.2f}x faster); CPU a run {ca:.2f} s (before {cb:.2f} s, "
        f"{cb / ca:.2f}x); every row identical: {same}",
        verdict=None,
        raw={"before": b, "after": a},
    )


def campaign_rows(
    quick: bool = False,
    gs: str | None = None,
    runs: int | None = None,
    dask: bool = True,
    before_root: Path | None = None,
    before_runs: int = 40,
    ab_only: bool = False,
) -> list[dict]:
    """Issue 14's campaign goals. With `before_root` (an earlier checkout with its own .venv), the
    same `before_runs`-run campaign is flown by both, before/after alternated, for the ratio of the
    per-run wall (the 1,000-run time of the earlier code is not re-measured: it is 17+ minutes)."""
    n = runs or (100 if quick else 1000)
    rows = []
    if before_root is not None:
        rows.append(_before_after(before_root, before_runs, gs))
        if ab_only:
            return rows
    r = campaign_wall(n, 2, "process", gs)
    scale = 1000 / n
    fixed_s = max(r["wall_s"] - (r["campaign_wall_s"] or r["wall_s"]), 0.0)  # start-up + report, paid once
    per_run_wall = (r["campaign_wall_s"] or r["wall_s"]) / n
    proj_1000 = r["wall_s"] if n == 1000 else fixed_s + per_run_wall * 1000
    proj_10000 = fixed_s + per_run_wall * 10000
    tag = "" if n == 1000 else f" (projected from {n} runs)"
    rows += [
        dict(
            goal=f"campaign: gs sim --monte-carlo 1000 --jobs 2, whole process <= {GOAL_1000_S:g} s{tag}",
            value=round(proj_1000, 1),
            verdict=proj_1000 <= GOAL_1000_S,
            raw=r | {"scale": scale},
        ),
        dict(
            goal="campaign: per-run cost (CPU s per run in its worker, median)",
            value=r["cpu_s_per_run_median"],
            verdict=None,
            raw={
                k: r[k]
                for k in ("cpu_s_per_run_median", "cpu_s_per_run_mean", "process_cpu_s_per_run", "core_s_per_run")
            }
            | {"load_avg": r["load_avg"]},
        ),
        dict(
            goal=f"campaign: 10,000 runs <= {GOAL_10000_S / 60:g} min (projected from {n} runs)",
            value=round(proj_10000, 1),
            verdict=proj_10000 <= GOAL_10000_S,
            raw={"per_run_wall_s": per_run_wall, "fixed_s": fixed_s},
        ),
    ]
    if dask:
        try:
            import distributed  # noqa: F401
        except ImportError:
            rows.append(
                dict(goal="campaign: Dask 2 workers vs 1", value=None, verdict=None, raw={"skipped": "no dask"})
            )
            return rows
        nd = max(20, n // 5) if quick else 200
        one = campaign_wall(nd, 1, "dask", gs)
        two = campaign_wall(nd, 2, "dask", gs)
        # The runs' own wall (report.json wall_s) excludes the cluster's start-up, the same for both.
        ratio = (one["campaign_wall_s"] or one["wall_s"]) / (two["campaign_wall_s"] or two["wall_s"])
        rows.append(
            dict(
                goal=f"campaign: Dask LocalCluster 2 workers >= {GOAL_DASK_RATIO:g}x 1 worker ({nd} runs)",
                value=round(ratio, 2),
                verdict=ratio >= GOAL_DASK_RATIO,
                raw={"one_worker": one, "two_workers": two},
            )
        )
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--gs", help="the gs executable (default: this venv's)")
    ap.add_argument("--runs", type=int)
    ap.add_argument("--no-dask", action="store_true")
    ap.add_argument("--before", type=Path, help="an earlier checkout with its own .venv: the interleaved A/B row")
    ap.add_argument("--before-runs", type=int, default=40, help="runs of each campaign of the A/B row")
    ap.add_argument("--ab-only", action="store_true", help="only the A/B row (with --before)")
    a = ap.parse_args()
    for row in campaign_rows(a.quick, a.gs, a.runs, not a.no_dask, a.before, a.before_runs, a.ab_only):
        print(json.dumps(row, default=str))


if __name__ == "__main__":
    main()
