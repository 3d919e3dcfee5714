"""Wiring one run: the backends by URI, the mission, the recorders, the summary and figures.

`run_sim` (virtual time, the in-process simulated world) and `run_fly` (real time through cflib,
simulated hardware started for UAVs without a URI) are what `gs sim`, `gs fly`, the campaign and
the tests call; the command line (groundstation.apps.cli) only parses arguments and calls them.
"""

from __future__ import annotations

import json
import logging
import sys
from pathlib import Path

from groundstation import __version__
from groundstation.core.errors import GsError

log = logging.getLogger("gs")

EXIT_OK, EXIT_UNSAFE, EXIT_USAGE = 0, 1, 2


def write_summary(d: Path, summary: dict) -> Path:
    p = d / "summary.json"
    p.write_text(json.dumps(summary, indent=2, default=str) + "\n")
    return p


def print_summary(s: dict, stream=sys.stdout) -> None:
    ms = s["min_separation_m"]
    sep = f"{ms['distance_m']:.3f} m ({'-'.join(ms['pair'])} at {ms['t_s']:.1f} s)" if ms["distance_m"] else "n/a"
    fmt = lambda v, f="{:.3f}": "n/a" if v is None else f.format(v)  # noqa: E731
    lines = [
        f"uavs: {', '.join(s['uavs'])}   tracking: {s['duration_s']:.1f} s   ticks: {s['ticks']} (late {s['late_ticks']})",
        f"min separation: {sep}   collisions: {len(s['collisions'])}",
        f"centroid error: rms {fmt(s['centroid_error_rms_m'])} m, final {fmt(s['centroid_error_final_m'])} m;"
        f" converged at {fmt(s['converged_at_s'], '{:.1f}')} s",
    ]
    for f in s["failures"]:
        lines.append(
            f"failure: {f['uav']} at {fmt(f['t_fail_s'], '{:.2f}')} s, detected {fmt(f['t_detected_s'], '{:.2f}')} s,"
            f" re-converged {fmt(f['t_reconverged_s'], '{:.1f}')} s"
        )
    lines.append(f"active at the end: {', '.join(s.get('active_final') or []) or 'none'}")
    print("\n".join(lines), file=stream)


def run_recorders(args, cfg, d: Path, style: str, realtime: bool):
    """The recorders a CLI run adds to its in-memory trace: the log, the live view, the status.
    In real time the log is written on its own thread (the tick never waits on the disk); in
    virtual time nothing waits, so it is written inline and no record can be dropped."""

    def make(names, clock):
        out = []
        if cfg.recording.enabled:
            from groundstation.record.writer import open_recorder

            out.append(open_recorder(d / "log.mcap", cfg, names, clock=clock, threaded=realtime))
        for viz in viz_modes(args):
            if is_foxglove(viz):
                from groundstation.apps.foxglove_live import open_foxglove_view

                view = open_foxglove_view(names, cfg, realtime=realtime, clock=clock, quiet=args.quiet)
                make.views.append(view)
            else:
                from groundstation.apps.liveview import open_live_view

                view = open_live_view(names, viz, out_dir=d, rate_hz=cfg.scheduler.rate_hz)
                url = getattr(view, "sink", {}).get("url")
                if url and not args.quiet:
                    print(f"gs: Rerun web viewer on {url}")
            out.append(view)
        if not args.quiet:
            from groundstation.apps.status import open_status

            out.append(open_status(names, style=style, stream=sys.stderr, duration_s=cfg.mission.duration_s))
        return out

    make.views = []  # the live views opened, for what the command does after the run (serve_to_end)
    return make


def viz_modes(args) -> list[str]:
    """The `--viz` values of a run (repeatable: at most one Rerun view and one Foxglove view)."""
    viz = getattr(args, "viz", None) or []
    modes = [viz] if isinstance(viz, str) else list(viz)
    rerun = [m for m in modes if not is_foxglove(m)]
    foxglove = [m for m in modes if is_foxglove(m)]
    if len(rerun) > 1 or len(foxglove) > 1:
        raise GsError(f"--viz {' --viz '.join(modes)}: at most one Rerun view and one Foxglove view")
    return modes


def is_foxglove(viz: str | None) -> bool:
    """`--viz foxglove` or `--viz foxglove:HOST:PORT` (anything else is a Rerun mode)."""
    return bool(viz) and viz.split(":", 1)[0] == "foxglove"


def foxglove_overrides(viz: str | None) -> list[str]:
    """`--viz foxglove:[HOST:]PORT` as `--set viz.foxglove.*` overrides (validated with the config)."""
    if not is_foxglove(viz) or ":" not in viz:
        return []
    return address_overrides(viz.split(":", 1)[1], "--viz foxglove:")


def address_overrides(addr: str, flag: str) -> list[str]:
    """`[HOST:]PORT` -> overrides of viz.foxglove.host/port (HOST may be an IPv6 address)."""
    from groundstation.core.errors import ConfigError

    host, _, port = addr.rpartition(":")
    if not port:
        raise ConfigError(f"{flag}{addr}: expected [HOST:]PORT, e.g. {flag}127.0.0.1:8765")
    out = [f"viz.foxglove.port={port}"]
    if host:
        out.append(f"viz.foxglove.host='{host.strip('[]')}'")
    return out


def close_all(recorders) -> list[str]:
    """Close every recorder; a failing one must not hide the run's result (its error is returned)."""
    errors = []
    for r in recorders:
        try:
            r.close()
        except GsError as exc:
            errors.append(f"{type(r).__name__}: {exc}")
            log.error("closing %s: %s", type(r).__name__, exc)
    return errors


def finish_run(d: Path, cfg, trace, result, extra: dict | None = None, quiet: bool = False, figure_process=None) -> int:
    """summary.json and the figures of a finished run; the exit code. `trace`: the run's trace (its
    `arrays()` are read once) or those TraceArrays themselves. `figure_process`: a started
    analysis.figure_process.FigureProcess that draws the figures while the summary is computed."""
    from groundstation.analysis.metrics import summarize

    arrays = trace.arrays() if hasattr(trace, "arrays") else trace
    if figure_process is not None:
        figure_process.submit_sim(arrays, d, cfg)
    summary = summarize(arrays, cfg)
    summary.update(
        {
            "scenario": cfg.name,
            "completed": result.completed,
            "aborted_reason": result.aborted_reason,
            "connect_errors": result.connect_errors,
            "final_modes": {k: v.value for k, v in result.final_modes.items()},
            "preflight": result.preflight,
            "version": __version__,
            "log": str(d / "log.mcap") if cfg.recording.enabled else None,
            "recording_errors": getattr(result, "recording_errors", []),
            **(extra or {}),
        }
    )
    if result.timing:
        summary.update({k: v for k, v in result.timing.items() if k.startswith("state_to_setpoint")})
    write_summary(d, summary)
    _write_figures(arrays, d, cfg, figure_process)
    if not quiet:
        print_summary(summary)
        print(f"wrote {d / 'summary.json'} and {d / 'figures'}/")
    safe = result.completed and not summary["collisions"] and not summary["recording_errors"]
    return EXIT_OK if safe else EXIT_UNSAFE


def _write_figures(arrays, d: Path, cfg, figure_process) -> None:
    if figure_process is not None and figure_process.wait() is not None:
        return
    from groundstation.analysis.figures import write_figures

    write_figures(arrays, d, cfg)


def sim_uris(cfg) -> tuple[dict[str, str], str]:
    uris = {n: (u.uri or f"sim://{n}") for n, u in cfg.uavs.items()}
    return uris, cfg.target.source or "sim://turtlebot"


def run_sim(cfg, recorders=(), make_recorders=None):
    """Run one mission in virtual time; returns (MissionResult, Trace). Used by `gs sim` and tests.
    `make_recorders(names, clock)` adds recorders once the link's names are known."""
    from groundstation.apps.backends import RunContext, open_swarm, open_target
    from groundstation.core.clock import VirtualClock
    from groundstation.mission import Mission
    from groundstation.record.trace import Trace

    clock = VirtualClock()
    ctx = RunContext(cfg, clock)
    uris, target_uri = sim_uris(cfg)
    link = open_swarm(uris, ctx)
    target = open_target(target_uri, ctx)
    trace = Trace(link.names, cfg.controller.k1, cfg.controller.k2)
    recorders = list(recorders) + (make_recorders(link.names, clock) if make_recorders else [])
    try:
        result = Mission(
            cfg,
            link,
            target,
            clock,
            [trace, *recorders],
            uav_truth=link.true_positions,
            target_truth=target.true_state,
            on_track_start=[link.arm_events],
        ).run()
    finally:
        errors = close_all(recorders)
        link.close()
        target.close()
    result.recording_errors = errors
    return result, trace


def _stop_signals() -> tuple:
    import signal

    return (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)


STOP_SIGNALS = _stop_signals()


def _detach_from_terminal() -> None:
    """Point fds 0-2 that are a terminal at /dev/null (after SIGHUP the terminal is gone)."""
    import os

    null = None
    for fd in (0, 1, 2):
        try:
            if not os.isatty(fd):
                continue
            if null is None:
                null = os.open(os.devnull, os.O_RDWR)
            os.dup2(null, fd)
        except OSError:
            continue
    if null is not None:
        os.close(null)


class Signals:
    """First Ctrl-C / SIGTERM / SIGHUP: land every UAV (the mission lands them and ends cleanly).
    A second one: emergency stop every UAV (motors off, latched), at once from the handler.

    SIGHUP is a closed terminal or a dropped SSH session: the terminal is gone, so its file
    descriptors are pointed at /dev/null first (a status line written to a hung-up terminal would
    raise EIO in the middle of the landing); output redirected to files or pipes is kept."""

    def __init__(self, mission, link):
        import signal

        self.mission = mission
        self.link = link
        self.received: list[str] = []
        self._old = {sig: signal.signal(sig, self._handle) for sig in STOP_SIGNALS}

    def _handle(self, signum, frame):
        import signal

        self.received.append(signal.Signals(signum).name)
        if signum == signal.SIGHUP:
            _detach_from_terminal()
        if len(self.received) == 1:
            print(f"gs: {self.received[0]}: landing every UAV (again to kill the motors)", file=sys.stderr)
            self.mission.request("land")
        else:
            print("gs: second stop: emergency stop (motors off, latched)", file=sys.stderr)
            self.link.emergency_stop(self.link.names)
            self.mission.request("kill")

    def restore(self):
        import signal

        for sig, old in self._old.items():
            signal.signal(sig, old)


class Console:
    """Operator commands typed on stdin while flying: `land|hold|resume|kill [UAV|all]`."""

    HELP = "operator commands: land|hold|resume|kill [UAV|all]  (e.g. 'hold cf2', 'land all')"

    def __init__(self, mission, stream):
        import threading

        self.mission = mission
        self.stream = stream
        self.thread = threading.Thread(target=self._run, name="gs-console", daemon=True)
        self.thread.start()

    def _run(self):
        for line in self.stream:
            words = line.split()
            if not words:
                continue
            cmd, who = words[0].lower(), (words[1] if len(words) > 1 else "all")
            try:
                self.mission.request(cmd, None if who == "all" else who)
            except ValueError as exc:
                print(f"gs: {exc}; {self.HELP}", file=sys.stderr)


class LoggedTrace:
    """The run's arrays read back from its log after the flight, so a long real-time flight keeps
    no per-tick history in memory (the log on disk is the history)."""

    def __init__(self, path: Path):
        self.path = Path(path)
        self._arrays = None

    def put(self, r):  # the recorder writing the log is separate; nothing kept here
        pass

    def event(self, e):
        pass

    def close(self):
        pass

    def arrays(self):
        if self._arrays is None:
            from groundstation.record.reader import read_log

            self._arrays = read_log(self.path)[0]
        return self._arrays


def run_fly(cfg, recorders=(), quiet=True, stop_event=None, make_recorders=None, console=None, log_path=None):
    """Fly one mission in real time through cflib; simulated hardware is started for UAVs without a
    URI (groundstation.apps.hardware.cflib_uris) and for a missing target source. Returns
    (MissionResult, trace, extra summary fields); the trace is read back from `log_path` when the
    run is recorded there, else kept in memory."""
    import contextlib

    from groundstation.apps.backends import RunContext, open_swarm, open_target
    from groundstation.apps.hardware import cflib_uris
    from groundstation.core.clock import RealClock
    from groundstation.core.realtime import settle_heap
    from groundstation.mission import Mission
    from groundstation.record.trace import Trace

    clock = RealClock()
    ctx = RunContext(cfg, clock)
    recorders = list(recorders)
    with contextlib.ExitStack() as stack:  # closed in reverse: recorders, target, link, then the simulators
        uris = stack.enter_context(cflib_uris(cfg, ctx))
        mock = ctx.shared.get("mock")
        if mock is not None and not quiet:
            print(f"gs fly: simulated Crazyflies on {', '.join(mock.uris.values())}")
        target_uri, server = _target_uri(stack, cfg, quiet)
        link = open_swarm(uris, ctx)
        stack.callback(link.close)
        target = open_target(target_uri, ctx)
        stack.callback(target.close)
        if hasattr(target, "wait_ready"):
            target.wait_ready(cfg.target.connect_timeout_s)
        trace = LoggedTrace(log_path) if log_path else Trace(link.names, cfg.controller.k1, cfg.controller.k2)
        recorders += make_recorders(link.names, clock) if make_recorders else []
        closed = []
        stack.callback(lambda: closed or close_all(recorders))
        mission = Mission(
            cfg,
            link,
            target,
            clock,
            [trace, *recorders],
            stop_event=stop_event,
            uav_truth=_mock_truth(mock, cfg, link.names),
            target_truth=server.true_state if server else None,
            on_track_start=[mock.arm_events] if mock is not None else [],
            on_connected=[settle_heap],
            **fly_tick_timing(cfg),
        )
        result = _run_with_operator(mission, link, console, quiet)
        result.recording_errors = close_all(recorders)  # before reading the log back
        closed.append(True)
        _link_latency(result, link)
        extra = {"timing": result.timing, "link_health": link.health()}
        if hasattr(target, "health"):
            extra["target_health"] = target.health()
        return result, trace, extra


# The scheduler's phase lock for gs fly alone (groundstation.core.scheduler.PhaseLockParams()), off:
# on the simulated Crazyflies of this 2-core machine it brings the estimate's age at the tick from
# p50 ~22 ms to ~5 ms, but their arrival jitter (p99 +12 ms; the mock emits on a 10 ms grid that
# re-phases under load) makes 1-2 % of estimates miss the tick, so p99 rises from ~26 to ~55 ms.
# With `scheduler.wake_on_state` the tick fires on the arrival itself and the lock only places the
# deadlines half a period after the arrivals (PhaseLockParams.centre; fly_tick_timing).
FLY_PHASE_LOCK = None


def fly_tick_timing(cfg) -> dict:
    """The Mission's `phase_lock` and `wake` for gs fly, from `scheduler.wake_on_state`."""
    from groundstation.core.errors import ConfigError
    from groundstation.core.scheduler import PhaseLockParams, WakeOnState

    w = cfg.scheduler.wake_on_state
    if not w.enabled:
        return {"phase_lock": FLY_PHASE_LOCK, "wake": None}
    wake = WakeOnState(min_spacing_s=w.min_spacing_s, stale_s=w.stale_s, quorum=w.quorum, grace_s=w.grace_s)
    if not w.min_spacing_s < 1.0 / cfg.scheduler.rate_hz:
        raise ConfigError(
            f"scheduler.wake_on_state.min_spacing_s: {w.min_spacing_s!r} must be below 1/scheduler.rate_hz "
            f"({1.0 / cfg.scheduler.rate_hz:g} s)"
        )
    lock = PhaseLockParams(centre=True) if w.phase_lock else None
    return {"phase_lock": lock, "wake": wake}


def _link_latency(result, link) -> None:
    """State-to-setpoint latency as the cflib link measured it (drivers/cflib/latency.py: per UAV, the
    estimate's arrival to its setpoint handed to cflib, in the link process) replaces the mission's
    own figure, which stops at the tick's send and takes the freshest UAV's estimate only."""
    stats = getattr(link, "latency_stats", None)
    lat = stats() if stats is not None else None
    if lat and lat["samples"]:
        result.timing.update(
            {
                "state_to_setpoint_ms_p50": lat["p50_ms"],
                "state_to_setpoint_ms_p99": lat["p99_ms"],
                "state_to_setpoint": lat,
            }
        )


def _target_uri(stack, cfg, quiet: bool):
    """(the target's URI, the simulated Turtlebot3's server or None): `target.source`, or a simulated
    robot behind a rosbridge server on loopback, stopped when `stack` closes."""
    if cfg.target.source:
        return cfg.target.source, None
    from gs_drivers.sim.turtlebot.server import start_rosbridge_sim

    server = stack.enter_context(start_rosbridge_sim(cfg, port=0, drive="cmd_vel"))
    if not quiet:
        print(f"gs fly: simulated Turtlebot3 (rosbridge) on {server.url}")
    return server.url, server


def _mock_truth(mock, cfg, names):
    """The simulated Crazyflies' true positions in the link's order, when every UAV is simulated."""
    from groundstation.apps.hardware import simulated_names

    if mock is None or len(simulated_names(cfg)) != len(cfg.uavs):
        return None
    order = [mock.names.index(n) for n in names]
    return lambda: mock.true_positions()[order]


def _run_with_operator(mission, link, console, quiet: bool):
    """Run the mission with Ctrl-C/SIGTERM handled (on the main thread) and, if given, operator
    commands read from `console`; the signals received are in the result."""
    import threading

    signals = Signals(mission, link) if threading.current_thread() is threading.main_thread() else None
    if console is not None:
        Console(mission, console)
        if not quiet:
            print(f"gs fly: {Console.HELP}", file=sys.stderr)
    try:
        result = mission.run()
    finally:
        if signals:
            signals.restore()
    result.signals = signals.received if signals else []
    return result
