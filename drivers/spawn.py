"""Starting child processes with multiprocessing's `spawn` (no fork: the parent has threads).

with main_not_reimported():
    process.start()
"""

from __future__ import annotations

import contextlib
import sys


@contextlib.contextmanager
def main_not_reimported():
    """Spawn re-runs a script's __main__ in the child unless it is guarded; the child needs nothing
    from it (its target lives in an importable module), so hide the script's path while the child starts."""
    main = sys.modules.get("__main__")
    path = getattr(main, "__file__", None)
    if main is None or path is None or getattr(main, "__spec__", None) is not None:
        yield
        return
    del main.__file__
    try:
        yield
    finally:
        main.__file__ = path
