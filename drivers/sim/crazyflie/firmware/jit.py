"""Kernels written once as plain Python and run either as they are or compiled by numba.

A module of scalar kernels (loops over UAVs, as the firmware's C) imports no numba; `compile_kernels`
makes numba copies of its functions (`cache=True`) that call one another compiled, and the plain
functions stay the module's own. numba's import (~0.4 s) and its first dispatch, which builds its
typing and target contexts and loads the cache (~1 s), are paid only by whoever asks for the compiled
kernels: the 1 kHz stabilizer always, the supervisor and the planner of a large fleet.
"""

from __future__ import annotations

import sys
import types


def numba_loaded() -> bool:
    """numba is imported in this process already (its import and first dispatch are paid): the compiled
    kernels then cost nothing extra to use (a campaign worker, a test run, a Crazyflie-model fleet)."""
    return "numba" in sys.modules


def compile_kernels(module, names: tuple[str, ...]) -> types.SimpleNamespace:
    """numba-compiled copies of `module`'s functions `names`, each calling the others' compiled copies
    (their globals are a copy of the module's with the compiled ones in place)."""
    from numba import njit

    glob = dict(vars(module))
    out = {}
    for name in names:
        f = getattr(module, name)
        copy = types.FunctionType(f.__code__, glob, f.__name__, f.__defaults__, f.__closure__)
        copy.__qualname__ = f.__qualname__
        copy.__module__ = f.__module__
        out[name] = glob[name] = njit(cache=True)(copy)
    return types.SimpleNamespace(**out)
