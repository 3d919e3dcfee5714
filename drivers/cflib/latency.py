"""State-to-setpoint latency inside gs, over a whole run in fixed memory, with each hop on its own.

The definition (the figure summary.json reports for a cflib run): for every setpoint handed to cflib,
the time from the arrival of the state estimate it was computed from (the log packet's cflib
callback, `Uav.state`'s stamp) to the moment the tick's setpoints were handed to cflib. Per UAV,
not per tick. With the link process (drivers/cflib/linkproc.py) it splits into three hops:

    tick_ms   arrival -> the tick's `send` (waiting for the tick, the tick's work up to the send)
    hop_ms    the tick's `send` -> the child's sender thread takes the batch (shared memory, doorbell)
    cflib_ms  the child takes the batch -> every setpoint of it handed to cflib

Samples go into histograms of HIST_BIN_S bins up to HIST_MAX_S (larger ones in the last bin, the
maximum kept exactly), so an hour costs what a minute does and the percentiles cover the whole run.
"""

from __future__ import annotations

import math

import numpy as np

HIST_BIN_S = 0.0001  # 0.1 ms
HIST_MAX_S = 0.5
PARTS = ("total", "tick", "hop", "cflib")


class LatencyHistogram:
    """Counts of latencies in HIST_BIN_S bins; percentiles at a bin's upper edge (never flattering)."""

    def __init__(self, bin_s: float = HIST_BIN_S, max_s: float = HIST_MAX_S):
        self.bin_s = bin_s
        self.counts = np.zeros(int(round(max_s / bin_s)) + 1, np.int64)
        self.max_s = -math.inf

    def add(self, lat_s: np.ndarray) -> None:
        lat = np.asarray(lat_s, float)
        lat = lat[np.isfinite(lat)]
        if not len(lat):
            return
        k = np.clip((np.maximum(lat, 0.0) / self.bin_s).astype(np.int64), 0, len(self.counts) - 1)
        np.add.at(self.counts, k, 1)
        self.max_s = max(self.max_s, float(lat.max()))

    @property
    def samples(self) -> int:
        return int(self.counts.sum())

    def percentile_s(self, q: float) -> float:
        n = self.samples
        if not n:
            return math.nan
        k = int(np.searchsorted(np.cumsum(self.counts), math.ceil(q / 100.0 * n)))
        return min((k + 1) * self.bin_s, self.max_s)

    def reset(self) -> None:
        self.counts.fill(0)
        self.max_s = -math.inf


class LatencyStats:
    """One histogram per part (PARTS); `stats()` is what `latency_stats()` returns."""

    def __init__(self):
        self.hist = {p: LatencyHistogram() for p in PARTS}

    def note(self, arrival_s: np.ndarray, sent_s: np.ndarray | float, taken_s: float, handed_s: float) -> None:
        """One tick's setpoints: per UAV its estimate's arrival and the tick's send (NaN: not known);
        the child's taking of the batch and its hand-over to cflib (both once per batch)."""
        arrival_s = np.asarray(arrival_s, float)
        sent_s = np.broadcast_to(np.asarray(sent_s, float), arrival_s.shape)
        self.hist["total"].add(handed_s - arrival_s)
        self.hist["tick"].add(sent_s - arrival_s)
        sent = sent_s[np.isfinite(sent_s)]
        if len(sent):
            self.hist["hop"].add([taken_s - float(sent[0])])
        self.hist["cflib"].add([handed_s - taken_s])

    def stats(self) -> dict[str, float]:
        total = self.hist["total"]
        out: dict[str, float] = {
            "samples": total.samples,
            "p50_ms": total.percentile_s(50) * 1e3,
            "p99_ms": total.percentile_s(99) * 1e3,
            "max_ms": total.max_s * 1e3 if total.samples else math.nan,
        }
        for part in PARTS[1:]:
            h = self.hist[part]
            out[f"{part}_p50_ms"] = h.percentile_s(50) * 1e3
            out[f"{part}_p99_ms"] = h.percentile_s(99) * 1e3
        return out

    def reset(self) -> None:
        for h in self.hist.values():
            h.reset()
