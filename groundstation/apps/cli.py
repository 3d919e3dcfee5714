"""The `gs` command line: one parser built by `build_parser()`, one function per subcommand (sim, fly,
mock, replay, bench), each loading the config and handing over to the code that runs it.

Errors a user can cause (bad scenario, key or value) print one line and exit 2.
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime as _dt
import logging
import sys
from pathlib import Path

from groundstation import __version__
from groundstation.apps.runner import (  # noqa: F401 - the run API, re-exported for scripts
    EXIT_OK,
    EXIT_UNSAFE,
    EXIT_USAGE,
    Console,
    LoggedTrace,
    Signals,
    close_all,
    finish_run,
    foxglove_overrides,
    print_summary,
    run_fly,
    run_recorders,
    run_sim,
    sim_uris,
    viz_modes,
    write_summary,
)
from groundstation.core.errors import GsError

log = logging.getLogger("gs")


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, exit 2 (argparse's own convention too)
        # An argument may contain a newline or another control character: escape it, keep one line.
        one_line = "".join(c if c.isprintable() else repr(c)[1:-1] for c in message)
        self.exit(EXIT_USAGE, f"gs: error: {one_line}\n")


def _add_run_args(p: argparse.ArgumentParser, *, sim: bool) -> None:
    src = p.add_mutually_exclusive_group()
    src.add_argument("--scenario", metavar="NAME", help="a shipped scenario (config/scenarios/NAME.yaml)")
    p.add_argument("--config", metavar="FILE", help="a YAML config file layered over the scenario")
    p.add_argument("--uavs", type=int, metavar="N", help="fly N UAVs (the first N of the config; more are generated)")
    p.add_argument("--fail-at", type=float, metavar="T", help="make one UAV fail T s after tracking starts")
    p.add_argument("--fail-uav", metavar="NAME", help="the UAV that fails (default: the last)")
    p.add_argument("--fail-mode", choices=("land", "motors", "link"), help="how it fails (default: land)")
    p.add_argument("--duration", type=float, metavar="S", help="length of the tracking phase [s]")
    if sim:
        p.add_argument("--seed", type=int, metavar="K", help="random seed of the simulated world")
    p.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override any config key (dotted path, YAML value); repeatable",
    )
    p.add_argument("--out", metavar="DIR", help="output folder (default: runs/<UTC time>/)")
    p.add_argument("--quiet", action="store_true", help="no live terminal status")
    p.add_argument(
        "--viz",
        nargs="?",
        const="spawn",
        action="append",
        metavar="MODE",
        help="live view: Rerun's spawn (default), rrd:FILE or web (served on 127.0.0.1), or foxglove[:HOST:PORT]"
        " (a Foxglove WebSocket server, 127.0.0.1:8765 unless configured: viz.foxglove); twice for one of each",
    )


def build_parser() -> argparse.ArgumentParser:
    # Longer than our ~60-line aim: one declaration per subcommand and flag, read top to bottom like
    # `gs --help`; splitting it would scatter the CLI's one definition.
    p = _Parser(prog="gs", description="Ground station: Crazyflies tracking a Turtlebot3 without collisions.")
    p.add_argument("--version", action="version", version=f"gs {__version__}")
    p.add_argument("-v", "--verbose", action="count", default=0, help="more logging (-vv for debug)")
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser)

    s = sub.add_parser("sim", help="run the mission in virtual time on the simulated world")
    _add_run_args(s, sim=True)
    mc = s.add_argument_group("Monte Carlo (randomized campaigns; groundstation/apps/campaign/)")
    mc.add_argument(
        "--monte-carlo",
        type=int,
        metavar="RUNS",
        help="fly RUNS randomized missions in parallel; writes runs.csv, report.md/json, figures",
    )
    mc.add_argument("--monte-carlo-run", metavar="SEED:INDEX", help="fly one campaign run again, exactly")
    mc.add_argument("--break-map", action="store_true", help="sweep gains/limits/latency: where does it break?")
    mc.add_argument("--jobs", type=int, metavar="J", help="worker processes (default: the CPU count)")
    mc.add_argument("--executor", metavar="E", help="process (default), serial, dask, or dask://HOST:PORT")
    s.set_defaults(func=cmd_sim)

    f = sub.add_parser(
        "fly", help="fly the mission in real time through cflib (the mock radio unless radio:// URIs are configured)"
    )
    _add_run_args(f, sim=False)
    f.add_argument(
        "--console",
        action="store_true",
        help="read operator commands from stdin even when it is not a terminal (land|hold|resume|kill [UAV|all])",
    )
    f.set_defaults(func=cmd_fly)

    m = sub.add_parser("mock", help="serve simulated Crazyflies and a simulated Turtlebot3 on loopback until Ctrl-C")
    m.add_argument("--config", metavar="FILE", help="a YAML config file")
    m.add_argument("--uavs", type=int, metavar="N", help="serve N Crazyflies")
    m.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override a config key")
    m.add_argument("--no-robot", action="store_true", help="no simulated Turtlebot3")
    m.set_defaults(func=cmd_mock, scenario=None)

    b = sub.add_parser(
        "bench",
        help="check a swarm on the bench with motors off (link, logging, setpoint "
        "round trip, battery, deck, estimator)",
    )
    b.add_argument("--config", metavar="FILE", help="a YAML config file (radio:// URIs for real Crazyflies)")
    b.add_argument("--uavs", type=int, metavar="N", help="check N UAVs")
    b.add_argument("--duration", type=float, metavar="S", help="measuring window [s] (default bench.duration_s)")
    b.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override a config key")
    b.add_argument("--out", metavar="DIR", help="where bench.json goes (default: runs/<UTC time>/)")
    b.add_argument("--quiet", action="store_true", help="only the FAIL lines")
    b.set_defaults(func=cmd_bench, scenario=None)

    r = sub.add_parser("replay", help="read a flight log: print and write its summary and figures")
    r.add_argument("log", metavar="LOG", help="a log.mcap written by gs sim / gs fly (also one cut short by a crash)")
    r.add_argument("--out", metavar="DIR", help="where summary.json and figures/ go (default: next to the log)")
    r.add_argument("--no-filter", action="store_true", help="plot raw data (default: the paper's Butterworth low-pass)")
    r.add_argument(
        "--recompute",
        action="store_true",
        help="re-run the controller on the logged inputs and report the largest difference",
    )
    r.add_argument(
        "--rerun", action="store_true", help="send the log to a Rerun viewer (spawned; an .rrd without a display)"
    )
    r.add_argument("--rrd", metavar="FILE", help="with --rerun: write a Rerun recording instead")
    r.add_argument("--web", action="store_true", help="with --rerun: serve the Rerun web viewer on 127.0.0.1")
    r.add_argument(
        "--foxglove",
        nargs="?",
        const="",
        metavar="HOST:PORT",
        help="then stream the log to Foxglove over a WebSocket server (viz.foxglove: 127.0.0.1:8765), at its"
        " recorded pace from the first subscription, until it ends or Ctrl-C",
    )
    r.add_argument("--speed", type=float, metavar="X", help="with --foxglove: X times the recorded pace (0: at once)")
    r.add_argument(
        "--foxglove-layout",
        metavar="FILE",
        help="also write a Foxglove layout for this log's UAVs (in Foxglove: Layouts, Import from file)",
    )
    r.add_argument("--quiet", action="store_true", help="print nothing but errors")
    r.set_defaults(func=cmd_replay)
    return p


# --- shared plumbing ---------------------------------------------------------------------------


def run_overrides(args) -> list[str]:
    """The CLI flags as `--set` overrides, applied after the user's own --set."""
    out = list(args.set)
    if args.fail_at is not None:
        out.append(f"failure.at_s={args.fail_at}")
    if args.fail_uav is not None:
        out.append(f"failure.uav={args.fail_uav}")
    if args.fail_mode is not None:
        out.append(f"failure.mode={args.fail_mode}")
    if args.duration is not None:
        out.append(f"mission.duration_s={args.duration}")
    if getattr(args, "seed", None) is not None:
        out.append(f"sim.seed={args.seed}")
    return out + [o for viz in viz_modes(args) for o in foxglove_overrides(viz)]


def load_run_config(args):
    from groundstation.config import load_config

    return load_config(scenario=args.scenario, file=args.config, overrides=run_overrides(args), uavs=args.uavs)


def out_dir(args) -> Path:
    if args.out:
        d = Path(args.out)
    else:
        d = Path("runs") / _dt.datetime.now(_dt.UTC).strftime("%Y%m%dT%H%M%SZ")
    d.mkdir(parents=True, exist_ok=True)
    return d


# --- gs sim ------------------------------------------------------------------------------------


def campaign_base(args) -> dict:
    """The layers every campaign run starts from (each run then adds its own draws)."""
    return {"scenario": args.scenario, "file": args.config, "overrides": list(args.set)}


def cmd_campaign(args) -> int:
    from groundstation.apps import campaign
    from groundstation.core.errors import ConfigError

    clash = [
        f
        for f, v in (
            ("--uavs", args.uavs),
            ("--fail-at", args.fail_at),
            ("--fail-uav", args.fail_uav),
            ("--fail-mode", args.fail_mode),
        )
        if v is not None
    ]
    if clash:
        raise ConfigError(f"{', '.join(clash)}: not with --monte-carlo/--break-map (each run draws its own)")
    d = out_dir(args)
    common = dict(
        seed=args.seed if args.seed is not None else 1,
        jobs=args.jobs,
        base=campaign_base(args),
        executor=args.executor or "process",
        progress=None if args.quiet else sys.stderr,
    )
    if args.break_map:
        campaign.run_break_map(d, seeds=3, duration_s=args.duration or 40.0, **common)
        if not args.quiet:
            print(f"wrote the break map to {d}/")
        return EXIT_OK
    rep = campaign.run_campaign(
        args.monte_carlo,
        out_dir=d,
        duration_s=args.duration if args.duration is not None else campaign.DEFAULT_DURATION_S,
        **common,
    )
    if not args.quiet:
        print(
            f"{args.monte_carlo} runs: {rep['collisions']['runs_with_collision']} with a collision; "
            f"wrote {d}/report.md, runs.csv, figures/"
        )
    return EXIT_OK if rep["collisions"]["runs_with_collision"] == 0 and not rep["errors"] else EXIT_UNSAFE


def cmd_sim(args) -> int:
    if args.monte_carlo is not None or args.break_map:
        return cmd_campaign(args)
    from groundstation.analysis.figure_process import FigureProcess

    # one child: it imports matplotlib on the other core while the mission flies, then forks to draw
    # the two figures at once (a second child would import matplotlib again beside the run)
    figures = FigureProcess.start(workers=1)
    try:
        return _sim_one(args, figures)
    finally:
        if figures is not None:
            figures.close()


def _sim_one(args, figures) -> int:
    import time

    if args.monte_carlo_run:
        from groundstation.apps import campaign

        cfg = campaign.monte_carlo_run_config(args.monte_carlo_run, args.duration, campaign_base(args))
    else:
        cfg = load_run_config(args)
    d = out_dir(args)
    if not args.quiet:
        print(f"gs sim: {cfg.name} with {len(cfg.uavs)} UAVs, {cfg.mission.duration_s:g} s tracking -> {d}/")
    wall0 = time.perf_counter()
    make = run_recorders(args, cfg, d, "progress", realtime=False)
    try:
        result, trace = _start_up_frozen(run_sim, cfg, make_recorders=make)
        wall = time.perf_counter() - wall0
        arrays = trace.arrays()  # stacked once: at 100 UAVs x 6,000 ticks that takes seconds
        sim_s = arrays.t_s[-1] - arrays.t_s[0] if len(arrays.t_s) else 0.0
        extra = {"wall_s": wall, "realtime_factor": sim_s / wall if wall > 0 else None}
        code = finish_run(d, cfg, arrays, result, extra, quiet=args.quiet, figure_process=figures)
        for view in make.views:  # a paced live view (Foxglove) streams the finished run on
            view.serve_to_end(stream=None if args.quiet else sys.stderr)
        return code
    finally:
        for view in make.views:
            view.stop()


def _start_up_frozen(run, *args, **kwargs):
    """`run(...)` with every object alive before it (the modules, the config) out of the cyclic
    collector's sight (`gc.freeze`, no collection first: that would cost what it saves), so the
    run's generation-2 collections do not walk them again (20-70 ms of a 65 s matlab-s2 run).
    Unfrozen after: a process that runs more than once collects them as before."""
    import gc

    gc.freeze()
    try:
        return run(*args, **kwargs)
    finally:
        gc.unfreeze()


# --- gs fly -------------------------------------------------------------------------------------


def cmd_fly(args) -> int:
    from groundstation.apps.radio_budget import budget, format_budget
    from groundstation.apps.radio_budget import warnings as budget_warnings

    cfg = load_run_config(args)
    d = out_dir(args)
    rows = budget(cfg)  # the expected packet budget per radio, before anything takes off
    if not args.quiet:
        print(format_budget(rows))
    for w in budget_warnings(rows):
        log.warning("radio budget: %s", w)
    if not args.quiet:
        print(f"gs fly: {cfg.name} with {len(cfg.uavs)} UAVs, {cfg.mission.duration_s:g} s tracking -> {d}/")
    console = sys.stdin if (args.console or (sys.stdin is not None and sys.stdin.isatty())) else None
    result, trace, extra = run_fly(
        cfg,
        quiet=args.quiet,
        make_recorders=run_recorders(args, cfg, d, "table", realtime=True),
        console=console,
        log_path=d / "log.mcap" if cfg.recording.enabled else None,
    )
    a = trace.arrays()
    if len(a.lateness_s):
        k = int(a.lateness_s.argmax())
        extra["worst_tick"] = {
            "phase": str(a.phase[k]),
            "t_s": float(a.t_track_s[k]),
            "lateness_ms": float(a.lateness_s[k] * 1e3),
        }
    extra["signals"] = result.signals
    extra["radio_budget"] = [dataclasses.asdict(r) for r in rows]
    code = finish_run(d, cfg, a, result, extra, quiet=args.quiet)
    if result.signals and code == EXIT_OK:  # landed cleanly, but on request: say so
        return 128 + {"SIGHUP": 1, "SIGINT": 2, "SIGTERM": 15}.get(result.signals[0], 0)
    return code


# --- gs mock ------------------------------------------------------------------------------------


def cmd_mock(args) -> int:
    import threading

    from groundstation.config import load_config
    from gs_drivers.sim.crazyflie.mock import start_mock

    cfg = load_config(file=args.config, overrides=args.set, uavs=args.uavs)
    stop = threading.Event()
    servers = []
    try:
        mock = start_mock(cfg)
        servers.append(mock)
        print("simulated Crazyflies (cflib URIs):")
        for name, uri in mock.uris.items():
            print(f"  {name}: {uri}")
        if not args.no_robot:
            from gs_drivers.sim.turtlebot.server import start_rosbridge_sim

            robot = start_rosbridge_sim(cfg)
            servers.append(robot)
            print(f"simulated Turtlebot3 (rosbridge v2): {robot.url}  (odometry on {cfg.target.topic})")
        print("Ctrl-C to stop.", flush=True)
        import signal

        for sig in (signal.SIGTERM, signal.SIGHUP):  # a closed terminal ends gs mock as SIGTERM does
            signal.signal(sig, lambda *a: stop.set())
        try:
            while not stop.wait(0.5):
                pass
        except KeyboardInterrupt:
            pass
    finally:
        for srv in reversed(servers):
            srv.stop()
    return EXIT_OK


# --- gs bench -----------------------------------------------------------------------------------


def cmd_bench(args) -> int:
    from groundstation.apps.bench import run_bench
    from groundstation.config import load_config

    cfg = load_config(file=args.config, overrides=args.set, uavs=args.uavs)
    return run_bench(cfg, args.duration, out_dir(args), quiet=args.quiet)


# --- gs replay ----------------------------------------------------------------------------------


def cmd_replay(args) -> int:
    import os

    # one OpenBLAS thread (unless the user chose): a replay multiplies no large matrices, and
    # numpy's import otherwise leaves a BLAS thread spinning for ~0.1 s of CPU on the cores the
    # figure processes are starting on (set before numpy is imported; the children inherit it)
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    from groundstation.analysis.figure_process import FigureProcess

    figures = FigureProcess.start(replay=True)  # imports matplotlib while the log is read
    try:
        return _replay(args, figures)
    finally:
        if figures is not None:
            figures.close()


def _replay(args, figures) -> int:
    from groundstation.analysis.replay import run_replay

    if args.foxglove_layout:
        from groundstation.record.foxglove_layout import write_layout
        from groundstation.record.reader import log_uav_names

        names = log_uav_names(args.log)
        written = write_layout(args.foxglove_layout, names)
        if not args.quiet:
            print(f"wrote {written} (Foxglove layout for {', '.join(names)})")
    mode = None
    if args.rerun or args.rrd or args.web:
        mode = f"rrd:{args.rrd}" if args.rrd else ("web" if args.web else "spawn")
    viewer = None
    if mode:

        def viewer(log_path, arrays, out, epoch_offset_ns):
            from groundstation.apps.liveview import send_log_to_rerun

            sent = send_log_to_rerun(
                log_path, arrays, mode, out_dir=out, wait=bool(args.web), epoch_offset_ns=epoch_offset_ns
            )
            live = sent.pop("_viewer", None)
            if live is not None:
                live.close()
            return sent

    fox = _foxglove_config(args) if args.foxglove is not None else None  # config errors before the work
    s = run_replay(
        args.log, args.out, filter=not args.no_filter, recompute=args.recompute, viewer=viewer, figure_process=figures
    )
    if not args.quiet:
        print_summary(s)
        rp = s.get("replay", {})
        if not rp.get("complete", True):
            print("log: cut short (no summary section) — read up to its last complete chunk", file=sys.stdout)
        if args.recompute and rp.get("recompute"):
            rc = rp["recompute"]
            print(
                f"recompute: largest |u - logged u| = {rc.get('max_abs_diff_u_m_s2')} m/s² "
                f"({'reproduced' if rc.get('reproduced') else 'NOT reproduced'})"
            )
        where = Path(args.out) if args.out else Path(args.log).parent
        print(f"wrote {where / 'summary.json'} and {where / 'figures'}/")
    if fox is not None:
        from groundstation.apps.foxglove_live import stream_log

        speed = fox.speed if args.speed is None else args.speed
        if speed < 0:
            raise GsError(f"--speed {args.speed}: must be >= 0")
        sys.stdout.flush()
        stream_log(
            args.log,
            host=fox.host,
            port=fox.port,
            speed=speed,
            backlog=fox.backlog,
            wait_for_client=fox.wait_for_client,
            stream=None if args.quiet else sys.stderr,
        )
    return EXIT_OK


def _foxglove_config(args):
    """viz.foxglove of the shipped defaults, with `--foxglove HOST:PORT` applied (validated)."""
    from groundstation.apps.runner import address_overrides
    from groundstation.config import load_config

    over = address_overrides(args.foxglove, "--foxglove ") if args.foxglove else []
    return load_config(overrides=over).viz.foxglove


# --- entry point -------------------------------------------------------------------------------


class Terminated(BaseException):
    """SIGTERM or SIGHUP outside a flight (gs fly's mission lands on them: runner.Signals): unwinds
    like Ctrl-C, so every `finally` runs and the child processes and servers gs started end with
    it (the Rerun web viewer runs in its own session and would outlive a plain death)."""

    def __init__(self, signum: int):
        super().__init__(signum)
        self.signum = signum


def _terminated(signum, frame):
    raise Terminated(signum)


def _unwind_on_termination() -> None:
    import signal

    for sig in (signal.SIGTERM, signal.SIGHUP):
        try:
            signal.signal(sig, _terminated)
        except ValueError:  # not the main thread (main() called from a test's thread): leave it
            return


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    level = logging.WARNING - 10 * min(args.verbose, 2)
    logging.basicConfig(level=level, format="%(levelname)s %(name)s: %(message)s")
    _unwind_on_termination()
    try:
        return int(args.func(args) or 0)
    except GsError as exc:
        print(f"gs: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print("gs: interrupted", file=sys.stderr)
        return 130
    except Terminated as t:
        import signal

        try:
            print(f"gs: {signal.Signals(t.signum).name}: stopped", file=sys.stderr)
        except OSError:  # the terminal is gone (SIGHUP)
            pass
        return 128 + t.signum


def entry() -> None:
    """The `gs` command (pyproject's script): `main()`, then the process ends as the interpreter
    would end it (non-daemon threads joined, atexit handlers run, stdout and stderr flushed) but
    without its teardown of every module and object, ~0.1 s after a `gs sim` that the user waited
    for. Every file gs writes is closed by then; an exception still ends the process the usual way."""
    code = main()
    if sys.getprofile() is not None or sys.gettrace() is not None:
        # under a profiler or a tracer (`python -m cProfile`, a debugger, coverage): the usual end,
        # so that whatever runs it gets control back to write its results
        sys.exit(code)
    _end_process(code)


def _end_process(code: int) -> None:
    import atexit
    import os
    import threading

    shutdown = getattr(threading, "_shutdown", None)
    if shutdown is not None:  # what the interpreter runs first: threading's exit hooks (an executor
        shutdown()  # left open stops its workers), then it joins every non-daemon thread
    else:
        for t in threading.enumerate():
            if t is not threading.main_thread() and not t.daemon:
                t.join()
    atexit._run_exitfuncs()  # logging's flush, weakref finalizers, the viewers' own handlers
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):  # a closed pipe or stream: nothing left to flush to
            pass
    os._exit(code)


if __name__ == "__main__":  # pragma: no cover
    entry()
