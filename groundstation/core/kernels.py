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


def sqeuclidean(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """`cdist(a, b, "sqeuclidean")`: (M, K) squared distances between the rows of float64 arrays
    a (M, D) and b (K, D), summed over D in order (numpy's reduction of fewer than 8 terms is
    sequential, as cdist's loop is)."""
    d = a[:, None, :] - b[None, :, :]
    return _add_reduce(d * d, axis=2)


def euclidean(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """`cdist(a, b)`: (M, K) Euclidean distances between the rows of float64 arrays a and b."""
    return np.sqrt(sqeuclidean(a, b))
