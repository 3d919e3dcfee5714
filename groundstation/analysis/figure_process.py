"""Figures drawn in one or two other processes, so that importing matplotlib and rendering happen
beside the run or the log's reading, not after it.

`FigureProcess.start()` is called first thing by `gs sim` and `gs replay`: each child imports its
libraries and draws a small warm-up figure (fonts, the Agg renderer) while the parent works, then
reads the arrays and then one job from its stdin. `submit_sim` / `submit_replay` send only the
arrays the figures read (pickled once, written from one thread per child, so the parent never
waits on a child's imports); `gs replay` sends the arrays as soon as the log is read
(`send_replay_arrays`) and the job once its config is built (`submit_replay_job`), so a child
unpickles and filters while the parent still works. Each child draws its share of the figures
(SIM_SHARES, REPLAY_SHARES: about equal drawing times), so two cores draw at once when two are
idle (idle_workers). `wait()` returns the paths once every figure is written: the user still
waits for the figures, the command ends after `wait()`. If a child fails, `wait()` logs why and
returns None, and the caller draws every figure in its own process. A child whose stdin closes
without a job (the run failed) exits.

The figures are the same functions as in-process (analysis.figures, analysis.replay_figures) on
the same numbers: the replay's filtering is `replay_filter.lowpass` (core.filtering's post-filter
without scipy, as analysis.replay's `filtered_arrays`) on the same raw arrays,
applied in each child only to the fields its figures read. The children run with one OpenBLAS
thread (OPENBLAS_NUM_THREADS=1, unless set): they need no BLAS, and numpy's import otherwise
leaves a BLAS thread spinning for ~0.1 s of CPU in each, on the cores the parent and the other
child are using.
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


def idle_workers() -> int:
    """Two figure processes when about two cores are idle beside this one (the load average), else
    one: on a busy machine a second child only adds its imports' CPU to what everyone waits for."""
    import os

    try:
        idle = (os.cpu_count() or 1) - os.getloadavg()[0]
    except OSError:
        return 1
    return 2 if idle >= 1.5 else 1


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
    def __init__(self, procs: list[subprocess.Popen]):
        self._procs = procs
        self._queues: list[queue.Queue] = [queue.Queue() for _ in procs]  # bytes to write; None: done
        self._senders = [
            threading.Thread(target=self._write, args=(p, q), name="gs-figures-send", daemon=True)
            for p, q in zip(procs, self._queues)
        ]
        self._send_errors: list[BaseException] = []
        self._sent_arrays = False
        self._done = False

    @classmethod
    def start(cls, *, replay: bool = False, workers: int | None = None) -> FigureProcess | None:
        """Start the children (None if they cannot be started: the figures are then drawn in-process).
        `replay`: they also import the post-filter (analysis.replay_filter) while they wait. `workers`: how
        many (default: idle_workers())."""
        import os

        workers = idle_workers() if workers is None else workers
        # -P: not the working directory first on the child's sys.path, or a gs run inside another
        # checkout of gs would draw with that checkout's code (a benchmark of one gs against
        # another from one folder did)
        mod = "groundstation.analysis.figure_process"
        argv = [sys.executable, "-P", "-m", mod, *(["--replay"] if replay else [])]
        env = {**os.environ, "OPENBLAS_NUM_THREADS": os.environ.get("OPENBLAS_NUM_THREADS", "1")}
        procs = []
        try:
            for _ in range(workers):
                procs.append(subprocess.Popen(argv, stdin=subprocess.PIPE, stdout=subprocess.PIPE, env=env))
        except OSError as exc:
            log.warning("figures: cannot start a figure process (%s); drawing them in this one", exc)
            for p in procs:
                p.stdin.close()
                p.wait()
            return None
        fp = cls(procs)
        for t in fp._senders:
            t.start()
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

    def send_replay_arrays(self, a) -> None:
        """The first half of submit_replay: the arrays its figures read (the children start
        unpickling them while the job is still being prepared)."""
        data = {f: getattr(a, f) for f in (*SIM_FIELDS, *REPLAY_RAW_FIELDS, *REPLAY_PLAIN_FIELDS)}
        # resolved here: a log's arrays decode a column when it is first read, and the estimates
        # are not needed where the truth is known
        data.update(names=a.names, events=tuple(a.events), best_pos_m=a.best_pos_m)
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
        arrays = pickle.dumps(data, protocol=pickle.HIGHEST_PROTOCOL)  # once for all children
        for q in self._queues:
            q.put(arrays)

    def _submit(self, job: dict, shares) -> None:
        if len(self._procs) < len(shares):  # fewer children: the shares merged into the last
            shares = (*shares[: len(self._procs) - 1], tuple(f for s in shares[len(self._procs) - 1 :] for f in s))
        for q, share in zip(self._queues, shares):
            q.put(pickle.dumps({**job, "only": share}, protocol=pickle.HIGHEST_PROTOCOL))
        self._finish_sending()

    def _finish_sending(self) -> None:
        if not self._done:
            self._done = True
            for q in self._queues:
                q.put(None)

    def _write(self, proc, q: queue.Queue) -> None:
        try:
            while (item := q.get()) is not None:
                proc.stdin.write(item)
            proc.stdin.close()
        except BaseException as exc:  # noqa: BLE001 - reported by wait()
            self._send_errors.append(exc)

    def wait(self) -> list[Path] | None:
        """Every written figure's path, once the children are done; None if one failed (logged: the
        caller then draws the figures itself)."""
        self._finish_sending()
        for t in self._senders:
            t.join()
        paths, codes = [], []
        for proc in self._procs:
            out = proc.stdout.read()
            codes.append(proc.wait())
            if codes[-1] == 0 and out:
                paths += [Path(p) for p in json.loads(out)]
        if self._send_errors or any(codes):
            why = self._send_errors[0] if self._send_errors else "its error is above"
            log.warning("figures: a figure process failed (exit %s; %s); drawing them in this one", codes, why)
            return None
        from groundstation.analysis import figures, replay_figures

        order = {name: k for k, name in enumerate((*figures.FIGURES, *replay_figures.FIGURES))}
        return sorted(paths, key=lambda p: order.get(p.name, len(order)))  # the in-process order

    def close(self) -> None:
        """End the children if the run failed before wait(): they are terminated, job or not (a
        child still importing matplotlib would otherwise hold an error's exit for seconds)."""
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


class _Filtered:
    """The replay's plotted arrays: what analysis.replay's `filtered_arrays` gives for every field
    the figures draw, by the same butterworth_lowpass call on the same array, computed when a figure
    first reads it (a child filters only what its figures draw). The post-filter keeps each value's
    finiteness, so the filtered `best_pos_m` is the filtered true positions exactly when the raw
    one is the raw true positions; `target_pos_m` is drawn only where the target's truth is not
    finite, so it is filtered only if some truth is not finite (else it is the raw one, unused)."""

    def __init__(self, raw: SimpleNamespace, lowpass):
        self._raw = raw
        self._lowpass = lowpass
        self._done: dict[str, np.ndarray] = {}

    def __getattr__(self, name: str):
        if name.startswith("_"):
            raise AttributeError(name)
        if name not in ("best_pos_m", "target_true_pos_m", "target_pos_m", "est_vel_m_s", "target_vel_m_s"):
            return getattr(self._raw, name)
        if name not in self._done:
            raw = getattr(self._raw, name)
            if name == "target_pos_m" and np.isfinite(self._raw.target_true_pos_m).all():
                self._done[name] = raw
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


def _serve(argv: list[str]) -> int:
    from groundstation.analysis import figures, replay_figures

    plt = figures._plt()
    if "--replay" in argv:
        import groundstation.analysis.replay_filter  # noqa: F401 - numpy's FFT only (no scipy.signal)

    _warm_up(plt)
    stdin = sys.stdin.buffer
    try:
        arrays = pickle.load(stdin)  # first: sent as soon as they exist, the job when it is ready
        job = pickle.load(stdin)
    except EOFError:  # the run ended without figures
        return 0
    cfg, out, only = job["config"], job["out_dir"], job["only"]
    if job["kind"] == "sim":
        paths = figures.write_figures(SimpleNamespace(**arrays), out, cfg, only=only)
    else:
        plotted, raw = _replay_arrays(arrays, job["filter"])
        Path(out).mkdir(parents=True, exist_ok=True)
        paths = list(figures.write_figures(plotted, out, cfg, only=only) or [])
        paths += replay_figures.write_replay_figures(plotted, out, cfg, raw=raw, only=only)
    sys.stdout.write(json.dumps([str(p) for p in paths]))
    sys.stdout.flush()
    return 0


if __name__ == "__main__":
    sys.exit(_serve(sys.argv[1:]))
