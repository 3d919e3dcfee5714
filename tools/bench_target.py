"""Benchmark: target estimator method vs error and lag on the simulated Turtlebot3.

Drives the simulated TB3 (drivers/sim/turtlebot/odometry.py: truth + sensor + network model, the same
code the rosbridge server runs) along a looped profile offline, feeds every delivered /odom sample
to each estimator, queries at 20 Hz on the station clock, and compares with the truth at the query
time. "steady" = more than 0.5 s after a (v, ω) switch (a switch makes the true tangential
acceleration spike to ~2 m/s² for ~60 ms, which no 20 Hz estimator follows); "a lag" = the shift
of the truth that minimises the steady acceleration RMSE.

    /tmp/venv/bin/python tools/bench_target.py [--profile paper] [--duration 300] [--noise tb3] [--seed 1]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from groundstation.core.profiles import BUILTIN_PROFILES  # noqa: E402
from groundstation.core.target_estimator import EstimatorParams  # noqa: E402
from gs_drivers.sim.turtlebot.odometry import estimate_along, simulate_odometry  # noqa: E402

# The reference notes' mixed profile: straight, curves both ways, a tight turn, a stop.
NOTES_PROFILE = [
    [0.15, 0, 4],
    [0.15, 0.5, 10],
    [0.2, -0.4, 8],
    [0.1, 1.0, 6],
    [0.22, 0.2, 8],
    [0.05, -1.5, 5],
    [0, 0, 2],
]

METHODS = [
    ("fd_pos (2nd difference of position)", EstimatorParams(method="fd_pos", pair_average=False)),
    ("fd_vel (difference of world velocity)", EstimatorParams(method="fd_vel", pair_average=False)),
    ("fd_vel_avg (2-sample average, then difference)", EstimatorParams(method="fd_vel_avg")),
    ("unicycle, no pair average", EstimatorParams(method="unicycle", pair_average=False)),
    ("**unicycle (default: α .5, β .05, pair avg)**", EstimatorParams(method="unicycle")),
    ("unicycle, β 0.1", EstimatorParams(method="unicycle", beta=0.1)),
    ("centripetal only (v·ω)", EstimatorParams(method="centripetal")),
]
SETTLE_S = 0.5
MAX_LAG_S = 0.5


def truth_arrays(run, times):
    """Truth p, v, a at `times` from the simulation's history (vectorised interpolation)."""
    ht = np.array(run.sim._hist_t)
    h = np.array(run.sim._hist)
    x, y, yaw, v, w, vd = (np.interp(times, ht, h[:, k]) for k in range(6))
    c, s = np.cos(yaw), np.sin(yaw)
    pos = np.stack([x, y], 1)
    vel = np.stack([v * c, v * s], 1)
    acc = np.stack([vd * c - v * w * s, vd * s + v * w * c], 1)
    return pos, vel, acc


def rms(err):
    return float(np.sqrt(np.mean(np.sum(err**2, axis=1))))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--profile", default="notes", help="a built-in profile name, or 'notes' (default)")
    ap.add_argument("--duration", type=float, default=300.0, help="simulated seconds (default 300)")
    ap.add_argument("--noise", default="tb3", choices=("tb3", "ideal"))
    ap.add_argument("--seed", type=int, default=1)
    args = ap.parse_args(argv)
    profile = np.array(NOTES_PROFILE if args.profile == "notes" else BUILTIN_PROFILES[args.profile], float)
    run = simulate_odometry(profile, args.duration, args.noise, seed=args.seed, loop=True)
    total = profile[:, 2].sum()
    switches = np.concatenate([[0.0], np.cumsum(profile[:, 2])[:-1]])
    print(
        f"profile {args.profile}, {args.duration:.0f} s looped, noise {args.noise}, seed {args.seed}, "
        f"20 Hz queries; {len(run.deliveries)} /odom samples"
    )
    lags = np.arange(0.0, MAX_LAG_S + 1e-9, 0.01)
    rows = []
    for label, params in METHODS:
        t, est, _ = estimate_along(run, params)
        phase = np.mod(t, total)
        since = np.min(np.where(phase[:, None] >= switches[None, :], phase[:, None] - switches[None, :], np.inf), 1)
        steady = since > SETTLE_S
        e_pos = np.array([e.pos_m[:2] for e in est])
        e_vel = np.array([e.vel_m_s[:2] for e in est])
        e_acc = np.array([e.acc_m_s2[:2] for e in est])
        p, v, a = truth_arrays(run, t)
        lag_rmse = [rms(e_acc[steady] - truth_arrays(run, t[steady] - L)[2]) for L in lags]
        k = int(np.argmin(lag_rmse))
        rows.append((label, rms(e_acc[steady] - a[steady]), lags[k], rms(e_acc - a), rms(e_vel - v), rms(e_pos - p)))
    _, _, a_true = truth_arrays(run, t)
    print(f"true |a| RMS in steady windows: {rms(a_true[steady]):.3f} m/s²\n")
    print("| method | a RMSE steady [m/s²] | a lag [s] | a RMSE all [m/s²] | v RMSE [m/s] | p RMSE [m] |")
    print("|---|---|---|---|---|---|")
    for label, a_st, lag, a_all, v_err, p_err in rows:
        print(f"| {label} | {a_st:.3f} | {lag:.2f} | {a_all:.3f} | {v_err:.3f} | {p_err:.3f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
