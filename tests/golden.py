"""The Crazyflie firmware's golden data (shared/reference/firmware beside or above the checkout).

The product never reads it; tests do, and skip with the reason where it is absent (a user's clone).
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest


def _find() -> Path | None:
    for p in Path(__file__).resolve().parents:
        d = p / "shared" / "reference" / "firmware"
        if d.is_dir():
            return d
    return None


GOLDEN_DIR: Path | None = _find()


def golden_path(name: str) -> Path | None:
    """The file's path, or None where the golden data is absent."""
    return GOLDEN_DIR / name if GOLDEN_DIR is not None and (GOLDEN_DIR / name).is_file() else None


def load_golden(name: str) -> dict:
    """The parsed file, or skip the test saying the golden data is absent."""
    path = golden_path(name)
    if path is None:
        pytest.skip(f"firmware golden data {name} is absent (shared/reference/firmware)")
    return json.loads(path.read_text())
