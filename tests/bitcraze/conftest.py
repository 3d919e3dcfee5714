"""The tier that runs Bitcraze's own tools, unchanged, against the simulated Crazyflie.

    .venv/bin/python tools/bitcraze_tools.py install        # once: a separate venv under ~/.cache/gs/bitcraze
    .venv/bin/pytest -m bitcraze tests/bitcraze              # about 5 minutes

Every test here is marked `bitcraze` and skips, saying why, unless the tools are installed and the
run asked for the tier (`-m bitcraze`): the examples fly for minutes, too long for the default run.
"""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import pytest

_TOOLS = Path(__file__).resolve().parents[2] / "tools" / "bitcraze_tools.py"


def _load_tools():
    spec = importlib.util.spec_from_file_location("bitcraze_tools", _TOOLS)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # its dataclasses look their module up
    spec.loader.exec_module(module)
    return module


bitcraze_tools = _load_tools()


def pytest_configure(config):
    config.addinivalue_line("markers", "bitcraze: Bitcraze's cflib examples and cfclient against gs mock (opt-in)")


@pytest.fixture(autouse=True)
def _only_when_asked_and_installed(request):
    if "bitcraze" not in (request.config.option.markexpr or ""):
        pytest.skip("Bitcraze's tools tier: run it with -m bitcraze")
    missing = bitcraze_tools.installed()
    if missing:
        pytest.skip(missing)


@pytest.fixture
def tools():
    return bitcraze_tools


@pytest.fixture
def tools_mock():
    """One simulated Crazyflie on a free loopback port, fresh for each tool run."""
    mock = bitcraze_tools.start_mock_for_tools()
    yield mock
    mock.stop()
