"""Shared fixtures. Tiers: tests/unit (pure, fast), tests/integration (full loop on the mock:
real cflib over loopback UDP, real websockets), tests/hardware (skipped unless GS_RADIO_URIS is set)."""

import logging

import pytest


@pytest.fixture(autouse=True)
def _quiet_logs(caplog):
    caplog.set_level(logging.WARNING)
    yield


@pytest.fixture
def default_config():
    from groundstation.config import load_config

    return load_config()


def pytest_sessionstart(session):
    """Compile the simulated Crazyflie's numba kernels once, here, into the shared cache: on a fresh
    clone the first compile takes about half a minute, and tests that start several `gs` processes at
    once (gs fly with its mock child) would each pay it, inside their timeouts."""
    import numpy as np

    from groundstation.config import load_config
    from gs_drivers.sim.crazyflie.model import CrazyflieFleet

    CrazyflieFleet(np.zeros((1, 3)), load_config().sim, np.random.default_rng(0))
