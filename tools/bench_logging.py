"""Benchmark the flight log: write cost per tick, replay time of a one-hour log, file size.

    python tools/bench_logging.py [--uavs 10] [--hours 1.0] [--paced-ticks 600] [--rate-hz 100]

Prints one table; asserts nothing. Measures:
* `put()` on the tick thread (what the 20 Hz loop pays), median and p99;
* the tick thread's work per tick (controller + setpoint-like work + recorder calls) in a loop paced
  at --rate-hz, with only the in-memory Trace vs with Trace + MCAP recorder (its writer thread
  competes for the GIL), median and p99;
* the writer thread's encode + write CPU per tick (single-threaded, measured directly);
* a synthetic --hours log of --uavs UAVs at 20 Hz: write time, file size (MB per hour), and
  `gs replay` time split into read, summary, post-filter and figures (goal: <= 10 s per hour).
"""

from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

_ROOT = Path(__file__).resolve().parents[1]
if len(sys.argv) > 2 and sys.argv[1] == "--child-root":  # a benchmark child importing another tree (main = before)
    _ROOT = Path(sys.argv[2])
sys.path.insert(0, str(_ROOT))

from groundstation.config import load_config  # noqa: E402
from groundstation.core.controller import ControlParams, control  # noqa: E402
from groundstation.record.reader import read_log  # noqa: E402
from groundstation.record.synthetic import names_for, synthetic_records  # noqa: E402
from groundstation.record.trace import TickRecord, Trace  # noqa: E402
from groundstation.record.writer import open_recorder  # noqa: E402


def pct(x, q):
    return float(np.percentile(np.asarray(x) * 1e3, q))


def records(n_uav, n_ticks):
    return [r for r in synthetic_records(n_uav, n_ticks, fail_at_tick=10**9) if isinstance(r, TickRecord)]


def paced_loop(cfg, recs, rate_hz, with_recorder, tmp):
    names = recs[0].snapshot.names
    params = ControlParams.from_config(cfg.controller, len(names))
    trace = Trace(names, cfg.controller.k1, cfg.controller.k2)
    rec = open_recorder(tmp / f"paced_{with_recorder}.mcap", cfg, names) if with_recorder else None
    work, puts = [], []
    dt = 1.0 / rate_hz
    t0 = time.monotonic()
    for k, r in enumerate(recs):
        deadline = t0 + k * dt
        while time.monotonic() < deadline:
            time.sleep(max(0.0, deadline - time.monotonic() - 0.0003))
        a = time.perf_counter()
        control(r.ctrl_pos_m, r.ctrl_vel_m_s, r.active, r.target.pos_m, r.target.vel_m_s, r.target.acc_m_s2, params)
        trace.put(r)
        if rec is not None:
            b = time.perf_counter()
            rec.put(r)
            puts.append(time.perf_counter() - b)
        work.append(time.perf_counter() - a)
    if rec is not None:
        rec.close()
    return work, puts


def replay_hour(cfg, uavs: int, hours: float, tmp: Path) -> dict:
    """Write a synthetic `hours` x `uavs` log (20 Hz), then time `gs replay`'s steps and run_replay end to end."""
    from groundstation.analysis.figures import write_figures
    from groundstation.analysis.metrics import summarize
    from groundstation.analysis.replay import filtered_arrays, run_replay
    from groundstation.analysis.replay_figures import write_replay_figures

    n_ticks = int(hours * 3600 * 20)
    path = tmp / "hour.mcap"
    rec = open_recorder(path, cfg, tuple(cfg.uavs), threaded=False)
    t0 = time.perf_counter()
    for item in synthetic_records(uavs, n_ticks, fail_at_tick=n_ticks // 2):
        (rec.put if isinstance(item, TickRecord) else rec.event)(item)
    rec.close()
    out = {"write_s": time.perf_counter() - t0, "size_mb": path.stat().st_size / 1e6}
    t0 = time.perf_counter()
    arrays, _, _ = read_log(path)
    t1 = time.perf_counter()
    summarize(arrays, cfg)
    t2 = time.perf_counter()
    filt = filtered_arrays(arrays, 20.0, cfg.replay.cutoff_hz, cfg.replay.filter_order)
    t3 = time.perf_counter()
    fig_dir = tmp / "replay"
    write_figures(filt, fig_dir, cfg)
    t4 = time.perf_counter()
    write_replay_figures(filt, fig_dir, cfg, raw=arrays)
    t5 = time.perf_counter()
    out.update(
        ticks=len(arrays.t_s),
        read_s=t1 - t0,
        summarize_s=t2 - t1,
        filter_s=t3 - t2,
        figures_s=t4 - t3,
        replay_figures_s=t5 - t4,
    )
    t0 = time.perf_counter()
    run_replay(path, fig_dir)
    out["run_replay_s"] = time.perf_counter() - t0
    return out


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--uavs", type=int, default=10)
    ap.add_argument("--hours", type=float, default=1.0)
    ap.add_argument("--paced-ticks", type=int, default=600)
    ap.add_argument("--rate-hz", type=float, default=100.0, help="pace of the with/without loop")
    ap.add_argument("--keep", action="store_true", help="keep the generated logs and figures")
    args = ap.parse_args(argv)
    cfg = load_config(overrides=["scheduler.rate_hz=20"], uavs=args.uavs)
    names = names_for(args.uavs)
    cfg_names = tuple(cfg.uavs)
    rows = []
    tmp = Path(tempfile.mkdtemp(prefix="bench_logging_"))

    if cfg_names != names:
        raise SystemExit(f"config UAV names {cfg_names} differ from the synthetic ones {names}")
    recs = records(args.uavs, args.paced_ticks)
    w0, _ = paced_loop(cfg, recs, args.rate_hz, False, tmp)
    w1, puts = paced_loop(cfg, recs, args.rate_hz, True, tmp)
    rows += [
        ("put() on the tick thread", f"median {pct(puts, 50):.3f} ms, p99 {pct(puts, 99):.3f} ms"),
        (
            f"tick work without recording ({args.rate_hz:g} Hz loop)",
            f"median {pct(w0, 50):.3f} ms, p99 {pct(w0, 99):.3f} ms",
        ),
        (
            f"tick work with recording ({args.rate_hz:g} Hz loop)",
            f"median {pct(w1, 50):.3f} ms, p99 {pct(w1, 99):.3f} ms",
        ),
    ]

    # writer-thread cost, measured single-threaded: encode + write of one tick (all topics)
    rec = open_recorder(tmp / "direct.mcap", cfg, cfg_names, threaded=False)
    c0 = time.thread_time()
    for r in recs:
        rec.put(r)
    c1 = time.thread_time()
    rec.close()
    rows.append(
        (
            "writer encode+write CPU per tick",
            f"{(c1 - c0) / len(recs) * 1e3:.3f} ms ({(c1 - c0) / len(recs) * 20 * 100:.1f} % of a core at 20 Hz)",
        )
    )

    r = replay_hour(cfg, args.uavs, args.hours, tmp)
    rows += [
        (f"write {args.hours:g} h x {args.uavs} UAVs (synthetic, incl. generation)", f"{r['write_s']:.1f} s"),
        ("file size", f"{r['size_mb']:.0f} MB ({r['size_mb'] / args.hours:.0f} MB per hour)"),
        (f"replay: read_log ({r['ticks']} ticks)", f"{r['read_s']:.2f} s"),
        ("replay: metrics.summarize", f"{r['summarize_s']:.2f} s"),
        ("replay: Butterworth post-filter", f"{r['filter_s']:.2f} s"),
        ("replay: paper figures (figures.write_figures)", f"{r['figures_s']:.2f} s"),
        ("replay: replay figures", f"{r['replay_figures_s']:.2f} s"),
        (f"gs replay end to end (run_replay, {args.hours:g} h)", f"{r['run_replay_s']:.2f} s"),
    ]

    w = max(len(a) for a, _ in rows)
    print(f"{'measure':<{w}}  value")
    print(f"{'-' * w}  {'-' * 40}")
    for a, b in rows:
        print(f"{a:<{w}}  {b}")
    if args.keep:
        print(f"(files in {tmp})")
    else:
        shutil.rmtree(tmp, ignore_errors=True)


# -- issue 14: recording cost per tick, MB per flight-hour, read time; before (main) and after in one run


def _child_sim5(tmp: Path) -> dict:
    """gs sim --scenario matlab-s2's records, then the recorder fed them inline (as gs sim runs it)."""
    from groundstation.apps.runner import run_sim

    cfg = load_config("matlab-s2")
    items = []

    class Capture:
        def put(self, r):
            items.append(r)

        def event(self, e):
            items.append(e)

        def close(self):
            pass

    run_sim(cfg, recorders=[Capture()])
    return _time_recorder(cfg, tuple(cfg.uavs), items, tmp / "sim5.mcap")


def _child_fly100(tmp: Path, n_ticks: int, block_ticks: int = 0) -> dict:
    """gs fly's recorder at 100 UAVs with viewer topics, fed synthetic TickRecords (inline).
    Inline and faster than real time, its blocks close at `chunk_size_bytes` (28 ticks at 100
    UAVs); `block_ticks` > 0 sizes them to that many ticks instead, e.g. 20: `gs fly`'s blocks,
    closed by `flush_interval_s` (1 s of wall time) at 20 Hz."""
    overrides = ["scheduler.rate_hz=20"]
    if block_ticks:
        from groundstation.record.writer import _tick_bytes

        overrides.append(f"recording.chunk_size_bytes={_tick_bytes(100) * block_ticks}")
    cfg = load_config(overrides=overrides, uavs=100)
    items = list(synthetic_records(100, n_ticks))
    return _time_recorder(cfg, tuple(cfg.uavs), items, tmp / "fly100.mcap")


def _time_recorder(cfg, names, items, path: Path) -> dict:
    """CPU (time.process_time) of every put/event and close, inline (threaded=False: the writer
    thread's work, on this thread), per tick (the file's opening, once before the run, apart);
    and the file's size per flight-hour."""
    n_ticks = sum(isinstance(x, TickRecord) for x in items)
    c0 = time.process_time()
    rec = open_recorder(path, cfg, names, threaded=False)
    c1 = time.process_time()
    for x in items:
        (rec.put if isinstance(x, TickRecord) else rec.event)(x)
    rec.close()
    c2 = time.process_time()
    hours = n_ticks / cfg.scheduler.rate_hz / 3600
    return {
        "ticks": n_ticks,
        "cpu_ms_per_tick": (c2 - c1) / n_ticks * 1e3,
        "cpu_ms_per_tick_with_open": (c2 - c0) / n_ticks * 1e3,
        "open_ms": (c1 - c0) * 1e3,
        "mb_per_hour": path.stat().st_size / 1e6 / hours,
    }


def _child_read(tmp: Path, hours: float, repeats: int) -> dict:
    """A synthetic `hours` x 10-UAV log written by this tree's writer, then read_log timed."""
    cfg = load_config(overrides=["scheduler.rate_hz=20"], uavs=10)
    n_ticks = int(hours * 3600 * 20)
    path = tmp / "hour.mcap"
    rec = open_recorder(path, cfg, tuple(cfg.uavs), threaded=False)
    for item in synthetic_records(10, n_ticks, fail_at_tick=n_ticks // 2):
        (rec.put if isinstance(item, TickRecord) else rec.event)(item)
    rec.close()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        arrays, _, _ = read_log(path)
        times.append(time.perf_counter() - t0)
        del arrays
    return {
        "read_s": float(np.median(times)),
        "read_all_s": times,
        "hours": hours,
        "size_mb": path.stat().st_size / 1e6,
    }


def _child_main(argv) -> None:
    import json

    what, tmp = argv[0], Path(tempfile.mkdtemp(prefix="bench_rec_"))
    # One wall clock for every run: the writer stamps each message with epoch nanoseconds from
    # time.time_ns(), whose varints differ in length from run to run (+-0.05 % of a file), so the
    # size rows compare the code, not the clock. The CPU rows are time.process_time, not affected.
    time.time_ns = lambda: 1_766_534_400_000_000_000  # 2025-12-24T00:00:00Z
    try:
        if what == "sim5":
            out = _child_sim5(tmp)
        elif what == "fly100":
            out = _child_fly100(tmp, int(argv[1]), int(argv[2]) if len(argv) > 2 else 0)
        else:
            out = _child_read(tmp, float(argv[1]), int(argv[2]))
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    print("RESULT " + json.dumps(out))


def _run_child(root: Path, python: Path, args: list[str]) -> dict:
    import json
    import subprocess

    env = {"PATH": "/usr/bin:/bin", "PYTHONPATH": str(root), "HOME": str(Path.home())}
    cmd = [str(python), str(Path(__file__).resolve()), "--child-root", str(root), *args]
    done = subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=root, timeout=3600, check=False)
    for line in done.stdout.splitlines():
        if line.startswith("RESULT "):
            return json.loads(line[7:])
    raise RuntimeError(f"{' '.join(cmd)} failed: {done.stderr[-2000:]}")


def recording_rows(quick: bool = False, before_root: Path | None = None) -> list[dict]:
    """Issue 14's recording goals, before (an earlier checkout with its own .venv at `before_root`,
    optional) and after (this tree), alternated A/B in child processes, medians. Recording CPU is measured inline
    (`threaded=False`, time.process_time around open + put/event + close: all the writer thread's
    work, on one thread). Rows: CPU per tick at 5 UAVs (gs sim matlab-s2's own records) and 100
    UAVs with viewer topics (synthetic records, as gs fly's recorder gets them), MB per
    flight-hour at 5 and 100 UAVs, read_log of a 1-h (--quick: 0.1 h) 10-UAV log."""
    after_root = Path(__file__).resolve().parents[1]
    roots = {"after": (after_root, Path(sys.executable))}
    if before_root is not None:
        roots = {"before": (Path(before_root), Path(before_root) / ".venv/bin/python"), **roots}
    reps = 2 if quick else 3
    n100 = 200 if quick else 600
    hours = 0.1 if quick else 1.0
    res: dict = {k: {"sim5": [], "fly100": [], "fly100_20": [], "read": []} for k in roots}
    for _ in range(reps):
        for k, (root, py) in roots.items():
            res[k]["sim5"].append(_run_child(root, py, ["sim5"]))
            res[k]["fly100"].append(_run_child(root, py, ["fly100", str(n100)]))
            res[k]["fly100_20"].append(_run_child(root, py, ["fly100", str(n100), "20"]))
    for k, (root, py) in roots.items():
        res[k]["read"].append(_run_child(root, py, ["read", str(hours), "3"]))

    def med(k, what, key):
        return float(np.median([r[key] for r in res[k][what]]))

    rows = []
    specs = [
        ("recording CPU per tick, 5 UAVs (gs sim matlab-s2, inline)", "sim5", "cpu_ms_per_tick", "ms", 0.1),
        (
            "... the same with the file's opening (config attachment) spread over the run",
            "sim5",
            "cpu_ms_per_tick_with_open",
            "ms",
            0.1,
        ),
        (
            "recording CPU per tick, 100 UAVs with viewer topics (gs fly's recorder)",
            "fly100",
            "cpu_ms_per_tick",
            "ms",
            0.5,
        ),
        (
            "... the same in 20-tick blocks (gs fly closes one a second)",
            "fly100_20",
            "cpu_ms_per_tick",
            "ms",
            0.5,
        ),
        ("log size per flight-hour, 5 UAVs (matlab-s2)", "sim5", "mb_per_hour", "MB/h", None),
        ("log size per flight-hour, 100 UAVs", "fly100", "mb_per_hour", "MB/h", None),
        (f"read_log of a {hours:g} h 10-UAV log", "read", "read_s", "s", None),
    ]
    for goal, what, key, unit, limit in specs:
        a = med("after", what, key)
        b = med("before", what, key) if "before" in res else None
        verdict = (a <= limit) if limit is not None else (a <= b if unit == "MB/h" and b is not None else None)
        rows.append(
            dict(
                goal=goal + (" <= before" if unit == "MB/h" and b is not None else ""),
                value=f"{a:.3g} {unit}" + (f" (before {b:.3g} {unit}, ratio {a / b:.2f})" if b is not None else ""),
                verdict=verdict,
                raw={"before": res.get("before", {}).get(what), "after": res["after"][what], "key": key},
            )
        )
    return rows


if __name__ == "__main__":
    if len(sys.argv) > 2 and sys.argv[1] == "--child-root":
        _child_main(sys.argv[3:])
    elif len(sys.argv) > 1 and sys.argv[1] == "--recording":
        # --before DIR: an earlier checkout with its own .venv (optional)
        before = Path(sys.argv[sys.argv.index("--before") + 1]) if "--before" in sys.argv else None
        for row in recording_rows(quick="--quick" in sys.argv, before_root=before):
            print(row["goal"], "|", row["value"], "|", row["verdict"])
    else:
        main()
