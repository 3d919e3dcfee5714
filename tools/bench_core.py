"""Benchmarks of the pure core (issue 2). One command, prints tables, no asserts:

    python tools/bench_core.py [--quick] [--json FILE]

1. controller time per tick for N = 3, 10, 100, 1000 vs a per-pair Python loop, same run;
2. `gs sim` speed (simulated seconds per wall second) on matlab-s2 and on 100 UAVs;
3. closing the loop: `measured` vs `reference` feedback (and position vs full-state setpoints)
   on the firmware-like model: tracking error, minimum separation, settling time.
Medians over repeats; the machine is shared and noisy, so compare ratios from the same run.
"""

from __future__ import annotations

import argparse
import json
import logging
import statistics
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from groundstation.analysis.metrics import summarize  # noqa: E402
from groundstation.apps.cli import run_sim  # noqa: E402
from groundstation.config import load_config  # noqa: E402
from groundstation.core.controller import ControlParams, control, control_loop_reference  # noqa: E402


def timeit(fn, min_time_s=0.2, max_reps=2000):
    times = []
    t_end = time.perf_counter() + min_time_s
    while len(times) < 3 or (time.perf_counter() < t_end and len(times) < max_reps):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return statistics.median(times)


def bench_controller(quick: bool):
    rows = []
    p = ControlParams(1.0, 1.0, 1.5, 1.0, altitude_m=0.5, max_accel_m_s2=2.0)
    rng = np.random.default_rng(0)
    for n in (3, 10, 100, 1000):
        side = int(np.ceil(np.sqrt(n)))
        grid = np.stack(np.meshgrid(np.arange(side), np.arange(side)), -1).reshape(-1, 2)[:n] * 0.6
        pos = np.column_stack([grid + rng.normal(0, 0.05, grid.shape), np.full(n, 0.5)])
        vel = rng.normal(0, 0.1, (n, 3))
        act = np.ones(n, bool)
        args = (pos, vel, act, np.zeros(3), np.zeros(3), np.zeros(3), p)
        fast = timeit(lambda: control(*args))
        slow = timeit(
            lambda: control_loop_reference(*args),
            min_time_s=0.0 if n >= 1000 else 0.3,
            max_reps=3 if n >= 1000 or quick else 2000,
        )
        rows.append({"n": n, "vectorised_ms": fast * 1e3, "python_loop_ms": slow * 1e3, "speedup": slow / fast})
    return rows


def bench_sim(quick: bool):
    logging.disable(logging.WARNING)
    rows = []
    for label, scen, uavs, dur, reps in (
        ("matlab-s2 (5 UAVs, ideal)", "matlab-s2", None, None, 5),
        ("100 UAVs, 60 s, crazyflie model", None, 100, 60.0, 1),
    ):
        if quick and uavs:
            dur = 10.0
        over = [f"mission.duration_s={dur}"] if dur else []
        cfg = load_config(scen, overrides=over, uavs=uavs)
        walls = []
        for _ in range(1 if quick and uavs else reps):  # matlab-s2 is short: always its repeats
            t = time.perf_counter()
            _, trace = run_sim(cfg)
            walls.append(time.perf_counter() - t)
        a = trace.arrays()
        sim_s = float(a.t_s[-1] - a.t_s[0])
        w = statistics.median(walls)
        rows.append({"run": label, "simulated_s": sim_s, "wall_s": w, "realtime_factor": sim_s / w})
    return rows


def bench_feedback(quick: bool):
    logging.disable(logging.WARNING)
    rows = []
    scenarios = ("lab-s2",) if quick else ("lab-s2", "gazebo-s2")
    for scen in scenarios:
        for fb, sp in (
            ("reference", "full_state"),
            ("measured", "full_state"),
            ("reference", "position"),
            ("measured", "position"),
        ):
            vals = []
            for seed in (1,) if quick else (1, 2, 3):
                cfg = load_config(
                    scen, overrides=[f"controller.feedback={fb}", f"controller.setpoint={sp}", f"sim.seed={seed}"]
                )
                result, trace = run_sim(cfg)
                s = summarize(trace.arrays(), cfg)
                vals.append(s)
            med = lambda k: statistics.median([v[k] if v[k] is not None else float("inf") for v in vals])  # noqa: E731
            rows.append(
                {
                    "scenario": scen,
                    "feedback": fb,
                    "setpoint": sp,
                    "centroid_rms_m": med("centroid_error_rms_m"),
                    "min_sep_m": statistics.median([v["min_separation_m"]["distance_m"] for v in vals]),
                    "settle_s": med("converged_at_s"),
                    "reconverge_s": statistics.median(
                        [
                            (f["t_reconverged_s"] - f["t_detected_s"])
                            if f.get("t_reconverged_s") is not None
                            else float("inf")
                            for v in vals
                            for f in v["failures"]
                        ]
                        or [float("nan")]
                    ),
                    "collisions": sum(len(v["collisions"]) for v in vals),
                }
            )
    return rows


def table(rows, title):
    if not rows:
        return
    keys = list(rows[0])
    fmt = lambda v: f"{v:.4g}" if isinstance(v, float) else str(v)  # noqa: E731
    widths = [max(len(k), *(len(fmt(r[k])) for r in rows)) for k in keys]
    print(f"\n{title}")
    print("| " + " | ".join(k.ljust(w) for k, w in zip(keys, widths)) + " |")
    print("|" + "|".join("-" * (w + 2) for w in widths) + "|")
    for r in rows:
        print("| " + " | ".join(fmt(r[k]).ljust(w) for k, w in zip(keys, widths)) + " |")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="fewer repeats (a smoke run)")
    ap.add_argument("--json", metavar="FILE", help="also write the results as JSON")
    ap.add_argument("--only", choices=("controller", "sim", "feedback"))
    args = ap.parse_args(argv)
    out = {}
    if args.only in (None, "controller"):
        out["controller"] = bench_controller(args.quick)
        table(out["controller"], "Controller time per tick (median)")
    if args.only in (None, "sim"):
        out["sim"] = bench_sim(args.quick)
        table(out["sim"], "gs sim speed (median wall time, virtual clock)")
    if args.only in (None, "feedback"):
        out["feedback"] = bench_feedback(args.quick)
        table(out["feedback"], "Closing the loop on the firmware-like model (median over seeds)")
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
