"""Fewer points for long time series, keeping what a figure shows: per bin (a fraction of a pixel
column) the minimum and the maximum at the times they occur, in time order. A spike of one
sample, a near-miss or a gap of a whole bin stays visible, where plain striding drops them.

At most 2 * bins points per line; a series of up to that many points is returned as it is (a
short run's figure is drawn from every sample).
"""

from __future__ import annotations

import numpy as np

ENVELOPE_BINS = 1000  # >= 1 bin per pixel column of every time axis drawn (at most ~850 px wide)


def envelope(t: np.ndarray, y: np.ndarray, bins: int = ENVELOPE_BINS) -> tuple[np.ndarray, np.ndarray]:
    """(t, y) of the min/max envelope of `y` (K,) or (K, M) over `t` (K,). With columns, `t` comes
    back (2B, M): each column's extremes sit at their own times. NaN only where a whole bin is NaN
    (a gap wider than a bin stays a gap)."""
    t = np.asarray(t)
    y = np.asarray(y)
    k = len(t)
    if k <= 2 * bins:
        return t, y
    step = -(-k // bins)  # ceil: every bin but the last holds `step` samples
    nb = -(-k // step)
    pad = nb * step - k
    y2 = y.reshape(k, -1).astype(float, copy=False)
    if pad:
        y2 = np.concatenate([y2, np.full((pad, y2.shape[1]), np.nan)])
    yb = y2.reshape(nb, step, -1)
    nan = np.isnan(yb)
    with np.errstate(invalid="ignore"):
        i_min = np.where(nan, np.inf, yb).argmin(axis=1)  # (nb, M) index inside the bin
        i_max = np.where(nan, -np.inf, yb).argmax(axis=1)
    first, second = np.minimum(i_min, i_max), np.maximum(i_min, i_max)
    base = (np.arange(nb) * step)[:, None]
    idx = np.stack([base + first, base + second], axis=1).reshape(2 * nb, -1)  # (2B, M) in time order
    empty = np.repeat(nan.all(axis=1), 2, axis=0)
    idx = np.minimum(idx, k - 1)  # the padded tail never holds an extreme of a non-empty bin
    cols = np.arange(y2.shape[1])[None, :]
    yo = np.where(empty, np.nan, y2[idx, cols])
    to = t[idx]
    if y.ndim == 1:
        return to[:, 0], yo[:, 0]
    return to, yo.reshape(2 * nb, *y.shape[1:])


def tight_layout(fig, max_points: int = 2 * ENVELOPE_BINS) -> None:
    """`fig.tight_layout()`, and every axes legend with loc "best" fixed at the corner matplotlib
    picks, decided once on every k-th vertex of the lines longer than `max_points` (matplotlib
    tests every vertex of every line each time it lays the legend out: ~0.8 s for 10 x 72,000
    points, 3-5 times per figure). The lines keep all their points for drawing; a figure without
    such long lines is laid out exactly as `fig.tight_layout()` does (same PNG). Then the layout
    engine is removed, so that savefig draws the figure once."""
    long = [ln for ax in fig.axes for ln in ax.get_lines() if len(ln.get_xdata(orig=False)) > max_points]
    legends = [ax.get_legend() for ax in fig.axes if ax.get_legend() is not None]
    best = [leg for leg in legends if getattr(leg, "_loc", None) == 0]  # 0: "best" (matplotlib's code)
    if not long or not best:
        fig.tight_layout()
        fig.set_layout_engine(None)  # see below
        return
    full = [(ln, ln.get_xdata(orig=True), ln.get_ydata(orig=True)) for ln in long]
    try:
        for ln, x, y in full:
            step = -(-len(x) // max_points)
            ln.set_data(x[::step], y[::step])
        fig.tight_layout()
        renderer = fig.canvas.get_renderer()
        for leg in best:
            where = leg.get_window_extent(renderer).p0
            for code in range(1, 11):  # the fixed locations "best" chooses among (Legend.codes)
                leg.set_loc(code)
                if np.allclose(leg.get_window_extent(renderer).p0, where, atol=0.5):
                    break
            else:
                leg.set_loc("best")
    finally:
        for ln, x, y in full:
            ln.set_data(x, y)
    # tight_layout leaves a placeholder layout engine, and savefig draws a figure that has one
    # twice (once without rendering, a third of a figure's time): the layout is done, drop it
    fig.set_layout_engine(None)
