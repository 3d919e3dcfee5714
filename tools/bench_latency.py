"""Benchmark: state-to-setpoint latency of `gs fly --uavs 4` over udp on the simulated Crazyflies,
before (an earlier checkout's gs, --before) and after (this tree's gs), whole processes, interleaved A/B.

    .venv/bin/python tools/bench_latency.py [--quick] [--before OLD/.venv/bin/gs] [--repeats 2]
        [--variant NAME=KEY=VALUE[,KEY=VALUE]]   # more after runs with --set overrides, raw only

Per run: summary.json's state_to_setpoint p50/p99 (this tree: per UAV, arrival in the link process
to the setpoint handed to cflib, drivers/cflib/latency.py; main: the freshest UAV's estimate to the
tick's send), and one definition computed the same way for both from the run's log: each UAV's
estimate age at its tick's deadline during tracking (the part the phase lock acts on; the hops come
on top; each tree's log read by its own reader). Late ticks (lateness counted from the deadline: a
tick woken early on the estimates' arrival is not late), with an idle 20 Hz sleep loop alongside to
tell machine stalls (bench_radio).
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


READ_LOG = """
import json, sys
import numpy as np
from groundstation.record.reader import read_log
a = read_log(sys.argv[1])[0]
print(json.dumps({k: np.asarray(getattr(a, k)).tolist() for k in ("t_s", "stamp_s", "active", "lateness_s", "phase")}))
"""


def _log_arrays(gs: str, log_path: Path) -> dict:
    """The log's arrays, read by the reader of the tree whose gs wrote it (formats may differ)."""
    py = Path(gs).parent / "python"
    tree = Path(gs).parents[2]  # <tree>/.venv/bin/gs
    out = subprocess.run(
        [str(py), "-c", READ_LOG, str(log_path)], cwd=tree, capture_output=True, text=True, check=True, timeout=300
    ).stdout
    return json.loads(out)  # NaN and -Infinity as Python's json writes them


def fly_once(gs: str, duration_s: float, extra: tuple[str, ...] = ()) -> dict:
    import bench_radio

    out = Path(tempfile.mkdtemp(prefix="bench_latency_"))
    sleeper = bench_radio.SleepLoopProcess(duration_s + 40.0)
    t0 = time.monotonic()
    with open(out / "stderr.txt", "w") as err:
        rc = subprocess.run(
            [gs, "fly", "--uavs", "4", "--duration", f"{duration_s:g}", "--quiet", "--out", str(out / "run"), *extra],
            cwd=ROOT,
            stdout=subprocess.DEVNULL,
            stderr=err,
            timeout=duration_s + 300,
        ).returncode
    wall_s = time.monotonic() - t0
    try:
        s = json.loads((out / "run" / "summary.json").read_text())
        a = _log_arrays(gs, out / "run" / "log.mcap")
        t_s, st, active, late_s = (np.asarray(a[k], float) for k in ("t_s", "stamp_s", "active", "lateness_s"))
        track = np.asarray(a["phase"]) == "track"
        t, st = t_s[track], st[track]
        age_ms = ((t[:, None] - st) * 1e3)[active[track] > 0]
        shared = bench_radio.machine_stalls(t_s, late_s, sleeper, sleeper.result())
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
            "wake_on_state": (s.get("timing") or {}).get("wake_on_state"),
        }
    finally:
        shutil.rmtree(out, ignore_errors=True)


def latency_rows(
    quick: bool,
    before_root: Path | None = None,
    repeats: int = 2,
    variants: dict | None = None,
    before: str | None = None,
) -> list[dict]:
    """`before_root`: an earlier checkout with its own .venv, flown interleaved (or `before`: its gs);
    `variants`: more "after" runs, name -> extra gs fly arguments (e.g. ("--set", "k=v")),
    interleaved with the others and reported in `raw` only."""
    after = str(Path(sys.executable).parent / "gs")
    if before is None and before_root is not None:
        before = str(Path(before_root) / ".venv" / "bin" / "gs")
    duration = 20.0 if quick else 60.0
    plan = [("before", before, ())] if before else []
    plan += [("after", after, ())] + [(k, after, tuple(v)) for k, v in (variants or {}).items()]
    runs: dict[str, list[dict]] = {who: [] for who, _, _ in plan} | {"before": []}
    for _ in range(repeats):
        for who, gs, extra in plan:
            runs[who].append(fly_once(gs, duration, extra))
            r = runs[who][-1]
            print(
                f"{who}: p50/p99 {r['summary_p50_ms']:.1f} / {r['summary_p99_ms']:.1f} ms, age p99 "
                f"{r['age_p99_ms']:.1f}, late {r['late_ticks']}",
                file=sys.stderr,
                flush=True,
            )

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
    ap.add_argument("--before", help="an earlier gs executable to fly interleaved (e.g. OLD/.venv/bin/gs)")
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument(
        "--variant",
        action="append",
        default=[],
        metavar="NAME=KEY=VALUE[,KEY=VALUE]",
        help="another after run with these --set overrides (raw only)",
    )
    args = ap.parse_args(argv)
    variants = {}
    for v in args.variant:
        name, sets = v.split("=", 1)
        variants[name] = [a for kv in sets.split(",") for a in ("--set", kv)]
    for row in latency_rows(args.quick, None, args.repeats, variants, before=args.before):
        print(json.dumps(row, indent=1, default=str))
    return 0


if __name__ == "__main__":
    sys.exit(main())
