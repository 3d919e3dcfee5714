"""Synthetic `TickRecord`s: a formation circling a moving target, for tests and benchmarks.

Pure (numpy only, seeded); nothing here flies or simulates physics. The values are plausible
(positions on a ring above a target on a circle, noise, a UAV that fails half-way, setpoints
with some UAVs missing) so that encoders, filters and figures see realistic data.
"""

from __future__ import annotations

import numpy as np

from groundstation.core.controller import ControlParams, control
from groundstation.core.records import Event, TickRecord
from groundstation.core.types import SetpointBatch, SetpointKind, SwarmSnapshot, TargetState, UavMode, frozen_array


def names_for(n: int) -> tuple[str, ...]:
    return tuple(f"cf{k + 1}" for k in range(n))


def synthetic_records(
    n_uav: int = 4,
    n_ticks: int = 200,
    rate_hz: float = 20.0,
    seed: int = 0,
    fail_at_tick: int | None = None,
    truth: bool = True,
    params: ControlParams | None = None,
):
    """Yield (TickRecord | Event) in mission order: a track phase with one failure event."""
    rng = np.random.default_rng(seed)
    names = names_for(n_uav)
    dt = 1.0 / rate_hz
    params = params or ControlParams(k1=1.0, k2=1.0, lam=1.5, a=1.0)
    fail_at = n_ticks // 2 if fail_at_tick is None else fail_at_tick
    for k in range(n_ticks):
        t = 100.0 + k * dt
        if k == fail_at:
            yield Event(t, "failure_detected", names[-1], f"{names[-1]} dropped out of the formation", "warning")
        yield _tick(rng, k, t, dt, names, fail_at, truth, params)
    yield Event(100.0 + n_ticks * dt, "landed", None, "all UAVs landed")


def _tick(rng, k: int, t: float, dt: float, names, fail_at: int, truth: bool, params: ControlParams) -> TickRecord:
    """Tick k (the random draws in a fixed order, so a seed always gives the same records)."""
    tp = np.array([np.cos(0.05 * k * dt), np.sin(0.05 * k * dt), 0.0])
    tv = 0.05 * np.array([-tp[1], tp[0], 0.0])
    ta = -0.0025 * np.array([tp[0], tp[1], 0.0])
    snap, modes, active = _swarm(rng, k, t, dt, names, tp, tv, fail_at)
    valid = k % 97 != 50
    target = TargetState(t, tp, tv, ta, age_s=float(rng.uniform(0, 0.1)), valid=valid, reason="" if valid else "stale")
    ctrl_pos = np.where(np.isfinite(snap.pos_m), snap.pos_m, 0.0)
    ctrl_vel = np.where(np.isfinite(snap.vel_m_s), snap.vel_m_s, 0.0)
    terms = control(ctrl_pos, ctrl_vel, active, tp, tv, ta, params) if k % 50 != 3 else None
    return TickRecord(
        tick=k,
        t_s=t,
        t_track_s=k * dt - 1.0,
        phase="takeoff" if k < 20 else "track",
        snapshot=snap,
        modes=modes,
        active=active,
        target=target,
        true_pos_m=(snap.pos_m + 0.002) if truth else None,
        target_true=TargetState(t, tp + 0.001, tv, ta, 0.0) if truth else None,
        ctrl_pos_m=ctrl_pos,
        ctrl_vel_m_s=ctrl_vel,
        terms=terms,
        setpoints=_setpoints(k, names, active, ctrl_pos, ctrl_vel, terms),
        lateness_s=float(rng.uniform(0, 0.002)),
        work_s=float(rng.uniform(0.0005, 0.003)),
    )


def _swarm(rng, k: int, t: float, dt: float, names, tp, tv, fail_at: int):
    """The snapshot (a noisy ring above the target; UAV 1 unheard for 5 ticks), modes and active."""
    n = len(names)
    ang = 2 * np.pi * np.arange(n) / n
    ring = 0.6 + 0.05 * np.sin(0.3 * k * dt)
    pos = tp + np.c_[ring * np.cos(ang), ring * np.sin(ang), np.full(n, 0.5)]
    pos = pos + rng.normal(0, 0.01, pos.shape)
    vel = np.tile(tv, (n, 1)) + rng.normal(0, 0.02, pos.shape)
    stamp = t - rng.uniform(0.0, 0.03, n)
    modes = [UavMode.TRACKING] * n
    active = np.ones(n, bool)
    if k >= fail_at:
        modes[-1] = UavMode.LANDING if k < fail_at + 20 else UavMode.LANDED
        active[-1] = False
    if k < 5:
        stamp[0] = -np.inf  # never heard from yet
        pos[0] = vel[0] = np.nan
    battery = 4.1 - 0.001 * k + rng.normal(0, 0.01, n)
    flags = [frozen_array(active, bool), frozen_array(np.zeros(n), bool), frozen_array(np.zeros(n), bool)]
    snap = SwarmSnapshot(
        t, names, frozen_array(pos), frozen_array(vel), frozen_array(stamp), frozen_array(battery), *flags
    )
    return snap, tuple(modes), active


def _setpoints(k: int, names, active, ctrl_pos, ctrl_vel, terms) -> SetpointBatch | None:
    """Full-state setpoints for the active UAVs; none on every 50th tick (+4)."""
    if k % 50 == 4:
        return None
    sent = [i for i in range(len(names)) if active[i]]
    acc = terms.u_m_s2[sent] if terms else np.zeros((len(sent), 3))
    return SetpointBatch(
        tuple(names[i] for i in sent),
        SetpointKind.FULL_STATE,
        ctrl_pos[sent] + 0.01,
        ctrl_vel[sent],
        acc,
        np.zeros(len(sent)),
    )
