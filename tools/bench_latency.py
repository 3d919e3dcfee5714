"""Benchmark: state-to-setpoint latency of `gs fly --uavs 4` over udp on the simulated Crazyflies,
before (main's gs) and after (this tree's gs), whole processes, interleaved A/B.

    .venv/bin/python tools/bench_latency.py [--quick] [--before /work/main/.venv/bin/gs] [--repeats 2]

Per run: summary.json's state_to_setpoint p50/p99 (this tree: per UAV, arrival in the link process
to the setpoint handed to cflib, drivers/cflib/latency.py; main: the freshest UAV's estimate to the
tick's send), and one definition computed the same way for both from the run's log: each UAV's
estimate age at its tick's deadline during tracking (the part the phase lock acts on; the hops come
on top). Late ticks, with an idle 20 Hz sleep loop alongside to tell machine stalls (bench_radio).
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

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tools"))

GOAL_P99_MS = 10.0


def fly_once(gs: str, duration_s: float) -> dict:
    import bench_radio

    from groundstation.record.reader import read_log

    out = Path(tempfile.mkdtemp(prefix="bench_latency_"))
    sleeper = bench_radio.SleepLoopProcess(duration_s + 40.0)
    t0 = time.monotonic()
    with open(out / "stderr.txt", "w") as err:
        rc = subprocess.run(
            [gs, "fly", "--uavs", "4", "--duration", f"{duration_s:g}", "--quiet", "--out", str(out / "run")],
            cwd=ROOT,
            stdout=subprocess.DEVNULL,
            stderr=err,
            timeout=duration_s + 300,
        ).returncode
    wall_s = time.monotonic() - t0
    try:
        s = json.loads((out / "run" / "summary.json").read_text())
        a = read_log(out / "run" / "log.mcap")[0]
        track = np.asarray(a.phase) == "track"
        t, st = np.asarray(a.t_s)[track], np.asarray(a.stamp_s)[track]
        age_ms = ((t[:, None] - st) * 1e3)[np.asarray(a.active)[track]]
        late_s = np.asarray(a.lateness_s)
        shared = bench_radio.machine_stalls(np.asarray(a.t_s), late_s, sleeper, sleeper.result())
        late = int(np.count_nonzero(late_s > 0.5 * bench_radio.DT_S))
        return {
            "rc": rc,
            "wall_s": wall_s,
            "summary_p50_ms": s.get("state_to_setpoint_ms_p50"),
            "summary_p99_ms": s.get("state_to_setpoint_ms_p99"),
            "hops": s.get("state_to_setpoint"),
            "age_p50_ms": float(np.percentile(age_ms, 50)),
            "age_p99_ms": float(np.percentile(age_ms, 99)),
            "late_ticks": late,
            "late_with_machine": shared,
            "phase_lock": (s.get("timing") or {}).get("phase_lock"),
        }
    finally:
        shutil.rmtree(out, ignore_errors=True)


def latency_rows(quick: bool, before: str = "/work/main/.venv/bin/gs", repeats: int = 2) -> list[dict]:
    after = str(ROOT / ".venv" / "bin" / "gs")
    duration = 20.0 if quick else 60.0
    runs: dict[str, list[dict]] = {"before": [], "after": []}
    for _ in range(repeats):
        for who, gs in (("before", before), ("after", after)):
            runs[who].append(fly_once(gs, duration))

    def med(who, key):
        vals = [r[key] for r in runs[who] if r.get(key) is not None]
        return statistics.median(vals) if vals else float("nan")

    p99 = med("after", "summary_p99_ms")
    late = max(r["late_ticks"] - r["late_with_machine"] for r in runs["after"])
    return [
        dict(
            goal=f"gs fly --uavs 4 over udp ({duration:.0f} s): state-to-setpoint p99 <= {GOAL_P99_MS:g} ms, zero late ticks",
            value=(
                f"after p50/p99 {med('after', 'summary_p50_ms'):.1f} / {p99:.1f} ms (per UAV, to cflib); "
                f"estimate age at the tick p50/p99 before {med('before', 'age_p50_ms'):.1f} / "
                f"{med('before', 'age_p99_ms'):.1f} ms, after {med('after', 'age_p50_ms'):.1f} / "
                f"{med('after', 'age_p99_ms'):.1f} ms; late ticks (not machine stalls) {late}"
            ),
            verdict=bool(p99 <= GOAL_P99_MS and late == 0),
            raw=runs,
        )
    ]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--before", default="/work/main/.venv/bin/gs")
    ap.add_argument("--repeats", type=int, default=2)
    args = ap.parse_args(argv)
    for row in latency_rows(args.quick, args.before, args.repeats):
        print(json.dumps(row, indent=1, default=str))
    return 0


if __name__ == "__main__":
    sys.exit(main())
