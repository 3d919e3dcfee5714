"""Monte Carlo campaign and break map: many randomized `gs sim` missions in parallel, one report.

Owns the draw of a randomized run, its expression as `--set` overrides, the parallel execution
(local process pool by default, Dask distributed as an option), `runs.csv`, the report
(`report.md`, `report.json`, `figures/min_separation.png`) and the break map (a grid sweep of
gains/limits/link faults, `figures/break_map.png`).

Run i of a campaign with seed K draws everything from `numpy.random.default_rng([K, i])`, so a run
is reproducible alone from (K, i) and the campaign's tracking duration: `run_overrides(K, i, D)`
gives the exact `--set` list and `monte_carlo_run_config("K:i", D)` the Config that `gs sim` flies.
What a run draws (ranges in `RANGES`): N UAVs from 2 to 8 on the ground near the target start, at
least `MIN_START_SPACING_M` apart; a piecewise (v, ω) Turtlebot3 path within its limits that stays
inside the fence; Flow-deck noise and drift; packet loss and extra latency on every link; one UAV
failing at a random time in a random mode; the simulator's seed.
"""

from __future__ import annotations

import concurrent.futures as cf
import csv
import dataclasses
import importlib.util
import json
import logging
import math
import os
import shlex
import subprocess
import sys
import time
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TextIO

import numpy as np

from groundstation.config import Config, load_config
from groundstation.core.errors import ConfigError, GsError
from groundstation.core.types import FailMode

log = logging.getLogger(__name__)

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
    tgt = cfg.target
    tx, ty = tgt.start_pos_m
    n = int(r_fleet.integers(RANGES["n_uavs"][0], RANGES["n_uavs"][1] + 1))

    # Starting positions: uniform over an annulus around the target's start, >= 0.3 m apart after
    # rounding to the millimetre that the override text carries.
    r_lo, r_hi = RANGES["start_radius_m"]
    starts: list[tuple[float, float]] = []
    while len(starts) < n:
        r = math.sqrt(r_fleet.uniform(r_lo**2, r_hi**2))
        phi = r_fleet.uniform(-math.pi, math.pi)
        p = (_round(tx + r * math.cos(phi), 3), _round(ty + r * math.sin(phi), 3))
        if all(math.dist(p, q) >= MIN_START_SPACING_M for q in starts):
            starts.append(p)

    # The target's path: (v, ω) segments covering the flight, within the TB3 limits and the fence.
    v_hi = tgt.max_speed_m_s
    w_hi = tgt.max_omega_rad_s
    fz = cfg.safety.fence
    m = RANGES["path_margin_m"]
    lo, hi = (fz.min_m[0] + m, fz.min_m[1] + m), (fz.max_m[0] - m, fz.max_m[1] - m)
    need_s = duration_s + cfg.mission.takeoff_duration_s + cfg.mission.land_duration_s + 5.0
    for _attempt in range(200):
        yaw = _round(r_path.uniform(*RANGES["start_yaw_deg"]), 1)
        prof: list[tuple[float, float, float]] = []
        total = 0.0
        while total < need_s:
            d = _round(r_path.uniform(*RANGES["segment_s"]), 1)
            v = min(_round(r_path.uniform(0.0, v_hi), 3), v_hi)
            w = float(np.clip(_round(r_path.uniform(-w_hi, w_hi), 3), -w_hi, w_hi))
            prof.append((v, w, d))
            total += d
        if _unicycle_inside(prof, tx, ty, math.radians(yaw), lo, hi):
            break
    else:  # pragma: no cover - needs a fence barely larger than the margin
        raise ConfigError(
            f"campaign: no target path inside the fence {list(fz.min_m)}..{list(fz.max_m)} "
            f"with a {m} m margin after 200 draws (run {seed}:{index})"
        )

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


# --- one run ---------------------------------------------------------------------------------------


def config_from_snapshot(data: Mapping, overrides: Sequence[str]) -> Config:
    """A Config from `Base.snapshot()` data plus `--set` overrides, exactly as load_config layers them."""
    from groundstation.config import apply_override, build_config, parse_override

    d = dict(data)
    for text in overrides:
        parts, value = parse_override(text)
        d = apply_override(d, parts, value)
    return build_config(d, "<campaign snapshot> + --set", ("<campaign snapshot>", "--set"))


def _quiet_worker() -> None:
    """Worker processes: the mission's per-event warnings of thousands of runs help nobody; the rows
    carry the outcome. (Only ever called inside a worker process.)"""
    for name in ("groundstation", "gs_drivers", "gs"):
        logging.getLogger(name).setLevel(logging.ERROR)


def execute_run(task: Mapping) -> dict:
    """Fly one run (a task from `_task`) and return its CSV row. Never raises: a run that fails to
    build or fly is a row with `error` set, so one bad run cannot sink a campaign."""
    from groundstation.analysis.metrics import summarize
    from groundstation.apps.runner import run_sim

    if task.get("quiet"):
        _quiet_worker()
    p: RunParams = task["params"]
    row = {**p.row(), **{k: None for k in OUTCOME_COLUMNS}, **task.get("tags", {})}
    t0 = time.perf_counter()
    try:
        b = Base.of(task["base"])
        ov = [*b.overrides, *p.overrides()]
        cfg = (
            config_from_snapshot(task["snapshot"], ov) if task.get("snapshot") is not None else b.config(p.overrides())
        )
        result, trace = run_sim(cfg)
        s = summarize(trace.arrays(), cfg)
    except Exception as exc:  # noqa: BLE001 - recorded in the row, counted in the report
        log.error("run %d:%d failed: %s: %s", p.seed, p.index, type(exc).__name__, exc)
        row.update(error=f"{type(exc).__name__}: {exc}", completed=False, wall_s=time.perf_counter() - t0)
        return row
    ms = s["min_separation_m"]
    track_err = tracking_error(trace.arrays())
    injected = [f for f in s["failures"] if f["t_fail_s"] is not None and f["uav"] == p.fail_uav]
    f = injected[0] if injected else None
    detected = bool(f and f["t_detected_s"] is not None)
    row.update(
        collisions=len(s["collisions"]),
        min_separation_m=ms["distance_m"],
        min_separation_pair="-".join(ms["pair"]) if ms["pair"] else None,
        min_separation_t_s=ms["t_s"],
        centroid_error_rms_m=s["centroid_error_rms_m"],
        tracking_error_rms_m=track_err[0],
        tracking_error_p95_m=track_err[1],
        converged_at_s=s["converged_at_s"],
        failure_detected=detected,
        detection_s=(f["t_detected_s"] - f["t_fail_s"]) if detected else None,
        reconfiguration_s=(f["t_reconverged_s"] - f["t_detected_s"])
        if detected and f["t_reconverged_s"] is not None
        else None,
        spurious_failures=sum(1 for x in s["failures"] if x["t_fail_s"] is None),
        completed=bool(result.completed),
        aborted_reason=result.aborted_reason,
        wall_s=time.perf_counter() - t0,
    )
    return row


TRACK_SKIP_S = 10.0  # tracking error counts from here on (after the approach from the ground)


def tracking_error(a) -> tuple[float | None, float | None]:
    """(rms, p95) of the formation centre's x-y distance to the true target over the tracking phase
    from TRACK_SKIP_S on, failures included: unlike summary's centroid_error_rms_m (settled part only)
    it exists for every run, even one that never meets the strict convergence test."""
    from groundstation.analysis.metrics import track_time

    t = track_time(a)
    act = a.active
    cnt = act.sum(axis=1)
    tgt = np.where(np.isfinite(a.target_true_pos_m), a.target_true_pos_m, a.target_pos_m)
    with np.errstate(invalid="ignore", divide="ignore"):
        cen = np.where(act[..., None], a.best_pos_m, 0.0).sum(axis=1) / cnt[:, None]
    err = np.linalg.norm(cen[:, :2] - tgt[:, :2], axis=1)
    sel = (a.phase == "track") & (t >= TRACK_SKIP_S) & (cnt > 0) & np.isfinite(err)
    if not sel.any():
        return None, None
    e = err[sel]
    return float(np.sqrt(np.mean(e**2))), float(np.percentile(e, 95))


def _task(p: RunParams, base: Base, quiet: bool, tags: Mapping | None = None, snapshot: Mapping | None = None) -> dict:
    return {"params": p, "base": base, "quiet": quiet, "tags": dict(tags or {}), "snapshot": snapshot}


# --- execution -------------------------------------------------------------------------------------


class TextProgress:
    """A rate-limited one-line progress bar on `stream` (tqdm's, if tqdm happens to be installed).
    On a terminal it redraws in place at most every `interval_s`; otherwise it writes a line at
    most every `line_interval_s` (logs stay short)."""

    def __init__(
        self,
        total: int,
        stream: TextIO | None,
        label: str = "runs",
        interval_s: float = 0.25,
        line_interval_s: float = 15.0,
    ):
        self.total, self.stream, self.label = total, stream, label
        self.done, self.t0, self._last = 0, time.monotonic(), -math.inf
        self.tty = bool(stream is not None and getattr(stream, "isatty", lambda: False)())
        self.interval_s = interval_s if self.tty else line_interval_s
        self._tqdm = None
        if stream is not None and importlib.util.find_spec("tqdm") is not None:
            from tqdm import tqdm  # optional; never a dependency

            self._tqdm = tqdm(total=total, file=stream, unit="run", desc=label)

    def update(self, n: int = 1, note: str = "") -> None:
        self.done += n
        if self.stream is None:
            return
        if self._tqdm is not None:
            self._tqdm.update(n)
            if note:
                self._tqdm.set_postfix_str(note, refresh=False)
            return
        now = time.monotonic()
        if now - self._last < self.interval_s and self.done < self.total:
            return
        self._last = now
        self.stream.write(("\r" if self.tty else "") + self.render(now, note) + ("" if self.tty else "\n"))
        self.stream.flush()

    def render(self, now: float | None = None, note: str = "") -> str:
        now = time.monotonic() if now is None else now
        el = now - self.t0
        frac = self.done / self.total if self.total else 1.0
        width = 30
        fill = int(round(frac * width))
        rate = self.done / el if el > 0 else 0.0
        eta = (self.total - self.done) / rate if rate > 0 else math.inf
        eta_txt = f"{int(eta // 60)}m{int(eta % 60):02d}s" if math.isfinite(eta) else "?"
        return (
            f"{self.label} [{'#' * fill}{'.' * (width - fill)}] {self.done}/{self.total} "
            f"{rate:.2f}/s eta {eta_txt}" + (f" {note}" if note else "")
        )

    def close(self) -> None:
        if self._tqdm is not None:
            self._tqdm.close()
        elif self.stream is not None and self.tty:
            self.stream.write("\n")
            self.stream.flush()


def _dask_client(executor: str, jobs: int):
    """(client, cluster or None) for `dask` (a LocalCluster on 127.0.0.1) or `dask://HOST:PORT`."""
    try:
        from dask.distributed import Client, LocalCluster
    except ImportError:
        raise GsError("executor 'dask' needs Dask distributed: pip install 'gs[dask]'") from None
    if executor == "dask":
        cluster = LocalCluster(
            n_workers=jobs, threads_per_worker=1, processes=True, host="127.0.0.1", dashboard_address=None
        )
        return Client(cluster), cluster
    addr = executor.split("://", 1)[1]
    if not addr:
        raise ConfigError(f"--executor: {executor!r} must be dask or dask://HOST:PORT")
    return Client(f"tcp://{addr}"), None


def execute(
    tasks: Sequence[Mapping],
    jobs: int | None = None,
    executor: str = "process",
    progress: TextIO | None = None,
    label: str = "runs",
) -> list[dict]:
    """Run every task (see `execute_run`) on `executor` and return the rows in task order.
    executor: `process` (a local process pool of `jobs` workers, the default), `serial` (this
    process), `dask` (a Dask LocalCluster of `jobs` workers bound to 127.0.0.1), or
    `dask://HOST:PORT` (an existing Dask scheduler; its workers need gs installed)."""
    jobs = int(jobs or os.cpu_count() or 1)
    if jobs < 1:
        raise ConfigError(f"--jobs: {jobs!r} must be >= 1")
    bar = TextProgress(len(tasks), progress, label)
    rows: list[dict | None] = [None] * len(tasks)
    collisions = 0

    def done(k: int, row: dict) -> None:
        nonlocal collisions
        rows[k] = row
        collisions += int(row.get("collisions") or 0)
        bar.update(1, f"collisions {collisions}")

    try:
        if executor == "serial":
            for k, t in enumerate(tasks):
                done(k, execute_run(t))
        elif executor == "process":
            with cf.ProcessPoolExecutor(max_workers=jobs, initializer=_quiet_worker) as pool:
                futs = {pool.submit(execute_run, t): k for k, t in enumerate(tasks)}
                for fut in cf.as_completed(futs):
                    done(futs[fut], fut.result())
        elif executor == "dask" or executor.startswith("dask://"):
            client, cluster = _dask_client(executor, jobs)
            try:
                from dask.distributed import as_completed

                futs = client.map(execute_run, list(tasks), pure=False)
                index = {f.key: k for k, f in enumerate(futs)}
                for fut in as_completed(futs):
                    done(index[fut.key], fut.result())
            finally:
                client.close()
                if cluster is not None:
                    cluster.close()
        else:
            raise ConfigError(f"--executor: {executor!r} is not one of process, serial, dask, dask://HOST:PORT")
    finally:
        bar.close()
    return rows  # type: ignore[return-value]


# --- the campaign ----------------------------------------------------------------------------------


def _git_commit() -> str | None:
    """The code a campaign ran: short commit, with `+dirty` if tracked files had local edits."""
    root = Path(__file__).resolve().parents[2]
    try:
        head = subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"], cwd=root, capture_output=True, text=True, timeout=5
        ).stdout.strip()
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no"],
            cwd=root,
            capture_output=True,
            text=True,
            timeout=5,
        ).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return None
    return (head + ("+dirty" if dirty else "")) or None


_INT_COLS = {"seed", "index", "sim_seed", "n_uavs", "profile_segments", "collisions", "spurious_failures", "panel"}
_BOOL_COLS = {"failure_detected", "completed"}
_STR_COLS = {
    "fail_uav",
    "fail_mode",
    "profile",
    "start_positions",
    "min_separation_pair",
    "aborted_reason",
    "error",
    "x_key",
    "y_key",
}


def read_csv(path: str | Path) -> list[dict]:
    """runs.csv back into typed rows (empty cells → None)."""
    out = []
    with open(path, newline="") as fh:
        for raw in csv.DictReader(fh):
            row: dict[str, Any] = {}
            for k, v in raw.items():
                if v == "":
                    row[k] = None
                elif k in _INT_COLS:
                    row[k] = int(v)
                elif k in _BOOL_COLS:
                    row[k] = v == "True"
                elif k in _STR_COLS:
                    row[k] = v
                else:
                    row[k] = float(v)
            out.append(row)
    return out


def rebuild_report(out_dir: str | Path, base: Base | Mapping | None = None, worst: int = 10) -> dict:
    """Rewrite report.md/json and the figure from DIR/runs.csv (keeps report.json's run metadata)."""
    out = Path(out_dir)
    rows = read_csv(out / "runs.csv")
    old = json.loads((out / "report.json").read_text()) if (out / "report.json").is_file() else {}
    b = Base.of(base if base is not None else old.get("base"))
    cfg0 = b.config()
    params = [draw_run(r["seed"], r["index"], r["duration_s"], b, _cfg=cfg0) for r in rows]
    meta = {k: old.get(k) for k in ("runs", "seed", "duration_s", "jobs", "executor", "wall_s", "commit")}
    meta.update(
        runs=len(rows),
        seed=rows[0]["seed"],
        duration_s=rows[0]["duration_s"],
        base={"scenario": b.scenario, "file": b.file, "overrides": list(b.overrides)},
    )
    report = campaign_report(rows, params, b, cfg0, meta, worst)
    return _write_report(out, rows, report, cfg0)


def write_csv(path: Path, rows: Iterable[Mapping], columns: Sequence[str]) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(columns), extrasaction="ignore")
        w.writeheader()
        for r in rows:
            w.writerow({k: ("" if r.get(k) is None else r.get(k)) for k in columns})
    return path


def _stats(values) -> dict | None:
    x = np.array([v for v in values if v is not None and np.isfinite(v)], float)
    if not len(x):
        return None
    q = np.percentile(x, [1, 5, 50, 95, 99])
    return {
        "n": int(len(x)),
        "min": float(x.min()),
        "p1": float(q[0]),
        "p5": float(q[1]),
        "median": float(q[2]),
        "mean": float(x.mean()),
        "p95": float(q[3]),
        "p99": float(q[4]),
        "max": float(x.max()),
    }


def _write_report(out: Path, rows: list[dict], report: dict, cfg0) -> dict:
    """report.json, report.md and the separation figure, for a campaign run or rebuilt from its CSV."""
    (out / "figures").mkdir(parents=True, exist_ok=True)
    plot_min_separation(
        rows, out / "figures" / "min_separation.png", cfg0.safety.collision_distance_m, cfg0.safety.min_separation_m
    )
    (out / "report.json").write_text(json.dumps(report, indent=2, default=str) + "\n")
    (out / "report.md").write_text(report_markdown(report))
    return report


def run_campaign(
    runs: int,
    seed: int = 1,
    jobs: int | None = None,
    out_dir: str | Path = "campaign",
    base: Base | Mapping | None = None,
    executor: str = "process",
    progress: TextIO | None = sys.stderr,
    duration_s: float = DEFAULT_DURATION_S,
    worst: int = 10,
) -> dict:
    """Fly `runs` randomized runs (indices 0..runs-1 of campaign `seed`) and write DIR/runs.csv,
    DIR/report.md, DIR/report.json and DIR/figures/min_separation.png. Returns the report dict."""
    if runs < 1:
        raise ConfigError(f"--monte-carlo: {runs!r} must be >= 1 run")
    b = Base.of(base)
    out = Path(out_dir)
    cfg0 = b.config()
    params = [draw_run(seed, i, duration_s, b, _cfg=cfg0) for i in range(runs)]
    snap = b.snapshot()
    tasks = [_task(p, b, quiet=executor != "serial", snapshot=snap) for p in params]
    jobs = int(jobs or os.cpu_count() or 1)
    log.info(
        "campaign: %d runs, seed %d, %g s tracking, %d jobs on %s -> %s", runs, seed, duration_s, jobs, executor, out
    )
    wall0 = time.perf_counter()
    rows = execute(tasks, jobs, executor, progress, "monte-carlo")
    wall = time.perf_counter() - wall0
    write_csv(out / "runs.csv", rows, COLUMNS)
    report = campaign_report(
        rows,
        params,
        b,
        cfg0,
        {
            "runs": runs,
            "seed": seed,
            "duration_s": duration_s,
            "jobs": jobs,
            "executor": executor,
            "wall_s": round(wall, 1),
            "commit": _git_commit(),
            "base": {"scenario": b.scenario, "file": b.file, "overrides": list(b.overrides)},
        },
        worst,
    )
    return _write_report(out, rows, report, cfg0)


def campaign_report(
    rows: Sequence[Mapping], params: Sequence[RunParams], base: Base, cfg0: Config, meta: Mapping, worst: int = 10
) -> dict:
    ok = [r for r in rows if not r.get("error")]
    by_index = {p.index: p for p in params}
    coll_runs = [r for r in ok if (r["collisions"] or 0) > 0]
    seps = [r for r in ok if r["min_separation_m"] is not None]
    seps.sort(key=lambda r: r["min_separation_m"])

    def entry(r):
        p = by_index[r["index"]]
        return {
            k: r[k]
            for k in (
                "index",
                "n_uavs",
                "min_separation_m",
                "min_separation_pair",
                "min_separation_t_s",
                "collisions",
                "loss",
                "latency_ms",
                "fail_uav",
                "fail_at_s",
                "fail_mode",
                "failure_detected",
                "spurious_failures",
                "completed",
            )
        } | {"reproduce": reproduce_commands(p, base)}

    by_mode = {}
    for mode in RANGES["fail_modes"]:
        rr = [r for r in ok if r["fail_mode"] == mode]
        by_mode[mode] = {
            "runs": len(rr),
            "detected": sum(1 for r in rr if r["failure_detected"]),
            "min_separation_m": _stats(r["min_separation_m"] for r in rr),
            "detection_s": _stats(r["detection_s"] for r in rr),
            "reconfiguration_s": _stats(r["reconfiguration_s"] for r in rr),
        }
    by_n = {
        int(n): {
            "runs": sum(1 for r in ok if r["n_uavs"] == n),
            "collision_runs": sum(1 for r in coll_runs if r["n_uavs"] == n),
            "min_separation_m": _stats(r["min_separation_m"] for r in ok if r["n_uavs"] == n),
        }
        for n in sorted({r["n_uavs"] for r in ok})
    }
    return {
        **meta,
        "ranges": {
            **{k: list(v) if isinstance(v, tuple) else v for k, v in RANGES.items()},
            "v_m_s": [0.0, cfg0.target.max_speed_m_s],
            "omega_rad_s": [-cfg0.target.max_omega_rad_s, cfg0.target.max_omega_rad_s],
        },
        "collision_distance_m": cfg0.safety.collision_distance_m,
        "errors": [{"index": r["index"], "error": r["error"]} for r in rows if r.get("error")],
        "collisions": {
            "runs_with_collision": len(coll_runs),
            "pairs": int(sum(r["collisions"] for r in coll_runs)),
            "indices": [r["index"] for r in coll_runs],
        },
        "min_separation_m": _stats(r["min_separation_m"] for r in ok),
        "below_min_separation_runs": sum(1 for r in seps if r["min_separation_m"] < cfg0.safety.min_separation_m),
        "centroid_error_rms_m": _stats(r["centroid_error_rms_m"] for r in ok),
        "tracking_error_rms_m": _stats(r["tracking_error_rms_m"] for r in ok),
        "converged_at_s": _stats(r["converged_at_s"] for r in ok),
        "never_converged_runs": sum(1 for r in ok if r["converged_at_s"] is None),
        "failures": {
            "injected": len(ok),
            "detected": sum(1 for r in ok if r["failure_detected"]),
            "not_reconverged": sum(1 for r in ok if r["failure_detected"] and r["reconfiguration_s"] is None),
            "spurious_runs": sum(1 for r in ok if (r["spurious_failures"] or 0) > 0),
            "spurious_total": int(sum(r["spurious_failures"] or 0 for r in ok)),
        },
        "detection_s": _stats(r["detection_s"] for r in ok),
        "reconfiguration_s": _stats(r["reconfiguration_s"] for r in ok),
        "by_fail_mode": by_mode,
        "by_n_uavs": by_n,
        "completed": sum(1 for r in ok if r["completed"]),
        "run_wall_s": _stats(r["wall_s"] for r in rows),
        "worst_runs": [entry(r) for r in seps[:worst]],
    }


def _fmt(x, nd=3, unit=""):
    if x is None:
        return "—"
    return f"{x:.{nd}f}{unit}"


def _stat_row(name: str, s: dict | None, nd: int = 3) -> str:
    if not s:
        return f"| {name} | — | — | — | — | — | — |"
    return (
        f"| {name} | {s['n']} | {_fmt(s['min'], nd)} | {_fmt(s['p5'], nd)} | {_fmt(s['median'], nd)} | "
        f"{_fmt(s['p95'], nd)} | {_fmt(s['max'], nd)} |"
    )


def report_markdown(rep: Mapping) -> str:
    c = rep["collisions"]
    f = rep["failures"]
    lines = [
        f"# Monte Carlo campaign: {rep['runs']} runs, seed {rep['seed']}",
        "",
        f"Tracking {rep['duration_s']:g} s per run (takeoff and landing on top), {rep['jobs']} jobs on "
        f"`{rep['executor']}`, {rep['wall_s']:g} s wall, commit `{rep.get('commit')}`. Base: "
        f"{rep['base']['scenario'] or rep['base']['file'] or 'config/default.yaml'}"
        f"{' + ' + ' '.join(rep['base']['overrides']) if rep['base']['overrides'] else ''}.",
        "",
        f"**Collisions (a pair closer than {rep['collision_distance_m']} m, true positions): "
        f"{c['runs_with_collision']} runs of {rep['runs']}** ({c['pairs']} pairs); "
        f"runs below safety.min_separation_m: {rep['below_min_separation_runs']}; "
        f"runs that errored: {len(rep['errors'])}; completed: {rep['completed']}.",
        "",
        "Drawn per run: " + ", ".join(f"{k} {v}" for k, v in rep["ranges"].items()) + ".",
        "",
        "| quantity | n | min | p5 | median | p95 | max |",
        "|---|---|---|---|---|---|---|",
        _stat_row("min separation [m]", rep["min_separation_m"]),
        _stat_row(f"tracking error rms from {TRACK_SKIP_S:g} s [m]", rep["tracking_error_rms_m"]),
        _stat_row("centroid error rms, settled part [m]", rep["centroid_error_rms_m"]),
        _stat_row("settle time [s]", rep["converged_at_s"], 2),
        _stat_row("failure detection [s]", rep["detection_s"], 2),
        _stat_row("reconfiguration [s]", rep["reconfiguration_s"], 2),
        "",
        f"Failures: {f['detected']} of {f['injected']} injected failures detected; {f['not_reconverged']} "
        f"detected but never re-converged; {f['spurious_runs']} runs ({f['spurious_total']} UAVs) declared "
        f"a UAV failed that was not (link loss); never converged at all: {rep['never_converged_runs']} runs.",
        "",
        "| failure mode | runs | detected | min sep p5 / min [m] | detection median [s] | reconfiguration median / max [s] |",
        "|---|---|---|---|---|---|",
    ]
    for mode, m in rep["by_fail_mode"].items():
        ms, ds, rs = m["min_separation_m"], m["detection_s"], m["reconfiguration_s"]
        lines.append(
            f"| {mode} | {m['runs']} | {m['detected']} | {_fmt(ms and ms['p5'])} / {_fmt(ms and ms['min'])} | "
            f"{_fmt(ds and ds['median'], 2)} | {_fmt(rs and rs['median'], 2)} / {_fmt(rs and rs['max'], 2)} |"
        )
    lines += ["", "| UAVs | runs | collision runs | min sep min / p5 / median [m] |", "|---|---|---|---|"]
    for n, m in rep["by_n_uavs"].items():
        ms = m["min_separation_m"]
        lines.append(
            f"| {n} | {m['runs']} | {m['collision_runs']} | {_fmt(ms and ms['min'])} / "
            f"{_fmt(ms and ms['p5'])} / {_fmt(ms and ms['median'])} |"
        )
    lines += [
        "",
        "![minimum separation](figures/min_separation.png)",
        "",
        "## Worst runs (smallest separation)",
        "",
        "| run | N | min sep [m] | pair at t [s] | loss | latency [ms] | failure | detected | reproduce |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for w in rep["worst_runs"]:
        lines.append(
            f"| {rep['seed']}:{w['index']} | {w['n_uavs']} | {w['min_separation_m']:.3f} | "
            f"{w['min_separation_pair']} at {_fmt(w['min_separation_t_s'], 2)} | {w['loss']:.3f} | "
            f"{w['latency_ms']:.0f} | {w['fail_uav']} {w['fail_mode']} at {w['fail_at_s']:.1f} s | "
            f"{w['failure_detected']} | `{w['reproduce']['by_seed']}` |"
        )
    lines += ["", "Explicit command lines (no campaign code involved):", ""]
    for w in rep["worst_runs"]:
        lines += [f"- {rep['seed']}:{w['index']}:", "", f"  ```sh\n  {w['reproduce']['explicit']}\n  ```", ""]
    if rep["errors"]:
        lines += ["## Runs that errored", ""] + [f"- {e['index']}: {e['error']}" for e in rep["errors"]]
    return "\n".join(lines) + "\n"


def _plt():
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


def plot_min_separation(rows: Sequence[Mapping], path: Path, collision_m: float, min_sep_m: float) -> Path:
    plt = _plt()
    ok = [r for r in rows if not r.get("error") and r["min_separation_m"] is not None]
    sep = np.array([r["min_separation_m"] for r in ok], float)
    fig, axes = plt.subplots(1, 3, figsize=(14, 4.2))
    ax = axes[0]
    if len(sep):
        ax.hist(sep, bins=np.linspace(0, max(1.0, sep.max() * 1.05), 60), color="tab:blue")
    ax.axvline(collision_m, color="tab:red", ls="-", label=f"collision {collision_m} m")
    ax.axvline(min_sep_m, color="tab:orange", ls="--", label=f"separation alarm {min_sep_m} m")
    ax.set(
        xlabel="minimum separation over the flight [m]",
        ylabel="runs",
        title=f"{len(sep)} runs: min {sep.min() if len(sep) else float('nan'):.3f} m",
    )
    ax.legend()
    colors = {"land": "tab:green", "motors": "tab:purple", "link": "tab:red"}
    for ax, key, xl in ((axes[1], "latency_ms", "extra one-way latency [ms]"), (axes[2], "n_uavs", "UAVs")):
        for mode, col in colors.items():
            rr = [r for r in ok if r["fail_mode"] == mode]
            x = np.array([float(r[key]) for r in rr])
            if key == "n_uavs":
                x = x + (list(colors).index(mode) - 1) * 0.15
            ax.scatter(x, [r["min_separation_m"] for r in rr], s=8, alpha=0.6, color=col, label=f"fails: {mode}")
        ax.axhline(collision_m, color="tab:red", lw=1)
        ax.set(xlabel=xl, ylabel="minimum separation [m]")
        ax.legend(fontsize=7)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


# --- the break map ---------------------------------------------------------------------------------

# Each panel: two swept keys (x, y) with their grid values. The rest of every run is a campaign draw.
DEFAULT_PANELS: tuple[tuple[tuple[str, tuple], tuple[str, tuple]], ...] = (
    (("mock.faults.latency_ms", (0, 50, 100, 200, 300, 500)), ("controller.k2", (0.1, 0.25, 0.5, 1.0, 2.0))),
    (
        ("mock.faults.latency_ms", (0, 50, 100, 200, 300, 500)),
        ("controller.max_accel_m_s2", (0.25, 0.5, 1.0, 2.0, 4.0)),
    ),
    (("mock.faults.loss", (0.0, 0.1, 0.2, 0.3, 0.5)), ("controller.a", (0.1, 0.25, 0.5, 1.0, 2.0))),
)


def _yaml_num(v) -> str:
    return f"{v:g}" if isinstance(v, (int, float)) else str(v)


def run_break_map(
    out_dir: str | Path = "campaign",
    panels=DEFAULT_PANELS,
    seeds: int = 3,
    seed: int = 1,
    jobs: int | None = None,
    base: Base | Mapping | None = None,
    executor: str = "process",
    progress: TextIO | None = sys.stderr,
    duration_s: float = 40.0,
) -> dict:
    """Sweep each panel's two keys on their grid; every cell flies campaign runs seed:0..seeds-1
    with the cell's values set on top (so latency/loss sweeps replace the drawn ones). Writes
    DIR/break_map.csv, DIR/break_map.json and DIR/figures/break_map.png; returns the map."""
    b = Base.of(base)
    out = Path(out_dir)
    cfg0 = b.config()
    draws = [draw_run(seed, s, duration_s, b, _cfg=cfg0) for s in range(seeds)]
    snap = b.snapshot()
    tasks, cells = [], []
    for pi, ((kx, xs), (ky, ys)) in enumerate(panels):
        for xv in xs:
            for yv in ys:
                extra = (f"{kx}={_yaml_num(xv)}", f"{ky}={_yaml_num(yv)}")
                b.config(extra)  # a bad key or value fails here, before any process starts
                for p in draws:
                    pp = dataclasses.replace(p, extra=extra)
                    tasks.append(
                        _task(
                            pp,
                            b,
                            quiet=executor != "serial",
                            tags={"panel": pi, "x_key": kx, "x": xv, "y_key": ky, "y": yv},
                            snapshot=snap,
                        )
                    )
                cells.append((pi, xv, yv))
    wall0 = time.perf_counter()
    rows = execute(tasks, jobs, executor, progress, "break-map")
    wall = time.perf_counter() - wall0
    write_csv(out / "break_map.csv", rows, ["panel", "x_key", "x", "y_key", "y"] + COLUMNS)
    cd = cfg0.safety.collision_distance_m
    result_panels = []
    for pi, ((kx, xs), (ky, ys)) in enumerate(panels):
        grid = []
        for yv in ys:
            line = []
            for xv in xs:
                rr = [r for r in rows if r["panel"] == pi and r["x"] == xv and r["y"] == yv]
                seps = [r["min_separation_m"] for r in rr if r["min_separation_m"] is not None]
                line.append(
                    {
                        "x": xv,
                        "y": yv,
                        "runs": len(rr),
                        "min_separation_m": min(seps) if seps else None,
                        "collision_runs": sum(
                            1
                            for r in rr
                            if (r["collisions"] or 0) > 0
                            or (r["min_separation_m"] is not None and r["min_separation_m"] < cd)
                        ),
                        "errors": sum(1 for r in rr if r.get("error")),
                        "incomplete": sum(1 for r in rr if not r.get("completed")),
                    }
                )
            grid.append(line)
        result_panels.append({"x_key": kx, "x": list(xs), "y_key": ky, "y": list(ys), "cells": grid})
    bm = {
        "seed": seed,
        "seeds": seeds,
        "duration_s": duration_s,
        "wall_s": round(wall, 1),
        "collision_distance_m": cd,
        "commit": _git_commit(),
        "defaults": {k: _config_value(cfg0, k) for p in panels for k in (p[0][0], p[1][0])},
        "panels": result_panels,
    }
    (out / "break_map.json").write_text(json.dumps(bm, indent=2, default=str) + "\n")
    plot_break_map(bm, out / "figures" / "break_map.png")
    return bm


def _config_value(cfg: Config, key: str):
    node: Any = cfg
    for part in key.split("."):
        node = getattr(node, "lambda_" if part == "lambda" else part)
    return node


def plot_break_map(bm: Mapping, path: Path) -> Path:
    plt = _plt()
    from matplotlib.colors import TwoSlopeNorm

    panels = bm["panels"]
    cd = bm["collision_distance_m"]
    fig, axes = plt.subplots(1, len(panels), figsize=(5.2 * len(panels), 4.4), squeeze=False)
    for ax, p in zip(axes[0], panels):
        z = np.array(
            [
                [c["min_separation_m"] if c["min_separation_m"] is not None else np.nan for c in line]
                for line in p["cells"]
            ],
            float,
        )
        im = ax.imshow(
            z,
            origin="lower",
            cmap="RdYlGn",
            aspect="auto",
            norm=TwoSlopeNorm(vmin=0.0, vcenter=cd, vmax=max(0.6, np.nanmax(z) if np.isfinite(z).any() else 0.6)),
        )
        for yi, line in enumerate(p["cells"]):
            for xi, c in enumerate(line):
                txt = "—" if c["min_separation_m"] is None else f"{c['min_separation_m']:.2f}"
                txt += f"\n{c['collision_runs']}/{c['runs']}"
                ax.text(xi, yi, txt, ha="center", va="center", fontsize=7)
        ax.set_xticks(range(len(p["x"])), [f"{v:g}" for v in p["x"]])
        ax.set_yticks(range(len(p["y"])), [f"{v:g}" for v in p["y"]])
        dx, dy = bm["defaults"].get(p["x_key"]), bm["defaults"].get(p["y_key"])
        ax.set(xlabel=f"{p['x_key']} (default {dx:g})", ylabel=f"{p['y_key']} (default {dy:g})")
        fig.colorbar(im, ax=ax, label="worst min separation [m]")
    fig.suptitle(
        f"Break map: worst min separation over {bm['seeds']} campaign draws per cell "
        f"(cell text: metres, and runs closer than {cd} m / runs)",
        fontsize=10,
    )
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
