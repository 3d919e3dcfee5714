"""Figures drawn in a second process, so that importing matplotlib (and scipy.signal for the
replay's post-filter) and rendering happen on the other core while the run flies or the log is read.

`FigureProcess.start()` is called first thing by `gs sim` and `gs replay`: the child imports its
libraries and draws a small warm-up figure (fonts, the Agg renderer) while the parent works, then
waits for one job on its stdin. `submit_sim` / `submit_replay` send only the arrays the figures
read (pickled, written from a thread so the parent never waits on the child's imports); `wait()`
returns the paths once the figures are written. The user still waits for the figures: the command
ends after `wait()`. If the child fails, `wait()` logs why and returns None, and the caller draws
in its own process instead. A child whose stdin closes without a job (the run failed) exits.

The figures are the same functions as in-process (analysis.figures, analysis.replay_figures) on
the same numbers: the replay's filtering is `filtering.butterworth_lowpass` on the same raw arrays.
"""

from __future__ import annotations

import json
import logging
import pickle
import subprocess
import sys
import threading
from pathlib import Path
from types import SimpleNamespace

import numpy as np

log = logging.getLogger(__name__)

# What the paper figures read (analysis.figures): `best_pos_m` is sent resolved.
SIM_FIELDS = ("t_s", "t_track_s", "phase", "active", "target_pos_m", "target_true_pos_m")
# What the replay figures read besides those: the post-filtered ones raw (the child filters them).
REPLAY_RAW_FIELDS = ("est_pos_m", "true_pos_m", "est_vel_m_s", "target_vel_m_s")
REPLAY_PLAIN_FIELDS = ("lyapunov", "lateness_s", "work_s")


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
    def __init__(self, proc: subprocess.Popen):
        self._proc = proc
        self._sender: threading.Thread | None = None
        self._send_error: BaseException | None = None

    @classmethod
    def start(cls, *, replay: bool = False) -> FigureProcess | None:
        """Start the child (None if it cannot be started: the figures are then drawn in-process).
        `replay`: it also imports the post-filter (scipy.signal) while it waits."""
        try:
            proc = subprocess.Popen(
                [sys.executable, "-m", "groundstation.analysis.figure_process", *(["--replay"] if replay else [])],
                stdin=subprocess.PIPE,
                stdout=subprocess.PIPE,
            )
        except OSError as exc:
            log.warning("figures: cannot start a figure process (%s); drawing them in this one", exc)
            return None
        return cls(proc)

    def submit_sim(self, a, out_dir, cfg) -> None:
        """The paper figures of a run (analysis.figures.write_figures) into out_dir/figures/."""
        data = {f: getattr(a, f) for f in SIM_FIELDS}
        data.update(names=a.names, events=tuple(a.events), best_pos_m=a.best_pos_m)
        self._send({"kind": "sim", "out_dir": str(out_dir), "config": _config_view(cfg), "arrays": data})

    def submit_replay(self, a, out_dir, cfg, *, filter: bool, fs_hz: float) -> None:
        """The replay's figures (paper + replay figures, post-filtered unless `filter` is False)."""
        data = {f: getattr(a, f) for f in (*SIM_FIELDS, *REPLAY_RAW_FIELDS, *REPLAY_PLAIN_FIELDS)}
        data.update(names=a.names, events=tuple(a.events))
        rc = cfg.replay
        job = {
            "kind": "replay",
            "out_dir": str(out_dir),
            "config": _config_view(cfg),
            "arrays": data,
            "filter": (fs_hz, rc.cutoff_hz, rc.filter_order) if filter else None,
        }
        self._send(job)

    def _send(self, job: dict) -> None:
        payload = pickle.dumps(job, protocol=pickle.HIGHEST_PROTOCOL)

        def write():
            try:
                self._proc.stdin.write(payload)
                self._proc.stdin.close()
            except BaseException as exc:  # noqa: BLE001 - reported by wait()
                self._send_error = exc

        self._sender = threading.Thread(target=write, name="gs-figures-send", daemon=True)
        self._sender.start()

    def wait(self) -> list[Path] | None:
        """The written figures' paths, once the child is done; None if it failed (logged: the caller
        then draws the figures itself)."""
        if self._sender is not None:
            self._sender.join()
        out = self._proc.stdout.read()
        code = self._proc.wait()
        if self._send_error is not None or code != 0:
            why = self._send_error or "its error is above"
            log.warning("figures: the figure process failed (exit %s; %s); drawing them in this one", code, why)
            return None
        return [Path(p) for p in json.loads(out)]

    def close(self) -> None:
        """End the child if the run failed before wait(): without a job its stdin closes and it exits;
        with one it is terminated (nobody waits for those figures)."""
        if self._proc.poll() is not None:
            return
        if self._sender is None:
            try:
                self._proc.stdin.close()
            except OSError:
                pass
        else:
            self._proc.terminate()
        self._proc.wait()


# --- the child ----------------------------------------------------------------------------------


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


def _best_pos_m(true_pos_m: np.ndarray, est_pos_m: np.ndarray) -> np.ndarray:
    """As TraceArrays.best_pos_m: the true positions where any is known, else the estimates."""
    return true_pos_m if np.isfinite(true_pos_m).any() else est_pos_m


def _replay_arrays(data: dict, filter_args) -> tuple[SimpleNamespace, SimpleNamespace]:
    """(plotted, raw) for the replay's figures: what analysis.replay's `filtered_arrays` gives for
    every field they draw, by the same butterworth_lowpass calls on the same arrays, but only for
    those fields (about half the filtering). The post-filter keeps each value's finiteness, so the
    filtered `best_pos_m` is the filtered true positions exactly when the raw one is the raw true
    ones, and the target's estimate is drawn only where its truth is not finite."""
    raw = SimpleNamespace(**data, best_pos_m=_best_pos_m(data["true_pos_m"], data["est_pos_m"]))
    if filter_args is None or len(raw.t_s) == 0:
        return raw, raw
    from groundstation.core.filtering import butterworth_lowpass

    def lowpass(x):
        return butterworth_lowpass(x, *filter_args)

    plotted = {k: v for k, v in data.items() if k not in ("true_pos_m", "est_pos_m")}
    plotted["best_pos_m"] = lowpass(raw.best_pos_m)
    plotted["target_true_pos_m"] = lowpass(data["target_true_pos_m"])
    if not np.isfinite(data["target_true_pos_m"]).all():
        plotted["target_pos_m"] = lowpass(data["target_pos_m"])
    plotted["est_vel_m_s"] = lowpass(data["est_vel_m_s"])
    plotted["target_vel_m_s"] = lowpass(data["target_vel_m_s"])
    return SimpleNamespace(**plotted), raw


def _serve(argv: list[str]) -> int:
    from groundstation.analysis import figures, replay_figures

    plt = figures._plt()
    if "--replay" in argv:
        import groundstation.core.filtering  # noqa: F401 - scipy.signal, imported while the parent reads

    _warm_up(plt)
    stdin = sys.stdin.buffer
    try:
        job = pickle.load(stdin)
    except EOFError:  # the run ended without figures
        return 0
    cfg = job["config"]
    out = job["out_dir"]
    if job["kind"] == "sim":
        paths = figures.write_figures(SimpleNamespace(**job["arrays"]), out, cfg)
    else:
        plotted, raw = _replay_arrays(job["arrays"], job["filter"])
        Path(out).mkdir(parents=True, exist_ok=True)
        paths = list(figures.write_figures(plotted, out, cfg) or [])
        paths += replay_figures.write_replay_figures(plotted, out, cfg, raw=raw)
    sys.stdout.write(json.dumps([str(p) for p in paths]))
    sys.stdout.flush()
    return 0


if __name__ == "__main__":
    sys.exit(_serve(sys.argv[1:]))
