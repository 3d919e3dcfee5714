"""Benchmark the cflib path: gs's driver vs a bare cflib loop, on the same simulated Crazyflies.

    /tmp/venv/bin/python tools/bench_radio.py [--window-s 5] [--ladder 5,10,20,40] [--repeats 3]

The simulated Crazyflies run in a child process (so the ground station's CPU is measured alone).
Measured in one run, medians over `--repeats` where repeated:
  * connect time of gs's driver (TOC cache warm) for 1/5/20 UAVs;
  * for each N of the ladder, 20 Hz full-state setpoints + the 20 Hz state log (+ 5 Hz status):
    gs (Scheduler on a RealClock, link.read + link.send per tick) beside a bare cflib loop (cflib
    Swarm + CachedCfFactory, the same log blocks, the same setpoints from one thread with a bare
    sleep loop, cflib's own 10 Hz ping left on): CPU per UAV, late ticks, tick lateness p50/p99,
    slowest UAV's state rate, slowest UAV's setpoint rate as the Crazyflie received it;
  * the largest N of the ladder holding 20 Hz with zero late ticks and >= 95 % of both rates.
No asserts: this machine's scheduler is noisy, compare the columns rather than absolutes.
This is a tool, so it may use cflib directly (the bare loop has to).
"""

from __future__ import annotations

import argparse
import logging
import multiprocessing as mp
import statistics
import sys
import threading
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

RATE_HZ = 20.0
DT_S = 1.0 / RATE_HZ


def _serve(n_uavs: int, conn) -> None:
    """Child process: serve n simulated Crazyflies; answer stats requests until told to stop."""
    from groundstation.config import load_config
    from gs_drivers.sim.crazyflie.mock import start_mock

    cfg = load_config(uavs=n_uavs)
    with start_mock(cfg, base_port=0) as mock:
        conn.send(mock.uris)
        while True:
            msg = conn.recv()
            if msg == "stop":
                break
            if msg == "setpoints":
                conn.send({n: mock.stats(n)["setpoints"] for n in mock.names})
            elif msg == "cpu":
                conn.send(time.process_time())


class MockProcess:
    def __init__(self, n_uavs: int):
        ctx = mp.get_context("spawn")
        self.conn, child = ctx.Pipe()
        self.proc = ctx.Process(target=_serve, args=(n_uavs, child), daemon=True)
        self.proc.start()
        if not self.conn.poll(60):
            raise RuntimeError("the mock did not start")
        self.uris = self.conn.recv()

    def ask(self, msg):
        self.conn.send(msg)
        return self.conn.recv()

    def stop(self):
        self.conn.send("stop")
        self.proc.join(5)


def _sleep_loop(window_s: float, conn) -> None:
    """Child process: a bare 20 Hz sleep loop (no work), its lateness per tick, for comparison."""
    late = []
    next_t = t0 = time.monotonic()
    for _ in range(int(window_s * RATE_HZ)):
        next_t += DT_S
        left = next_t - time.monotonic()
        if left > 0:
            time.sleep(left)
        late.append(time.monotonic() - next_t)
    conn.send((t0 + DT_S, late))


class SleepLoopProcess:
    """A bare sleep loop measured alongside a run (same machine, same time, its own process)."""

    def __init__(self, window_s: float):
        ctx = mp.get_context("fork")
        self.conn, child = ctx.Pipe()
        self.proc = ctx.Process(target=_sleep_loop, args=(window_s, child), daemon=True)
        self.proc.start()
        self.window_s = window_s

    def result(self) -> list[float]:
        """Lateness per tick; `self.t0` is the deadline of its first tick (time.monotonic())."""
        if not self.conn.poll(self.window_s + 10.0):
            raise RuntimeError("the sleep loop did not report")
        self.t0, late = self.conn.recv()
        self.proc.join(2)
        return late


def machine_stalls(deadlines, late_s, sleeper: SleepLoopProcess, sleep_late_s) -> int:
    """How many of a loop's late ticks (their deadlines, time.monotonic()) fall within 1.5 ticks of a
    late tick of the sleep loop alongside: the whole machine stalled then (that loop does no work)."""
    mine = np.asarray(deadlines)[np.flatnonzero(np.asarray(late_s) > 0.5 * DT_S)]
    theirs = sleeper.t0 + DT_S * np.flatnonzero(np.asarray(sleep_late_s) > 0.5 * DT_S)
    return int(sum(np.any(np.abs(theirs - t) <= 1.5 * DT_S) for t in mine))


def compare(n_uavs: int, window_s: float, mock: MockProcess | None = None, in_process_too: bool = False) -> dict:
    """gs vs bare cflib on the same `n_uavs` simulated Crazyflies (a child process), one after the other.
    gs runs as configured by default (`radio.link_process: true`: cflib in a child process);
    `in_process_too` also runs gs with cflib in its own process (`gs_in_process`), for comparison."""
    from groundstation.config import load_config
    from gs_drivers.cflib.wire import toc_cache_dir

    logging.getLogger("cflib").setLevel(logging.ERROR)
    cfg = load_config(uavs=n_uavs)
    names = cfg.uav_names
    own = mock is None
    mock = mock or MockProcess(n_uavs)
    out = {"n": n_uavs, "window_s": window_s}
    try:
        run_gs(mock, cfg, names[:1], 0.1)  # warm the TOC cache
        cpu0 = mock.ask("cpu")
        out["gs"] = run_gs(mock, cfg, names, window_s)
        cpu1 = mock.ask("cpu")
        out["gs"]["mock_cpu_s"] = cpu1 - cpu0
        if in_process_too:
            in_proc = load_config(uavs=n_uavs, overrides=["radio.link_process=false"])
            out["gs_in_process"] = run_gs(mock, in_proc, names, window_s)
        out["bare"] = run_bare(mock, cfg, names, window_s, toc_cache_dir())
    finally:
        if own:
            mock.stop()
    return out


def _hold(cfg, names):
    pos = np.array([cfg.uavs[n].initial_pos_m for n in names], float)
    pos[:, 2] = 0.3
    return pos


def _lateness_stats(late_s: list[float]) -> dict:
    a = np.asarray(late_s) * 1e3
    late = np.flatnonzero(a > 0.5 * DT_S * 1e3)
    return {
        "late": int(len(late)),
        "p50_ms": float(np.percentile(a, 50)),
        "p99_ms": float(np.percentile(a, 99)),
        "max_ms": float(a.max()),
        "late_at": [(int(k), round(float(a[k]), 1)) for k in late[:20]],
    }


def run_gs(mock: MockProcess, cfg, names, window_s: float) -> dict:
    from groundstation.core.clock import RealClock
    from groundstation.core.controller import ControlParams, control
    from groundstation.core.interfaces import RunContext
    from groundstation.core.realtime import settle_heap
    from groundstation.core.scheduler import Scheduler
    from groundstation.core.types import SetpointBatch, SetpointKind
    from gs_drivers.cflib.factory import open_cflib_swarm

    ctx = RunContext(cfg, RealClock())
    link = open_cflib_swarm({n: mock.uris[n] for n in names}, ctx)
    params = ControlParams.from_config(cfg.controller, len(names))
    t0 = time.monotonic()
    res = link.connect(20.0)
    connect_s = time.monotonic() - t0
    settle_heap()  # as gs fly does between connecting and the first tick
    ok = [n for n, e in res.items() if e is None]
    try:
        hold = _hold(cfg, ok)
        z = np.zeros_like(hold)
        batch = SetpointBatch(tuple(ok), SetpointKind.FULL_STATE, hold, z, z)
        time.sleep(1.0)  # warm-up: the keepalive takes over cflib's pings
        active = np.ones(len(ok), bool)
        target = np.zeros(3)
        link_pid = getattr(link, "pid", None)  # radio.link_process: cflib runs in this child process
        threads = threading.active_count() + (_threads(link_pid) if link_pid else 0)
        sleeper = SleepLoopProcess(window_s)
        link.reset_latency_stats()
        child_cpu0 = link.cpu_s() if link_pid else 0.0
        h0, sp0, cpu0, w0 = link.health(), mock.ask("setpoints"), time.process_time(), time.monotonic()
        # The grid starts here, as the mission's does right before its loop: forking the sleep loop
        # (a 100-link process) and the first stats take tens of ms, which made tick 0 "late".
        sched = Scheduler(ctx.clock, RATE_HZ)
        deadlines = []
        for _ in range(int(window_s * RATE_HZ)):
            t = sched.wait_next()
            deadlines.append(t)
            snap = link.read(t)
            control(snap.pos_m, snap.vel_m_s, active, target, target, target, params)  # the tick's maths
            link.send(batch)
            sched.done_tick()
        tick_cpu, wall = time.process_time() - cpu0, time.monotonic() - w0
        child_cpu = (link.cpu_s() - child_cpu0) if link_pid else 0.0
        cpu = tick_cpu + child_cpu  # gs's cost is both processes'
        h1, sp1 = link.health(), mock.ask("setpoints")
        latency = link.latency_stats()
        sleep_late = sleeper.result()
    finally:
        link.close()
    state_hz = min((h1[n]["state_packets"] - h0[n]["state_packets"]) / wall for n in ok)
    sp_hz = min((sp1[n] - sp0[n]) / wall for n in ok)
    return {
        "connected": len(ok),
        "connect_s": connect_s,
        "cpu_pct_per_uav": 100 * cpu / wall / len(ok),
        "cpu_pct": 100 * cpu / wall,
        "tick_process_cpu_pct": 100 * tick_cpu / wall,
        "link_process_cpu_pct": 100 * child_cpu / wall,
        "link_process": bool(link_pid),
        "threads": threads,
        "threads_per_uav": (threads - 1) / len(ok),
        "state_hz_min": state_hz,
        "setpoint_hz_min": sp_hz,
        **_lateness_stats(sched.timing.lateness_s),
        "work_ms_p99": float(np.percentile(np.asarray(sched.timing.work_s), 99) * 1e3),
        "work_ms_max": float(np.max(sched.timing.work_s) * 1e3),
        "latency_p50_ms": latency["p50_ms"],
        "latency_p99_ms": latency["p99_ms"],
        "sleep_loop": _lateness_stats(sleep_late),
        "late_with_machine": machine_stalls(deadlines, sched.timing.lateness_s, sleeper, sleep_late),
    }


def _threads(pid: int) -> int:
    """Threads of another process (Linux /proc)."""
    with open(f"/proc/{pid}/status") as f:
        return next(int(line.split()[1]) for line in f if line.startswith("Threads:"))


def run_bare(mock: MockProcess, cfg, names, window_s: float, cache_dir: str) -> dict:
    from cflib.crazyflie.log import LogConfig
    from cflib.crazyflie.swarm import CachedCfFactory, Swarm

    from gs_drivers.cflib.wire import close_links, init_cflib

    init_cflib()
    uris = [mock.uris[n] for n in names]
    counts = {u: 0 for u in uris}
    swarm = Swarm(uris, factory=CachedCfFactory(rw_cache=cache_dir))
    swarm.open_links()
    scfs = []
    lock = threading.Lock()

    def setup(scf):
        def on_state(ts, data, conf, uri=scf.cf.link_uri):
            counts[uri] += 1

        state = LogConfig("bare_state", 50)
        for v in ("x", "y", "z", "vx", "vy", "vz"):
            state.add_variable(f"stateEstimate.{v}", "float")
        status = LogConfig("bare_status", 200)
        status.add_variable("pm.vbat", "float")
        status.add_variable("pm.state", "int8_t")
        status.add_variable("supervisor.info", "uint16_t")
        for conf in (state, status):
            scf.cf.log.add_config(conf)
        state.data_received_cb.add_callback(on_state)
        state.start()
        status.start()
        with lock:
            scfs.append(scf)

    try:
        swarm.parallel_safe(setup)
        hold = _hold(cfg, names).tolist()
        cfs = {scf.cf.link_uri: scf.cf for scf in scfs}
        order = [cfs[u] for u in uris]
        time.sleep(1.0)
        threads = threading.active_count()
        sleeper = SleepLoopProcess(window_s)
        c0, sp0, cpu0, w0 = dict(counts), mock.ask("setpoints"), time.process_time(), time.monotonic()
        late = []
        next_t = time.monotonic()
        t_first = next_t + DT_S
        quat = (0.0, 0.0, 0.0, 1.0)
        for _ in range(int(window_s * RATE_HZ)):
            next_t += DT_S
            left = next_t - time.monotonic()
            if left > 0:
                time.sleep(left)
            late.append(time.monotonic() - next_t)
            for cf, p in zip(order, hold):
                cf.commander.send_full_state_setpoint(p, (0, 0, 0), (0, 0, 0), quat, 0, 0, 0)
        cpu, wall = time.process_time() - cpu0, time.monotonic() - w0
        sp1 = mock.ask("setpoints")
        c1 = dict(counts)
        sleep_late = sleeper.result()
    finally:
        close_links([scf.cf for scf in swarm._cfs.values()])  # side by side: Swarm closes one by one (~1 s each)
    state_hz = min((c1[u] - c0[u]) / wall for u in uris)
    sp_hz = min((sp1[n] - sp0[n]) / wall for n in names)
    return {
        "connected": len(scfs),
        "cpu_pct_per_uav": 100 * cpu / wall / len(names),
        "cpu_pct": 100 * cpu / wall,
        "threads": threads,
        "threads_per_uav": (threads - 1) / len(names),
        "state_hz_min": state_hz,
        "setpoint_hz_min": sp_hz,
        **_lateness_stats(late),
        "sleep_loop": _lateness_stats(sleep_late),
        "late_with_machine": machine_stalls(t_first + DT_S * np.arange(len(late)), late, sleeper, sleep_late),
    }


def holds(r: dict) -> bool:
    return r["late"] == 0 and r["state_hz_min"] >= 0.95 * RATE_HZ and r["setpoint_hz_min"] >= 0.95 * RATE_HZ


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--window-s", type=float, default=5.0, help="measurement window per run (issue: 60)")
    ap.add_argument("--ladder", default="5,10,20,40", help="swarm sizes to try, ascending")
    ap.add_argument("--repeats", type=int, default=3, help="repeats of each connect-time measurement")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.ERROR)
    ladder = [int(x) for x in args.ladder.split(",")]
    from groundstation.config import load_config
    from gs_drivers.cflib.wire import toc_cache_dir

    n_max = max(ladder + [20])
    cfg = load_config(uavs=n_max)
    names = cfg.uav_names
    mock = MockProcess(n_max)
    try:
        print(f"simulated Crazyflies: {n_max} in a child process; window {args.window_s} s; rate {RATE_HZ} Hz")
        print(f"\nconnect time, gs driver, TOC cache warm (median of {args.repeats}):")
        print(f"{'N':>4} {'connect_s':>10}")
        run_gs(mock, cfg, names[:1], 0.1)  # warm the TOC cache
        for n in (1, 5, 20):
            times = []
            for _ in range(args.repeats):
                from groundstation.core.clock import RealClock
                from groundstation.core.interfaces import RunContext
                from gs_drivers.cflib.factory import open_cflib_swarm

                link = open_cflib_swarm({k: mock.uris[k] for k in names[:n]}, RunContext(cfg, RealClock()))
                t0 = time.monotonic()
                res = link.connect(20.0)
                times.append(time.monotonic() - t0)
                link.close()
                if any(res.values()):
                    print("  failures:", {k: v for k, v in res.items() if v})
            print(f"{n:>4} {statistics.median(times):>10.3f}")

        print("\n20 Hz setpoints + 20 Hz state: gs vs bare cflib (same run, same simulated Crazyflies)")
        hdr = (
            f"{'N':>4} {'who':>5} {'cpu%/uav':>9} {'late':>5} {'lat_p50_ms':>10} {'lat_p99_ms':>10} "
            f"{'state_hz_min':>12} {'sp_hz_min':>10} {'holds':>6}"
        )
        print(hdr)
        best = {"gs": 0, "bare": 0}
        for n in ladder:
            rows = {
                "gs": run_gs(mock, cfg, names[:n], args.window_s),
                "bare": run_bare(mock, cfg, names[:n], args.window_s, toc_cache_dir()),
            }
            for who, r in rows.items():
                ok = holds(r)
                if ok:
                    best[who] = max(best[who], n)
                print(
                    f"{n:>4} {who:>5} {r['cpu_pct_per_uav']:>9.2f} {r['late']:>5} {r['p50_ms']:>10.2f} "
                    f"{r['p99_ms']:>10.2f} {r['state_hz_min']:>12.2f} {r['setpoint_hz_min']:>10.2f} "
                    f"{'yes' if ok else 'no':>6}"
                )
        print(
            f"\nlargest N holding 20 Hz with zero late ticks (of {ladder}): gs {best['gs']}, bare cflib {best['bare']}"
        )
        print(f"mock server CPU over the whole run: {mock.ask('cpu'):.1f} s")
    finally:
        mock.stop()
    return 0


if __name__ == "__main__":
    sys.exit(main())
