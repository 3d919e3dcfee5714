"""The Crazyflie firmware's flight algorithms, re-implemented in our own code from reading its source.

Pure numeric code (numpy, numba), no I/O: the stabilizer's controllers (PID cascade, Mellinger),
power distribution and motors, a rigid-body quadrotor, the high-level planner, the commander and
the supervisor. `layout` fixes the packed arrays they exchange. Tests compare these modules with
golden data computed by the firmware's own C code. Imports nothing of the project but `layout`.

numba's on-disk cache keys each kernel on its own file only: a kernel that inlines a function of
another module (the stabilizer calls the PID and Mellinger) would keep a stale build after that
module changes. So the cache lives in a folder named by a hash of this package's sources
(~/.cache/gs/numba/<hash>, or the temp folder where home is not writable), unless NUMBA_CACHE_DIR
is set. It also keeps compiled files out of a read-only install.
"""

from __future__ import annotations

import hashlib
import os
import sys
import tempfile
from pathlib import Path


def _cache_dir() -> str:
    digest = hashlib.sha1()
    for f in sorted(Path(__file__).parent.glob("*.py")):
        digest.update(f.name.encode() + f.read_bytes())
    tag = digest.hexdigest()[:16]
    home = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache")
    for base in (home / "gs" / "numba", Path(tempfile.gettempdir()) / "gs-numba"):
        try:
            (base / tag).mkdir(parents=True, exist_ok=True)
            if os.access(base / tag, os.W_OK):
                return str(base / tag)
        except OSError:
            continue
    return ""


if not os.environ.get("NUMBA_CACHE_DIR"):
    _dir = _cache_dir()
    if _dir:
        os.environ["NUMBA_CACHE_DIR"] = _dir  # read when numba is imported (and by child processes)
        if "numba" in sys.modules:  # already imported by someone else: tell its config too
            sys.modules["numba"].config.CACHE_DIR = _dir
