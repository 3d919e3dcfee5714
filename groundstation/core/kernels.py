"""numpy and scipy kernels called without their Python wrappers, for the per-tick core.

With a few UAVs a tick's arrays hold a handful of numbers, and the Python layer around a kernel
costs more than the kernel: scipy's `cdist` spends ~10 µs checking its arguments, `np.einsum`
and `np.count_nonzero` pass through numpy's dispatch wrappers. These are the very same kernels
(the same numbers, bit for bit), each falling back to the public function if a release moves it.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.distance import cdist

try:
    from scipy.spatial._distance_pybind import cdist_euclidean as _euclidean
    from scipy.spatial._distance_pybind import cdist_sqeuclidean as _sqeuclidean
except ImportError:  # pragma: no cover - a scipy without the pybind kernels
    _euclidean = _sqeuclidean = None

try:
    from numpy._core.multiarray import c_einsum as einsum  # what np.einsum calls (optimize=False)
    from numpy._core.multiarray import count_nonzero  # what np.count_nonzero(a) calls
except ImportError:  # pragma: no cover - a numpy that moved them
    einsum = np.einsum
    count_nonzero = np.count_nonzero

__all__ = ["count_nonzero", "einsum", "euclidean", "sqeuclidean"]


def euclidean(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """`cdist(a, b)`: (M, K) Euclidean distances between the rows of float64 arrays a and b."""
    return _euclidean(a, b) if _euclidean is not None else cdist(a, b)


def sqeuclidean(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """`cdist(a, b, "sqeuclidean")`: (M, K) squared distances between the rows of a and b."""
    return _sqeuclidean(a, b) if _sqeuclidean is not None else cdist(a, b, "sqeuclidean")
