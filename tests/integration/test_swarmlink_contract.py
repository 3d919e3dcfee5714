"""One SwarmLink contract, every backend: `sim://` (in-process, VirtualClock) and `udp://` (the cflib
driver over the simulated Crazyflies on loopback, RealClock). Deliberate gaps are listed in the
README's capability table, not skipped here."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import pytest

from groundstation.core.clock import RealClock, VirtualClock
from groundstation.core.interfaces import RunContext, SwarmLink
from groundstation.core.types import FailMode, SetpointBatch, SetpointKind
from gs_drivers.cflib.factory import open_cflib_swarm
from gs_drivers.sim.backend import open_sim_swarm
from gs_drivers.sim.crazyflie.mock import start_mock
from tests.integration._mock_helpers import CONNECT_TIMEOUT_S, mock_config, mock_shared

pytestmark = pytest.mark.integration

HEIGHT_M = 0.5
TICK_S = 0.05


@dataclass
class Backend:
    link: SwarmLink
    clock: object
    cfg: object
    true_positions: Callable[[], np.ndarray]


def _sim(cfg, refuse):
    clock = VirtualClock()
    ctx = RunContext(cfg, clock)
    link = open_sim_swarm({n: f"sim://{n}" for n in cfg.uav_names}, ctx)
    for n in refuse:
        link.refuse(n)
    return Backend(link, clock, cfg, link.true_positions), lambda: None


def _udp(cfg, refuse):
    if refuse:
        cfg = mock_config(len(cfg.uavs), [f"mock.uavs={{{n}: {{faults: {{refuse: true}}}}}}" for n in refuse])
    mock = start_mock(cfg, base_port=0)
    ctx = RunContext(cfg, RealClock(), mock_shared(mock))
    link = open_cflib_swarm(mock.uris, ctx)

    def cleanup():
        link.close()
        mock.stop()

    return Backend(link, ctx.clock, cfg, mock.true_positions), cleanup


@pytest.fixture(params=["sim", "udp"])
def backend(request):
    cleanups = []

    def make(n_uavs=3, refuse=()):
        cfg = mock_config(n_uavs)
        b, cleanup = (_sim if request.param == "sim" else _udp)(cfg, refuse)
        cleanups.append(cleanup)
        return b

    yield make
    for c in cleanups:
        c()


def _run(b: Backend, seconds: float, until=None, hold_m: np.ndarray | None = None, names=None) -> bool:
    """Tick at 20 Hz on the backend's clock (streaming `hold_m` if given) until `until(snapshot)`."""
    names = tuple(names or b.link.names)
    t = b.clock.now()
    for _ in range(int(round(seconds / TICK_S))):
        t += TICK_S
        b.clock.sleep_until(t)
        snap = b.link.read(b.clock.now())
        if hold_m is not None:
            z = np.zeros_like(hold_m)
            b.link.send(SetpointBatch(names, SetpointKind.FULL_STATE, hold_m, z, z))
        if until is not None and until(snap):
            return True
    return until is None


def _connected_and_flying(b: Backend) -> np.ndarray:
    assert b.link.connect(CONNECT_TIMEOUT_S) == {n: None for n in b.link.names}
    b.link.takeoff(b.link.names, HEIGHT_M, 1.0)
    assert _run(b, 4.0, until=lambda s: np.all(s.pos_m[:, 2] > HEIGHT_M - 0.08))
    hold = np.array([b.cfg.uavs[n].initial_pos_m for n in b.link.names], float)
    hold[:, 2] = HEIGHT_M
    return hold


def test_the_backend_implements_the_swarmlink_protocol(backend):
    b = backend()
    assert isinstance(b.link, SwarmLink)
    assert b.link.names == b.cfg.uav_names


def test_connect_then_read_gives_fresh_world_frame_estimates_at_the_configured_starts(backend):
    b = backend()
    assert b.link.connect(CONNECT_TIMEOUT_S) == {n: None for n in b.link.names}
    assert _run(b, 1.0, until=lambda s: np.all(np.isfinite(s.battery_v)))
    snap = b.link.read(b.clock.now())
    starts = np.array([b.cfg.uavs[n].initial_pos_m for n in b.link.names])
    assert snap.names == b.link.names and snap.pos_m.shape == (3, 3)
    assert np.allclose(snap.pos_m, starts, atol=0.03)
    assert np.all(snap.age_s >= 0) and np.all(snap.age_s < 0.3)
    assert np.all(snap.battery_v > 3.6) and not snap.is_flying.any() and not snap.is_locked.any()
    assert not snap.pos_m.flags.writeable
    assert set(b.link.health()) == set(b.link.names)


def test_takeoff_then_streamed_setpoints_move_the_uavs_and_land_brings_them_down(backend):
    b = backend()
    hold = _connected_and_flying(b)
    target = hold + (0.2, 0.0, 0.0)
    assert _run(b, 3.0, hold_m=target, until=lambda s: np.all(np.linalg.norm(s.pos_m - target, axis=1) < 0.05))
    assert np.allclose(b.true_positions(), target, atol=0.08)
    assert b.link.read(b.clock.now()).is_flying.all()
    b.link.land(b.link.names, 1.0)
    assert _run(b, 4.0, until=lambda s: np.all(s.pos_m[:, 2] < b.cfg.detection.landed_z_m))
    b.link.stop(b.link.names)


def test_a_refused_uav_is_reported_and_the_others_still_fly(backend):
    b = backend(refuse=("cf2",))
    result = b.link.connect(CONNECT_TIMEOUT_S)
    assert result["cf1"] is None and result["cf3"] is None and result["cf2"]
    b.link.takeoff(b.link.names, HEIGHT_M, 1.0)
    assert _run(b, 4.0, until=lambda s: np.all(s.pos_m[[0, 2], 2] > HEIGHT_M - 0.08))
    assert b.true_positions()[1, 2] == 0.0
    assert np.isinf(b.link.read(b.clock.now()).stamp_s[1])


def test_a_link_fault_freezes_that_uavs_stamp_and_nobody_elses(backend):
    b = backend()
    hold = _connected_and_flying(b)
    b.link.inject_fault("cf2", FailMode.LINK)
    stale = b.cfg.detection.stale_s
    assert _run(b, 2.0, hold_m=hold, until=lambda s: s.age_s[1] > stale)
    snap = b.link.read(b.clock.now())
    assert np.all(snap.age_s[[0, 2]] < stale)


def test_a_motor_fault_drops_the_uav_to_the_floor(backend):
    b = backend()
    hold = _connected_and_flying(b)
    b.link.inject_fault("cf1", FailMode.MOTORS)
    assert _run(b, 3.0, hold_m=hold, until=lambda s: s.pos_m[0, 2] < 0.05)
    assert b.true_positions()[0, 2] < 0.05 and np.all(b.true_positions()[1:, 2] > HEIGHT_M - 0.1)


def test_a_land_fault_lands_the_uav_although_the_mission_keeps_streaming(backend):
    b = backend()
    hold = _connected_and_flying(b)
    b.link.inject_fault("cf3", FailMode.LAND)
    landed = b.cfg.detection.landed_z_m
    assert _run(b, 5.0, hold_m=hold, until=lambda s: s.pos_m[2, 2] < landed)
    assert np.all(b.true_positions()[:2, 2] > HEIGHT_M - 0.1)


def test_emergency_stop_cuts_the_motors_and_latches(backend):
    b = backend()
    hold = _connected_and_flying(b)
    b.link.emergency_stop(("cf1",))
    assert _run(b, 3.0, hold_m=hold, until=lambda s: s.pos_m[0, 2] < 0.05 and s.is_locked[0])
    b.link.takeoff(("cf1",), HEIGHT_M, 1.0)
    assert not _run(b, 1.5, until=lambda s: s.pos_m[0, 2] > 0.1)  # latched until reboot
