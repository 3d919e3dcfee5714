"""Figures drawn in another process, so that importing matplotlib and rendering happen beside
the run or the log's reading, not after it.

`FigureProcess.start()` is called first thing by `gs sim` and `gs replay`: its child imports its
libraries and draws a small warm-up figure (fonts, the Agg renderer) while the parent works, then
reads the arrays and then one job from its stdin. `submit_sim` / `submit_replay` send only the
arrays the figures read (pickled, written from a thread, so the parent never waits on the child's
imports); `gs replay` sends the arrays as soon as the log is read (`send_replay_arrays`) and the
job once its config is built (`submit_replay_job`), so the child unpickles them, and filters what
both shares draw with the log's own filter settings, while the parent still works. The figures
are drawn in `workers` processes at once (two where there are two cores, on Linux:
drawing_workers): with the job in hand the child forks, after its imports and after the
filtering both halves read, so the second drawing process costs a fork, not a second
interpreter importing matplotlib (~0.5 s of CPU); each draws its share (SIM_SHARES,
REPLAY_SHARES: about equal drawing times). `wait()` returns the paths once every figure is
written: the user still waits for the figures, the command ends after `wait()`. If the child (or
its fork) fails, `wait()` logs why and returns None, and the caller draws every figure in its own
process. A child whose stdin closes without a job (the run failed) exits.

The figures are the same functions as in-process (analysis.figures, analysis.replay_figures) on
the same numbers: the replay's filtering is `replay_filter.lowpass` (core.filtering's post-filter
without scipy, as analysis.replay's `filtered_arrays`) on the same raw arrays, applied only to the
fields the figures read. The child runs with one OpenBLAS thread (OPENBLAS_NUM_THREADS=1, unless
set): it needs no BLAS, numpy's import otherwise leaves a BLAS thread spinning for ~0.1 s of CPU
on the cores the parent is using, and a fork is safe only without other threads.
"""

from __future__ import annotations

import json
import logging
import pickle
import queue
import subprocess
import sys
import threading
from pathlib import Path
from types import SimpleNamespace
from typing import TYPE_CHECKING

if TYPE_CHECKING:  # numpy is the children's: gs sim starts its child before importing it (~50 ms)
    import numpy as np

log = logging.getLogger(__name__)

# What the paper figures read (analysis.figures): `best_pos_m` is sent resolved.
SIM_FIELDS = ("t_s", "t_track_s", "phase", "active", "target_pos_m", "target_true_pos_m")
# What the replay figures read besides those (and best_pos_m, sent resolved): the post-filtered
# ones raw (the child filters them).
REPLAY_RAW_FIELDS = ("est_vel_m_s", "target_vel_m_s")
REPLAY_PLAIN_FIELDS = ("lyapunov", "lateness_s", "work_s")
# Which child draws which figures (measured on a one-hour, 10-UAV log: CPU s xy_tracks 0.95,
# centroid 0.38, pair_distances 0.61, velocity_errors 0.66, lyapunov 0.16, tick_timing 0.37).
SIM_SHARES = (("xy_tracks.png",), ("centroid.png",))
REPLAY_SHARES = (
    ("xy_tracks.png", "pair_distances.png"),
    ("centroid.png", "velocity_errors.png", "lyapunov.png", "tick_timing.png"),
)


def drawing_workers() -> int:
    """How many processes draw the figures: two where this process may run on two CPUs or more
    and can fork (the second one is a fork of the first: it adds no imports, so a busy machine
    pays little for it), else one."""
    import os

    if not sys.platform.startswith("linux"):  # a fork of a process that imported matplotlib: Linux only
        return 1
    try:
        cpus = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        cpus = os.cpu_count() or 1
    return 2 if cpus >= 2 else 1


def _config_view(cfg) -> SimpleNamespace:
    """The few config values the figures read, as plain numbers (the child never imports config)."""
    return SimpleNamespace(
        name=cfg.name,
        safety=SimpleNamespace(
            min_separation_m=cfg.safety.min_separation_m, collision_distance_m=cfg.safety.collision_distance_m
        ),
        scheduler=SimpleNamespace(rate_hz=cfg.scheduler.rate_hz),
    )


class FigureProcess:
    def __init__(self, proc: subprocess.Popen, workers: int):
        self._procs = [proc]
        self._workers = workers
        self._queue: queue.Queue = queue.Queue()  # bytes to write; None: done
        self._sender = threading.Thread(target=self._write, name="gs-figures-send", daemon=True)
        self._send_errors: list[BaseException] = []
        self._sent_arrays = False
        self._done = False

    @classmethod
    def start(cls, *, replay: bool = False, workers: int | None = None) -> FigureProcess | None:
        """Start the child (None if it cannot be started: the figures are then drawn in-process).
        `replay`: it also imports the post-filter (analysis.replay_filter) while it waits. `workers`:
        how many processes draw (default: drawing_workers())."""
        import os

        workers = drawing_workers() if workers is None else max(1, workers)
        # -P: not the working directory first on the child's sys.path, or a gs run inside another
        # checkout of gs would draw with that checkout's code (a benchmark of one gs against
        # another from one folder did)
        mod = "groundstation.analysis.figure_process"
        argv = [sys.executable, "-P", "-m", mod, *(["--replay"] if replay else [])]
        env = {**os.environ, "OPENBLAS_NUM_THREADS": os.environ.get("OPENBLAS_NUM_THREADS", "1")}
        try:
            proc = subprocess.Popen(argv, stdin=subprocess.PIPE, stdout=subprocess.PIPE, env=env)
        except OSError as exc:
            log.warning("figures: cannot start a figure process (%s); drawing them in this one", exc)
            return None
        fp = cls(proc, workers)
        fp._sender.start()
        return fp

    def submit_sim(self, a, out_dir, cfg) -> None:
        """The paper figures of a run (analysis.figures.write_figures) into out_dir/figures/."""
        data = {f: getattr(a, f) for f in SIM_FIELDS}
        data.update(names=a.names, events=tuple(a.events), best_pos_m=a.best_pos_m)
        self._send_arrays(data)
        self._submit({"kind": "sim", "out_dir": str(out_dir), "config": _config_view(cfg)}, SIM_SHARES)

    def submit_replay(self, a, out_dir, cfg, *, filter: bool, fs_hz: float) -> None:
        """The replay's figures (paper + replay figures, post-filtered unless `filter` is False)."""
        self.send_replay_arrays(a)
        self.submit_replay_job(out_dir, cfg, filter=filter, fs_hz=fs_hz)

    def send_replay_arrays(self, a, filter_ahead: tuple | None = None) -> None:
        """The first half of submit_replay: the arrays its figures read (the child starts
        unpickling them while the job is still being prepared). `filter_ahead`: the post-filter's
        (sample rate, cutoff, order) as the log's config gives them before it is validated: the
        child filters what both shares draw with them while it waits for the job, and filters
        again should the job's settings differ."""
        data = {f: getattr(a, f) for f in (*SIM_FIELDS, *REPLAY_RAW_FIELDS, *REPLAY_PLAIN_FIELDS)}
        # resolved here: a log's arrays decode a column when it is first read, and the estimates
        # are not needed where the truth is known
        data.update(names=a.names, events=tuple(a.events), best_pos_m=a.best_pos_m)
        if filter_ahead is not None:
            data["_filter_ahead"] = {"filter": tuple(filter_ahead), "shares": self._shares(REPLAY_SHARES)}
        self._send_arrays(data)

    def submit_replay_job(self, out_dir, cfg, *, filter: bool, fs_hz: float) -> None:
        """The second half of submit_replay, after send_replay_arrays."""
        rc = cfg.replay
        job = {
            "kind": "replay",
            "out_dir": str(out_dir),
            "config": _config_view(cfg),
            "filter": (fs_hz, rc.cutoff_hz, rc.filter_order) if filter else None,
        }
        self._submit(job, REPLAY_SHARES)

    def _send_arrays(self, data: dict) -> None:
        if self._sent_arrays:
            raise RuntimeError("figures: the arrays were sent already")
        self._sent_arrays = True
        self._queue.put(pickle.dumps(data, protocol=pickle.HIGHEST_PROTOCOL))

    def _shares(self, shares) -> tuple:
        n = self._workers
        if n < len(shares):  # fewer drawing processes: the shares merged into the last
            shares = (*shares[: n - 1], tuple(f for s in shares[n - 1 :] for f in s))
        return tuple(shares)

    def _submit(self, job: dict, shares) -> None:
        self._queue.put(pickle.dumps({**job, "shares": self._shares(shares)}, protocol=pickle.HIGHEST_PROTOCOL))
        self._finish_sending()

    def _finish_sending(self) -> None:
        if not self._done:
            self._done = True
            self._queue.put(None)

    def _write(self) -> None:
        stdin = self._procs[0].stdin
        try:
            while (item := self._queue.get()) is not None:
                stdin.write(item)
            stdin.close()
        except BaseException as exc:  # noqa: BLE001 - reported by wait()
            self._send_errors.append(exc)

    def wait(self) -> list[Path] | None:
        """Every written figure's path, once the child is done; None if it failed (logged: the
        caller then draws the figures itself)."""
        self._finish_sending()
        self._sender.join()
        proc = self._procs[0]
        out = proc.stdout.read()
        code = proc.wait()
        if self._send_errors or code:
            why = self._send_errors[0] if self._send_errors else "its error is above"
            log.warning("figures: the figure process failed (exit %s; %s); drawing them in this one", code, why)
            return None
        from groundstation.analysis import figures, replay_figures

        paths = [Path(p) for p in json.loads(out)] if out else []
        order = {name: k for k, name in enumerate((*figures.FIGURES, *replay_figures.FIGURES))}
        return sorted(paths, key=lambda p: order.get(p.name, len(order)))  # the in-process order

    def close(self) -> None:
        """End the child if the run failed before wait(): it is terminated, job or not (a child
        still importing matplotlib would otherwise hold an error's exit for seconds; a drawing
        child ends its fork with it)."""
        self._finish_sending()
        for proc in self._procs:
            if proc.poll() is not None:
                continue
            proc.terminate()
            try:
                proc.stdin.close()
            except OSError:
                pass
            proc.wait()


# --- the children -------------------------------------------------------------------------------


def _warm_up(plt) -> None:
    """Load the fonts and the Agg renderer while the parent works (a small figure, not saved)."""
    import io

    fig, ax = plt.subplots(figsize=(2, 2))
    ax.plot([0, 1], [0, 1], label="x")
    ax.legend()
    ax.set_title("warm-up")
    fig.tight_layout()
    fig.savefig(io.BytesIO(), format="png", dpi=20)
    plt.close(fig)


_XY_ONLY = ("est_vel_m_s", "target_vel_m_s")  # the figures draw their x-y part (velocity_errors)


class _Filtered:
    """The replay's plotted arrays: what analysis.replay's `filtered_arrays` gives for every field
    the figures draw, by the same butterworth_lowpass call on the same array, computed when a figure
    first reads it (a child filters only what its figures draw). The post-filter keeps each value's
    finiteness, so the filtered `best_pos_m` is the filtered true positions exactly when the raw
    one is the raw true positions; `target_pos_m` is drawn only where the target's truth is not
    finite, so it is filtered only if some truth is not finite (else it is the raw one, unused).
    The velocities are drawn in the x-y plane only: their x and y are filtered (each column on its
    own, the same numbers), their z is NaN."""

    def __init__(self, raw: SimpleNamespace, lowpass):
        self._raw = raw
        self._lowpass = lowpass
        self._done: dict[str, np.ndarray] = {}

    def __getattr__(self, name: str):
        import numpy as np

        if name.startswith("_"):
            raise AttributeError(name)
        if name not in ("best_pos_m", "target_true_pos_m", "target_pos_m", "est_vel_m_s", "target_vel_m_s"):
            return getattr(self._raw, name)
        if name not in self._done:
            raw = getattr(self._raw, name)
            if name == "target_pos_m" and np.isfinite(self._raw.target_true_pos_m).all():
                self._done[name] = raw
            elif name in _XY_ONLY:
                xy = np.full(raw.shape, np.nan)
                xy[..., :2] = self._lowpass(raw[..., :2])
                self._done[name] = xy
            else:
                self._done[name] = self._lowpass(raw)
        return self._done[name]


def _replay_arrays(data: dict, filter_args) -> tuple[object, SimpleNamespace]:
    """(plotted, raw) for the replay's figures (see _Filtered)."""
    raw = SimpleNamespace(**data)
    if filter_args is None or len(raw.t_s) == 0:
        return raw, raw
    from groundstation.analysis.replay_filter import lowpass

    return _Filtered(raw, lambda x: lowpass(x, *filter_args)), raw


# the filtered fields each figure reads (see _Filtered): those read by more than one share are
# filtered before the fork, once
FILTERED_BY_FIGURE = {
    "xy_tracks.png": ("best_pos_m", "target_true_pos_m", "target_pos_m"),
    "centroid.png": ("best_pos_m", "target_true_pos_m", "target_pos_m"),
    "pair_distances.png": ("best_pos_m",),
    "velocity_errors.png": ("est_vel_m_s", "target_vel_m_s"),
}


def _shared_fields(shares) -> list[str]:
    seen: dict[str, int] = {}
    for share in shares:
        for f in {f for name in share for f in FILTERED_BY_FIGURE.get(name, ())}:
            seen[f] = seen.get(f, 0) + 1
    return [f for f, n in seen.items() if n > 1]


def _draw_shares(draw, shares) -> list[str]:
    """`draw(share)` for every share, the first here and the others in forks of this process (one
    each), at once; every written path. A fork that fails raises here (after the others end)."""
    import os
    import signal
    import traceback

    if len(shares) == 1:
        return [str(p) for p in draw(shares[0])]
    import gc

    sys.stdout.flush()
    sys.stderr.flush()
    # the objects so far out of the collector's passes: a full pass in a fork writes to every
    # object's header, and each page written to is copied instead of shared (~5,000 pages after
    # matplotlib's import, ~100 frozen)
    gc.freeze()
    forks = []  # (pid, read end of its pipe)

    def end_forks():
        for pid, _ in forks:
            try:
                os.kill(pid, signal.SIGTERM)
            except ProcessLookupError:
                pass

    def terminated(signum, _frame):  # terminated while drawing: the forks end too
        end_forks()
        signal.signal(signum, signal.SIG_DFL)
        os.kill(os.getpid(), signum)

    before = signal.signal(signal.SIGTERM, terminated)
    try:
        for share in shares[1:]:
            # SIGTERM held while forking: a fork is in `forks` before the handler can run
            signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGTERM})
            r, w = os.pipe()
            pid = os.fork()
            if pid == 0:  # a drawing fork: its share, its paths to the pipe, and out (never back)
                code = 1
                try:
                    os.close(r)
                    signal.signal(signal.SIGTERM, signal.SIG_DFL)
                    signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGTERM})
                    with os.fdopen(w, "w") as f:
                        f.write(json.dumps([str(p) for p in draw(share)]))
                    code = 0
                except BaseException:  # noqa: BLE001 - reported, then this process ends
                    traceback.print_exc()
                finally:
                    os._exit(code)
            os.close(w)
            forks.append((pid, r))
            signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGTERM})
        try:
            paths = [str(p) for p in draw(shares[0])]
        except BaseException:
            end_forks()
            raise
        failed = []
        for pid, r in forks:
            with os.fdopen(r) as f:
                theirs = f.read()
            _, status = os.waitpid(pid, 0)
            if status:
                failed.append(os.waitstatus_to_exitcode(status))
            else:
                paths += json.loads(theirs)
    finally:
        signal.signal(signal.SIGTERM, before)
    if failed:
        raise RuntimeError(f"a drawing fork failed (exit {failed}); its error is above")
    return paths


def _serve(argv: list[str]) -> int:
    from groundstation.analysis import figures, replay_figures

    plt = figures._plt()
    if "--replay" in argv:
        import groundstation.analysis.replay_filter  # noqa: F401 - numpy's FFT only (no scipy.signal)

    _warm_up(plt)
    stdin = sys.stdin.buffer
    try:
        arrays = pickle.load(stdin)  # first: sent as soon as they exist, the job when it is ready
        ahead = arrays.pop("_filter_ahead", None)
        if ahead is not None:  # filter with the log's own settings while the parent validates them
            early = (ahead["filter"], *_replay_arrays(arrays, ahead["filter"]))
            for f in _shared_fields(ahead["shares"]):
                getattr(early[1], f)
        job = pickle.load(stdin)
    except EOFError:  # the run ended without figures
        return 0
    cfg, out, shares = job["config"], job["out_dir"], job["shares"]
    if job["kind"] == "sim":
        data = SimpleNamespace(**arrays)

        def draw(only):
            return figures.write_figures(data, out, cfg, only=only)

    else:
        if ahead is not None and early[0] == job["filter"]:
            plotted, raw = early[1:]
        else:
            plotted, raw = _replay_arrays(arrays, job["filter"])
        Path(out).mkdir(parents=True, exist_ok=True)
        for f in _shared_fields(shares):
            getattr(plotted, f)

        def draw(only):
            paths = list(figures.write_figures(plotted, out, cfg, only=only) or [])
            return paths + replay_figures.write_replay_figures(plotted, out, cfg, raw=raw, only=only)

    paths = _draw_shares(draw, shares)
    sys.stdout.write(json.dumps(paths))
    sys.stdout.flush()
    return 0


if __name__ == "__main__":
    # The figures are written and their paths flushed: exit without the interpreter's teardown of
    # matplotlib's hundreds of modules (~0.1 s that the user waited for; nothing is left to flush).
    code = _serve(sys.argv[1:])
    sys.stdout.flush()
    sys.stderr.flush()
    import os

    os._exit(code)
