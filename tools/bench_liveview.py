"""Benchmark the Foxglove live view (`--viz foxglove`): its cost per tick, with and without a client.

    python tools/bench_liveview.py [--quick] [--no-fly100]

Prints one table; asserts nothing. Measures:
* in-process, at 4 and 100 UAVs (synthetic records): `put()` on the tick thread (what the 20 Hz
  loop pays) and the CPU per tick of the view's worker and the SDK's server threads (encode and
  publish, `time.process_time` of the whole process around publishing N ticks), with no client
  and with one client subscribed to every topic and reading (in a child process);
* what the user sees: `gs fly` on the mock (4 UAVs; 100 UAVs unless --no-fly100), tick work and
  lateness (the run's summary) without a viewer, with `--viz foxglove` and no client, and with a
  client reading every topic, interleaved A/B/C, medians.
`liveview_rows()` returns the rows for tools/bench.py (goal, value, verdict, raw).
"""

from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

_ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(_ROOT))

from groundstation.record.synthetic import names_for, synthetic_records  # noqa: E402

_CLIENT = """
import sys, time
sys.path.insert(0, {root!r})
from tests.integration._foxglove_client import FoxgloveClient
c = FoxgloveClient({url!r}, timeout_s=60)
c.subscribe(list(c.wait_advertised()))
print("subscribed", flush=True)
n = 0
while not c.closed:
    n += c.recv(1.0) is not None
print("received", n, flush=True)
"""


def _client(url: str) -> subprocess.Popen:
    """A child process subscribing to every topic at `url` and reading everything."""
    p = subprocess.Popen(
        [sys.executable, "-c", _CLIENT.format(root=str(_ROOT), url=url)], stdout=subprocess.PIPE, text=True
    )
    assert p.stdout.readline().strip() == "subscribed"
    return p


def inprocess(n_uav: int, n_ticks: int, with_client: bool) -> dict:
    """CPU per tick of the view (worker + server threads) and put() time, `n_ticks` at 20 Hz."""
    from groundstation.apps.foxglove_live import FoxgloveLiveView

    names = names_for(n_uav)
    items = list(synthetic_records(n_uav=n_uav, n_ticks=n_ticks + 20))
    view = FoxgloveLiveView(names, host="127.0.0.1", port=0, queue_max=10_000, backlog=100_000)
    client = _client(view.url) if with_client else None
    time.sleep(0.5)
    ticks = [x for x in items if hasattr(x, "snapshot")]
    for r in ticks[:20]:  # warm-up (numpy paths, channel tables)
        view._publish([("tick", r, r.t_s)])
    put_s = []
    c0 = time.process_time()
    for r in ticks[20 : 20 + n_ticks]:
        t0 = time.perf_counter()
        view.put(r)
        put_s.append(time.perf_counter() - t0)
        while view._queue.qsize():  # let the worker publish it (what it costs, not how it keeps up)
            time.sleep(0.0005)
    cpu = time.process_time() - c0
    time.sleep(0.5)
    published, dropped = view.published, view.dropped
    view.close()
    received = None
    if client is not None:
        out = client.communicate(timeout=60)[0]
        m = re.search(r"received (\d+)", out)
        received = int(m.group(1)) if m else None
    return {
        "cpu_ms_per_tick": cpu / n_ticks * 1e3,
        "put_us_p50": float(np.median(put_s) * 1e6),
        "put_us_p99": float(np.percentile(put_s, 99) * 1e6),
        "published": published,
        "received": received,
        "dropped": dropped,
    }


def paced(n_uav: int, n_ticks: int, variant: str) -> dict:
    """A 20 Hz loop on this thread (controller + recorder calls, as the mission's tick) feeding the
    view: its work per tick and lateness (wake-up after the deadline), variant none | view | client."""
    from groundstation.apps.foxglove_live import FoxgloveLiveView
    from groundstation.config import load_config
    from groundstation.core.controller import ControlParams, control

    names = names_for(n_uav)
    cfg = load_config(uavs=n_uav)
    params = ControlParams.from_config(cfg.controller, n_uav)
    recs = [x for x in synthetic_records(n_uav=n_uav, n_ticks=n_ticks) if hasattr(x, "snapshot")]
    view = client = None
    if variant != "none":
        view = FoxgloveLiveView(names, host="127.0.0.1", port=0)
        if variant == "client":
            client = _client(view.url)
    work, late = [], []
    dt = 0.05
    t0 = time.monotonic() + 0.2
    for k, r in enumerate(recs):
        deadline = t0 + k * dt
        while time.monotonic() < deadline:
            time.sleep(max(0.0, deadline - time.monotonic() - 0.0003))
        late.append(time.monotonic() - deadline)
        a = time.perf_counter()
        control(r.ctrl_pos_m, r.ctrl_vel_m_s, r.active, r.target.pos_m, r.target.vel_m_s, r.target.acc_m_s2, params)
        if view is not None:
            view.put(r)
        work.append(time.perf_counter() - a)
    dropped = view.dropped if view else 0
    if view is not None:
        view.close()
    if client is not None:
        client.communicate(timeout=60)
    w, lt = np.array(work) * 1e3, np.array(late) * 1e3
    return {
        "work_ms_p50": float(np.median(w)),
        "work_ms_p99": float(np.percentile(w, 99)),
        "lateness_ms_p99": float(np.percentile(lt, 99)),
        "late_ticks": int((lt > dt * 1e3).sum()),  # woke more than a period late
        "dropped": dropped,
    }


def fly(n_uav: int, duration_s: float, variant: str, tmp: Path) -> dict:
    """`gs fly` on the mock; variant: none | view (no client) | client. The summary's tick timing."""
    out = tmp / f"fly{n_uav}-{variant}-{time.monotonic_ns()}"
    cmd = [str(Path(sys.executable).with_name("gs")), "fly", "--uavs", str(n_uav), "--duration", str(duration_s)]
    cmd += ["--out", str(out), "--set", "mock.base_port=0"]
    if variant != "none":
        cmd += ["--viz", "foxglove:127.0.0.1:0"]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    client = None
    lines: list[str] = []
    for line in proc.stdout:
        lines.append(line)
        m = re.search(r"Foxglove live view on (ws://\S+)", line)
        if m:
            if variant == "client":
                client = _client(m.group(1))
            break
    threading.Thread(target=lambda: [lines.append(x) for x in proc.stdout], daemon=True).start()
    proc.wait(timeout=600)
    received = None
    if client is not None:
        m = re.search(r"received (\d+)", client.communicate(timeout=60)[0])
        received = int(m.group(1)) if m else None
    s = json.loads((out / "summary.json").read_text())
    t = s.get("timing") or {}
    return {
        "work_ms_p50": t.get("work_ms_p50", float("nan")),
        "work_ms_p99": t.get("work_ms_p99", float("nan")),
        "lateness_ms_p99": t.get("lateness_ms_p99", float("nan")),
        "late_ticks": s["late_ticks"],
        "ticks": s["ticks"],
        "completed": s["completed"],
        "aborted_reason": s.get("aborted_reason"),
        "landed": all(v == "landed" for v in s["final_modes"].values()),
        "received": received,
    }


def liveview_rows(quick: bool = False, fly100: bool = True) -> list[dict]:
    rows = []
    n_ticks = 100 if quick else 300
    for n in (4, 100):
        res = {c: [inprocess(n, n_ticks, c) for _ in range(1 if quick else 2)] for c in (False, True)}
        for c, label in ((False, "no client"), (True, "a client reading every topic")):
            cpu = float(np.median([r["cpu_ms_per_tick"] for r in res[c]]))
            put = float(np.median([r["put_us_p99"] for r in res[c]]))
            rows.append(
                dict(
                    goal=f"live view CPU per tick (worker + server), {n} UAVs, {label}",
                    value=f"{cpu:.2f} ms; put() p99 {put:.1f} us",
                    verdict=None,
                    raw={"runs": res[c]},
                )
            )
    reps = 1 if quick else 2
    for n in (4, 100):  # the tick thread's view of it, in-process (gs fly at 100 UAVs may not connect here)
        res = {v: [] for v in ("none", "view", "client")}
        for _ in range(reps):
            for v in res:
                res[v].append(paced(n, 200 if quick else 400, v))
        for v, label in (("none", "no viewer"), ("view", "live view, no client"), ("client", "live view + a client")):
            med = {
                k: float(np.median([r[k] for r in res[v]])) for k in ("work_ms_p50", "work_ms_p99", "lateness_ms_p99")
            }
            rows.append(
                dict(
                    goal=f"20 Hz loop in-process, {n} UAVs (controller + put), {label}",
                    value=f"work p50 {med['work_ms_p50']:.3f} ms, p99 {med['work_ms_p99']:.3f} ms; wake-up lateness p99"
                    f" {med['lateness_ms_p99']:.2f} ms; late {[r['late_ticks'] for r in res[v]]};"
                    f" dropped {[r['dropped'] for r in res[v]]}",
                    verdict=None,
                    raw={"runs": res[v], "load": [round(x, 2) for x in os.getloadavg()]},
                )
            )
    cases = [(4, 8.0 if quick else 15.0)] + ([(100, 8.0 if quick else 15.0)] if fly100 else [])  # gs fly: real links
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        for n, dur in cases:
            res: dict = {v: [] for v in ("none", "view", "client")}
            for _ in range(reps):
                for v in res:  # interleaved A/B/C
                    res[v].append(fly(n, dur, v, tmp))
            base = res["none"]
            for v, label in (
                ("none", "no viewer"),
                ("view", "--viz foxglove, no client"),
                ("client", "--viz foxglove + a client"),
            ):
                med = {
                    k: float(np.median([r[k] for r in res[v]]))
                    for k in ("work_ms_p50", "work_ms_p99", "lateness_ms_p99")
                }
                late = [r["late_ticks"] for r in res[v]]
                if not all(r["completed"] for r in res[v]):
                    late = [f"{r['late_ticks']} (aborted: {r['aborted_reason']})" for r in res[v]]
                ratio = med["work_ms_p50"] / float(np.median([r["work_ms_p50"] for r in base])) if v != "none" else None
                rows.append(
                    dict(
                        goal=f"gs fly tick, {n} UAVs (mock), {label}",
                        value=f"work p50 {med['work_ms_p50']:.2f} ms, p99 {med['work_ms_p99']:.2f} ms; lateness p99"
                        f" {med['lateness_ms_p99']:.2f} ms; late ticks {late}"
                        + (f"; work p50 ratio to no viewer {ratio:.2f}" if ratio else ""),
                        verdict=None,
                        raw={"runs": res[v], "load": [round(x, 2) for x in os.getloadavg()]},
                    )
                )
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--no-fly100", action="store_true", help="skip gs fly at 100 UAVs")
    args = ap.parse_args()
    print(f"load {os.getloadavg()}")
    rows = liveview_rows(args.quick, fly100=not args.no_fly100)
    for r in rows:
        print(f"{r['goal']:<70} {r['value']}", flush=True)
    print(json.dumps([r["raw"] for r in rows], default=str)[:4000])


if __name__ == "__main__":
    main()
