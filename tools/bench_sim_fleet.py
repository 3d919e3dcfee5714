"""Large simulated fleet benchmark (issue 14): `gs sim --uavs 100 --duration 300` as a user waits for it.

Rows (`sim_fleet_rows(quick)`, for tools/bench.py):
- the whole process `gs sim --uavs 100 --duration 300 --quiet --out DIR` (wall clock, median of runs), goal
  <= 15 s; quick runs durations 30 and 60 s and projects 300 s linearly (start-up is the intercept), marked so;
- the stabilizer kernel alone: ns per UAV-tick, serial (`run_ticks`) and parallel (`run_ticks_parallel`), at
  100 UAVs (50-tick calls, as the fleet makes them while streamed setpoints hold), median of calls.

Run alone: `python tools/bench_sim_fleet.py [--quick] [--gs PATH] [--repeats K]`; `--gs` picks the `gs`
executable (e.g. main's for the before figure). On a loaded machine compare ratios measured together.
"""

from __future__ import annotations

import argparse
import json
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

GOAL_S = 15.0
N_UAVS = 100
DURATION_S = 300.0


def _gs() -> str:
    here = Path(sys.executable).parent / "gs"
    return str(here) if here.exists() else (shutil.which("gs") or "gs")


def sim_wall_s(duration_s: float, n_uavs: int = N_UAVS, gs: str | None = None) -> float:
    """Wall clock of one whole `gs sim --uavs n --duration d` process."""
    with tempfile.TemporaryDirectory() as tmp:
        cmd = [gs or _gs(), "sim", "--uavs", str(n_uavs), "--duration", str(duration_s), "--quiet", "--out", tmp]
        t0 = time.perf_counter()
        proc = subprocess.run(cmd, capture_output=True, text=True)
        wall = time.perf_counter() - t0
    if proc.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} exited {proc.returncode}: {proc.stderr[-400:]}")
    return wall


def kernel_ns_per_uav_tick(n_uavs: int = N_UAVS, calls: int = 100, ticks: int = 50) -> dict:
    """The stabilizer kernel alone, serial and parallel, on a hovering fleet (PID and Mellinger mixed)."""
    import numpy as np

    from gs_drivers.sim.crazyflie.firmware import layout as L
    from gs_drivers.sim.crazyflie.firmware import stabilizer as S
    from gs_drivers.sim.crazyflie.firmware.physics import default_params

    S.select_run_ticks(n_uavs)  # the threading layer the fleet would use
    out = {}
    for name, kernel in (("serial", S.run_ticks), ("parallel", S.run_ticks_parallel)):
        p0 = np.c_[np.arange(n_uavs) * 0.5, np.zeros(n_uavs), np.zeros(n_uavs)]
        a = S.StabilizerArrays(p0)
        for i in range(1, n_uavs, 3):
            a.set_controller(i, L.CONTROLLER_MELLINGER)
        a.enabled[:] = True
        for j in (0, 1, 2, 5):
            a.sp[:, L.SP_MODE_X + j] = L.MODE_ABS
        a.sp[:, L.SP_POS : L.SP_POS + 3] = p0 + (0.0, 0.0, 0.5)
        pos, vel, acc, bv = p0.copy(), np.zeros((n_uavs, 3)), np.zeros((n_uavs, 3)), np.full(n_uavs, 4.0)
        args = (a.tick, a.ctrl_id, a.sp, a.pid_state, a.mel_state, a.ctl, a.st, a.gyro_lpf, pos, vel, acc,
                a.quat, a.omega, a.motor_f, a.pwm, a.enabled, bv, a.vbat_filt, default_params(), a.impact)  # fmt: skip
        kernel(1000, *args)  # load and take off
        ts = []
        for _ in range(calls):
            t0 = time.perf_counter()
            kernel(ticks, *args)
            ts.append(time.perf_counter() - t0)
        out[name] = statistics.median(ts) / (n_uavs * ticks) * 1e9
    return out


def sim_fleet_rows(quick: bool = False, gs: str | None = None, repeats: int = 3) -> list[dict]:
    raw: dict = {"n_uavs": N_UAVS, "repeats": repeats}
    if quick:
        w30 = statistics.median(sim_wall_s(30.0, gs=gs) for _ in range(repeats))
        w60 = statistics.median(sim_wall_s(60.0, gs=gs) for _ in range(repeats))
        slope = (w60 - w30) / 30.0
        wall = w60 + slope * (DURATION_S - 60.0)
        raw.update(wall_30_s=w30, wall_60_s=w60, projected=True)
        goal = f"gs sim --uavs {N_UAVS} --duration 300, whole process (projected from 30 and 60 s)"
    else:
        wall = statistics.median(sim_wall_s(DURATION_S, gs=gs) for _ in range(repeats))
        goal = f"gs sim --uavs {N_UAVS} --duration 300, whole process"
    rows = [dict(goal=goal + " <= 15 s", value=f"{wall:.1f} s", verdict=wall <= GOAL_S, raw={**raw, "wall_s": wall})]
    if gs is None:  # the kernel of this tree (in-process)
        k = kernel_ns_per_uav_tick()
        rows.append(
            dict(
                goal=f"stabilizer kernel at {N_UAVS} UAVs (ns per UAV-tick, serial / parallel)",
                value=f"{k['serial']:.0f} / {k['parallel']:.0f} ns",
                verdict=None,
                raw=k,
            )
        )
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--gs", help="the gs executable (default: this venv's)")
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    for row in sim_fleet_rows(args.quick, args.gs, args.repeats):
        print(json.dumps(row))


if __name__ == "__main__":
    main()
