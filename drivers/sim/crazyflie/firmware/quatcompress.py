"""The firmware's quaternion compression (quatcompress.h), re-implemented as numba kernels.

A unit quaternion (x, y, z, w) in 32 bits: bits 31-30 the index of the largest-magnitude element
(ties keep the lowest index), then for each other element in index order a sign bit (its sign XOR
the largest's) and a 9-bit magnitude, 511 * |q_i| / (1/sqrt 2) rounded, the first in the highest
bits. The decoder rebuilds the largest element as sqrtf(1 - sum of squares), always positive, so
it may return -q (the same rotation); zero elements of a q whose largest element was negative
come back as -0.0. cflib's `send_full_state_setpoint` sends such a word (cflib.utils.encoding),
the firmware decodes it into `setpoint.attitudeQuaternion` and logs `stateEstimateZ.quat` with it.
Arithmetic is float32 as in the firmware.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

_SQRT1_2 = np.float32(math.sqrt(0.5))  # (float)M_SQRT1_2
_MASK = 511  # (1 << 9) - 1
_MASK_F = np.float32(_MASK)
_HALF = np.float32(0.5)
_ONE = np.float32(1.0)


@njit(cache=True)
def quatcompress(q) -> int:
    """quatcompress: float32[4] (x, y, z, w) -> the 32-bit word (a Python int, 0 .. 2**32 - 1)."""
    i_largest = 0
    for i in range(1, 4):
        if abs(q[i]) > abs(q[i_largest]):
            i_largest = i
    negate = q[i_largest] < 0
    comp = i_largest
    for i in range(4):
        if i != i_largest:
            negbit = 1 if (q[i] < 0) != negate else 0
            mag = int(_MASK_F * (abs(q[i]) / _SQRT1_2) + _HALF)  # the unsigned store truncates
            comp = ((comp << 10) | (negbit << 9) | mag) & 0xFFFFFFFF
    return comp


@njit(cache=True)
def quatdecompress(comp, q):
    """quatdecompress: the 32-bit word -> q (float32[4], x, y, z, w) with its largest element >= 0."""
    i_largest = (comp >> 30) & 3
    sum_squares = np.float32(0.0)
    for i in range(3, -1, -1):
        if i != i_largest:
            mag = comp & _MASK
            negbit = (comp >> 9) & 1
            comp = comp >> 10
            v = _SQRT1_2 * np.float32(mag) / _MASK_F
            q[i] = -v if negbit == 1 else v
            sum_squares += q[i] * q[i]
    q[i_largest] = np.float32(math.sqrt(_ONE - sum_squares))


def quat_xyzw_from_word(comp: int) -> tuple[float, float, float, float]:
    """The quaternion the firmware decodes from a compressed word, as Python floats (x, y, z, w)."""
    q = np.zeros(4, np.float32)
    quatdecompress(int(comp) & 0xFFFFFFFF, q)
    return float(q[0]), float(q[1]), float(q[2]), float(q[3])
