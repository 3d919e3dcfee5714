"""Fewer points for long time series, keeping what a figure shows: per bin (a fraction of a pixel
column) the minimum and the maximum at the times they occur, in time order. A spike of one
sample, a near-miss or a gap of a whole bin stays visible, where plain striding drops them.

At most 2 * bins points per line; a series of up to that many points is returned as it is (a
short run's figure is drawn from every sample).
"""

from __future__ import annotations

import numpy as np

ENVELOPE_BINS = 1000  # >= 1 bin per pixel column of every time axis drawn (at most ~850 px wide)


def long_line(n_points: int) -> dict:
    """Line style for an x-y line of n_points: bevel joins from 2 * ENVELOPE_BINS points on (at
    ~1.8 px wide they differ from the default round joins by a sub-pixel of antialiasing, and
    matplotlib strokes a 72,000-point track ~20 % faster), nothing for a shorter one (drawn as
    ever)."""
    return {"solid_joinstyle": "bevel"} if n_points > 2 * ENVELOPE_BINS else {}


def png_options(n_points: int) -> dict:
    """savefig keywords for a figure of a series of n_points: zlib level 1 from 2 * ENVELOPE_BINS
    points on (a long run's busy pixels take the default level 6 about twice as long to compress,
    for files ~13 % smaller), nothing for a shorter one (its PNG as ever). The pixels are the same."""
    return {"pil_kwargs": {"compress_level": 1}} if n_points > 2 * ENVELOPE_BINS else {}


def _bin_extremes(t: np.ndarray, y: np.ndarray, bins: int):
    """Per bin of `step` samples (the last one shorter) the indices of the minimum and maximum of
    each column of y (K, M), and whether the bin holds no finite value: (i_min, i_max, empty),
    each (B, M), indices into y's rows."""
    k = len(t)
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
    base = (np.arange(nb) * step)[:, None]
    # the padded tail never holds an extreme of a non-empty bin
    return np.minimum(base + i_min, k - 1), np.minimum(base + i_max, k - 1), nan.all(axis=1)


def envelope(t: np.ndarray, y: np.ndarray, bins: int = ENVELOPE_BINS) -> tuple[np.ndarray, np.ndarray]:
    """(t, y) of the min/max envelope of `y` (K,) or (K, M) over `t` (K,). With columns, `t` comes
    back (2B, M): each column's extremes sit at their own times. NaN only where a whole bin is NaN
    (a gap wider than a bin stays a gap)."""
    t = np.asarray(t)
    y = np.asarray(y)
    k = len(t)
    if k <= 2 * bins:
        return t, y
    i_min, i_max, empty = _bin_extremes(t, y, bins)
    nb = len(i_min)
    idx = np.stack([np.minimum(i_min, i_max), np.maximum(i_min, i_max)], axis=1).reshape(2 * nb, -1)  # time order
    y2 = y.reshape(k, -1)
    cols = np.arange(y2.shape[1])[None, :]
    yo = np.where(np.repeat(empty, 2, axis=0), np.nan, y2[idx, cols])
    to = t[idx]
    if y.ndim == 1:
        return to[:, 0], yo[:, 0]
    return to, yo.reshape(2 * nb, *y.shape[1:])


def envelope_bands(t: np.ndarray, y: np.ndarray, bins: int = ENVELOPE_BINS) -> list[list[np.ndarray]] | None:
    """The min/max envelope of each column of `y` (K,) or (K, M) over `t` (K,) as closed outlines:
    per column a list of (V, 2) vertex arrays, one per run of bins holding a finite value, each
    going along the bins' maxima (at the times they occur) and back along their minima. Filled
    and stroked, an outline covers what `envelope`'s zig-zag line covers (every extreme, a bin of
    NaN a gap), with a few thousand short edges instead of a thousand tall strokes (~3x cheaper for
    matplotlib to draw). None for a series of up to 2 * bins samples (draw it whole)."""
    t = np.asarray(t)
    y = np.asarray(y)
    k = len(t)
    if k <= 2 * bins:
        return None
    y2 = y.reshape(k, -1)
    if not np.isfinite(t).all():  # a sample without a time is not drawn (a line has a gap there)
        y2 = np.where(np.isfinite(t)[:, None], y2, np.nan)
    i_min, i_max, empty = _bin_extremes(t, y2, bins)
    out = []
    for j in range(y2.shape[1]):
        full = ~empty[:, j]
        d = np.diff(np.concatenate(([0], full.astype(np.int8), [0])))
        top = np.stack([t[i_max[:, j]], y2[i_max[:, j], j]], axis=1)
        bottom = np.stack([t[i_min[:, j]], y2[i_min[:, j], j]], axis=1)
        out.append(
            [
                np.concatenate([top[a:b], bottom[a:b][::-1]])
                for a, b in zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1))
            ]
        )
    return out


def plot_envelope(ax, t, y, labels=None, *, bins: int = ENVELOPE_BINS, **line_kw) -> list:
    """Draw `y` (K,) or (K, M) over `t` on `ax`, one line per column in matplotlib's colour cycle
    (`labels`: one per column, or None). A series of up to 2 * bins samples is plotted whole
    (`ax.plot`); a longer one as the filled and stroked outline of its envelope (envelope_bands),
    with an empty line of the same style carrying its label and colour (the legend shows a line,
    as before). Returns the lines."""
    from matplotlib.patches import PathPatch
    from matplotlib.path import Path as MplPath

    y = np.asarray(y)
    cols = y.reshape(len(y), -1)
    labels = [None] * cols.shape[1] if labels is None else list(labels)
    bands = envelope_bands(t, cols, bins)
    lines = []
    for j in range(cols.shape[1]):
        if bands is None:
            lines += ax.plot(t, cols[:, j], label=labels[j], **line_kw)
            continue
        (line,) = ax.plot([], [], label=labels[j], **line_kw)
        lines.append(line)
        runs = bands[j]
        if not runs:
            continue
        # each run closed by returning to its first vertex, not by CLOSEPOLY: a path of MOVETO and
        # LINETO only is simplified by matplotlib at drawing (as a line is; a closed one is not)
        verts = np.concatenate([np.concatenate([r, r[:1]]) for r in runs])
        codes = np.full(len(verts), MplPath.LINETO, dtype=MplPath.code_type)
        codes[np.cumsum([0] + [len(r) + 1 for r in runs[:-1]])] = MplPath.MOVETO
        color = line.get_color()
        band = PathPatch(MplPath(verts, codes), facecolor=color, edgecolor=color, lw=line.get_linewidth())
        band.set_zorder(line.get_zorder())
        # add_artist + update_datalim: add_patch computes the data limits vertex by vertex in Python
        ax.add_artist(band)
        ax.update_datalim(verts)
        ax._request_autoscale_view()
    return lines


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
