"""summary.json: what a run achieved, computed from its `TraceArrays` (live or replayed alike).

Times are seconds since tracking started. Safety numbers use true positions when the backend has
them and the estimates otherwise; tracking numbers use the active UAVs. `converged_at_s` is the
first convergence before the first failure, `t_reconverged_s` the first after a failure was
detected.
"""

from __future__ import annotations

import dataclasses
import itertools

import numpy as np

from groundstation.core.types import UavMode
from groundstation.record.trace import MODES_BY_CODE, TraceArrays


def _pairs(n: int):
    return list(itertools.combinations(range(n), 2))


def pair_distances_m(pos: np.ndarray, ii: np.ndarray, jj: np.ndarray) -> np.ndarray:
    """(k, P) |pos_i - pos_j| for pos (k, N, 3): the same numbers as np.linalg.norm(pos[:, ii] -
    pos[:, jj], axis=2) (sqrt of dx² + dy² + dz², summed in that order), from 2-D gathers per axis,
    a third of its time at 100 UAVs."""
    x, y, z = (np.ascontiguousarray(pos[..., c]) for c in range(3))
    dx = x[:, ii] - x[:, jj]
    s = dx * dx
    dy = y[:, ii] - y[:, jj]
    s += dy * dy
    dz = z[:, ii] - z[:, jj]
    s += dz * dz
    return np.sqrt(s, out=s)


def _first_hold(t: np.ndarray, ok: np.ndarray, hold_s: float, start: float) -> float | None:
    """First time ≥ start from which ok stays true for hold_s (None if never)."""
    run_start = None
    for k in range(len(t)):
        if t[k] < start:
            continue
        if ok[k]:
            if run_start is None:
                run_start = t[k]
            if t[k] - run_start >= hold_s - 1e-9:
                return float(run_start)
        else:
            run_start = None
    return None


def _centroid_error(a: TraceArrays, pos: np.ndarray, tgt: np.ndarray) -> np.ndarray:
    act = a.active
    cnt = act.sum(axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        cen = np.where(act[..., None], pos, 0.0).sum(axis=1) / cnt[:, None]
    err = np.linalg.norm(cen[:, :2] - tgt[:, :2], axis=1)
    err[cnt == 0] = np.nan
    return err


def track_time(a: TraceArrays) -> np.ndarray:
    """Seconds since tracking started for every tick (negative before it; NaN if it never did).
    Ticks recorded before tracking began carry NaN; the offset is known from any later tick."""
    known = np.flatnonzero(np.isfinite(a.t_track_s))
    if not len(known):
        return np.full(len(a.t_s), np.nan)
    return a.t_s - (a.t_s[known[0]] - a.t_track_s[known[0]])


def summarize(a: TraceArrays, config) -> dict:
    """The run's summary.json (module docstring): safety, tracking, the final state, timing."""
    cfg = config
    t = track_time(a)
    track = a.phase == "track"
    pos = a.best_pos_m
    tgt_pos = np.where(np.isfinite(a.target_true_pos_m), a.target_true_pos_m, a.target_pos_m)
    scan = _scan_pairs(a, pos, t, cfg)  # one pass over the pair distances for both uses
    min_sep, collisions = _separation(a, pos, t, cfg, scan)
    cen_err = _centroid_error(a, pos, tgt_pos)
    conv, failures, rms = _convergence(a, t, track, cen_err, cfg.metrics, scan.rate)
    final = _final_state(a, pos, tgt_pos, track, cen_err)
    late = a.lateness_s
    dt = float(np.median(np.diff(a.t_s))) if len(a.t_s) > 1 else 0.05
    duration = float(t[track][-1] - t[track][0] + dt) if track.any() else 0.0
    first = ("centroid_error_final_m", "velocity_error_final_m_s")
    out = {
        "uavs": list(a.names),
        "duration_s": round(duration, 6),
        "min_separation_m": min_sep,
        "collisions": collisions,
        "centroid_error_rms_m": rms,
        **({k: final.get(k) for k in first}),
        "converged_at_s": conv,
        "failures": failures,
        **{k: v for k, v in final.items() if k not in first},
        "lyapunov_max_increase": _lyapunov_max_increase(a),
        "ticks": int(len(t)),
        "late_ticks": int(np.sum(late > 0.5 * dt)),
        "tick_lateness_ms": {
            "p50": _f(np.percentile(late, 50) * 1e3) if len(late) else None,
            "p99": _f(np.percentile(late, 99) * 1e3) if len(late) else None,
            "max": _f(late.max() * 1e3) if len(late) else None,
        },
        "ground_truth": a.has_truth,
    }
    tv = np.isfinite(a.target_true_pos_m[:, 0]) & track
    if tv.any():
        out["target_estimate_error"] = {
            "pos_rms_m": _rms_norm(a.target_pos_m[tv] - a.target_true_pos_m[tv]),
            "vel_rms_m_s": _rms_norm(a.target_vel_m_s[tv] - a.target_true_vel_m_s[tv]),
            "acc_rms_m_s2": _rms_norm(a.target_acc_m_s2[tv] - a.target_true_acc_m_s2[tv]),
        }
    return out


def _rms_norm(d: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.sum(d**2, axis=1))))


@dataclasses.dataclass
class _PairScan:
    """What one pass over every pair's distance per tick gives: the closest pair in the air
    (distance, pair, tick), each pair's first contact below the collision distance and closest
    distance then, and the per-tick pair rate before its smoothing (see _pair_rate)."""

    pairs: tuple[np.ndarray, np.ndarray]
    best: tuple[float, int, int]
    first_close: dict[int, tuple[float, float]]
    rate: np.ndarray | None


def _scan_pairs(a: TraceArrays, pos: np.ndarray, t: np.ndarray, cfg) -> _PairScan:
    """The pair distances in chunks of ticks (bounded memory: K x P gets large for 100 UAVs),
    each chunk computed once for the separation and the pair rate. Any chunking gives the same
    numbers: every value is per tick, the closest pair is the first in (tick, pair) order."""
    n, k_n = len(a.names), len(t)
    pairs = _pairs(n)
    ii = np.array([p[0] for p in pairs], dtype=np.intp)
    jj = np.array([p[1] for p in pairs], dtype=np.intp)
    scan = _PairScan((ii, jj), (np.inf, 0, 0), {}, None)
    if k_n > 1:
        scan.rate = np.full(k_n, np.inf)
        if n < 2:
            scan.rate[1:] = 0.0
    if not (pairs and k_n):
        return scan
    in_air = pos[..., 2] > cfg.detection.landed_z_m
    cd = cfg.safety.collision_distance_m
    same = np.all(a.active[1:] == a.active[:-1], axis=1)
    dt = np.diff(a.t_s)
    prev = None  # the previous chunk's last tick of distances (the rate's difference spans chunks)
    for ks in _chunks(k_n, len(pairs)):
        d = pair_distances_m(pos[ks], ii, jj)  # (k, P)
        air = in_air[ks]
        dm = np.where(air[:, ii] & air[:, jj] & np.isfinite(d), d, np.inf)
        k, p = np.unravel_index(np.argmin(dm), dm.shape)
        if dm[k, p] < scan.best[0]:
            scan.best = (float(dm[k, p]), int(p), int(ks.start + k))
        for p in np.flatnonzero((dm < cd).any(axis=0)):
            col = dm[:, p]
            close = np.flatnonzero(col < cd)
            t_first, dmin = scan.first_close.get(int(p), (float(t[ks.start + close[0]]), np.inf))
            scan.first_close[int(p)] = (t_first, min(dmin, float(col[close].min())))
        if scan.rate is not None:
            ext = d if prev is None else np.concatenate([prev, d])
            m0 = ks.start + 1 if prev is None else ks.start  # the tick of ext's first difference
            if ks.stop > m0:
                dd = np.abs(np.diff(ext, axis=0)) / dt[m0 - 1 : ks.stop - 1, None]
                act = a.active[m0 : ks.stop]
                val = np.where(act[:, ii] & act[:, jj], dd, 0.0).max(axis=1)
                scan.rate[m0 : ks.stop] = np.where(same[m0 - 1 : ks.stop - 1], val, np.inf)
        prev = d[-1:]
    return scan


def _separation(a: TraceArrays, pos: np.ndarray, t: np.ndarray, cfg, scan: _PairScan | None = None):
    """(min_separation_m, collisions): the closest pair over the whole flight and every pair closer
    than the collision distance, among UAVs in the air (above `detection.landed_z_m`)."""
    scan = scan or _scan_pairs(a, pos, t, cfg)
    names = a.names
    ii, jj = scan.pairs
    min_sep = {"distance_m": None, "pair": None, "t_s": None}
    collisions = []
    if np.isfinite(scan.best[0]):
        dist, p, k = scan.best
        min_sep = {"distance_m": dist, "pair": [names[ii[p]], names[jj[p]]], "t_s": float(t[k])}
    for p, (t_first, dmin) in sorted(scan.first_close.items()):
        collisions.append({"pair": [names[ii[p]], names[jj[p]]], "t_s": t_first, "distance_m": dmin})
    return min_sep, collisions


def _convergence(a: TraceArrays, t, track, cen_err, mc, rate_raw) -> tuple[float | None, list[dict], float | None]:
    """(converged_at_s, failures with t_reconverged_s, centroid error RMS over the settled part)."""
    failures = _failures(a)
    t_first_fail = min((f["t_detected_s"] for f in failures if f["t_detected_s"] is not None), default=np.inf)
    ok = np.zeros(len(t), bool)
    if len(t) > 1:
        rate = _pair_rate(a, rate_raw)
        ok = track & (cen_err < mc.centroid_tol_m) & (rate < mc.rate_tol_m_s)
    conv = _first_hold(t, ok & (t < t_first_fail), mc.hold_s, 0.0)
    for f in failures:
        f["t_reconverged_s"] = (
            _first_hold(t, ok, mc.hold_s, f["t_detected_s"]) if f["t_detected_s"] is not None else None
        )
    settled = track & np.isfinite(cen_err)
    settled &= t >= (conv if conv is not None else np.inf)
    for f in failures:
        if f["t_detected_s"] is not None:
            end = f["t_reconverged_s"] if f["t_reconverged_s"] is not None else np.inf
            start = f["t_fail_s"] if f["t_fail_s"] is not None else f["t_detected_s"]
            settled &= ~((t >= start) & (t < end))
    rms = float(np.sqrt(np.mean(cen_err[settled] ** 2))) if settled.any() else None
    return conv, failures, rms


def _final_state(a: TraceArrays, pos, tgt_pos, track, cen_err) -> dict:
    """The last tracking tick with an active UAV: errors, positions, distances, the residual."""
    names = a.names
    k_end = np.flatnonzero(track & a.active.any(axis=1))
    if not len(k_end):
        return {}
    k_end = int(k_end[-1])
    tgt_vel = np.where(np.isfinite(a.target_true_vel_m_s), a.target_true_vel_m_s, a.target_vel_m_s)
    act = a.active[k_end]
    ai = np.flatnonzero(act)
    vel_err = np.linalg.norm(a.est_vel_m_s[k_end, ai] - tgt_vel[k_end], axis=1) if len(ai) else np.array([])
    pd = {
        f"{names[i]}-{names[j]}": float(np.linalg.norm(pos[k_end, i] - pos[k_end, j]))
        for i, j in _pairs(len(names))
        if act[i] and act[j]
    }
    resid = a.residual[k_end, ai]
    return {
        "centroid_error_final_m": _f(cen_err[k_end]),
        "velocity_error_final_m_s": float(vel_err.mean()) if len(vel_err) else None,
        "active_final": [names[i] for i in ai],
        "final_positions_m": {names[i]: [round(float(x), 4) for x in pos[k_end, i]] for i in range(len(names))},
        "final_target_m": [round(float(x), 4) for x in tgt_pos[k_end]],
        "pairwise_distances_final_m": pd,
        "equilibrium_residual": float(np.max(np.linalg.norm(resid, axis=1)))
        if len(ai) and np.isfinite(resid).all()
        else None,
    }


def _f(x):
    x = float(x)
    return x if np.isfinite(x) else None


def _chunks(k: int, pairs: int, budget: int = 2_000_000):
    """Slices over k ticks so that one (ticks x pairs) array stays under `budget` elements."""
    step = max(1, budget // max(pairs, 1))
    return [slice(s, min(s + step, k)) for s in range(0, k, step)]


def _pair_rate(a: TraceArrays, raw: np.ndarray) -> np.ndarray:
    """max_ij |d r_ij / dt| among active UAVs per tick (inf where the active set just changed),
    smoothed; `raw`: _scan_pairs' unsmoothed rate. A single UAV: 0 (inf on the first tick)."""
    k_n = len(a.t_s)
    out = raw
    if len(a.names) < 2:
        return out
    # Smooth over ~0.5 s so estimate noise does not flicker the flag.
    w = max(1, int(round(0.5 / max(float(np.median(np.diff(a.t_s))), 1e-6))))
    if w > 1:
        finite = np.where(np.isfinite(out), out, 1e3)
        kern = np.ones(w) / w
        sm = np.convolve(finite, kern, mode="full")[:k_n]
        out = np.where(np.isfinite(out), sm, np.inf)
    return out


def _lyapunov_max_increase(a: TraceArrays) -> float | None:
    h = a.lyapunov
    ok = np.isfinite(h[1:]) & np.isfinite(h[:-1]) & np.all(a.active[1:] == a.active[:-1], axis=1)
    if not ok.any():
        return None
    return float(np.max(np.diff(h)[ok]))


def _failures(a: TraceArrays) -> list[dict]:
    """One row per UAV that failed: injected (fault_injected event) and/or detected."""
    tt = track_time(a)
    t0 = float(a.t_s[0] - tt[0]) if len(tt) and np.isfinite(tt[0]) else None
    rows: dict[str, dict] = {}
    for e in a.events:
        if e.kind not in ("fault_injected", "failure_detected") or e.uav is None:
            continue
        r = rows.setdefault(e.uav, {"uav": e.uav, "t_fail_s": None, "t_detected_s": None, "reason": None})
        tt = float(e.t_s - t0) if t0 is not None else None
        if e.kind == "fault_injected" and r["t_fail_s"] is None:
            r["t_fail_s"] = tt
        elif e.kind == "failure_detected" and r["t_detected_s"] is None:
            r["t_detected_s"] = tt
            r["reason"] = e.message
    return list(rows.values())


def final_mode_counts(a: TraceArrays) -> dict[str, int]:
    if not len(a.mode):
        return {}
    last = a.mode[-1]
    out: dict[str, int] = {}
    for c in last:
        m = MODES_BY_CODE[int(c)]
        out[m.value] = out.get(m.value, 0) + 1
    return out


def is_safe(summary: dict) -> bool:
    return not summary["collisions"]


__all__ = ["summarize", "is_safe", "final_mode_counts", "UavMode"]
