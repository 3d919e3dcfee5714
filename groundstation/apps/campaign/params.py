"""What one randomized campaign run is: its draw, its `--set` overrides and how to fly it again.

Run i of a campaign with seed K draws everything from `numpy.random.default_rng([K, i])`, so a run
is reproducible alone from (K, i) and the campaign's tracking duration: `run_overrides(K, i, D)`
gives the exact `--set` list and `monte_carlo_run_config("K:i", D)` the Config that `gs sim` flies.
What a run draws (ranges in `RANGES`): N UAVs from 2 to 8 on the ground near the target start, at
least `MIN_START_SPACING_M` apart; a piecewise (v, ω) Turtlebot3 path within its limits that stays
inside the fence; Flow-deck noise and drift; packet loss and extra latency on every link; one UAV
failing at a random time in a random mode; the simulator's seed. Also the columns of runs.csv.
"""

from __future__ import annotations

import json
import math
import shlex
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from groundstation.config import Config, load_config
from groundstation.core.errors import ConfigError
from groundstation.core.types import FailMode

DEFAULT_DURATION_S = 60.0  # the default config's mission.duration_s: the campaign flies it unchanged
MIN_START_SPACING_M = 0.3  # issue 8: starting positions at least 0.3 m apart

# Every random range of a run, in one place (the report prints it).
RANGES: dict[str, Any] = {
    "n_uavs": (2, 8),  # inclusive
    "start_radius_m": (0.5, 1.8),  # annulus around the target's start where the UAVs sit
    "start_yaw_deg": (-180.0, 180.0),  # the target's initial heading
    "segment_s": (3.0, 12.0),  # duration of one (v, ω) segment of the target's path
    "v_m_s": (0.0, None),  # None: target.max_speed_m_s (Turtlebot3 Burger 0.22)
    "omega_rad_s": (None, None),  # None: ±target.max_omega_rad_s (2.84)
    "path_margin_m": 1.0,  # the target's path stays this far inside the fence (room for the ring)
    "est_noise_pos_m": (0.0, 0.01),  # default 0.003
    "est_drift_m_sqrt_s": (0.0, 0.01),  # default 0.002
    "loss": (0.0, 0.10),
    "latency_ms": (0.0, 50.0),
    "fail_at_frac": (0.2, 0.7),  # failure time as a fraction of the tracking duration
    "fail_modes": tuple(m.value for m in FailMode),
}

PARAM_COLUMNS = [
    "seed",
    "index",
    "sim_seed",
    "n_uavs",
    "duration_s",
    "loss",
    "latency_ms",
    "est_noise_pos_m",
    "est_drift_m_sqrt_s",
    "fail_uav",
    "fail_at_s",
    "fail_mode",
    "target_start_yaw_deg",
    "profile_segments",
    "profile",
    "start_positions",
]
OUTCOME_COLUMNS = [
    "collisions",
    "min_separation_m",
    "min_separation_pair",
    "min_separation_t_s",
    "centroid_error_rms_m",
    "tracking_error_rms_m",
    "tracking_error_p95_m",
    "converged_at_s",
    "failure_detected",
    "detection_s",
    "reconfiguration_s",
    "spurious_failures",
    "completed",
    "aborted_reason",
    "wall_s",
    "cpu_s",
    "error",
]
COLUMNS = PARAM_COLUMNS + OUTCOME_COLUMNS


# --- the draw ------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Base:
    """The configuration layers every run starts from (like `gs sim --scenario/--config/--set`)."""

    scenario: str | None = None
    file: str | None = None
    overrides: tuple[str, ...] = ()

    @classmethod
    def of(cls, base: Base | Mapping | None) -> Base:
        if base is None:
            return cls()
        if isinstance(base, Base):
            return base
        unknown = set(base) - {"scenario", "file", "overrides"}
        if unknown:
            raise ConfigError(f"campaign base: unknown key {sorted(unknown)[0]!r} (valid: file, overrides, scenario)")
        return cls(
            base.get("scenario"), str(base["file"]) if base.get("file") else None, tuple(base.get("overrides") or ())
        )

    def config(self, extra: Sequence[str] = ()) -> Config:
        return load_config(scenario=self.scenario, file=self.file, overrides=[*self.overrides, *extra])

    def snapshot(self) -> dict:
        """The merged YAML layers (default → scenario → file) as plain data, read once. Workers build
        every run from this, not from the files: a config file edited while a long campaign runs
        (or missing on a remote Dask worker) cannot change or break its runs."""
        from groundstation.config import config_dir, deep_merge, read_yaml, scenario_path

        data = read_yaml(config_dir() / "default.yaml")
        if self.scenario:
            data = deep_merge(data, read_yaml(scenario_path(self.scenario)))
        if self.file:
            data = deep_merge(data, read_yaml(Path(self.file)))
        return data

    def cli_args(self) -> list[str]:
        out = []
        if self.scenario:
            out += ["--scenario", self.scenario]
        if self.file:
            out += ["--config", self.file]
        for o in self.overrides:
            out += ["--set", o]
        return out


@dataclass(frozen=True)
class RunParams:
    """One randomized run: what was drawn, and the overrides that make it a Config."""

    seed: int
    index: int
    sim_seed: int
    duration_s: float
    starts_m: tuple[tuple[float, float], ...]  # x, y on the ground, per UAV cf1..cfN
    target_start_yaw_deg: float
    profile: tuple[tuple[float, float, float], ...]  # (v_m_s, omega_rad_s, duration_s)
    est_noise_pos_m: float
    est_drift_m_sqrt_s: float
    loss: float
    latency_ms: float
    fail_uav: str
    fail_at_s: float
    fail_mode: str
    extra: tuple[str, ...] = ()  # overrides applied after the draw (the break map's grid values)

    @property
    def n_uavs(self) -> int:
        return len(self.starts_m)

    @property
    def names(self) -> list[str]:
        return [f"cf{k + 1}" for k in range(self.n_uavs)]

    def overrides(self) -> list[str]:
        """The `--set` list that makes this run from its base (order matters: later wins)."""
        uavs = ", ".join(
            f"{n}: {{initial_pos_m: [{x:.3f}, {y:.3f}, 0.0]}}" for n, (x, y) in zip(self.names, self.starts_m)
        )
        prof = ", ".join(f"[{v:.3f}, {w:.3f}, {d:.1f}]" for v, w, d in self.profile)
        return [
            f"uavs={{{uavs}}}",
            f"target.start_yaw_deg={self.target_start_yaw_deg:.1f}",
            f"target.profile=[{prof}]",
            f"sim.seed={self.sim_seed}",
            f"sim.est_noise_pos_m={self.est_noise_pos_m:.5f}",
            f"sim.est_drift_m_sqrt_s={self.est_drift_m_sqrt_s:.5f}",
            f"mock.faults.loss={self.loss:.4f}",
            f"mock.faults.latency_ms={self.latency_ms:.1f}",
            f"failure.uav={self.fail_uav}",
            f"failure.at_s={self.fail_at_s:.2f}",
            f"failure.mode={self.fail_mode}",
            f"mission.duration_s={self.duration_s:g}",
            *self.extra,
        ]

    def row(self) -> dict:
        return {
            "seed": self.seed,
            "index": self.index,
            "sim_seed": self.sim_seed,
            "n_uavs": self.n_uavs,
            "duration_s": self.duration_s,
            "loss": self.loss,
            "latency_ms": self.latency_ms,
            "est_noise_pos_m": self.est_noise_pos_m,
            "est_drift_m_sqrt_s": self.est_drift_m_sqrt_s,
            "fail_uav": self.fail_uav,
            "fail_at_s": self.fail_at_s,
            "fail_mode": self.fail_mode,
            "target_start_yaw_deg": self.target_start_yaw_deg,
            "profile_segments": len(self.profile),
            "profile": json.dumps([list(r) for r in self.profile], separators=(",", ":")),
            "start_positions": json.dumps([list(p) for p in self.starts_m], separators=(",", ":")),
        }


def _round(x: float, nd: int) -> float:
    return float(round(float(x), nd))


def _unicycle_inside(profile, x0: float, y0: float, yaw0_rad: float, lo, hi, dt: float = 0.05) -> bool:
    """Does the robot, driven by `profile` from (x0, y0, yaw0), stay inside the box [lo, hi]?"""
    x, y, th = x0, y0, yaw0_rad
    for v, w, d in profile:
        steps = max(1, int(math.ceil(d / dt)))
        h = d / steps
        for _ in range(steps):
            x += v * math.cos(th) * h
            y += v * math.sin(th) * h
            th += w * h
            if not (lo[0] <= x <= hi[0] and lo[1] <= y <= hi[1]):
                return False
    return True


def _draw_starts(rng: np.random.Generator, n: int, centre: tuple[float, float]) -> list[tuple[float, float]]:
    """N starting positions, uniform over an annulus around the target's start, >= 0.3 m apart after
    rounding to the millimetre that the override text carries."""
    tx, ty = centre
    r_lo, r_hi = RANGES["start_radius_m"]
    starts: list[tuple[float, float]] = []
    while len(starts) < n:
        r = math.sqrt(rng.uniform(r_lo**2, r_hi**2))
        phi = rng.uniform(-math.pi, math.pi)
        p = (_round(tx + r * math.cos(phi), 3), _round(ty + r * math.sin(phi), 3))
        if all(math.dist(p, q) >= MIN_START_SPACING_M for q in starts):
            starts.append(p)
    return starts


def _draw_path(
    rng: np.random.Generator, cfg: Config, duration_s: float, run: str
) -> tuple[float, list[tuple[float, float, float]]]:
    """The target's initial yaw and path: (v, ω) segments covering the flight, within the TB3
    limits, redrawn until the path stays inside the fence with the margin."""
    tgt = cfg.target
    tx, ty = tgt.start_pos_m
    v_hi = tgt.max_speed_m_s
    w_hi = tgt.max_omega_rad_s
    fz = cfg.safety.fence
    m = RANGES["path_margin_m"]
    lo, hi = (fz.min_m[0] + m, fz.min_m[1] + m), (fz.max_m[0] - m, fz.max_m[1] - m)
    need_s = duration_s + cfg.mission.takeoff_duration_s + cfg.mission.land_duration_s + 5.0
    for _attempt in range(200):
        yaw = _round(rng.uniform(*RANGES["start_yaw_deg"]), 1)
        prof: list[tuple[float, float, float]] = []
        total = 0.0
        while total < need_s:
            d = _round(rng.uniform(*RANGES["segment_s"]), 1)
            v = min(_round(rng.uniform(0.0, v_hi), 3), v_hi)
            w = float(np.clip(_round(rng.uniform(-w_hi, w_hi), 3), -w_hi, w_hi))
            prof.append((v, w, d))
            total += d
        if _unicycle_inside(prof, tx, ty, math.radians(yaw), lo, hi):
            return yaw, prof
    raise ConfigError(  # pragma: no cover - needs a fence barely larger than the margin
        f"campaign: no target path inside the fence {list(fz.min_m)}..{list(fz.max_m)} "
        f"with a {m} m margin after 200 draws (run {run})"
    )


def draw_run(
    seed: int,
    index: int,
    duration_s: float = DEFAULT_DURATION_S,
    base: Base | Mapping | None = None,
    _cfg: Config | None = None,
) -> RunParams:
    """The parameters of run `index` of the campaign seeded `seed`: a pure function of its inputs."""
    if seed < 0 or index < 0:
        raise ConfigError(f"campaign: seed {seed!r} and index {index!r} must be >= 0")
    if not duration_s > 0:
        raise ConfigError(f"campaign: duration_s {duration_s!r} must be > 0")
    cfg = _cfg if _cfg is not None else Base.of(base).config()
    # Independent streams, so the fleet, the faults and the failure do not change with the tracking
    # duration (only the path's length and the failure time scale with it).
    r_fleet, r_path, r_faults, r_fail = (
        np.random.default_rng(s) for s in np.random.SeedSequence([int(seed), int(index)]).spawn(4)
    )
    n = int(r_fleet.integers(RANGES["n_uavs"][0], RANGES["n_uavs"][1] + 1))
    starts = _draw_starts(r_fleet, n, cfg.target.start_pos_m)
    yaw, prof = _draw_path(r_path, cfg, duration_s, f"{seed}:{index}")
    fail_at = _round(r_fail.uniform(*RANGES["fail_at_frac"]) * duration_s, 2)
    return RunParams(
        seed=int(seed),
        index=int(index),
        sim_seed=int(r_faults.integers(0, 2**31 - 1)),
        duration_s=float(duration_s),
        starts_m=tuple(starts),
        target_start_yaw_deg=yaw,
        profile=tuple(prof),
        est_noise_pos_m=_round(r_faults.uniform(*RANGES["est_noise_pos_m"]), 5),
        est_drift_m_sqrt_s=_round(r_faults.uniform(*RANGES["est_drift_m_sqrt_s"]), 5),
        loss=_round(r_faults.uniform(*RANGES["loss"]), 4),
        latency_ms=_round(r_faults.uniform(*RANGES["latency_ms"]), 1),
        fail_uav=f"cf{int(r_fail.integers(1, n + 1))}",
        fail_at_s=fail_at,
        fail_mode=str(r_fail.choice(RANGES["fail_modes"])),
    )


def parse_run_spec(spec: str) -> tuple[int, int]:
    """`SEED:INDEX` → (seed, index); raises ConfigError naming the bad text."""
    try:
        s, i = str(spec).split(":")
        seed, index = int(s), int(i)
    except ValueError:
        raise ConfigError(f"--monte-carlo-run: {spec!r} must look like SEED:INDEX (two integers >= 0)") from None
    if seed < 0 or index < 0:
        raise ConfigError(f"--monte-carlo-run: {spec!r} must look like SEED:INDEX (two integers >= 0)")
    return seed, index


def run_overrides(
    seed: int, index: int, duration_s: float = DEFAULT_DURATION_S, base: Base | Mapping | None = None
) -> list[str]:
    """The explicit `--set` list of run (seed, index), after the base's own overrides."""
    b = Base.of(base)
    return [*b.overrides, *draw_run(seed, index, duration_s, b).overrides()]


def monte_carlo_run_config(
    spec: str | tuple[int, int], duration_s: float | None = None, base: Base | Mapping | None = None
) -> Config:
    """The Config of one campaign run (`gs sim --monte-carlo-run SEED:INDEX`), ready for run_sim."""
    seed, index = parse_run_spec(spec) if isinstance(spec, str) else spec
    b = Base.of(base)
    p = draw_run(seed, index, DEFAULT_DURATION_S if duration_s is None else duration_s, b)
    return b.config(p.overrides())


def reproduce_commands(p: RunParams, base: Base | Mapping | None = None) -> dict[str, str]:
    """The two command lines that fly run p again: by its (seed, index), and fully explicit."""
    b = Base.of(base)
    short = ["gs", "sim", *b.cli_args(), "--monte-carlo-run", f"{p.seed}:{p.index}"]
    if p.duration_s != DEFAULT_DURATION_S:
        short += ["--duration", f"{p.duration_s:g}"]
    for o in p.extra:
        short += ["--set", o]
    explicit = ["gs", "sim", *b.cli_args()]
    for o in p.overrides():
        explicit += ["--set", o]
    return {"by_seed": shlex.join(short), "explicit": shlex.join(explicit)}


def config_from_snapshot(data: Mapping, overrides: Sequence[str]) -> Config:
    """A Config from `Base.snapshot()` data plus `--set` overrides, exactly as load_config layers them."""
    from groundstation.config import apply_override, build_config, parse_override

    d = dict(data)
    for text in overrides:
        parts, value = parse_override(text)
        d = apply_override(d, parts, value)
    return build_config(d, "<campaign snapshot> + --set", ("<campaign snapshot>", "--set"))
