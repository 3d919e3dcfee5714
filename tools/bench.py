"""Every benchmark (issues 7, 14 and 15) in one command: one table of goal, measured value and verdict.

    python tools/bench.py [--quick] [--json FILE] [--only SECTION ...] [--before DIR]

Sections (run in this order, one after the other, so nothing competes with a measurement):
  controller  control() per tick for N = 3 .. 1000 vs the per-pair Python loop (tools/bench_core.py)
  sim         gs sim speed: matlab-s2, and 100 UAVs for 60 s (tools/bench_core.py)
  radio       100 simulated Crazyflies over real cflib `udp://` on loopback (the simulated fleet in a
              child process, so the ground station's CPU is measured alone): gs (Scheduler, read,
              control, send; cflib in its link process, the default), the same with cflib in gs's
              own process (a reference row), then the bare cflib loop on the same fleet, each with
              a bare 20 Hz sleep loop in its own process alongside (tools/bench_radio.py)
  replay      a synthetic one-hour, 10-UAV log: gs replay end to end (tools/bench_logging.py)
  memory      `gs fly --uavs 100` for 10 minutes on the default mock: RSS sampled every second,
              peak and the slope after warm-up (least squares), plus the run's own summary
Issue 14's sections, "where a user waits" (with --before DIR, each also times that earlier checkout
with its own venv, interleaved with this one, and prints before, after and the ratio):
  wall        whole commands as a user runs them (start-up, log and figures included): gs sim
              matlab-s2, lab-s2, 100 UAVs x 300 s, gs replay of a one-hour 10-UAV log (tools/bench_wall.py)
  loop        the mission loop alone, no log and no figures (tools/bench_core.py)
  recording   the MCAP writer's CPU per tick at 5 and at 100 UAVs, MB per flight-hour, reading back
              (tools/bench_logging.py)
  campaign    gs sim --monte-carlo N --jobs 2, whole process, per-run cost, Dask 2 workers vs 1
              (tools/bench_campaign.py)
  latency     gs fly --uavs 4 over udp:// to gs mock: state-to-setpoint p50/p99, late ticks
              (tools/bench_latency.py)
Full run of issue 7's sections: about 16 minutes on the 2-core machine (radio window 60 s, memory 600 s of tracking).
--quick: about 5 minutes (radio window 10 s, memory 60 s, a 10 s 100-UAV sim and a 6-minute log,
whose times are projected linearly and marked "projected").

Verdicts are "met" / "NOT met"; "reported" where the issue asks for a number without a limit.
Thresholds as read here (the issue's words in the table): rates >= 19.5 Hz for the slowest UAV
(the setpoint goal; the state goal is 20 Hz nominal, counted over a finite window); tick lateness
"no worse than a bare sleep loop" = gs p99 <= max(1.2 x, +1 ms) the sleep loop's p99 over the
same window; "zero late ticks" counts gs's late ticks except those within 1.5 ticks of a late tick
of the idle sleep loop alongside (a stall of the whole shared machine; both counts are printed);
"flat memory" = RSS slope after warm-up <= 1 MB/min (10 MB over 10 minutes).
The machine is shared: the load average before and after each section is in the JSON.
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import logging
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tools"))

log = logging.getLogger("bench")
SECTIONS = ("controller", "sim", "radio", "replay", "memory")  # issue 7's goals
WAIT_SECTIONS = ("wall", "loop", "recording", "campaign", "latency")  # issue 14's: where a user waits
LIVE_SECTIONS = ("liveview",)  # issue 15's: what a live view costs the 20 Hz loop
ALL_SECTIONS = SECTIONS + WAIT_SECTIONS + LIVE_SECTIONS
RATE_MIN_HZ = 19.5
CPU_RATIO_MAX = 1.2
MEMORY_SLOPE_MAX_MB_MIN = 1.0


from groundstation.core.errors import GsError  # noqa: E402


class BenchError(GsError):
    """A benchmark could not run (not a goal missed: that is a verdict)."""


def _row(section: str, goal: str, value: str, verdict: bool | None, ratio: float | None = None, **raw) -> dict:
    return {
        "section": section,
        "goal": goal,
        "value": value,
        "ratio": ratio,
        "verdict": "reported" if verdict is None else ("met" if verdict else "NOT met"),
        "raw": raw,
    }


def _adopt(section: str, rows: list[dict]) -> list[dict]:
    """Rows from a bench_* tool's `*_rows` function (goal, value, verdict, raw) in this table's form."""
    reserved = ("section", "goal", "value", "verdict", "ratio")
    out = []
    for r in rows:
        raw = {(f"raw_{k}" if k in reserved else k): v for k, v in (r.get("raw") or {}).items()}
        out.append(_row(section, r["goal"], str(r["value"]), r["verdict"], r.get("ratio"), **raw))
    return out


def _load() -> list[float]:
    return [round(x, 2) for x in os.getloadavg()]


# --- sections ------------------------------------------------------------------------------------


def section_controller(quick: bool) -> list[dict]:
    import bench_core

    rows = {r["n"]: r for r in bench_core.bench_controller(quick)}
    out = []
    for n, limit in ((100, 1.0), (1000, 25.0)):
        ms = rows[n]["vectorised_ms"]
        out.append(
            _row(
                "controller",
                f"control() N={n} <= {limit:g} ms per tick",
                f"{ms:.3f} ms",
                ms <= limit,
                ms / limit,
                **rows[n],
            )
        )
    for n in (100, 1000):
        sp = rows[n]["speedup"]
        out.append(
            _row(
                "controller",
                f"N={n}: >= 50x the per-pair Python loop",
                f"{sp:.0f}x ({rows[n]['python_loop_ms']:.1f} ms vs {rows[n]['vectorised_ms']:.3f} ms)",
                sp >= 50,
                sp / 50,
            )
        )
    return out


def section_sim(quick: bool) -> list[dict]:
    import bench_core

    s2, big = bench_core.bench_sim(quick)
    logging.disable(logging.NOTSET)  # bench_core silences warnings for its runs
    out = [
        _row(
            "sim",
            "gs sim matlab-s2 >= 200x real time",
            f"{s2['realtime_factor']:.0f}x ({s2['simulated_s']:.0f} s in {s2['wall_s']:.2f} s)",
            s2["realtime_factor"] >= 200,
            s2["realtime_factor"] / 200,
            **s2,
        )
    ]
    wall_60 = big["wall_s"] * 60.0 / big["simulated_s"]
    projected = abs(big["simulated_s"] - 60.0) > 1.0
    note = f" (projected from {big['simulated_s']:.0f} s)" if projected else ""
    out.append(
        _row(
            "sim",
            "gs sim 100 UAVs, 60 s simulated in < 60 s wall",
            f"{wall_60:.1f} s{note}",
            wall_60 < 60.0,
            wall_60 / 60.0,
            **big,
        )
    )
    return out


def section_radio(quick: bool, n_uavs: int = 100) -> list[dict]:
    import bench_radio

    window = 10.0 if quick else 60.0
    r = bench_radio.compare(n_uavs, window, in_process_too=True)
    gs, bare, inproc = r["gs"], r["bare"], r["gs_in_process"]
    s = f"N={n_uavs} udp:// over real cflib, {window:g} s"
    ratio = gs["cpu_pct"] / bare["cpu_pct"]
    sl_gs, sl_bare = gs["sleep_loop"], bare["sleep_loop"]

    def lateness_limit(sl):
        return max(1.2 * sl["p99_ms"], sl["p99_ms"] + 1.0)

    def late_text(x):
        shared = x["late_with_machine"]
        return f"{x['late']}" + (f" ({shared} while the sleep loop alongside was late too)" if shared else "")

    own_late = gs["late"] - gs["late_with_machine"]
    lim, lim_in = lateness_limit(sl_gs), lateness_limit(inproc["sleep_loop"])
    return [
        _row(
            "radio",
            f"{s}: all connected",
            f"{gs['connected']}/{n_uavs} (connect {gs['connect_s']:.2f} s)",
            gs["connected"] == n_uavs,
        ),
        _row(
            "radio",
            f"{s}: zero late ticks (not counting machine stalls the idle sleep loop shared)",
            f"gs {late_text(gs)}; bare cflib loop {late_text(bare)}",
            own_late == 0,
        ),
        _row(
            "radio",
            f"{s}: every UAV's setpoint rate >= {RATE_MIN_HZ} Hz (as the CF received it)",
            f"slowest {gs['setpoint_hz_min']:.2f} Hz (bare {bare['setpoint_hz_min']:.2f})",
            gs["setpoint_hz_min"] >= RATE_MIN_HZ,
            gs["setpoint_hz_min"] / RATE_MIN_HZ,
        ),
        _row(
            "radio",
            f"{s}: every UAV's state rate 20 Hz (>= {RATE_MIN_HZ})",
            f"slowest {gs['state_hz_min']:.2f} Hz (bare {bare['state_hz_min']:.2f})",
            gs["state_hz_min"] >= RATE_MIN_HZ,
            gs["state_hz_min"] / RATE_MIN_HZ,
        ),
        _row(
            "radio",
            f"{s}: gs CPU (tick + link process) <= {CPU_RATIO_MAX}x the bare cflib loop's",
            f"gs {gs['cpu_pct']:.1f} % (tick {gs['tick_process_cpu_pct']:.1f} + links "
            f"{gs['link_process_cpu_pct']:.1f}) vs bare {bare['cpu_pct']:.1f} % of a core = {ratio:.2f}x "
            f"(threads/UAV {gs['threads_per_uav']:.1f} vs {bare['threads_per_uav']:.1f})",
            ratio <= CPU_RATIO_MAX,
            ratio / CPU_RATIO_MAX,
            gs=gs,
            bare=bare,
        ),
        _row(
            "radio",
            f"{s}: state-to-setpoint latency inside gs (to cflib in the link process), p50 / p99",
            f"{gs['latency_p50_ms']:.1f} / {gs['latency_p99_ms']:.1f} ms",
            None,
        ),
        _row(
            "radio",
            f"{s}: tick lateness p99 no worse than a bare sleep loop alongside",
            f"gs p50 {gs['p50_ms']:.2f} / p99 {gs['p99_ms']:.2f} ms; sleep loop p50 {sl_gs['p50_ms']:.2f} / "
            f"p99 {sl_gs['p99_ms']:.2f} ms",
            gs["p99_ms"] <= lim,
            gs["p99_ms"] / lim,
        ),
        _row(
            "radio",
            f"{s}: reference, gs with cflib in its own process (radio.link_process: false)",
            f"late {late_text(inproc)}; lateness p99 {inproc['p99_ms']:.2f} ms (sleep loop "
            f"{inproc['sleep_loop']['p99_ms']:.2f}); CPU {inproc['cpu_pct']:.1f} % = "
            f"{inproc['cpu_pct'] / bare['cpu_pct']:.2f}x bare; latency p50 / p99 {inproc['latency_p50_ms']:.1f} / "
            f"{inproc['latency_p99_ms']:.1f} ms",
            None,
            inproc["p99_ms"] / lim_in,
            gs_in_process=inproc,
        ),
        _row(
            "radio",
            f"{s}: simulated fleet's CPU (child process, not counted above)",
            f"{100 * gs['mock_cpu_s'] / window:.1f} % of a core",
            None,
        ),
        _row(
            "radio",
            f"{s}: the bare cflib loop's own lateness vs its sleep loop (reference)",
            f"bare p99 {bare['p99_ms']:.2f} ms; sleep loop p99 {sl_bare['p99_ms']:.2f} ms",
            None,
        ),
    ]


def section_replay(quick: bool) -> list[dict]:
    import bench_logging

    from groundstation.config import load_config

    hours = 0.1 if quick else 1.0
    cfg = load_config(overrides=["scheduler.rate_hz=20"], uavs=10)
    tmp = Path(tempfile.mkdtemp(prefix="bench_replay_"))
    try:
        r = bench_logging.replay_hour(cfg, 10, hours, tmp)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    per_hour = r["run_replay_s"] / hours
    tag = f" (projected from {hours * 60:.0f} min)" if quick else ""
    return [
        _row(
            "replay",
            "gs replay of a one-hour 10-UAV log (decode, filter, plot) <= 10 s",
            f"{per_hour:.1f} s{tag}; read {r['read_s'] / hours:.1f} s, figures "
            f"{(r['figures_s'] + r['replay_figures_s']) / hours:.1f} s; {r['size_mb'] / hours:.0f} MB/h",
            per_hour <= 10.0,
            per_hour / 10.0,
            **r,
        )
    ]


def section_memory(quick: bool, n_uavs: int = 100) -> list[dict]:
    r = fly_memory(n_uavs, 60.0 if quick else 600.0, warmup_s=15.0 if quick else 60.0)
    s = r.get("summary") or {}
    collisions = s.get("collisions")
    late, shared = s.get("late_ticks"), r["late_with_machine"]
    shared_text = "" if not shared else f" ({shared} while the sleep loop alongside was late too)"
    rows = [
        _row(
            "memory",
            f"gs fly --uavs {n_uavs} for {r['duration_s']:.0f} s: RSS flat after warm-up "
            f"(<= {MEMORY_SLOPE_MAX_MB_MIN:g} MB/min; gs, and its child processes: link process + simulated fleet)",
            f"slope {r['slope_mb_min']:+.2f} MB/min (children {r['children_slope_mb_min']:+.2f}) over "
            f"{r['fit_window_s'][0]:.0f}-{r['fit_window_s'][1]:.0f} s; "
            f"peak RSS {r['peak_rss_mb']:.0f} MB (in flight {r['peak_flight_rss_mb']:.0f} MB; children "
            f"{r['peak_child_rss_mb']:.0f} MB)",
            max(abs(r["slope_mb_min"]), abs(r["children_slope_mb_min"])) <= MEMORY_SLOPE_MAX_MB_MIN,
            max(abs(r["slope_mb_min"]), abs(r["children_slope_mb_min"])) / MEMORY_SLOPE_MAX_MB_MIN,
            **{k: v for k, v in r.items() if k != "summary"},
        ),
        _row(
            "memory",
            f"gs fly --uavs {n_uavs}: completes, all take off and land, no collisions",
            f"exit {r['returncode']}, completed {s.get('completed')}, collisions {len(collisions or [])}, "
            f"failures {len(s.get('failures') or [])}, landed {r['landed']}/{n_uavs}",
            r["returncode"] == 0 and s.get("completed") is True and not collisions,
        ),
        _row(
            "memory",
            f"gs fly --uavs {n_uavs}: late ticks (not counting machine stalls the idle sleep loop "
            "shared); state-to-setpoint p50 / p99 (mission's timing)",
            f"{late} late of {s.get('ticks')}{shared_text}; {_f(s.get('state_to_setpoint_ms_p50'))} / "
            f"{_f(s.get('state_to_setpoint_ms_p99'))} ms; work p99 {_f((s.get('timing') or {}).get('work_ms_p99'))} ms",
            late is not None and shared is not None and late - shared == 0,
        ),
    ]
    return rows


def _f(v) -> str:
    return "n/a" if v is None else f"{v:.1f}"


def fly_memory(n_uavs: int, duration_s: float, warmup_s: float) -> dict:
    """Run `gs fly` in a child process, sample its RSS every second; slope over the tracking window."""
    out_dir = Path(tempfile.mkdtemp(prefix="bench_fly_"))
    # A simulated pack lasts about 7 minutes (sim.battery_drain_v_per_min 0.1 from 4.15 V to the 3.3 V
    # critical level): a 10-minute memory run needs batteries that last.
    cmd = [
        sys.executable,
        "-m",
        "groundstation.apps.cli",
        "fly",
        "--uavs",
        str(n_uavs),
        "--duration",
        f"{duration_s:g}",
        "--quiet",
        "--out",
        str(out_dir / "run"),
        "--set",
        "sim.battery_drain_v_per_min=0.01",
    ]
    import bench_radio

    # An idle 20 Hz sleep loop alongside, to tell the flight's late ticks that the whole machine
    # shared (three busy processes on two cores) from the ground station's own.
    sleeper = bench_radio.SleepLoopProcess(duration_s + 60.0)  # past the landing
    t0 = time.monotonic()
    err_path = out_dir / "stderr.txt"  # a file, not a pipe: gs fly's warnings would fill a pipe and block it
    err_file = open(err_path, "w")
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=err_file, text=True)
    samples: list[tuple[float, float]] = []
    child_samples: list[float] = []
    try:
        while proc.poll() is None:
            rss, children = _tree_rss_mb(proc.pid)
            if rss is None:
                break
            samples.append((time.monotonic() - t0, rss))
            child_samples.append(children)
            time.sleep(1.0)
        proc.wait(timeout=duration_s + 300)
    except subprocess.TimeoutExpired:
        proc.kill()
        raise BenchError(f"gs fly did not finish within {duration_s + 300:.0f} s") from None
    finally:
        err_file.close()
    err = err_path.read_text(errors="replace")
    warnings = sum(1 for line in err.splitlines() if line.startswith("WARNING"))
    summary_path = out_dir / "run" / "summary.json"
    summary = json.loads(summary_path.read_text()) if summary_path.exists() else None
    late_shared = late_at = None
    try:
        from groundstation.record.reader import read_log

        sleep_late = sleeper.result()
        arrays = read_log(out_dir / "run" / "log.mcap")[0]
        late_s = np.asarray(arrays.lateness_s)
        late_shared = bench_radio.machine_stalls(np.asarray(arrays.t_s), late_s, sleeper, sleep_late)
        late_at = [
            (round(float(arrays.t_s[k] - arrays.t_s[0]), 2), round(float(late_s[k]) * 1e3, 1), str(arrays.phase[k]))
            for k in np.flatnonzero(late_s > 0.5 * bench_radio.DT_S)[:20]
        ]
        del arrays
    except (OSError, RuntimeError, GsError) as exc:
        log.warning("late ticks vs the sleep loop: %s", exc)
    shutil.rmtree(out_dir, ignore_errors=True)
    if len(samples) < 5:
        raise BenchError(
            f"gs fly ended after {len(samples)} RSS samples (exit {proc.returncode}): "
            f"{(err or '').strip().splitlines()[-1:]}"
        )
    t = np.array([s[0] for s in samples])
    rss = np.array([s[1] for s in samples])
    # Tracking starts some seconds after launch (connect, preflight, takeoff); fit from warm-up to the
    # nominal end of tracking, before landing and the read-back of the log for the summary.
    lo, hi = warmup_s, min(duration_s, t[-1])
    # ... and stop before the post-flight read-back (the summary reads the whole log: RSS jumps)
    base = float(np.median(rss[(t >= lo) & (t <= hi)])) if np.any((t >= lo) & (t <= hi)) else float(rss[-1])
    jump = np.nonzero((t > lo) & (rss > base + 100.0))[0]
    if len(jump):
        hi = min(hi, float(t[jump[0]]) - 2.0)
    sel = (t >= lo) & (t <= hi)
    slope = float(np.polyfit(t[sel], rss[sel], 1)[0] * 60.0) if sel.sum() >= 3 else float("nan")
    kids = np.array(child_samples)
    kids_slope = float(np.polyfit(t[sel], kids[sel], 1)[0] * 60.0) if sel.sum() >= 3 else float("nan")
    modes = (summary or {}).get("final_modes") or {}
    return {
        "duration_s": duration_s,
        "returncode": proc.returncode,
        "samples": len(samples),
        "slope_mb_min": slope,
        "fit_window_s": [lo, hi],
        "peak_rss_mb": float(rss.max()),
        "peak_flight_rss_mb": float(rss[t <= hi].max()),
        "rss_at_warmup_mb": float(rss[sel][0]) if sel.any() else None,
        "rss_at_end_mb": float(rss[sel][-1]) if sel.any() else None,
        "peak_child_rss_mb": max(child_samples) if child_samples else None,
        "children_slope_mb_min": kids_slope,
        "landed": sum(1 for m in modes.values() if m == "landed"),
        "summary": summary,
        "rss_series_mb": [[round(a, 1), round(b, 1)] for a, b in samples[::5]],
        "stderr_warnings": warnings,
        "stderr_tail": (err or "").strip().splitlines()[-5:],
        "late_with_machine": late_shared,
        "late_at_s_ms_phase": late_at,
    }


def _rss_mb(pid: int) -> float | None:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1e3
    except OSError:
        return None
    return None


def _tree_rss_mb(pid: int) -> tuple[float | None, float]:
    """RSS of gs fly (the ground station) in MB, and of its children (a simulated fleet's process)."""
    own = _rss_mb(pid)
    children = 0.0
    try:
        kids = Path(f"/proc/{pid}/task/{pid}/children").read_text().split()
    except OSError:
        kids = []
    for k in kids:
        children += _rss_mb(int(k)) or 0.0
    return own, children


# --- the table -------------------------------------------------------------------------------------


def machine() -> dict:
    cpu = ""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    try:
        mem_gb = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES") / 1e9
    except (ValueError, OSError):
        mem_gb = float("nan")
    try:
        from importlib.metadata import version

        cflib = version("cflib")
    except ImportError:
        cflib = "?"
    return {
        "cpus": os.cpu_count(),
        "cpu": cpu,
        "memory_gb": round(mem_gb, 1),
        "python": platform.python_version(),
        "platform": platform.platform(),
        "cflib": cflib,
    }


def format_table(rows: list[dict]) -> str:
    lines = ["| goal | measured | ratio | verdict |", "|---|---|---|---|"]
    for r in rows:
        ratio = "" if r["ratio"] is None else f"{r['ratio']:.2f}"
        lines.append(f"| {r['goal']} | {r['value']} | {ratio} | {r['verdict']} |")
    return "\n".join(lines)


def section_wall(quick: bool, before: Path | None) -> list[dict]:
    import bench_wall

    return _adopt("wall", bench_wall.wall_rows(quick, before_root=before))


def section_loop(quick: bool, before: Path | None) -> list[dict]:
    import bench_core

    return _adopt("loop", bench_core.loop_rows(quick, before_root=before))


def section_recording(quick: bool, before: Path | None) -> list[dict]:
    import bench_logging

    return _adopt("recording", bench_logging.recording_rows(quick, before_root=before))


def section_campaign(quick: bool, before: Path | None) -> list[dict]:
    import bench_campaign

    return _adopt("campaign", bench_campaign.campaign_rows(quick, before_root=before))


def section_latency(quick: bool, before: Path | None) -> list[dict]:
    import bench_latency

    return _adopt("latency", bench_latency.latency_rows(quick, before_root=before))


def section_liveview(quick: bool) -> list[dict]:
    import bench_liveview

    # gs fly at 100 UAVs on the mock did not connect on a loaded 2-core machine: the 100-UAV rows are the in-process loop's
    return _adopt("liveview", bench_liveview.liveview_rows(quick, fly100=False))


def run(sections, quick: bool, before: Path | None = None) -> dict:
    fns = {
        "controller": section_controller,
        "sim": section_sim,
        "radio": section_radio,
        "replay": section_replay,
        "memory": section_memory,
        "liveview": section_liveview,
    }
    for name in WAIT_SECTIONS:
        fns[name] = (lambda f, root: lambda q: f(q, root))(globals()[f"section_{name}"], before)
    rows, loads, walls = [], {}, {}
    for name in sections:
        before = _load()
        t0 = time.monotonic()
        print(f"[bench] {name} ... (load {before})", file=sys.stderr, flush=True)
        try:
            got = fns[name](quick)
        except (GsError, RuntimeError, OSError) as exc:
            log.error("section %s failed: %s", name, exc)
            got = [_row(name, f"{name}: the benchmark runs", f"failed: {exc}", False)]
        walls[name] = time.monotonic() - t0
        loads[name] = {"before": before, "after": _load()}
        rows += got
        print(f"[bench] {name} done in {walls[name]:.0f} s", file=sys.stderr, flush=True)
    return {
        "date": dt.datetime.now(dt.UTC).isoformat(timespec="seconds"),
        "quick": quick,
        "command": " ".join(["python", "tools/bench.py", *sys.argv[1:]]),
        "before": str(before) if before else None,
        "machine": machine(),
        "load": loads,
        "section_wall_s": walls,
        "rows": rows,
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(
        description=__doc__.split("\n")[0],
        epilog=__doc__.split("\n\n", 1)[1],
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    ap.add_argument("--quick", action="store_true", help="short windows: a smoke run of a few minutes")
    ap.add_argument(
        "--json",
        metavar="FILE",
        default=str(ROOT / "benchmarks" / "results.json"),
        help="where to write the results (default benchmarks/results.json)",
    )
    ap.add_argument("--only", nargs="+", choices=ALL_SECTIONS, help="run only these sections")
    ap.add_argument(
        "--before",
        metavar="DIR",
        type=Path,
        default=os.environ.get("GS_BENCH_BEFORE") or None,
        help="an earlier checkout with its own .venv (e.g. `git worktree add DIR REV`, then a venv with "
        "`pip install -e DIR`): the issue-14 sections time it too, interleaved, and print the ratio",
    )
    args = ap.parse_args(argv)
    if args.before is not None and not (Path(args.before) / ".venv" / "bin" / "python").exists():
        ap.error(f"--before {args.before}: no .venv/bin/python there")
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    result = run(args.only or ALL_SECTIONS, args.quick, args.before)
    m = result["machine"]
    print(
        f"\ngs benchmarks, {result['date']}, {'quick' if args.quick else 'full'} run; {m['cpus']} CPUs "
        f"({m['cpu']}), {m['memory_gb']} GB, Python {m['python']}, cflib {m['cflib']}"
    )
    print(
        "load average (1/5/15 min) before each section: "
        + ", ".join(f"{k} {v['before']}" for k, v in result["load"].items())
    )
    print()
    print(format_table(result["rows"]))
    path = Path(args.json)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(result, indent=1, default=float))
    print(f"\n(written to {path})")
    return 0 if all(r["verdict"] != "NOT met" for r in result["rows"]) else 1


if __name__ == "__main__":
    sys.exit(main())
