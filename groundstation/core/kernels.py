"""numpy kernels called without their Python wrappers, and the distance matrices, for the per-tick core.

With a few UAVs a tick's arrays hold a handful of numbers, and the Python layer around a kernel
costs more than the kernel: `np.einsum` and `np.count_nonzero` pass through numpy's dispatch
wrappers; these are the very same kernels (the same numbers, bit for bit), each falling back to
the public function if a release moves it. The distance matrices are numpy, not scipy's `cdist`:
importing scipy.spatial costs ~0.4 s of every command's start (it pulls in scipy.sparse), and for
3-D rows both compute sqrt((dx² + dy²) + dz²) in that order, so the numbers are the same bit for
bit (tests/unit/test_tick_fast_paths.py compares them with cdist).
"""

from __future__ import annotations

import numpy as np

try:
    from numpy._core.multiarray import c_einsum as einsum  # what np.einsum calls (optimize=False)
    from numpy._core.multiarray import count_nonzero  # what np.count_nonzero(a) calls
except ImportError:  # pragma: no cover - a numpy that moved them
    einsum = np.einsum
    count_nonzero = np.count_nonzero

__all__ = ["count_nonzero", "einsum", "euclidean", "sqeuclidean"]


_add_reduce = np.add.reduce


# From this many pairs on, the squares are summed one coordinate at a time over whole (M, K) planes:
# the same additions in the same order, but no reduction over a length-D inner axis, which numpy runs
# slowly (at 100 UAVs 0.44 ms -> 0.03 ms; below ~16 x 16 pairs the extra calls cost more than they save).
_PLANES_MIN_PAIRS = 256


def sqeuclidean(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """`cdist(a, b, "sqeuclidean")`: (M, K) squared distances between the rows of float64 arrays
    a (M, D) and b (K, D), summed over D in order (numpy's reduction of fewer than 8 terms is
    sequential, as cdist's loop is: ((d0² + d1²) + d2²), also when summed plane by plane)."""
    if len(a) * len(b) >= _PLANES_MIN_PAIRS and a.shape[1] < 8:
        s = a[:, 0, None] - b[None, :, 0]
        s *= s
        for k in range(1, a.shape[1]):
            d = a[:, k, None] - b[None, :, k]
            d *= d
            s += d
        return s
    d = a[:, None, :] - b[None, :, :]
    return _add_reduce(d * d, axis=2)


def euclidean(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """`cdist(a, b)`: (M, K) Euclidean distances between the rows of float64 arrays a and b."""
    return np.sqrt(sqeuclidean(a, b))
