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
import os
import statistics
import subprocess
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


LOOP_RUNS = (  # (label, scenario, uavs, tracking duration s)
    ("matlab-s2 (5 UAVs, ideal model)", "matlab-s2", None, None),
    ("100 UAVs x 60 s (crazyflie model)", None, 100, 60.0),
)
MAIN_ROOT = Path("/work/main")  # `before`: the main checkout and its venv, when present


# Run by `python -c` in a fresh process on a checkout (this one or main): it must import only that
# checkout's groundstation, so it is source text, not a function of this module.
_LOOP_CHILD = """
import json, logging, sys, time
root, scenario, uavs, duration_s, reps = sys.argv[1], sys.argv[2], int(sys.argv[3]), float(sys.argv[4]), int(sys.argv[5])
sys.path.insert(0, root)
logging.disable(logging.WARNING)
from groundstation.apps.runner import run_sim
from groundstation.config import load_config
from groundstation.mission import machine
over = [f"mission.duration_s={duration_s}"] if duration_s else []
cfg = load_config(scenario or None, overrides=over, uavs=uavs or None)
spans = []
inner = machine.Mission.run
def timed(self):
    t = time.perf_counter()
    try:
        return inner(self)
    finally:
        spans.append(time.perf_counter() - t)
machine.Mission.run = timed
for k in range(reps + 1):  # run 0: warm-up (numba cache load, first-call costs)
    _, trace = run_sim(cfg)
a = trace.arrays()
print(json.dumps({"walls_s": spans[1:], "simulated_s": float(a.t_s[-1] - a.t_s[0]), "ticks": len(a.t_s),
                  "module": machine.__file__}))
"""


def _loop_measure(python: str, root: Path, scenario, uavs, duration_s, reps: int) -> dict:
    """`Mission.run` timed inside `run_sim(cfg)` (which records only the in-memory trace: no MCAP
    log, no figures, no summary), `reps` runs after one warm-up, in a fresh process on `root`."""
    args = [python, "-c", _LOOP_CHILD, str(root), scenario or "", str(uavs or 0), str(duration_s or 0.0), str(reps)]
    env = {**os.environ, "PYTHONPATH": str(root)}
    out = subprocess.run(args, capture_output=True, text=True, env=env, cwd=root, check=True)
    res = json.loads(out.stdout.strip().splitlines()[-1])
    if not res["module"].startswith(str(root)):
        raise RuntimeError(f"loop bench: {root} ran {res['module']}")
    return res


def loop_rows(quick: bool) -> list[dict]:
    """Issue 14: the mission loop alone >= 1,000x real time on matlab-s2, and its speed at 100 UAVs.

    Each run is `Mission.run` timed inside `run_sim(cfg)` (no MCAP log, no figures: see
    `_loop_child`), in a fresh process, median of >= 5 runs after one warm-up. `before` runs the
    same measurement with /work/main's venv on /work/main (when it exists), `after` this checkout,
    alternated in the same session; ratio = before / after wall time."""
    here = Path(__file__).resolve().parents[1]
    main_py = MAIN_ROOT / ".venv/bin/python"
    have_main = main_py.exists() and MAIN_ROOT.resolve() != here
    rows = []
    for label, scen, uavs, dur in LOOP_RUNS:
        if quick and uavs:
            dur = 10.0
        reps = 5 if not quick else 3
        rounds = 1 if quick or uavs else 2  # before/after alternated, each round `reps` runs in one process
        before, after = [], []
        sim_s = ticks = None
        for _ in range(rounds):
            if have_main:
                before += _loop_measure(str(main_py), MAIN_ROOT, scen, uavs, dur, reps)["walls_s"]
            m = _loop_measure(sys.executable, here, scen, uavs, dur, reps)
            after += m["walls_s"]
            sim_s, ticks = m["simulated_s"], m["ticks"]
        w_after = statistics.median(after)
        w_before = statistics.median(before) if before else None
        rtf = sim_s / w_after
        goal_rtf = 1000.0 if scen == "matlab-s2" else None
        rows.append(
            {
                "goal": f"mission loop alone, {label}" + (" >= 1,000x real time" if goal_rtf else ""),
                "value": f"{rtf:.0f}x real time ({w_after * 1e3:.0f} ms for {sim_s:.1f} s, "
                f"{w_after / ticks * 1e6:.0f} us/tick)"
                + (f"; before {sim_s / w_before:.0f}x, ratio {w_before / w_after:.2f}" if w_before else ""),
                "verdict": (rtf >= goal_rtf) if goal_rtf else None,
                "raw": {
                    "simulated_s": sim_s,
                    "ticks": ticks,
                    "after_walls_s": after,
                    "before_walls_s": before,
                    "after_median_s": w_after,
                    "before_median_s": w_before,
                    "realtime_factor": rtf,
                    "ratio_before_over_after": (w_before / w_after) if w_before else None,
                    "how": "Mission.run timed inside run_sim(cfg) (trace only: no MCAP, figures or summary), "
                    "fresh process, 1 warm-up, median",
                },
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
    ap.add_argument("--only", choices=("controller", "sim", "feedback", "loop"))
    args = ap.parse_args(argv)
    out = {}
    if args.only in (None, "controller"):
        out["controller"] = bench_controller(args.quick)
        table(out["controller"], "Controller time per tick (median)")
    if args.only in (None, "sim"):
        out["sim"] = bench_sim(args.quick)
        table(out["sim"], "gs sim speed (median wall time, virtual clock)")
    if args.only in (None, "loop"):
        out["loop"] = loop_rows(args.quick)
        table(
            [{"goal": r["goal"], "value": r["value"], "verdict": r["verdict"]} for r in out["loop"]],
            "Mission loop alone",
        )
    if args.only in (None, "feedback"):
        out["feedback"] = bench_feedback(args.quick)
        table(out["feedback"], "Closing the loop on the firmware-like model (median over seeds)")
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
