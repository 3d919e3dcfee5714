"""`gs replay log.mcap`: summary, figures, controller re-run and Rerun view of a flight log.

Metrics are computed on the raw logged data, as the run computed them, so a replay's summary
equals the run's. The post-filter (analysis.replay_filter: core.filtering's numbers without scipy)
smooths only the plotted measured
series (estimates, ground truth, the target estimate); commands, H and timing are plotted raw, and
`filter=False` plots everything raw.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import math
import time
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from groundstation.core.errors import ConfigError, RecordingError

if TYPE_CHECKING:
    from groundstation.record.trace import TraceArrays

# The rest is imported where used: the figure process imports this module for FILTERED_FIELDS, and
# `gs replay` should not wait for scipy.signal (the post-filter) before it starts reading the log.

log = logging.getLogger(__name__)

FILTERED_FIELDS = (
    "est_pos_m",
    "est_vel_m_s",
    "true_pos_m",
    "target_pos_m",
    "target_vel_m_s",
    "target_true_pos_m",
    "target_true_vel_m_s",
)


def config_from_log(config_dict: dict, source: str):
    """The logged config as a Config; a log from an older gs whose config lacks keys added since
    is completed with today's defaults (with a warning), so old logs stay replayable."""
    from groundstation.config import build_config, config_dir, deep_merge, read_yaml

    try:
        return build_config(config_dict, source)
    except ConfigError as first:
        merged = deep_merge(read_yaml(config_dir() / "default.yaml"), config_dict)
        try:
            cfg = build_config(merged, source + " + today's default.yaml")
        except ConfigError:
            raise first from None
        log.warning("%s; completed the logged config with today's defaults", first)
        return cfg


def _filter_ahead(config_dict: dict) -> tuple[float, float, int] | None:
    """The post-filter's (sample rate, cutoff, order) as a logged config gives them, before it is
    validated (None where one is missing or not a number): the figure child starts filtering with
    them; the validated config's settings decide (a difference is filtered again)."""
    try:
        rc = config_dict["replay"]
        return (float(config_dict["scheduler"]["rate_hz"]), float(rc["cutoff_hz"]), int(rc["filter_order"]))
    except (KeyError, TypeError, ValueError):
        return None


def sample_rate_hz(arrays: TraceArrays, config) -> float:
    return float(config.scheduler.rate_hz)


def filtered_arrays(arrays: TraceArrays, fs_hz: float, cutoff_hz: float, order: int) -> TraceArrays:
    """A copy of `arrays` with the measured series (FILTERED_FIELDS) low-pass filtered
    (analysis.replay_filter: core.filtering's Butterworth post-filter without scipy)."""
    from groundstation.analysis.replay_filter import lowpass

    if len(arrays.t_s) == 0:
        return arrays
    return dataclasses.replace(
        arrays, **{f: lowpass(getattr(arrays, f), fs_hz, cutoff_hz, order) for f in FILTERED_FIELDS}
    )


def recompute_controller(arrays: TraceArrays, terms: dict, config) -> dict:
    """Re-run `controller.control` on the logged controller inputs; largest differences to the log."""
    from groundstation.core.controller import ControlParams, control
    from groundstation.core.obstacles import failed_obstacles, out_of_formation

    params = ControlParams.from_config(config.controller, len(arrays.names))
    has = terms["has_terms"]
    worst = {"u_m_s2": 0.0, "pd_m_s2": 0.0, "ff_m_s2": 0.0, "avoid_m_s2": 0.0, "h": 0.0, "e_m": 0.0, "lyapunov": 0.0}
    worst_tick = None
    for k in np.flatnonzero(has):
        obstacles = failed_obstacles(
            arrays.est_pos_m[k], arrays.t_s[k] - arrays.stamp_s[k], out_of_formation(arrays.mode[k]), config
        )
        t = control(
            arrays.ctrl_pos_m[k],
            arrays.ctrl_vel_m_s[k],
            arrays.active[k],
            arrays.target_pos_m[k],
            arrays.target_vel_m_s[k],
            arrays.target_acc_m_s2[k],
            params,
            obstacles,
        )
        got = {
            "u_m_s2": t.u_m_s2,
            "pd_m_s2": t.pd_m_s2,
            "ff_m_s2": t.feedforward_m_s2,
            "avoid_m_s2": t.avoidance_m_s2,
            "h": t.h,
            "e_m": t.e_m,
            "lyapunov": t.lyapunov,
        }
        logged = {
            "u_m_s2": arrays.u_m_s2[k],
            "pd_m_s2": arrays.pd_m_s2[k],
            "ff_m_s2": arrays.ff_m_s2[k],
            "avoid_m_s2": arrays.avoid_m_s2[k],
            "h": terms["h"][k],
            "e_m": terms["e_m"][k],
            "lyapunov": arrays.lyapunov[k],
        }
        for name, v in got.items():
            d = float(np.max(np.abs(np.asarray(v) - logged[name]))) if np.size(v) else 0.0
            if not math.isfinite(d):
                d = math.inf
            if d > worst[name]:
                worst[name] = d
                if name == "u_m_s2":
                    worst_tick = int(k)
    scale = max(1.0, float(np.nanmax(np.abs(arrays.u_m_s2))) if has.any() else 1.0)
    max_u = worst["u_m_s2"]
    return {
        "ticks": int(has.sum()),
        "max_abs_diff": worst,
        "max_abs_diff_u_m_s2": max_u,
        "worst_tick": worst_tick,
        "reproduced": bool(max_u <= 1e-9 * scale),
    }


def _write_replay_figures_here(arrays, out: Path, cfg, filter: bool, fs: float) -> list[Path]:
    from groundstation.analysis.figures import write_figures
    from groundstation.analysis.replay_figures import write_replay_figures

    rc = cfg.replay
    plotted = filtered_arrays(arrays, fs, rc.cutoff_hz, rc.filter_order) if filter else arrays
    out.mkdir(parents=True, exist_ok=True)
    paths = list(write_figures(plotted, out, cfg) or [])
    return paths + write_replay_figures(plotted, out, cfg, raw=arrays)


def _json_default(o):
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, Path):
        return str(o)
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


def _clean(o):
    """NaN/inf → None, so summary.json is strict JSON."""
    if isinstance(o, float) and not math.isfinite(o):
        return None
    if isinstance(o, dict):
        return {k: _clean(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_clean(v) for v in o]
    return o


def run_replay(
    log_path,
    out_dir=None,
    *,
    filter: bool = True,
    recompute: bool = False,
    viewer=None,
    figures: bool = True,
    figure_process=None,
) -> dict:
    """Replay a log: read it, summarise (raw data), write summary.json and figures into `out_dir`
    (default: the log's folder), optionally re-run the controller and send the log to Rerun.

    `viewer(log_path, arrays, out_dir, epoch_offset_ns) -> dict`: sends the log to a viewer (the CLI
    passes the Rerun one, groundstation.apps.liveview.send_log_to_rerun); its answer is the
    summary's `replay.rerun`. `figure_process`: a started analysis.figure_process.FigureProcess
    that draws the figures while this process summarises (None: drawn here).
    Returns the summary dict, with a `replay` section (log, completeness, filter, timings, figures,
    recompute result).
    """
    from groundstation.analysis.metrics import summarize
    from groundstation.record.reader import read_controller_terms, read_log

    t0 = time.perf_counter()
    log_path = Path(log_path)
    out = Path(out_dir) if out_dir is not None else log_path.parent
    arrays, config_dict, metadata = read_log(log_path)
    if figures and figure_process is not None:  # the child unpickles and filters while the config is built
        figure_process.send_replay_arrays(arrays, _filter_ahead(config_dict) if filter else None)
    cfg = config_from_log(config_dict, f"{log_path} (config.yaml)")
    t_read = time.perf_counter()
    rc = cfg.replay
    fs = sample_rate_hz(arrays, cfg)
    if figures and figure_process is not None:
        out.mkdir(parents=True, exist_ok=True)
        figure_process.submit_replay_job(out, cfg, filter=filter, fs_hz=fs)
    summary = summarize(arrays, cfg)
    info = {
        "log": str(log_path),
        "complete": metadata["read"]["complete"] == "true",
        "gs_version": metadata.get("session", {}).get("gs_version"),
        "ticks": int(len(arrays.t_s)),
        "filter": {
            "applied": bool(filter),
            "order": rc.filter_order,
            "cutoff_hz": rc.cutoff_hz,
            "sample_rate_hz": fs,
            "fields": list(FILTERED_FIELDS) if filter else [],
        },
    }
    if not info["complete"]:
        log.warning("%s has no footer: the run did not finish writing it; replaying what was flushed", log_path)
    t_fig = time.perf_counter()
    if figures:
        paths = figure_process.wait() if figure_process is not None else None
        if paths is None:
            paths = _write_replay_figures_here(arrays, out, cfg, filter, fs)
        info["figures"] = [str(p) for p in paths]
    t_done_fig = time.perf_counter()
    if recompute:
        info["recompute"] = recompute_controller(arrays, read_controller_terms(log_path), cfg)
    if viewer is not None:
        offset = metadata["read"].get("epoch_offset_ns")
        info["rerun"] = viewer(log_path, arrays, out, int(offset) if offset else None)
    info["timing_s"] = {"read": t_read - t0, "figures": t_done_fig - t_fig, "total": time.perf_counter() - t0}
    summary = {**summary, "scenario": cfg.name, "replay": info}
    out.mkdir(parents=True, exist_ok=True)
    try:
        (out / "summary.json").write_text(json.dumps(_clean(summary), indent=2, default=_json_default) + "\n")
    except OSError as exc:
        raise RecordingError(f"{out / 'summary.json'}: cannot write: {exc.strerror}") from None
    return summary
