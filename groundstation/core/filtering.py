"""The paper's post-filter: a zero-phase Butterworth low-pass for logged series.

`cutoff_hz` is the -3 dB point of the designed filter, which runs forward and backward
(`sosfiltfilt`), so the applied amplitude is 1/2 there. NaNs stay where they were: each finite
stretch is filtered on its own, and one too short for the edge padding is returned unfiltered.
"""

from __future__ import annotations

import numpy as np
from scipy import signal

from groundstation.core.errors import ConfigError


def butterworth_sos(fs_hz: float, cutoff_hz: float, order: int) -> np.ndarray:
    """Second-order sections of the designed (single-pass) low-pass filter."""
    if not isinstance(order, (int, np.integer)) or order < 1:
        raise ConfigError(f"replay.filter_order: {order!r} must be an integer >= 1")
    if not 0 < cutoff_hz < fs_hz / 2:
        raise ConfigError(
            f"replay.cutoff_hz: {cutoff_hz!r} must be between 0 and half the sample rate ({fs_hz / 2:g} Hz)"
        )
    return signal.butter(int(order), cutoff_hz, btype="low", fs=fs_hz, output="sos")


def _padlen(sos: np.ndarray) -> int:
    # sosfiltfilt's default edge padding
    return 3 * (2 * len(sos) + 1 - min((sos[:, 2] == 0).sum(), (sos[:, 5] == 0).sum()))


def _finite_runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """[start, stop) of each run of True in a 1-D mask."""
    d = np.diff(np.concatenate(([0], mask.astype(np.int8), [0])))
    return list(zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1)))


def butterworth_lowpass(x, fs_hz: float, cutoff_hz: float, order: int) -> np.ndarray:
    """Zero-phase Butterworth low-pass of `x` along axis 0 (see the module docstring)."""
    sos = butterworth_sos(fs_hz, cutoff_hz, order)
    x = np.asarray(x, dtype=float)
    if x.shape[0] == 0:
        return x.copy()
    flat = x.reshape(x.shape[0], -1)
    finite = np.isfinite(flat)
    pad = _padlen(sos)
    if finite.all() and flat.shape[0] > pad:
        return signal.sosfiltfilt(sos, x, axis=0)
    out = flat.copy()
    for j in range(flat.shape[1]):
        for a, b in _finite_runs(finite[:, j]):
            if b - a > pad:
                out[a:b, j] = signal.sosfiltfilt(sos, flat[a:b, j])
    return out.reshape(x.shape)
