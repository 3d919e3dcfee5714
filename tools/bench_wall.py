"""The wall clock of whole `gs` commands as a user runs them (issue 14): each a fresh subprocess with
a fresh output folder, its log and figures, timed from spawn to exit; medians.

    python tools/bench_wall.py [--quick] [--compare GS_BIN] [--gs GS_BIN] [--json FILE]

Commands (goal in brackets):
  gs --help                                   import time of the command line [reported]
  gs sim --scenario matlab-s2                 ideal model, 5 UAVs, 65 s [<= 1.0 s]
  gs sim --scenario lab-s2                    Crazyflie model (numba kernels) [<= 1.5 s]
  gs sim --uavs 100 --duration 300            [<= 15 s]
  gs replay LOG                               a one-hour, 10-UAV synthetic log [<= 2 s]
Runs: 5 of each short command, 3 of the long ones (--quick: 3 and 1). The numba cache is warm:
one untimed lab-s2 run comes first (the state is printed: "numba cache warm"). The one-hour log
is built once (groundstation.record.synthetic, as tools/bench_logging.py does) and kept in
$GS_BENCH_CACHE (default ~/.cache/gs-bench/).
--compare GS_BIN: time GS_BIN (before, e.g. OLD/.venv/bin/gs of an earlier checkout) and this checkout's gs
(after) interleaved A/B/A/B, and print before / after / ratio per command. The machine is shared:
the load average before and after each command is in the rows.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
GS = Path(sys.executable).parent / "gs"

GOALS_S = {"help": None, "matlab-s2": 1.0, "lab-s2": 1.5, "uavs100": 15.0, "replay1h": 2.0}
LABELS = {
    "help": "gs --help (import time of the command line)",
    "matlab-s2": "gs sim --scenario matlab-s2, whole process with its log and figures",
    "lab-s2": "gs sim --scenario lab-s2 (Crazyflie model), whole process",
    "uavs100": "gs sim --uavs 100 --duration 300, whole process",
    "replay1h": "gs replay of a one-hour 10-UAV log, whole process",
}


CPU_S: dict[str, list[float]] = {}  # every timed run's CPU (user + sys, with its children), per gs


def _load() -> list[float]:
    return [round(x, 2) for x in os.getloadavg()]


def hour_log(gs: Path | None = None) -> Path:
    """The one-hour, 10-UAV, 20 Hz synthetic log (built once, then reused), written by the tree of
    `gs` (default: this one), so that each version reads a log in its own format (gs-log/1 before
    issue 14, gs-log/2 after) with the same content."""
    cache = Path(os.environ.get("GS_BENCH_CACHE", Path.home() / ".cache" / "gs-bench"))
    tree = Path(gs).resolve().parents[2] if gs is not None else ROOT
    python = Path(gs).parent / "python" if gs is not None else Path(sys.executable)
    tag = "" if tree == ROOT else "_" + hashlib.sha1(str(tree).encode()).hexdigest()[:8]
    path = cache / f"hour_10uav{tag}.mcap"
    if path.is_file():
        return path
    cache.mkdir(parents=True, exist_ok=True)
    code = (
        "import sys\n"
        "from pathlib import Path\n"
        "from groundstation.config import load_config\n"
        "from groundstation.record.synthetic import synthetic_records\n"
        "from groundstation.record.trace import TickRecord\n"
        "from groundstation.record.writer import open_recorder\n"
        "cfg = load_config(overrides=['scheduler.rate_hz=20'], uavs=10)\n"
        "n = 3600 * 20\n"
        "rec = open_recorder(Path(sys.argv[1]), cfg, tuple(cfg.uavs), threaded=False)\n"
        "for item in synthetic_records(10, n, fail_at_tick=n // 2):\n"
        "    (rec.put if isinstance(item, TickRecord) else rec.event)(item)\n"
        "rec.close()\n"
    )
    tmp = path.with_suffix(".partial")
    print(f"[bench_wall] building the one-hour log {path} (minutes, once)", file=sys.stderr, flush=True)
    subprocess.run(
        [str(python), "-c", code, str(tmp)], check=True, cwd=tree, env={**os.environ, "PYTHONPATH": str(tree)}
    )
    tmp.replace(path)
    return path


def commands(log: Path | None) -> dict[str, list[str]]:
    out = {
        "help": ["--help"],
        "matlab-s2": ["sim", "--scenario", "matlab-s2"],
        "lab-s2": ["sim", "--scenario", "lab-s2"],
        "uavs100": ["sim", "--uavs", "100", "--duration", "300"],
    }
    if log is not None:
        out["replay1h"] = ["replay", str(log)]  # "{log}": each gs's own (hour_log(gs))
    return out


def time_once(gs: Path, key: str, argv: list[str], work: Path) -> float:
    """One whole command: spawn to exit, in a fresh output folder; raises if it fails. The CPU time
    of it and its children (user + sys) goes to CPU_S[gs] (on a shared machine the wall follows it)."""
    out = Path(tempfile.mkdtemp(prefix=f"{key}_", dir=work))
    args = [str(gs), *argv]
    if argv[0] == "sim":
        args += ["--out", str(out)]
    elif argv[0] == "replay":
        args += ["--out", str(out)]
    r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    # not from a checkout: a `python -m` child (the figure process before -P) would import that
    # checkout's gs instead of its own
    done = subprocess.run(args, cwd=work, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    wall = time.perf_counter() - t0
    r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    CPU_S.setdefault(str(gs), []).append(r1.ru_utime - r0.ru_utime + r1.ru_stime - r0.ru_stime)
    if done.returncode not in (0, 1):  # 1: the run finished but judged unsafe; still a whole run
        raise RuntimeError(f"{' '.join(args)}: exit {done.returncode}: {done.stderr.decode()[-400:]}")
    shutil.rmtree(out, ignore_errors=True)
    return wall


def runs_for(key: str, quick: bool) -> int:
    long = key in ("uavs100",)
    return (1 if long else 3) if quick else (3 if long else 5)


def measure(bins: dict[str, Path], quick: bool, only=None) -> dict[str, dict]:
    """{key: {bin_name: [walls]}, ...}, the binaries interleaved run by run."""
    want_log = only is None or "replay1h" in only
    logs = {name: str(hour_log(gs)) for name, gs in bins.items()} if want_log else {}
    cmds = {k: v for k, v in commands(Path("{log}") if want_log else None).items() if only is None or k in only}
    work = Path(tempfile.mkdtemp(prefix="bench_wall_"))
    try:
        for gs in bins.values():  # numba cache warm for every binary (and the .pyc files written)
            time_once(gs, "warm", commands(None)["lab-s2"], work)
        res = {}
        for key, argv in cmds.items():
            load0 = _load()
            walls = {name: [] for name in bins}
            cpus = {name: [] for name in bins}
            for _ in range(runs_for(key, quick)):
                for name, gs in bins.items():
                    own = [logs.get(name, a) if a == "{log}" else a for a in argv]
                    walls[name].append(time_once(gs, key, own, work))
                    cpus[name].append(CPU_S[str(gs)][-1])
            res[key] = {"walls_s": walls, "cpu_s": cpus, "load": {"before": load0, "after": _load()}}
            print(f"[bench_wall] {key}: " + ", ".join(f"{n} {statistics.median(w):.2f} s" for n, w in walls.items()),
                  file=sys.stderr, flush=True)  # fmt: skip
    finally:
        shutil.rmtree(work, ignore_errors=True)
    return res


def _verdict(key: str, median_s: float):
    goal = GOALS_S[key]
    return None if goal is None else median_s <= goal


def wall_rows(quick: bool, gs: Path = GS, only=None, before_root: Path | None = None) -> list[dict]:
    """Rows for tools/bench.py: goal, value, verdict, raw (every wall, the load, warm/cold). With
    `before_root` (an earlier checkout with its own .venv) its gs is timed too, interleaved."""
    if before_root is not None:
        return _compare_rows(Path(before_root) / ".venv" / "bin" / "gs", gs, quick, only)
    res = measure({"gs": gs}, quick, only)
    rows = []
    for key, r in res.items():
        walls = r["walls_s"]["gs"]
        med = statistics.median(walls)
        goal = GOALS_S[key]
        rows.append(
            dict(
                goal=LABELS[key] + (f" <= {goal:g} s" if goal else ""),
                value=f"{med:.2f} s (median of {len(walls)}, numba cache warm)",
                verdict=_verdict(key, med),
                raw={
                    "walls_s": walls,
                    "median_s": med,
                    "cpu_s": r["cpu_s"]["gs"],
                    "load": r["load"],
                    "numba_cache": "warm",
                    "gs": str(gs),
                },
            )
        )
    return rows


def _compare_rows(before: Path, after: Path, quick: bool, only=None) -> list[dict]:
    out = []
    for r in compare(before, after, quick, only)[0]:
        key, b, a = r["key"], r["before_s"], r["after_s"]
        goal = GOALS_S[key]
        n = len(r["walls_s"]["after"])
        out.append(
            dict(
                goal=LABELS[key] + (f" <= {goal:g} s" if goal else ""),
                value=f"{a:.2f} s (before {b:.2f} s; {b / a:.2f}x faster; medians of {n}, interleaved)",
                verdict=_verdict(key, a),
                raw={k: v for k, v in r.items() if k != "key"} | {"numba_cache": "warm"},
            )
        )
    return out


def compare(before: Path, after: Path, quick: bool, only=None) -> tuple[list[dict], str]:
    res = measure({"before": before, "after": after}, quick, only)
    head = "| command | before (s) | after (s) | after/before | CPU before/after (s) | goal |"
    rows, lines = [], [head, "|---|---|---|---|---|---|"]
    for key, r in res.items():
        b, a = (statistics.median(r["walls_s"][n]) for n in ("before", "after"))
        cb, ca = (statistics.median(r["cpu_s"][n]) for n in ("before", "after"))
        goal = GOALS_S[key]
        rows.append({"key": key, "before_s": b, "after_s": a, "ratio": a / b, **r})
        verdict = "" if goal is None else (f"<= {goal:g} s: " + ("met" if a <= goal else "NOT met"))
        lines.append(f"| {LABELS[key]} | {b:.2f} | {a:.2f} | {a / b:.2f} | {cb:.2f} / {ca:.2f} | {verdict} |")
    return rows, "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0], epilog=__doc__.split("\n\n", 1)[1],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)  # fmt: skip
    ap.add_argument("--quick", action="store_true", help="3 runs of the short commands, 1 of the long")
    ap.add_argument("--gs", type=Path, default=GS, help="the gs to time (default: this venv's)")
    ap.add_argument("--compare", type=Path, metavar="GS_BIN", help="time GS_BIN as 'before', interleaved")
    ap.add_argument("--only", nargs="+", choices=list(GOALS_S), help="only these commands")
    ap.add_argument("--json", type=Path, help="write the rows here")
    args = ap.parse_args(argv)
    if args.compare:
        rows, table = compare(args.compare, args.gs, args.quick, args.only)
        print(table)
    else:
        rows = wall_rows(args.quick, args.gs, args.only)
        for r in rows:
            v = "reported" if r["verdict"] is None else ("met" if r["verdict"] else "NOT met")
            print(f"| {r['goal']} | {r['value']} | {v} |")
    if args.json:
        args.json.write_text(json.dumps(rows, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
