"""The replay's post-filter without scipy: the same zero-phase Butterworth low-pass as
groundstation.core.filtering.butterworth_lowpass (scipy.signal's `butter` + `sosfiltfilt`), computed
with numpy's FFT, so that `gs replay` and its figure processes need not import scipy.signal
(~1.1 s of CPU in each process).

How: the designed filter is linear and time-invariant, so its forward pass is the convolution of
the input with its impulse response `h` (computed once from the same poles and zeros scipy's
`butter` places; it decays geometrically and is cut where it is below 1e-18 of its peak). The
edges are treated as sosfiltfilt treats them: the series is extended by odd reflection (its
`padlen`), the forward pass starts in the steady state of its first value (as if the input had
been that value for ever), the backward pass in the steady state of the forward output's last
value. The result equals sosfiltfilt's to rounding (about 1e-15 of the series' range; tested).
NaNs as in butterworth_lowpass: each finite stretch on its own, one not longer than `padlen` left
unfiltered. A filter whose impulse response would be longer than the series (a cutoff very close
to 0 Hz) is handed to butterworth_lowpass itself.
"""

from __future__ import annotations

import functools
import math

import numpy as np

from groundstation.core.errors import ConfigError

_TAIL = 1e-18  # the impulse response is cut where |h| stays below this fraction of its peak
# columns filtered at once: the FFTs' temporaries of an hour at 20 Hz stay ~5 MB and are reused
# (30 columns at once: ~18 MB each, a hundred MB of fresh memory to fault in); each column's
# numbers do not depend on its neighbours
_COLUMNS_AT_ONCE = 8


def _check(fs_hz: float, cutoff_hz: float, order: int) -> None:
    # the messages of core.filtering.butterworth_sos
    if not isinstance(order, (int, np.integer)) or order < 1:
        raise ConfigError(f"replay.filter_order: {order!r} must be an integer >= 1")
    if not 0 < cutoff_hz < fs_hz / 2:
        raise ConfigError(
            f"replay.cutoff_hz: {cutoff_hz!r} must be between 0 and half the sample rate ({fs_hz / 2:g} Hz)"
        )


def padlen(order: int) -> int:
    """sosfiltfilt's default edge padding for butter(order)'s second-order sections (an odd order
    has one first-order section, whose b2 and a2 are 0)."""
    return 3 * (2 * ((order + 1) // 2) + 1 - order % 2)


@functools.lru_cache(maxsize=16)
def impulse_response(fs_hz: float, cutoff_hz: float, order: int, max_len: int = 1 << 20) -> np.ndarray | None:
    """h[0..L) of the digital Butterworth low-pass (bilinear transform with pre-warping, unit DC
    gain, as scipy.signal.butter), or None if it does not decay below _TAIL within max_len."""
    n = int(order)
    k = np.arange(-n + 1, n, 2)
    poles_a = -np.exp(1j * np.pi * k / (2 * n))  # the analog prototype's, on the unit circle
    fs2 = 2.0 * fs_hz
    warped = fs2 * math.tan(math.pi * cutoff_hz / fs_hz)
    p = poles_a * warped
    poles = (fs2 + p) / (fs2 - p)
    r = float(np.max(np.abs(poles)))
    length = max(8, int(math.ceil(math.log(_TAIL) / math.log(r))) + 8) if r > 0 else 8
    if r >= 1 or length > max_len:
        return None
    # H(z) = g (1 + z^-1)^n / prod(1 - p z^-1): first the zeros (binomial FIR), then each pole
    h = np.zeros(length)
    h[: n + 1] = [math.comb(n, j) for j in range(n + 1)]
    for pole in poles:  # y[t] = x[t] + pole y[t-1], complex poles in conjugate pairs
        h = _one_pole(h, pole)
    h = np.real(h)
    return h / h.sum()  # unit DC gain (butter's gain normalisation)


def _one_pole(x: np.ndarray, pole: complex) -> np.ndarray:
    """y[t] = x[t] + pole * y[t-1] (y[-1] = 0), by a geometric-series convolution via FFT."""
    m = len(x)
    g = pole ** np.arange(m)
    size = _fft_size(2 * m)
    return np.fft.ifft(np.fft.fft(x, size) * np.fft.fft(g, size))[:m]


def _fft_size(n: int) -> int:
    """The smallest 2^a 3^b >= n (a fast length for numpy's FFT)."""
    best = 1 << (n - 1).bit_length()
    p3 = 1
    while p3 < best:
        p2 = p3 * (1 << max(0, (-(-n // p3) - 1).bit_length()))
        best = min(best, p2)
        p3 *= 3
    return best


def _causal(x: np.ndarray, h: np.ndarray) -> np.ndarray:
    """y[t] = x[0] + sum_j h[j] (x[t-j] - x[0]) along axis 0 (x before t=0 equal to x[0]: the
    steady state sosfilt_zi starts in), for every column of x (L, M)."""
    lx = len(x)
    base = x[:1]
    size = _fft_size(lx + len(h) - 1)
    rows = np.ascontiguousarray((x - base).T)  # each column contiguous (numpy's FFT is faster so)
    spec = np.fft.rfft(rows, size, axis=1)
    spec *= np.fft.rfft(h, size)
    return base + np.fft.irfft(spec, size, axis=1)[:, :lx].T


def _filtfilt(x: np.ndarray, h: np.ndarray, pad: int) -> np.ndarray:
    """sosfiltfilt(sos, x, axis=0) for (L, M) x with L > pad (see the module docstring)."""
    left = 2 * x[:1] - x[pad:0:-1]
    right = 2 * x[-1:] - x[-2 : -pad - 2 : -1]
    ext = np.concatenate([left, x, right])
    y = _causal(ext, h)
    z = _causal(y[::-1], h)[::-1]
    return z[pad : pad + len(x)]


def lowpass(x, fs_hz: float, cutoff_hz: float, order: int) -> np.ndarray:
    """Zero-phase Butterworth low-pass of `x` along axis 0: butterworth_lowpass's numbers (to
    rounding), without scipy (see the module docstring)."""
    _check(fs_hz, cutoff_hz, order)
    x = np.asarray(x, dtype=float)
    if x.shape[0] == 0:
        return x.copy()
    h = impulse_response(float(fs_hz), float(cutoff_hz), int(order), max_len=max(64, 4 * x.shape[0]))
    if h is None:
        from groundstation.core.filtering import butterworth_lowpass

        return butterworth_lowpass(x, fs_hz, cutoff_hz, order)
    pad = padlen(int(order))
    flat = x.reshape(x.shape[0], -1)
    out = flat.copy()
    if flat.shape[0] <= pad:  # too short for the edge padding: unfiltered
        return out.reshape(x.shape)
    finite = np.isfinite(flat)
    whole = finite.all(axis=0)
    cols = np.flatnonzero(whole)
    for c in range(0, len(cols), _COLUMNS_AT_ONCE):  # the finite columns a few at a time
        at = cols[c : c + _COLUMNS_AT_ONCE]
        out[:, at] = _filtfilt(flat[:, at], h, pad)
    for j in np.flatnonzero(~whole):  # each finite stretch of the others
        d = np.diff(np.concatenate(([0], finite[:, j].astype(np.int8), [0])))
        for a, b in zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1)):
            if b - a > pad:
                out[a:b, j] = _filtfilt(flat[a:b, j : j + 1], h, pad)[:, 0]
    return out.reshape(x.shape)
