"""Flying campaign runs: one run to one CSV row (`execute_run`), and many on an executor (`execute`).

Executors: `process` (a local process pool, the default), `serial` (this process), `dask` (a Dask
LocalCluster bound to 127.0.0.1) and `dask://HOST:PORT` (an existing Dask scheduler). Rows come back
in task order whatever the order the runs finish in.
"""

from __future__ import annotations

import concurrent.futures as cf
import logging
import os
import time
from collections.abc import Callable, Mapping, Sequence
from typing import TextIO

import numpy as np

from groundstation.apps.campaign.params import OUTCOME_COLUMNS, Base, RunParams, config_from_snapshot
from groundstation.apps.campaign.progress import TextProgress
from groundstation.core.errors import ConfigError, GsError

log = logging.getLogger(__name__)

TRACK_SKIP_S = 10.0  # tracking error counts from here on (after the approach from the ground)


def make_task(
    p: RunParams, base: Base, quiet: bool, tags: Mapping | None = None, snapshot: Mapping | None = None
) -> dict:
    """What a worker needs to fly run p: its draw, its base, and the base's config snapshot."""
    return {"params": p, "base": base, "quiet": quiet, "tags": dict(tags or {}), "snapshot": snapshot}


def _quiet_worker() -> None:
    """Worker processes: the mission's per-event warnings of thousands of runs help nobody; the rows
    carry the outcome. (Only ever called inside a worker process.)"""
    for name in ("groundstation", "gs_drivers", "gs"):
        logging.getLogger(name).setLevel(logging.ERROR)


def execute_run(task: Mapping) -> dict:
    """Fly one run (a task from `make_task`) and return its CSV row. Never raises: a run that fails to
    build or fly is a row with `error` set, so one bad run cannot sink a campaign."""
    from groundstation.analysis.metrics import summarize
    from groundstation.apps.runner import run_sim

    if task.get("quiet"):
        _quiet_worker()
    p: RunParams = task["params"]
    row = {**p.row(), **{k: None for k in OUTCOME_COLUMNS}, **task.get("tags", {})}
    t0, c0 = time.perf_counter(), time.process_time()
    try:
        b = Base.of(task["base"])
        ov = [*b.overrides, *p.overrides()]
        cfg = (
            config_from_snapshot(task["snapshot"], ov) if task.get("snapshot") is not None else b.config(p.overrides())
        )
        result, trace = run_sim(cfg)
        arrays = trace.arrays()  # stacked once: the summary and the tracking error read the same arrays
        s = summarize(arrays, cfg)
    except Exception as exc:  # noqa: BLE001 - recorded in the row, counted in the report
        log.error("run %d:%d failed: %s: %s", p.seed, p.index, type(exc).__name__, exc)
        row.update(error=f"{type(exc).__name__}: {exc}", completed=False, **_cost(t0, c0))
        return row
    row.update(_outcome(p, s, tracking_error(arrays)))
    row.update(completed=bool(result.completed), aborted_reason=result.aborted_reason, **_cost(t0, c0))
    return row


def _cost(t0: float, c0: float) -> dict:
    """What the run cost its worker: wall_s and cpu_s (the worker process's CPU time; a worker flies
    one run at a time, so on a busy machine cpu_s is the run's own cost and wall_s is not)."""
    return {"wall_s": time.perf_counter() - t0, "cpu_s": time.process_time() - c0}


def _outcome(p: RunParams, s: Mapping, track_err: tuple[float | None, float | None]) -> dict:
    """The outcome columns of a flown run from its summary (`summarize`) and its tracking error."""
    ms = s["min_separation_m"]
    injected = [f for f in s["failures"] if f["t_fail_s"] is not None and f["uav"] == p.fail_uav]
    f = injected[0] if injected else None
    detected = bool(f and f["t_detected_s"] is not None)
    return dict(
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
    )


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


# --- executors: each calls done(k, row) once per task k, in whatever order the runs finish ----------

Done = Callable[[int, dict], None]


def _run_serial(tasks: Sequence[Mapping], jobs: int, done: Done) -> None:
    for k, t in enumerate(tasks):
        done(k, execute_run(t))


def _run_process(tasks: Sequence[Mapping], jobs: int, done: Done) -> None:
    with cf.ProcessPoolExecutor(max_workers=jobs, initializer=_quiet_worker) as pool:
        futs = {pool.submit(execute_run, t): k for k, t in enumerate(tasks)}
        for fut in cf.as_completed(futs):
            done(futs[fut], fut.result())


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


def _run_dask(tasks: Sequence[Mapping], jobs: int, done: Done, executor: str) -> None:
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


def _executor(executor: str) -> Callable[[Sequence[Mapping], int, Done], None]:
    if executor == "serial":
        return _run_serial
    if executor == "process":
        return _run_process
    if executor == "dask" or executor.startswith("dask://"):
        return lambda tasks, jobs, done: _run_dask(tasks, jobs, done, executor)
    raise ConfigError(f"--executor: {executor!r} is not one of process, serial, dask, dask://HOST:PORT")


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
        _executor(executor)(tasks, jobs, done)
    finally:
        bar.close()
    return rows  # type: ignore[return-value]
