"""Where a campaign run's time goes (issue 14): runs of `gs sim --monte-carlo` flown one by one in this
process, each part's CPU time summed per run.

    python tools/profile_campaign_run.py [--runs 20] [--seed 1] [--skip 1]

Prints the mean per run of: the whole run (`execute_run`), the mission's ticks, the simulated fleet's
steps and within them the stabilizer kernel (numba), the link's read and send, the target, the stacking
of the trace and the summary, and the run's set-up (its Config). The parts nest (the fleet is stepped
from inside the scheduler's wait, the kernel inside the fleet's step), so they do not add up to the
whole. Timers (this process's CPU time, so other work on the machine does not count) wrap the methods,
about a microsecond a call; the first `--skip` runs warm the numba kernels and are not counted. No
cProfile: its per-call overhead would inflate the Python parts about 2x against the compiled kernel.
"""

from __future__ import annotations

import argparse
import collections
import statistics
import sys
import time

PARTS: list[str] = []  # the parts in the order they print


def _wrap(obj, name: str, key: str, acc: collections.Counter) -> None:
    f = getattr(obj, name)

    def timed(*a, **k):
        t0 = time.process_time()
        try:
            return f(*a, **k)
        finally:
            acc[key] += time.process_time() - t0

    setattr(obj, name, timed)


def profile(runs: int = 20, seed: int = 1, skip: int = 1) -> dict:
    import groundstation.analysis.metrics as metrics
    import groundstation.apps.runner as runner
    import groundstation.mission.machine as machine
    import groundstation.record.trace as trace
    import gs_drivers.sim.backend as backend
    import gs_drivers.sim.crazyflie.firmware.stabilizer as stabilizer
    import gs_drivers.sim.crazyflie.model as model
    import gs_drivers.sim.turtlebot.model as turtlebot
    from groundstation.apps.campaign import Base, draw_run, execute_run, make_task

    execute = sys.modules["groundstation.apps.campaign.execute"]
    acc: collections.Counter = collections.Counter()
    kernel = stabilizer.run_ticks

    def timed_kernel(*a):
        t0 = time.process_time()
        try:
            return kernel(*a)
        finally:
            acc["  of which the stabilizer kernel (numba)"] += time.process_time() - t0

    b = Base()
    cfg0 = b.config()
    snap = b.snapshot()
    tasks = [make_task(draw_run(seed, i, 60.0, b, _cfg=cfg0), b, quiet=True, snapshot=snap) for i in range(runs + skip)]
    for t in tasks[:skip]:
        execute_run(t)
    stabilizer.select_run_ticks = lambda n: timed_kernel  # campaign fleets take the serial kernel
    for obj, name, key in (
        (execute, "execute_run", "whole run (execute_run)"),
        (runner, "run_sim", "run_sim (set-up, mission, close)"),
        (machine.Mission, "_tick", "mission ticks (_tick)"),
        (machine.Mission, "_track", "  of which the track phase"),
        (machine.Mission, "_supervise", "  of which supervision"),
        (backend.SimSwarmLink, "read", "  of which link.read"),
        (backend.SimSwarmLink, "send", "  of which link.send"),
        (backend.SimTargetSource, "state", "  of which target state (and truth)"),
        (model.CrazyflieFleet, "step_to", "fleet steps (step_to, kernel included)"),
        (stabilizer, None, "  of which the stabilizer kernel (numba)"),
        (turtlebot.Turtlebot3, "step_to", "turtlebot steps"),
        (trace.Trace, "arrays", "trace stacked (Trace.arrays)"),
        (metrics, "summarize", "summary (summarize)"),
        (execute, "config_from_snapshot", "the run's Config"),
    ):
        PARTS.append(key)
        if name is not None:
            _wrap(obj, name, key, acc)
    execute_run_timed = execute.execute_run
    cpu, n_uavs = [], []
    for t in tasks[skip:]:
        row = execute_run_timed(t)
        cpu.append(row["cpu_s"])
        n_uavs.append(row["n_uavs"])
    return {
        "runs": runs,
        "mean_uavs": statistics.fmean(n_uavs),
        "cpu_s_mean": statistics.fmean(cpu),
        "cpu_s_median": statistics.median(cpu),
        "ms_per_run": {k: 1e3 * acc[k] / runs for k in PARTS if k in acc},
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=20)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--skip", type=int, default=1)
    a = ap.parse_args()
    r = profile(a.runs, a.seed, a.skip)
    print(f"{r['runs']} runs, {r['mean_uavs']:.1f} UAVs on average; CPU a run: mean {r['cpu_s_mean']:.3f} s, "
          f"median {r['cpu_s_median']:.3f} s")  # fmt: skip
    for key, ms in r["ms_per_run"].items():
        print(f"  {key:42s} {ms:8.1f} ms a run")


if __name__ == "__main__":
    main()
