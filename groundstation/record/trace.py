"""The in-memory trace of a run: `Trace` (a `Recorder`) stacks every `TickRecord` into `TraceArrays`.

Metrics and figures read `TraceArrays` at the end of a run; a log read back by `gs replay`
becomes the same `TraceArrays`, so a replay computes the same metrics.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from groundstation.core.records import MODE_CODES, MODES_BY_CODE, PHASES, Event, Recorder, TickRecord

__all__ = ["MODE_CODES", "MODES_BY_CODE", "PHASES", "Event", "Recorder", "TickRecord", "Trace", "TraceArrays"]


@dataclass(frozen=True)
class TraceArrays:
    """A whole run as arrays: K ticks × N UAVs. NaN where a value does not exist."""

    names: tuple[str, ...]
    t_s: np.ndarray  # (K,)
    t_track_s: np.ndarray  # (K,)
    phase: np.ndarray  # (K,) str
    est_pos_m: np.ndarray  # (K, N, 3)
    est_vel_m_s: np.ndarray
    stamp_s: np.ndarray  # (K, N)
    battery_v: np.ndarray  # (K, N)
    true_pos_m: np.ndarray  # (K, N, 3), NaN without ground truth
    mode: np.ndarray  # (K, N) int codes into MODES_BY_CODE
    active: np.ndarray  # (K, N) bool
    ctrl_pos_m: np.ndarray  # (K, N, 3)
    ctrl_vel_m_s: np.ndarray
    u_m_s2: np.ndarray  # (K, N, 3)
    pd_m_s2: np.ndarray
    ff_m_s2: np.ndarray
    avoid_m_s2: np.ndarray
    lyapunov: np.ndarray  # (K,)
    residual: np.ndarray  # (K, N, 3): K1 e + K2 h
    sp_pos_m: np.ndarray  # (K, N, 3), NaN where no setpoint was sent
    sp_vel_m_s: np.ndarray
    sp_acc_m_s2: np.ndarray
    target_pos_m: np.ndarray  # (K, 3)
    target_vel_m_s: np.ndarray
    target_acc_m_s2: np.ndarray
    target_valid: np.ndarray  # (K,) bool
    target_age_s: np.ndarray  # (K,)
    target_true_pos_m: np.ndarray  # (K, 3) NaN without ground truth
    target_true_vel_m_s: np.ndarray
    target_true_acc_m_s2: np.ndarray
    lateness_s: np.ndarray  # (K,)
    work_s: np.ndarray  # (K,)
    events: tuple[Event, ...] = ()

    @property
    def has_truth(self) -> bool:
        return bool(np.isfinite(self.true_pos_m).any())

    @property
    def best_pos_m(self) -> np.ndarray:
        """True positions where known, else the estimates (for safety metrics)."""
        return self.true_pos_m if self.has_truth else self.est_pos_m


@dataclass
class Trace:
    """An in-memory `Recorder` that keeps every tick, for metrics and figures at the end."""

    names: tuple[str, ...]
    k1: float = 1.0
    k2: float = 1.0
    _rows: list = field(default_factory=list)
    events: list = field(default_factory=list)

    def put(self, r: TickRecord) -> None:
        self._rows.append(r)  # records are immutable: keep them, stack at the end (off the tick)

    def _row(self, r: TickRecord, nan3: np.ndarray) -> tuple:
        s = r.snapshot
        sp_p = sp_v = sp_a = nan3
        if r.setpoints is not None and len(r.setpoints.names):
            sp_p, sp_v, sp_a = nan3.copy(), nan3.copy(), nan3.copy()
            idx = [self._index[x] for x in r.setpoints.names]
            sp_p[idx], sp_v[idx], sp_a[idx] = r.setpoints.pos_m, r.setpoints.vel_m_s, r.setpoints.acc_m_s2
        t = r.terms
        if t is not None:
            terms = (
                t.u_m_s2,
                t.pd_m_s2,
                t.feedforward_m_s2,
                t.avoidance_m_s2,
                t.lyapunov,
                self.k1 * t.e_m + self.k2 * t.h,
            )
        else:
            terms = (nan3, nan3, nan3, nan3, np.nan, nan3)
        tt = r.target_true
        nan_t = np.full(3, np.nan)
        return (
            r.t_s,
            r.t_track_s,
            r.phase,
            s.pos_m,
            s.vel_m_s,
            s.stamp_s,
            s.battery_v,
            r.true_pos_m if r.true_pos_m is not None else nan3,
            np.array([MODE_CODES[m] for m in r.modes]),
            np.array(r.active, bool),
            r.ctrl_pos_m if r.ctrl_pos_m is not None else nan3,
            r.ctrl_vel_m_s if r.ctrl_vel_m_s is not None else nan3,
            *terms,
            sp_p,
            sp_v,
            sp_a,
            r.target.pos_m,
            r.target.vel_m_s,
            r.target.acc_m_s2,
            r.target.valid,
            r.target.age_s,
            tt.pos_m if tt is not None else nan_t,
            tt.vel_m_s if tt is not None else nan_t,
            tt.acc_m_s2 if tt is not None else nan_t,
            r.lateness_s,
            r.work_s,
        )

    def event(self, e: Event) -> None:
        self.events.append(e)

    def close(self) -> None:
        pass

    def arrays(self) -> TraceArrays:
        n = len(self.names)
        self._index = {x: i for i, x in enumerate(self.names)}
        nan3 = np.full((n, 3), np.nan)
        cols = list(zip(*(self._row(r, nan3) for r in self._rows))) if self._rows else None
        if cols is None:
            e3 = np.zeros((0, n, 3))
            e1 = np.zeros((0, n))
            z = np.zeros(0)
            return TraceArrays(
                self.names,
                z,
                z,
                np.array([], str),
                e3,
                e3,
                e1,
                e1,
                e3,
                e1.astype(int),
                e1.astype(bool),
                e3,
                e3,
                e3,
                e3,
                e3,
                e3,
                z,
                e3,
                e3,
                e3,
                e3,
                np.zeros((0, 3)),
                np.zeros((0, 3)),
                np.zeros((0, 3)),
                z.astype(bool),
                z,
                np.zeros((0, 3)),
                np.zeros((0, 3)),
                np.zeros((0, 3)),
                z,
                z,
                tuple(self.events),
            )
        arr = [np.asarray(c) for c in cols]
        arr[2] = np.asarray(cols[2], dtype=str)
        return TraceArrays(self.names, *arr, events=tuple(self.events))
