"""Fewer points for long time series, keeping what a figure shows: per bin (a fraction of a pixel
column) the minimum and the maximum at the times they occur, in time order. A spike of one
sample, a near-miss or a gap of a whole bin stays visible, where plain striding drops them.

At most 2 * bins points per line; a series of up to that many points is returned as it is (a
short run's figure is drawn from every sample).
"""

from __future__ import annotations

import numpy as np

ENVELOPE_BINS = 1000  # >= 1 bin per pixel column of every time axis drawn (at most ~850 px wide)


LEGEND_MAX_UAVS = 12  # more UAVs than this: one legend entry for all of them, not one each


def uav_labels(ax, names, **line_kw) -> list:
    """The legend labels of one line per UAV: their names for a team of up to LEGEND_MAX_UAVS;
    for a larger swarm none, and one entry standing for every UAV's line (an empty line drawn in
    grey with `line_kw`), since a hundred names would cover the plot."""
    if len(names) <= LEGEND_MAX_UAVS:
        return list(names)
    ax.plot([], [], color="0.45", label=f"{len(names)} UAVs, a line each", **line_kw)
    return [None] * len(names)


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


def _columns(y) -> np.ndarray:
    """y (K,) or (K, ...) as (K, M) (M may be 0)."""
    y = np.asarray(y)
    return y[:, None] if y.ndim == 1 else y.reshape(len(y), int(np.prod(y.shape[1:], dtype=np.int64)))


def _step(k: int, bins: int) -> int:
    return -(-k // bins)  # ceil: every bin but the last holds `step` samples


def _bin_extremes(y2: np.ndarray, step: int):
    """Per bin of `step` rows of y2 (L, M) (the last one shorter) the indices of the minimum and
    maximum of each column, and whether the bin holds no finite value: (i_min, i_max, empty),
    each (B, M), indices into y2's rows."""
    k = len(y2)
    nb = -(-k // step)
    pad = nb * step - k
    y2 = y2.astype(float, copy=False)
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
    y2 = y.reshape(k, -1)
    i_min, i_max, empty = _bin_extremes(y2, _step(k, bins))
    nb = len(i_min)
    idx = np.stack([np.minimum(i_min, i_max), np.maximum(i_min, i_max)], axis=1).reshape(2 * nb, -1)  # time order
    cols = np.arange(y2.shape[1])[None, :]
    yo = np.where(np.repeat(empty, 2, axis=0), np.nan, y2[idx, cols])
    to = t[idx]
    if y.ndim == 1:
        return to[:, 0], yo[:, 0]
    return to, yo.reshape(2 * nb, *y.shape[1:])


CHUNK_BINS = 64  # bins computed at once by envelope_bands from a function of rows


def envelope_bands(t: np.ndarray, y, bins: int = ENVELOPE_BINS) -> list[list[np.ndarray]] | None:
    """The min/max envelope of each column of `y` (K,) or (K, M) over `t` (K,) as closed outlines:
    per column a list of (V, 2) vertex arrays, one per run of bins holding a finite value, each
    going along the bins' maxima (at the times they occur) and back along their minima. Filled
    and stroked, an outline covers what `envelope`'s zig-zag line covers (every extreme, a bin of
    NaN a gap), with a few thousand short edges instead of a thousand tall strokes (~3x cheaper for
    matplotlib to draw). None for a series of up to 2 * bins samples (draw it whole).

    `y` may also be a function of a slice of rows returning those rows of y: it is then called
    CHUNK_BINS bins at a time, so that a long (K, M) series (45 pair distances of an hour at
    20 Hz: 26 MB, several temporaries) never exists at once; the bins are the same."""
    t = np.asarray(t)
    k = len(t)
    if k <= 2 * bins:
        return None
    whole = None if callable(y) else np.asarray(y)
    rows_of = y if whole is None else whole.__getitem__
    step = _step(k, bins)
    timed = np.isfinite(t)
    parts = []  # per chunk: global (i_min, i_max), their values, empty
    for r0 in range(0, k, step * CHUNK_BINS):
        rows = slice(r0, min(k, r0 + step * CHUNK_BINS))
        yc = _columns(rows_of(rows))
        if not timed[rows].all():  # a sample without a time is not drawn (a line has a gap there)
            yc = np.where(timed[rows, None], yc, np.nan)
        i_min, i_max, empty = _bin_extremes(yc, step)
        cols = np.arange(yc.shape[1])[None, :]
        parts.append((r0 + i_min, r0 + i_max, yc[i_min, cols], yc[i_max, cols], empty))
    i_min, i_max, lo, hi, empty = (np.concatenate(x) for x in zip(*parts))
    out = []
    for j in range(lo.shape[1]):
        d = np.diff(np.concatenate(([0], (~empty[:, j]).astype(np.int8), [0])))
        top = np.stack([t[i_max[:, j]], hi[:, j]], axis=1)
        bottom = np.stack([t[i_min[:, j]], lo[:, j]], axis=1)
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

    bands = envelope_bands(t, y, bins)
    if bands is None:
        y = y(slice(0, len(t))) if callable(y) else y
        cols = _columns(y)
        labels = [None] * cols.shape[1] if labels is None else list(labels)
        return [line for j in range(cols.shape[1]) for line in ax.plot(t, cols[:, j], label=labels[j], **line_kw)]
    labels = [None] * len(bands) if labels is None else list(labels)
    lines = []
    for j in range(len(bands)):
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
        # add_artist + update_datalim: add_patch computes the data limits vertex by vertex in
        # Python (the empty line above asked for the autoscaling, done when the figure is drawn)
        ax.add_artist(band)
        ax.update_datalim(verts)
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
