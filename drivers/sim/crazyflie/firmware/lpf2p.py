"""The firmware's 2nd-order Butterworth low-pass (filter.c: lpf2pInit / lpf2pApply), in float32.

A filter is 7 consecutive float32 slots of a state array, starting at `off`:
b0, b1, b2, a1, a2 (coefficients) and the two delay elements. `lpf2p_init` sets the coefficients
and zeroes the delays; `lpf2p_reset_delays` only zeroes the delays (the firmware re-runs
lpf2pInit, which gives the same coefficients).
"""

from __future__ import annotations

import numpy as np
from numba import njit

LPF2P_WIDTH = 7
_B0, _B1, _B2, _A1, _A2, _D1, _D2 = 0, 1, 2, 3, 4, 5, 6

_PI = np.float32(np.pi)  # M_PI_F
_ONE = np.float32(1.0)
_TWO = np.float32(2.0)
_FOUR = np.float32(4.0)


@njit(cache=True)
def lpf2p_init(buf, off, sample_hz, cutoff_hz):
    """lpf2pInit: a cut-off <= 0 leaves the filter untouched, as the firmware does."""
    fs = np.float32(sample_hz)
    fc = np.float32(cutoff_hz)
    if fc <= np.float32(0.0):
        return
    fr = fs / fc
    ohm = np.tan(_PI / fr)
    cq = np.cos(_PI / _FOUR)
    c = _ONE + _TWO * cq * ohm + ohm * ohm
    b0 = ohm * ohm / c
    buf[off + _B0] = b0
    buf[off + _B1] = _TWO * b0
    buf[off + _B2] = b0
    buf[off + _A1] = _TWO * (ohm * ohm - _ONE) / c
    buf[off + _A2] = (_ONE - _TWO * cq * ohm + ohm * ohm) / c
    buf[off + _D1] = np.float32(0.0)
    buf[off + _D2] = np.float32(0.0)


@njit(cache=True)
def lpf2p_reset_delays(buf, off):
    buf[off + _D1] = np.float32(0.0)
    buf[off + _D2] = np.float32(0.0)


@njit(cache=True)
def lpf2p_apply(buf, off, sample):
    """lpf2pApply: one sample in, one out; a non-finite internal value restarts from the sample."""
    x = np.float32(sample)
    d1 = buf[off + _D1]
    d2 = buf[off + _D2]
    d0 = x - d1 * buf[off + _A1] - d2 * buf[off + _A2]
    if not np.isfinite(d0):
        d0 = x
    y = d0 * buf[off + _B0] + d1 * buf[off + _B1] + d2 * buf[off + _B2]
    buf[off + _D2] = d1
    buf[off + _D1] = d0
    return y
