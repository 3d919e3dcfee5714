"""Tracking on the faithful simulated Crazyflie, per onboard controller and setpoint path.

For each scenario (default lab-s2, gazebo-s2) and each (controller.onboard, controller.setpoint)
pair, fly `gs sim` in-process on `sim.model: crazyflie` and print one table row: the tracking
error of every UAV's true position to its reference (the mission's reference state, which the
setpoint carries; a `position` setpoint is that reference led by v / position_gain): RMS and worst
over all tracking UAVs, the lag (the delay of the true path behind the reference that maximises
their velocity cross-correlation, median over UAVs), the mission's centroid tracking error (RMS)
and the closest approach between two UAVs. A UAV's samples stop when its fault starts.

    .venv/bin/python tools/setpoint_paths.py [--scenarios lab-s2 gazebo-s2] [--duration S]
"""

from __future__ import annotations

import argparse
import logging

import numpy as np

import groundstation.mission.tracking as tracking
from groundstation.analysis.metrics import summarize
from groundstation.apps.runner import run_sim
from groundstation.config import load_config
from gs_drivers.sim.crazyflie import model

PAIRS = (("pid", "full_state"), ("pid", "position"), ("mellinger", "full_state"), ("mellinger", "position"))
MAX_LAG_S = 1.0
LAG_STEP_S = 0.002


class _Recorder:
    """Captures the fleet and, at every reference setpoint, (t, UAV, reference pos, true pos)."""

    def __init__(self):
        self.fleet = None
        self.rows: list[tuple[float, int, np.ndarray, np.ndarray]] = []

    def install(self):
        rec = self
        orig_init = model.CrazyflieFleet.__init__
        orig_ref = tracking.reference_setpoints

        def init(self, *a, **k):
            orig_init(self, *a, **k)
            rec.fleet = self

        def ref_sp(names, ref, acc, idx, kind, gain):
            f = rec.fleet
            for i in idx:
                if not (f.fault_landing[i] or f.motor_failed[i]):
                    rec.rows.append((f.t_s, int(i), ref.pos_m[i].copy(), f.pos[i].copy()))
            return orig_ref(names, ref, acc, idx, kind, gain)

        model.CrazyflieFleet.__init__ = init
        tracking.reference_setpoints = ref_sp
        return lambda: (
            setattr(model.CrazyflieFleet, "__init__", orig_init),
            setattr(tracking, "reference_setpoints", orig_ref),
        )


def _lag_s(t, ref, true):
    """Delay of true behind ref maximising the cross-correlation of their velocities."""
    if len(t) < 20:
        return np.nan
    tt = np.arange(t[0], t[-1], LAG_STEP_S)
    r = np.stack([np.interp(tt, t, ref[:, k]) for k in range(3)], 1)
    x = np.stack([np.interp(tt, t, true[:, k]) for k in range(3)], 1)
    vr, vx = np.diff(r, axis=0), np.diff(x, axis=0)
    best, best_lag = -np.inf, np.nan
    for s in range(int(MAX_LAG_S / LAG_STEP_S)):
        c = float((vr[: len(vr) - s] * vx[s:]).sum())
        if c > best:
            best, best_lag = c, s * LAG_STEP_S
    return best_lag


def measure(scenario: str, onboard: str, setpoint: str, duration_s: float | None) -> dict:
    over = [f"controller.onboard={onboard}", f"controller.setpoint={setpoint}", "sim.model=crazyflie"]
    over += ["recording.enabled=false"]
    if duration_s:
        over.append(f"mission.duration_s={duration_s}")
    cfg = load_config(scenario=scenario, overrides=over)
    rec = _Recorder()
    undo = rec.install()
    try:
        _, trace = run_sim(cfg)
    finally:
        undo()
    summary = summarize(trace.arrays(), cfg)
    errs, lags = [], []
    uavs = sorted({i for _, i, _, _ in rec.rows})
    for i in uavs:
        rows = [r for r in rec.rows if r[1] == i]
        t = np.array([r[0] for r in rows])
        ref = np.array([r[2] for r in rows])
        true = np.array([r[3] for r in rows])
        errs.append(np.linalg.norm(true - ref, axis=1))
        lags.append(_lag_s(t, ref, true))
    e = np.concatenate(errs) if errs else np.array([np.nan])
    return {
        "rms_mm": 1e3 * float(np.sqrt(np.mean(e * e))),
        "worst_mm": 1e3 * float(e.max()),
        "lag_ms": 1e3 * float(np.nanmedian(lags)),
        "centroid_rms_mm": 1e3 * float(summary["centroid_error_rms_m"]),
        "closest_m": float(summary["min_separation_m"]["distance_m"]),
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenarios", nargs="+", default=["lab-s2", "gazebo-s2"])
    ap.add_argument("--duration", type=float, default=None, help="tracking phase [s] (default: the scenario's)")
    args = ap.parse_args(argv)
    logging.disable(logging.WARNING)  # the missions' own deviation warnings would drown the table
    head = f"{'scenario':10} {'onboard':9} {'setpoint':10} {'RMS mm':>7} {'worst mm':>8} {'lag ms':>7}"
    print(head + f" {'centroid RMS mm':>15} {'closest m':>9}")
    for sc in args.scenarios:
        for onboard, setpoint in PAIRS:
            m = measure(sc, onboard, setpoint, args.duration)
            print(
                f"{sc:10} {onboard:9} {setpoint:10} {m['rms_mm']:7.1f} {m['worst_mm']:8.1f} {m['lag_ms']:7.0f}"
                f" {m['centroid_rms_mm']:15.1f} {m['closest_m']:9.3f}",
                flush=True,
            )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
