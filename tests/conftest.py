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
