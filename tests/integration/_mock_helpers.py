"""Helpers for the tests that fly simulated Crazyflies over real cflib on loopback."""

from __future__ import annotations

import os
import threading
import time

from groundstation.config import load_config

CONNECT_TIMEOUT_S = 10.0


def wait_until(predicate, timeout_s: float, poll_s: float = 0.005) -> bool:
    """Poll `predicate` until it is true or `timeout_s` passes; return whether it became true."""
    deadline = time.monotonic() + timeout_s
    while True:
        if predicate():
            return True
        if time.monotonic() >= deadline:
            return False
        time.sleep(poll_s)


def mock_shared(mock) -> dict:
    """`RunContext.shared` as groundstation.apps.hardware fills it for a run on this mock: the mock,
    and the fault injector through which the cflib driver makes `motors` and `link` faults real."""
    from gs_drivers.cflib.settings import FAULT_INJECTOR_KEY
    from gs_drivers.sim.crazyflie.mock_faults import MockFaults

    return {"mock": mock, FAULT_INJECTOR_KEY: MockFaults(mock)}


def mock_config(n_uavs: int = 3, overrides=()):
    """The default config with `n_uavs` UAVs at different starting places, deterministic seeds."""
    return load_config(uavs=n_uavs, overrides=["sim.seed=7", *overrides])


def open_raw_cf(uri: str, rw_cache: str | None = None, timeout_s: float = CONNECT_TIMEOUT_S):
    """A plain cflib Crazyflie, fully connected (all params read), or raise AssertionError."""
    from cflib.crazyflie import Crazyflie

    from gs_drivers.cflib.wire import init_cflib

    init_cflib()
    cf = Crazyflie(rw_cache=rw_cache)
    done = threading.Event()
    failure = []
    cf.fully_connected.add_callback(lambda uri: done.set())
    cf.connection_failed.add_callback(lambda uri, msg: (failure.append(msg), done.set()))
    cf.open_link(uri)
    if not done.wait(timeout_s) or failure:
        cf.close_link()
        raise AssertionError(f"cflib could not connect to {uri}: {failure or 'timeout'}")
    return cf


def group_gone(pgid: int, timeout_s: float) -> bool:
    """Wait until no process of group `pgid` is left; whether none is (within `timeout_s`)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        try:
            os.killpg(pgid, 0)
        except ProcessLookupError:
            return True
        time.sleep(0.1)
    return False
