"""`gs replay`'s own figures, beside the paper's (groundstation.analysis.figures): pairwise distances,
velocity errors, H over time and tick timing (matplotlib Agg: no display needed).

Long logs are drawn decimated (after the post-filter) to each line's min/max envelope
(analysis.decimate): at most 2 x ENVELOPE_BINS points per line, a near-miss, a spike or a late tick
never disappears from the plot. Histograms and the axis scales use every sample.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from groundstation.analysis.decimate import plot_envelope, png_options, tight_layout, uav_labels
from groundstation.analysis.metrics import pair_distances_m
from groundstation.record.trace import TraceArrays


def _plt():
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


def pair_distances(a: TraceArrays, rows: slice = slice(None)) -> tuple[list[tuple[str, str]], np.ndarray]:
    """(pairs, (K, P) distances of each pair, NaN unless both UAVs are active), of the ticks `rows`."""
    pos = a.best_pos_m[rows]
    n = len(a.names)
    i, j = np.triu_indices(n, 1)
    d = pair_distances_m(pos, i, j)
    act = a.active[rows]
    both = act[:, i] & act[:, j]
    return [(a.names[p], a.names[q]) for p, q in zip(i, j)], np.where(both, d, np.nan)


def velocity_errors(a: TraceArrays, rows: slice = slice(None)) -> np.ndarray:
    """(K, N) |v_i - v_target| in the x-y plane, NaN where the UAV is not active, of the ticks `rows`."""
    err = np.linalg.norm(a.est_vel_m_s[rows, :, :2] - a.target_vel_m_s[rows, None, :2], axis=2)
    return np.where(a.active[rows], err, np.nan)


FIGURES = ("pair_distances.png", "velocity_errors.png", "lyapunov.png", "tick_timing.png")


def write_replay_figures(a: TraceArrays, out_dir, config=None, raw: TraceArrays | None = None, only=None) -> list[Path]:
    """Write figures/{pair_distances,velocity_errors,lyapunov,tick_timing}.png (`only`: those of
    FIGURES); return the paths. `a`: the (possibly post-filtered) arrays to plot; `raw`: the
    unfiltered ones, for timing and H."""
    plt = _plt()
    raw = raw if raw is not None else a
    fig_dir = Path(out_dir) / "figures"
    fig_dir.mkdir(parents=True, exist_ok=True)
    if len(a.t_s) == 0:
        return []
    rate_hz = getattr(getattr(config, "scheduler", None), "rate_hz", None)
    drawings = (
        ("pair_distances.png", lambda: _pair_distances_figure(plt, a, getattr(config, "safety", None))),
        ("velocity_errors.png", lambda: _velocity_errors_figure(plt, a)),
        ("lyapunov.png", lambda: _lyapunov_figure(plt, raw)),
        ("tick_timing.png", lambda: _tick_timing_figure(plt, raw, rate_hz)),
    )
    paths = []
    for name, draw in drawings:  # one open figure at a time
        if only is not None and name not in only:
            continue
        fig = draw()
        path = fig_dir / name
        tight_layout(fig)
        fig.savefig(path, dpi=100, **png_options(len(a.t_s)))
        plt.close(fig)
        paths.append(path)
    return paths


def _pair_distances_figure(plt, a: TraceArrays, safety):
    n = len(a.names)
    pairs = [(a.names[p], a.names[q]) for p, q in zip(*np.triu_indices(n, 1))]
    fig, ax = plt.subplots(figsize=(9, 4.5))
    show_labels = len(pairs) <= 10
    labels = [f"{u}-{v}" for u, v in pairs] if show_labels else [None] * len(pairs)
    # computed a few thousand ticks at a time (45 pairs of an hour at 20 Hz: 26 MB an array)
    plot_envelope(ax, a.t_track_s, lambda rows: pair_distances(a, rows)[1], labels, lw=0.8)
    if safety is not None:
        ax.axhline(safety.min_separation_m, color="orange", ls="--", lw=1, label="min separation")
        ax.axhline(safety.collision_distance_m, color="red", ls="--", lw=1, label="collision")
    ax.set_xlabel("time since tracking started [s]")
    ax.set_ylabel("distance [m]")
    ax.set_title("pairwise distances of active UAVs")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, ncol=4, loc="upper right")
    return fig


def _velocity_errors_figure(plt, a: TraceArrays):
    fig, ax = plt.subplots(figsize=(9, 4.5))
    labels = uav_labels(ax, a.names, lw=0.8)
    plot_envelope(ax, a.t_track_s, lambda rows: velocity_errors(a, rows), labels, lw=0.8)
    ax.set_xlabel("time since tracking started [s]")
    ax.set_ylabel("|v_i - v_target| (x-y) [m/s]")
    ax.set_title("velocity errors")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, ncol=5)
    return fig


def _lyapunov_figure(plt, raw: TraceArrays):
    fig, ax = plt.subplots(figsize=(9, 4.5))
    h = raw.lyapunov
    plot_envelope(ax, raw.t_track_s, h, lw=1)
    if np.any(np.isfinite(h)) and np.nanmin(h) > 0 and np.nanmax(h) / np.nanmin(h) > 100:
        ax.set_yscale("log")
    for e in raw.events:
        if e.kind == "failure_detected":
            k = min(int(np.searchsorted(raw.t_s, e.t_s)), len(raw.t_s) - 1)
            ax.axvline(raw.t_track_s[k], color="k", ls=":", lw=1)
            ax.annotate(
                f"{e.uav} fails",
                (raw.t_track_s[k], np.nanmax(h) if np.any(np.isfinite(h)) else 0),
                fontsize=8,
                rotation=90,
                va="top",
            )
    ax.set_xlabel("time since tracking started [s]")
    ax.set_ylabel("H")
    ax.set_title("Lyapunov function H over the active UAVs (eq. 9)")
    ax.grid(alpha=0.3)
    return fig


def _tick_timing_figure(plt, raw: TraceArrays, rate_hz: float | None):
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(12, 4.5), gridspec_kw={"width_ratios": [3, 1]})
    late, work = raw.lateness_s * 1e3, raw.work_s * 1e3
    tt = raw.t_s - raw.t_s[0]
    plot_envelope(ax1, tt, late, ["lateness"], lw=0.7)
    plot_envelope(ax1, tt, work, ["work (previous tick)"], lw=0.7)
    if rate_hz:
        ax1.axhline(1e3 / rate_hz, color="red", ls="--", lw=1, label="tick period")
    ax1.set_xlabel("run time [s]")
    ax1.set_ylabel("[ms]")
    ax1.set_title("scheduler timing")
    ax1.grid(alpha=0.3)
    ax1.legend(fontsize=8)
    fin = np.isfinite(work)
    if fin.any():
        ax2.hist(work[fin], bins=50, orientation="horizontal", color="C1")
    ax2.set_xlabel("ticks")
    ax2.set_title("work per tick")
    return fig
