"""The break map (`gs sim --break-map`): a grid sweep of gains, limits and link faults over campaign draws.

Each panel sweeps two config keys on their grid; every cell flies the same campaign draws with the
cell's values set on top, and records the worst minimum separation and the runs that came closer than
the collision distance. Writes DIR/break_map.csv, DIR/break_map.json and DIR/figures/break_map.png.
"""

from __future__ import annotations

import dataclasses
import json
import sys
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, TextIO

from groundstation.apps.campaign.execute import execute, make_task
from groundstation.apps.campaign.params import COLUMNS, Base, RunParams, draw_run
from groundstation.apps.campaign.plots import plot_break_map
from groundstation.apps.campaign.report import git_commit, write_csv
from groundstation.config import Config

# Each panel: two swept keys (x, y) with their grid values. The rest of every run is a campaign draw.
DEFAULT_PANELS: tuple[tuple[tuple[str, tuple], tuple[str, tuple]], ...] = (
    (("mock.faults.latency_ms", (0, 50, 100, 200, 300, 500)), ("controller.k2", (0.1, 0.25, 0.5, 1.0, 2.0))),
    (
        ("mock.faults.latency_ms", (0, 50, 100, 200, 300, 500)),
        ("controller.max_accel_m_s2", (0.25, 0.5, 1.0, 2.0, 4.0)),
    ),
    (("mock.faults.loss", (0.0, 0.1, 0.2, 0.3, 0.5)), ("controller.a", (0.1, 0.25, 0.5, 1.0, 2.0))),
)


def _yaml_num(v) -> str:
    return f"{v:g}" if isinstance(v, (int, float)) else str(v)


def _tasks(panels, draws: Sequence[RunParams], b: Base, executor: str) -> list[dict]:
    """One task per (panel, x, y, draw), each draw with the cell's two values set on top."""
    snap = b.snapshot()
    tasks = []
    for pi, ((kx, xs), (ky, ys)) in enumerate(panels):
        for xv in xs:
            for yv in ys:
                extra = (f"{kx}={_yaml_num(xv)}", f"{ky}={_yaml_num(yv)}")
                b.config(extra)  # a bad key or value fails here, before any process starts
                tags = {"panel": pi, "x_key": kx, "x": xv, "y_key": ky, "y": yv}
                for p in draws:
                    pp = dataclasses.replace(p, extra=extra)
                    tasks.append(make_task(pp, b, quiet=executor != "serial", tags=tags, snapshot=snap))
    return tasks


def _cell(rows: Sequence[Mapping], pi: int, xv, yv, collision_m: float) -> dict:
    """One cell of a panel: its runs, their worst separation, and the runs that collided."""
    rr = [r for r in rows if r["panel"] == pi and r["x"] == xv and r["y"] == yv]
    seps = [r["min_separation_m"] for r in rr if r["min_separation_m"] is not None]
    return {
        "x": xv,
        "y": yv,
        "runs": len(rr),
        "min_separation_m": min(seps) if seps else None,
        "collision_runs": sum(
            1
            for r in rr
            if (r["collisions"] or 0) > 0 or (r["min_separation_m"] is not None and r["min_separation_m"] < collision_m)
        ),
        "errors": sum(1 for r in rr if r.get("error")),
        "incomplete": sum(1 for r in rr if not r.get("completed")),
    }


def _config_value(cfg: Config, key: str):
    node: Any = cfg
    for part in key.split("."):
        node = getattr(node, "lambda_" if part == "lambda" else part)
    return node


def run_break_map(
    out_dir: str | Path = "campaign",
    panels=DEFAULT_PANELS,
    seeds: int = 3,
    seed: int = 1,
    jobs: int | None = None,
    base: Base | Mapping | None = None,
    executor: str = "process",
    progress: TextIO | None = sys.stderr,
    duration_s: float = 40.0,
) -> dict:
    """Sweep each panel's two keys on their grid; every cell flies campaign runs seed:0..seeds-1
    with the cell's values set on top (so latency/loss sweeps replace the drawn ones). Writes
    DIR/break_map.csv, DIR/break_map.json and DIR/figures/break_map.png; returns the map."""
    b = Base.of(base)
    out = Path(out_dir)
    cfg0 = b.config()
    draws = [draw_run(seed, s, duration_s, b, _cfg=cfg0) for s in range(seeds)]
    tasks = _tasks(panels, draws, b, executor)
    wall0 = time.perf_counter()
    rows = execute(tasks, jobs, executor, progress, "break-map")
    wall = time.perf_counter() - wall0
    write_csv(out / "break_map.csv", rows, ["panel", "x_key", "x", "y_key", "y"] + COLUMNS)
    cd = cfg0.safety.collision_distance_m
    result_panels = [
        {
            "x_key": kx,
            "x": list(xs),
            "y_key": ky,
            "y": list(ys),
            "cells": [[_cell(rows, pi, xv, yv, cd) for xv in xs] for yv in ys],
        }
        for pi, ((kx, xs), (ky, ys)) in enumerate(panels)
    ]
    bm = {
        "seed": seed,
        "seeds": seeds,
        "duration_s": duration_s,
        "wall_s": round(wall, 1),
        "collision_distance_m": cd,
        "commit": git_commit(),
        "defaults": {k: _config_value(cfg0, k) for p in panels for k in (p[0][0], p[1][0])},
        "panels": result_panels,
    }
    (out / "break_map.json").write_text(json.dumps(bm, indent=2, default=str) + "\n")
    plot_break_map(bm, out / "figures" / "break_map.png")
    return bm
