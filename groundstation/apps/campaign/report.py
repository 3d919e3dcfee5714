"""The campaign's tables and report: runs.csv written and read back typed, the statistics, and the
report as data (report.json) and as text (report.md).
"""

from __future__ import annotations

import csv
import subprocess
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from groundstation.apps.campaign.execute import TRACK_SKIP_S
from groundstation.apps.campaign.params import RANGES, Base, RunParams, reproduce_commands
from groundstation.config import Config


def git_commit() -> str | None:
    """The code a campaign ran: short commit, with `+dirty` if tracked files had local edits."""
    root = Path(__file__).resolve().parents[3]
    try:
        head = subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"], cwd=root, capture_output=True, text=True, timeout=5
        ).stdout.strip()
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no"],
            cwd=root,
            capture_output=True,
            text=True,
            timeout=5,
        ).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return None
    return (head + ("+dirty" if dirty else "")) or None


_INT_COLS = {"seed", "index", "sim_seed", "n_uavs", "profile_segments", "collisions", "spurious_failures", "panel"}
_BOOL_COLS = {"failure_detected", "completed"}
_STR_COLS = {
    "fail_uav",
    "fail_mode",
    "profile",
    "start_positions",
    "min_separation_pair",
    "aborted_reason",
    "error",
    "x_key",
    "y_key",
}


def read_csv(path: str | Path) -> list[dict]:
    """runs.csv back into typed rows (empty cells → None)."""
    out = []
    with open(path, newline="") as fh:
        for raw in csv.DictReader(fh):
            row: dict[str, Any] = {}
            for k, v in raw.items():
                if v == "":
                    row[k] = None
                elif k in _INT_COLS:
                    row[k] = int(v)
                elif k in _BOOL_COLS:
                    row[k] = v == "True"
                elif k in _STR_COLS:
                    row[k] = v
                else:
                    row[k] = float(v)
            out.append(row)
    return out


def write_csv(path: Path, rows: Iterable[Mapping], columns: Sequence[str]) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(columns), extrasaction="ignore")
        w.writeheader()
        for r in rows:
            w.writerow({k: ("" if r.get(k) is None else r.get(k)) for k in columns})
    return path


def _stats(values) -> dict | None:
    x = np.array([v for v in values if v is not None and np.isfinite(v)], float)
    if not len(x):
        return None
    q = np.percentile(x, [1, 5, 50, 95, 99])
    return {
        "n": int(len(x)),
        "min": float(x.min()),
        "p1": float(q[0]),
        "p5": float(q[1]),
        "median": float(q[2]),
        "mean": float(x.mean()),
        "p95": float(q[3]),
        "p99": float(q[4]),
        "max": float(x.max()),
    }


_WORST_KEYS = (
    "index",
    "n_uavs",
    "min_separation_m",
    "min_separation_pair",
    "min_separation_t_s",
    "collisions",
    "loss",
    "latency_ms",
    "fail_uav",
    "fail_at_s",
    "fail_mode",
    "failure_detected",
    "spurious_failures",
    "completed",
)


def _by_fail_mode(ok: Sequence[Mapping]) -> dict:
    by_mode = {}
    for mode in RANGES["fail_modes"]:
        rr = [r for r in ok if r["fail_mode"] == mode]
        by_mode[mode] = {
            "runs": len(rr),
            "detected": sum(1 for r in rr if r["failure_detected"]),
            "min_separation_m": _stats(r["min_separation_m"] for r in rr),
            "detection_s": _stats(r["detection_s"] for r in rr),
            "reconfiguration_s": _stats(r["reconfiguration_s"] for r in rr),
        }
    return by_mode


def _by_n_uavs(ok: Sequence[Mapping], coll_runs: Sequence[Mapping]) -> dict:
    return {
        int(n): {
            "runs": sum(1 for r in ok if r["n_uavs"] == n),
            "collision_runs": sum(1 for r in coll_runs if r["n_uavs"] == n),
            "min_separation_m": _stats(r["min_separation_m"] for r in ok if r["n_uavs"] == n),
        }
        for n in sorted({r["n_uavs"] for r in ok})
    }


def _failures(ok: Sequence[Mapping]) -> dict:
    return {
        "injected": len(ok),
        "detected": sum(1 for r in ok if r["failure_detected"]),
        "not_reconverged": sum(1 for r in ok if r["failure_detected"] and r["reconfiguration_s"] is None),
        "spurious_runs": sum(1 for r in ok if (r["spurious_failures"] or 0) > 0),
        "spurious_total": int(sum(r["spurious_failures"] or 0 for r in ok)),
    }


def campaign_report(
    rows: Sequence[Mapping], params: Sequence[RunParams], base: Base, cfg0: Config, meta: Mapping, worst: int = 10
) -> dict:
    """The report (report.json) of a campaign's rows: `meta` (how it ran), then the statistics."""
    ok = [r for r in rows if not r.get("error")]
    by_index = {p.index: p for p in params}
    coll_runs = [r for r in ok if (r["collisions"] or 0) > 0]
    seps = [r for r in ok if r["min_separation_m"] is not None]
    seps.sort(key=lambda r: r["min_separation_m"])
    return {
        **meta,
        "ranges": {
            **{k: list(v) if isinstance(v, tuple) else v for k, v in RANGES.items()},
            "v_m_s": [0.0, cfg0.target.max_speed_m_s],
            "omega_rad_s": [-cfg0.target.max_omega_rad_s, cfg0.target.max_omega_rad_s],
        },
        "collision_distance_m": cfg0.safety.collision_distance_m,
        "errors": [{"index": r["index"], "error": r["error"]} for r in rows if r.get("error")],
        "collisions": {
            "runs_with_collision": len(coll_runs),
            "pairs": int(sum(r["collisions"] for r in coll_runs)),
            "indices": [r["index"] for r in coll_runs],
        },
        "min_separation_m": _stats(r["min_separation_m"] for r in ok),
        "below_min_separation_runs": sum(1 for r in seps if r["min_separation_m"] < cfg0.safety.min_separation_m),
        "centroid_error_rms_m": _stats(r["centroid_error_rms_m"] for r in ok),
        "tracking_error_rms_m": _stats(r["tracking_error_rms_m"] for r in ok),
        "converged_at_s": _stats(r["converged_at_s"] for r in ok),
        "never_converged_runs": sum(1 for r in ok if r["converged_at_s"] is None),
        "failures": _failures(ok),
        "detection_s": _stats(r["detection_s"] for r in ok),
        "reconfiguration_s": _stats(r["reconfiguration_s"] for r in ok),
        "by_fail_mode": _by_fail_mode(ok),
        "by_n_uavs": _by_n_uavs(ok, coll_runs),
        "completed": sum(1 for r in ok if r["completed"]),
        "run_wall_s": _stats(r["wall_s"] for r in rows),
        "run_cpu_s": _stats(r.get("cpu_s") for r in rows),
        "core_s_per_run": (
            round(meta["wall_s"] * meta["jobs"] / len(rows), 3)
            if meta.get("wall_s") and meta.get("jobs") and rows
            else None
        ),
        "worst_runs": [
            {k: r[k] for k in _WORST_KEYS} | {"reproduce": reproduce_commands(by_index[r["index"]], base)}
            for r in seps[:worst]
        ],
    }


def _fmt(x, nd=3, unit=""):
    if x is None:
        return "—"
    return f"{x:.{nd}f}{unit}"


def _stat_row(name: str, s: dict | None, nd: int = 3) -> str:
    if not s:
        return f"| {name} | — | — | — | — | — | — |"
    return (
        f"| {name} | {s['n']} | {_fmt(s['min'], nd)} | {_fmt(s['p5'], nd)} | {_fmt(s['median'], nd)} | "
        f"{_fmt(s['p95'], nd)} | {_fmt(s['max'], nd)} |"
    )


def _md_summary(rep: Mapping) -> list[str]:
    """The report's head: how the campaign ran, its collisions, its ranges and its statistics."""
    c = rep["collisions"]
    f = rep["failures"]
    return [
        f"# Monte Carlo campaign: {rep['runs']} runs, seed {rep['seed']}",
        "",
        f"Tracking {rep['duration_s']:g} s per run (takeoff and landing on top), {rep['jobs']} jobs on "
        f"`{rep['executor']}`, {rep['wall_s']:g} s wall, commit `{rep.get('commit')}`. Base: "
        f"{rep['base']['scenario'] or rep['base']['file'] or 'config/default.yaml'}"
        f"{' + ' + ' '.join(rep['base']['overrides']) if rep['base']['overrides'] else ''}.",
        "",
        f"**Collisions (a pair closer than {rep['collision_distance_m']} m, true positions): "
        f"{c['runs_with_collision']} runs of {rep['runs']}** ({c['pairs']} pairs); "
        f"runs below safety.min_separation_m: {rep['below_min_separation_runs']}; "
        f"runs that errored: {len(rep['errors'])}; completed: {rep['completed']}.",
        "",
        "Drawn per run: " + ", ".join(f"{k} {v}" for k, v in rep["ranges"].items()) + ".",
        "",
        "| quantity | n | min | p5 | median | p95 | max |",
        "|---|---|---|---|---|---|---|",
        _stat_row("min separation [m]", rep["min_separation_m"]),
        _stat_row(f"tracking error rms from {TRACK_SKIP_S:g} s [m]", rep["tracking_error_rms_m"]),
        _stat_row("centroid error rms, settled part [m]", rep["centroid_error_rms_m"]),
        _stat_row("settle time [s]", rep["converged_at_s"], 2),
        _stat_row("failure detection [s]", rep["detection_s"], 2),
        _stat_row("reconfiguration [s]", rep["reconfiguration_s"], 2),
        "",
        f"Failures: {f['detected']} of {f['injected']} injected failures detected; {f['not_reconverged']} "
        f"detected but never re-converged; {f['spurious_runs']} runs ({f['spurious_total']} UAVs) declared "
        f"a UAV failed that was not (link loss); never converged at all: {rep['never_converged_runs']} runs.",
        "",
        _md_cost(rep),
        "",
    ]


def _md_cost(rep: Mapping) -> str:
    """The per-run cost: each run's CPU time in its worker, and the campaign's wall time per run."""
    cpu, wall = rep.get("run_cpu_s"), rep.get("run_wall_s")
    parts = []
    if cpu:
        parts.append(f"median {cpu['median']:.2f} s of CPU per run (mean {cpu['mean']:.2f}, max {cpu['max']:.2f})")
    if wall:
        parts.append(f"median {wall['median']:.2f} s wall per run in its worker")
    if rep.get("core_s_per_run"):
        parts.append(
            f"{rep['core_s_per_run']:.2f} core-seconds per run for the whole campaign ({rep['wall_s']:g} s wall "
            f"x {rep['jobs']} jobs / {rep['runs']} runs)"
        )
    return "Per-run cost: " + ("; ".join(parts) if parts else "—") + "."


def _md_breakdowns(rep: Mapping) -> list[str]:
    """The tables by failure mode and by number of UAVs."""
    lines = [
        "| failure mode | runs | detected | min sep p5 / min [m] | detection median [s] | reconfiguration median / max [s] |",
        "|---|---|---|---|---|---|",
    ]
    for mode, m in rep["by_fail_mode"].items():
        ms, ds, rs = m["min_separation_m"], m["detection_s"], m["reconfiguration_s"]
        lines.append(
            f"| {mode} | {m['runs']} | {m['detected']} | {_fmt(ms and ms['p5'])} / {_fmt(ms and ms['min'])} | "
            f"{_fmt(ds and ds['median'], 2)} | {_fmt(rs and rs['median'], 2)} / {_fmt(rs and rs['max'], 2)} |"
        )
    lines += ["", "| UAVs | runs | collision runs | min sep min / p5 / median [m] |", "|---|---|---|---|"]
    for n, m in rep["by_n_uavs"].items():
        ms = m["min_separation_m"]
        lines.append(
            f"| {n} | {m['runs']} | {m['collision_runs']} | {_fmt(ms and ms['min'])} / "
            f"{_fmt(ms and ms['p5'])} / {_fmt(ms and ms['median'])} |"
        )
    return lines


def _md_worst(rep: Mapping) -> list[str]:
    """The worst runs with the command lines that fly each again, then the runs that errored."""
    lines = [
        "",
        "![minimum separation](figures/min_separation.png)",
        "",
        "## Worst runs (smallest separation)",
        "",
        "| run | N | min sep [m] | pair at t [s] | loss | latency [ms] | failure | detected | reproduce |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for w in rep["worst_runs"]:
        lines.append(
            f"| {rep['seed']}:{w['index']} | {w['n_uavs']} | {w['min_separation_m']:.3f} | "
            f"{w['min_separation_pair']} at {_fmt(w['min_separation_t_s'], 2)} | {w['loss']:.3f} | "
            f"{w['latency_ms']:.0f} | {w['fail_uav']} {w['fail_mode']} at {w['fail_at_s']:.1f} s | "
            f"{w['failure_detected']} | `{w['reproduce']['by_seed']}` |"
        )
    lines += ["", "Explicit command lines (no campaign code involved):", ""]
    for w in rep["worst_runs"]:
        lines += [f"- {rep['seed']}:{w['index']}:", "", f"  ```sh\n  {w['reproduce']['explicit']}\n  ```", ""]
    if rep["errors"]:
        lines += ["## Runs that errored", ""] + [f"- {e['index']}: {e['error']}" for e in rep["errors"]]
    return lines


def report_markdown(rep: Mapping) -> str:
    """report.md: the report (`campaign_report`) as text."""
    return "\n".join([*_md_summary(rep), *_md_breakdowns(rep), *_md_worst(rep)]) + "\n"
