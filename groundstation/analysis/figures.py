"""The paper's figures from a run's `TraceArrays`: x-y tracks (failure points marked) and the
formation centre against the target (Figs. 2-7). Uses matplotlib's Agg backend: no display needed.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from groundstation.analysis.decimate import long_line, plot_envelope, png_options, tight_layout, uav_labels


def _plt():
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


def _failure_points(a):
    """(name, index of the tick its failure was detected) for every failed UAV."""
    out = []
    for e in a.events:
        if e.kind == "failure_detected" and e.uav in a.names:
            k = int(np.searchsorted(a.t_s, e.t_s))
            out.append((e.uav, min(k, len(a.t_s) - 1)))
    return out


FIGURES = ("xy_tracks.png", "centroid.png")


def write_figures(a, out_dir, config=None, title: str | None = None, only=None) -> list[Path]:
    """Write figures/xy_tracks.png and figures/centroid.png into out_dir (`only`: those of FIGURES);
    return their paths."""
    plt = _plt()
    fig_dir = Path(out_dir) / "figures"
    fig_dir.mkdir(parents=True, exist_ok=True)
    pos = a.best_pos_m
    tgt = np.where(np.isfinite(a.target_true_pos_m), a.target_true_pos_m, a.target_pos_m)
    title = title or (getattr(config, "name", "") if config is not None else "")
    paths = []
    drawings = (
        ("xy_tracks.png", lambda: _tracks_figure(plt, a, pos, tgt, title)),
        ("centroid.png", lambda: _centroid_figure(plt, a, pos, tgt)),
    )
    for name, draw in drawings:  # one open figure at a time
        if only is not None and name not in only:
            continue
        fig = draw()
        path = fig_dir / name
        tight_layout(fig)
        fig.savefig(path, dpi=110, **png_options(len(a.t_s)))
        plt.close(fig)
        paths.append(path)
    return paths


def _tracks_figure(plt, a, pos, tgt, title: str):
    flying = a.phase != "connect"
    fig, ax = plt.subplots(figsize=(7, 6))
    ax.plot(tgt[flying, 0], tgt[flying, 1], "k--", lw=2, label="target")
    style = long_line(int(flying.sum()))
    labels = uav_labels(ax, a.names, lw=1.2)
    for i, label in enumerate(labels):
        ax.plot(pos[flying, i, 0], pos[flying, i, 1], lw=1.2, label=label, **style)
        if flying.any():
            k0 = np.flatnonzero(flying)[0]
            ax.plot(pos[k0, i, 0], pos[k0, i, 1], "o", ms=4, color=ax.lines[-1].get_color())
    for name, k in _failure_points(a):
        i = a.names.index(name)
        ax.plot(pos[k, i, 0], pos[k, i, 1], "o", mfc="none", mec="k", ms=10, mew=2)
        ax.annotate(f"{name} fails", (pos[k, i, 0], pos[k, i, 1]), xytext=(8, 8), textcoords="offset points")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="best")
    ax.set_title(f"{title}: x-y tracks of the target and UAVs".strip(": "))
    return fig


def _centroid_figure(plt, a, pos, tgt):
    from groundstation.analysis.metrics import track_time

    track = a.phase == "track"
    act = a.active
    cnt = act.sum(axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        cen = np.where(act[..., None], pos, 0).sum(axis=1) / cnt[:, None]
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(12, 5))
    ax1.plot(tgt[track, 0], tgt[track, 1], "k--", lw=2, label="target")
    ax1.plot(cen[track, 0], cen[track, 1], "r", lw=1.5, label="formation centre", **long_line(int(track.sum())))
    for _, k in _failure_points(a):
        if track[k]:
            ax1.plot(cen[k, 0], cen[k, 1], "o", mfc="none", mec="k", ms=10, mew=2)
    ax1.set_aspect("equal", adjustable="datalim")
    ax1.set_xlabel("x [m]")
    ax1.set_ylabel("y [m]")
    ax1.grid(alpha=0.3)
    ax1.legend(fontsize=8)
    ax1.set_title("formation centre vs target (x-y)")
    err = np.linalg.norm(cen[:, :2] - tgt[:, :2], axis=1)
    tt = track_time(a)
    plot_envelope(ax2, tt[track], err[track], color="r")
    for _, k in _failure_points(a):
        ax2.axvline(tt[k], color="k", ls=":", lw=1)
    ax2.set_xlabel("time since tracking started [s]")
    ax2.set_ylabel("|centre - target| (x-y) [m]")
    ax2.grid(alpha=0.3)
    ax2.set_title("formation centre error")
    return fig
