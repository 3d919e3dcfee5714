"""Checks across keys, run on a validated Config: UAV types exist, batteries, the fence holds the
altitude and the formation's ring, starting positions apart, mock faults and events, watchdog and
stale-target ordering, the target's profile. Also the formation's size: `controller.a: auto` and
the radius of the ring N UAVs settle on.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping

from groundstation.config.messages import bad_value, of, validate
from groundstation.config.schema import CONFIG_VERSION, Config, FaultsConfig, MockConfig
from groundstation.core.errors import ConfigError

AUTO_A_UAVS_PER_M2 = 25  # `controller.a: auto`: the paper's 1 m² up to 25 UAVs, then N / 25 m²


def auto_a_m2(n_uavs: int) -> float:
    """`controller.a: auto`. The formation's spacing shrinks as N grows (every UAV is pulled to the
    target, the neighbours push back), and grows with √a. Measured (`gs sim --uavs N --duration
    120`, default world): a = max(1, N / 25) m² keeps the closest pair at 0.52-0.54 m over the run
    for N = 25, 49 and 100, where a = 1 m² lets 100 UAVs pack to the collision distance."""
    return max(1.0, n_uavs / AUTO_A_UAVS_PER_M2)


def ring_radius_m(n_uavs: int, k1: float, k2: float, a: float) -> float:
    """Radius of the paper's equilibrium ring (eq. 14) for N UAVs evenly around a still target:
    k1 R² = (k2 / 2) Σ_j (a / r_j² - 1) r_j with r_j = 2 R sin(π j / N). Both sides are monotonic
    in R, so the root is unique; 0 for a single UAV."""
    if n_uavs < 2:
        return 0.0
    chords = [2 * math.sin(math.pi * j / n_uavs) for j in range(1, n_uavs)]
    inv, tot = sum(1 / c for c in chords), sum(chords)  # Σ (a / (c R)² - 1) c R = a/R Σ 1/c - R Σ c

    def f(r):
        return k1 * r * r - 0.5 * k2 * (a * inv / r - r * tot)

    lo, hi = 1e-9, 1.0
    if f(lo) >= 0:
        return lo
    while f(hi) < 0:
        hi *= 2
    # r f(r) = k1 r³ + (k2/2) Σc r² - (k2/2) a Σ1/c is convex and increasing for r > 0, so Newton's
    # method from hi (right of the root) falls monotonically onto it; it stops when a step no longer
    # moves r down, i.e. at the root to a few ulps (brentq's xtol 1e-13 answer, without importing
    # scipy.optimize: ~0.7 s of `gs sim`'s start).
    b, c = 0.5 * k2 * tot, 0.5 * k2 * a * inv
    r = hi
    for _ in range(200):
        g = (k1 * r + b) * r * r - c
        step = g / ((3 * k1 * r + 2 * b) * r)
        nxt = max(r - step, lo)
        if not nxt < r:
            break
        r = nxt
    return r


def check_config(cfg: Config, source) -> None:
    """Every check across keys, in the order a user meets them; raises ConfigError."""
    if cfg.version != CONFIG_VERSION:
        raise ConfigError(
            f"{of(source, 'version')}: version: {cfg.version!r} is not supported (this gs reads version {CONFIG_VERSION})"
        )
    _check_types(cfg, source)
    _check_fence(cfg, source)
    _check_ring_fits_fence(cfg, source)
    _check_names(cfg, source)
    _check_starts(cfg, source)
    _check_mock(cfg.mock, cfg, source)
    _check_timing(cfg, source)


def _check_types(cfg: Config, source) -> None:
    for name, u in cfg.uavs.items():
        if u.type not in cfg.uav_types:
            path = f"uavs.{name}.type"
            raise bad_value(source, path, u.type, f"is not one of {sorted(cfg.uav_types)}")
    for tname, t in cfg.uav_types.items():
        if t.battery_critical_v >= t.battery_warn_v:
            path = f"uav_types.{tname}.battery_critical_v"
            raise bad_value(source, path, t.battery_critical_v, f"must be below battery_warn_v ({t.battery_warn_v})")


def _check_fence(cfg: Config, source) -> None:
    fz = cfg.safety.fence
    if any(a >= b for a, b in zip(fz.min_m, fz.max_m)):
        raise ConfigError(
            f"{of(source, 'safety.fence')}: safety.fence: min_m {list(fz.min_m)} must be below max_m {list(fz.max_m)}"
        )
    if not fz.min_m[2] < cfg.controller.altitude_m < fz.max_m[2]:
        raise bad_value(
            source,
            "controller.altitude_m",
            cfg.controller.altitude_m,
            f"must lie inside the fence's z range ({fz.min_m[2]}, {fz.max_m[2]})",
        )


def _check_ring_fits_fence(cfg: Config, source) -> None:
    """The equilibrium ring must fit inside the fence's x-y extent (as grown by `auto_grow`, like
    safety.Fence does), or the fence would clamp the formation into itself."""
    c, fz = cfg.controller, cfg.safety.fence
    radius = ring_radius_m(len(cfg.uavs), c.k1, c.k2, c.a)
    lo, hi = list(fz.min_m[:2]), list(fz.max_m[:2])
    if fz.auto_grow and cfg.uavs:
        for ax in (0, 1):
            lo[ax] = min(lo[ax], min(u.initial_pos_m[ax] for u in cfg.uavs.values()) - 1.0)
            hi[ax] = max(hi[ax], max(u.initial_pos_m[ax] for u in cfg.uavs.values()) + 1.0)
    extent = min(high - low for low, high in zip(lo, hi))
    if 2 * radius >= extent:
        raise ConfigError(
            f"{of(source, 'safety.fence')}: safety.fence: x-y extent {extent:.2f} m is smaller than the "
            f"formation: {len(cfg.uavs)} UAVs settle on a ring of radius {radius:.2f} m "
            f"(controller.k1 {c.k1}, k2 {c.k2}, a {c.a}); widen the fence or lower controller.a"
        )


def _check_names(cfg: Config, source) -> None:
    for name in cfg.preflight.force:
        if name not in cfg.uavs:
            raise bad_value(source, "preflight.force", name, f"is not one of {list(cfg.uavs)}")
    f = cfg.failure
    if f.uav is not None and f.uav not in cfg.uavs:
        raise bad_value(source, "failure.uav", f.uav, f"is not one of {list(cfg.uavs)}")


def _check_starts(cfg: Config, source) -> None:
    pos = [(n, u.initial_pos_m) for n, u in cfg.uavs.items()]
    for i, (ni, pi) in enumerate(pos):
        for nj, pj in pos[i + 1 :]:
            d = math.dist(pi, pj)
            if d < cfg.safety.collision_distance_m:
                raise bad_value(
                    source,
                    f"uavs.{nj}.initial_pos_m",
                    list(pj),
                    f"is {d:.2f} m from {ni}; starting positions must be >= safety.collision_distance_m "
                    f"({cfg.safety.collision_distance_m}) apart",
                )


def _must_exceed(source, key: str, value: float, other_key: str, other: float) -> None:
    if value <= other:
        raise bad_value(source, key, value, f"must exceed {other_key} ({other})")


def _check_timing(cfg: Config, source) -> None:
    _must_exceed(
        source, "sim.watchdog_cutoff_s", cfg.sim.watchdog_cutoff_s, "sim.watchdog_level_s", cfg.sim.watchdog_level_s
    )
    from groundstation.core.profiles import resolve_profile  # local: profiles imports config's error only

    resolve_profile(cfg.target, source)
    _must_exceed(source, "target.stale_land_s", cfg.target.stale_land_s, "target.stale_hold_s", cfg.target.stale_hold_s)


def _check_mock(m: MockConfig, cfg: Config, source) -> None:
    """Per-UAV fault overrides and timed events: each value as the FaultsConfig key it sets."""
    base = dataclasses.asdict(m.faults)
    fault_keys = sorted(base)
    for name, spec in m.uavs.items():
        if not isinstance(spec, Mapping) or set(spec) - {"faults"}:
            raise bad_value(source, f"mock.uavs.{name}", spec, "must be a mapping with one key, faults")
        faults = spec.get("faults") or {}
        if not isinstance(faults, Mapping):
            raise bad_value(source, f"mock.uavs.{name}.faults", faults, "must be a mapping")
        for k, v in faults.items():  # one at a time: the first bad one in the file is named
            validate(FaultsConfig, {**base, k: v}, source, lambda p, name=name: f"mock.uavs.{name}.faults.{p}")
    for i, ev in enumerate(m.events):
        where = f"mock.events[{i}]"
        if ev.fault not in base:
            raise ConfigError(f"{of(source, where)}: {where}.fault: {ev.fault!r} is not one of {fault_keys}")
        if ev.uav is not None and ev.uav not in cfg.uavs and not ev.uav.startswith("cf"):
            raise ConfigError(f"{of(source, where)}: {where}.uav: {ev.uav!r} is not one of {list(cfg.uavs)}")
        validate(FaultsConfig, {**base, ev.fault: ev.value}, source, lambda p, where=where: f"{where}.value")
