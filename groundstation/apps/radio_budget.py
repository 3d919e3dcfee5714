"""The expected packet budget per Crazyradio, from the configured URIs and rates, printed before takeoff.

UAVs are grouped by (radio index, channel, data rate) of their `radio://N/CHANNEL/RATE[/ADDR]` URI;
`udp://`, `sim://`, `mock://` and no URI go into one "loopback" group with no limit, `usb://` into
"usb". Packets up (setpoints, keepalive echo) and down (state and status log blocks, echo answer)
are counted per dongle against `radio.budget_packets_per_s`, conservatively; a dongle over it, or
two dongles on the same or adjacent 2M channels, are warned. The model: docs/design.md ("Scale").
"""

from __future__ import annotations

import logging
import re
from dataclasses import dataclass

from groundstation.core.errors import ConfigError

log = logging.getLogger(__name__)

LOOPBACK = "loopback/no radio limit"
USB = "usb/no radio limit"
_RADIO_URI = re.compile(
    r"^radio://(?P<radio>\d+|\*)/(?P<channel>\d+)(?:/(?P<rate>250K|1M|2M))?(?:/(?P<addr>[0-9A-Fa-f]+))?"
    r"(?:\?.*)?$"
)
DEFAULT_DATARATE = "2M"  # cflib's default when a radio:// URI names no rate


@dataclass(frozen=True)
class RadioBudget:
    """One (radio, channel, data rate) group and what it is expected to carry per second."""

    radio: str  # the dongle index ("0"), "*" (cflib picks), or LOOPBACK / USB
    channel: int | None
    datarate: str | None
    uavs: tuple[str, ...]
    up_packets_per_s: float
    down_packets_per_s: float
    budget_packets_per_s: float | None  # None: no radio limit
    warnings: tuple[str, ...] = ()

    @property
    def total_packets_per_s(self) -> float:
        return self.up_packets_per_s + self.down_packets_per_s

    @property
    def limited(self) -> bool:
        return self.budget_packets_per_s is not None

    @property
    def load_ratio(self) -> float | None:
        return self.total_packets_per_s / self.budget_packets_per_s if self.limited else None

    @property
    def label(self) -> str:
        if not self.limited:
            return self.radio
        return f"radio {self.radio} ch {self.channel} {self.datarate}"


def per_uav_packets_per_s(setpoint_rate_hz: float) -> tuple[float, float]:
    """(up, down) packets per second of one UAV streamed by the cflib driver."""
    from gs_drivers.cflib.wire import KEEPALIVE_PERIOD_S, STATE_LOG_PERIOD_MS, STATUS_LOG_PERIOD_MS

    keepalive_hz = 1.0 / KEEPALIVE_PERIOD_S
    up = setpoint_rate_hz + keepalive_hz
    down = 1000.0 / STATE_LOG_PERIOD_MS + 1000.0 / STATUS_LOG_PERIOD_MS + keepalive_hz
    return up, down


def bench_packets_per_s(echo_hz: float, setpoint_hz: float) -> float:
    """Packets per second (up + down) that probing one UAV adds to its radio: the echo and its
    answer, the round-trip setpoint, the probe's ctrltarget log block (drivers/cflib/bench_probe.py)."""
    from gs_drivers.cflib.wire import BENCH_LOG_PERIOD_MS

    return 2.0 * echo_hz + setpoint_hz + 1000.0 / BENCH_LOG_PERIOD_MS


def bench_rounds(cfg, names: list[str]) -> tuple[list[list[str]], dict[str, int]]:
    """The UAVs `gs bench` probes together, round after round, so that no Crazyradio carries more
    than `radio.budget_packets_per_s`: every connected UAV of a dongle streams its state and status
    logs and the keepalive all along (per_uav_packets_per_s at no setpoints), and each probed one
    adds bench_packets_per_s. Returns (rounds, K per dongle); loopback and usb UAVs all go in round 1."""
    _, down_idle = per_uav_packets_per_s(0.0)
    idle = per_uav_packets_per_s(0.0)[0] + down_idle
    probe = bench_packets_per_s(cfg.bench.echo_rate_hz, cfg.bench.setpoint_rate_hz)
    by_dongle: dict[str, list[str]] = {}
    free: list[str] = []
    for n in names:
        radio, channel, _ = radio_key(cfg.uavs[n].uri)
        (by_dongle.setdefault(radio, []) if channel is not None else free).append(n)
    per_dongle: dict[str, int] = {}
    rounds: list[list[str]] = [list(free)]
    for radio, group in by_dongle.items():
        k = int((cfg.radio.budget_packets_per_s - idle * len(group)) // probe)
        if k < 1:
            log.warning(
                "bench: radio %s: %d connected UAVs leave no budget for a probe (%.0f packets/s); probing one at a time",
                radio,
                len(group),
                probe,
            )
            k = 1
        per_dongle[radio] = k
        for r, start in enumerate(range(0, len(group), k)):
            while len(rounds) <= r:
                rounds.append([])
            rounds[r].extend(group[start : start + k])
    return [r for r in rounds if r], per_dongle


def radio_key(uri: str | None) -> tuple[str, int | None, str | None]:
    """(radio, channel, datarate) of a URI; loopback and usb URIs have no channel. Raises ConfigError."""
    if not uri or not uri.startswith("radio://"):
        return (USB, None, None) if uri and uri.startswith("usb://") else (LOOPBACK, None, None)
    m = _RADIO_URI.match(uri)
    if m is None:
        raise ConfigError(f"radio budget: {uri!r} is not radio://N/CHANNEL[/250K|1M|2M][/ADDRESS]")
    channel = int(m["channel"])
    if not 0 <= channel <= 125:
        raise ConfigError(f"radio budget: {uri!r}: channel {channel} must be 0..125")
    return m["radio"], channel, m["rate"] or DEFAULT_DATARATE


def budget(cfg) -> list[RadioBudget]:
    """The expected packets per radio group for `cfg` (see the module docstring), radio groups first."""
    up1, down1 = per_uav_packets_per_s(cfg.scheduler.rate_hz)
    limit = cfg.radio.budget_packets_per_s
    groups: dict[tuple, list[str]] = {}
    for name, u in cfg.uavs.items():
        groups.setdefault(radio_key(u.uri), []).append(name)
    keys = sorted(groups, key=lambda k: (k[1] is None, str(k[0]), k[1] or 0, str(k[2])))
    rows = []
    for key in keys:
        radio, channel, rate = key
        names = tuple(groups[key])
        rows.append(
            RadioBudget(
                radio,
                channel,
                rate,
                names,
                up1 * len(names),
                down1 * len(names),
                limit if channel is not None else None,
            )
        )
    return _with_warnings(rows, limit, up1 + down1)


def _with_warnings(rows: list[RadioBudget], limit: float, per_uav: float) -> list[RadioBudget]:
    warn: dict[int, list[str]] = {i: [] for i in range(len(rows))}
    by_dongle: dict[str, list[int]] = {}
    for i, r in enumerate(rows):
        if r.limited:
            by_dongle.setdefault(r.radio, []).append(i)
    fit = int(limit // per_uav) if per_uav > 0 else 0
    for dongle, idx in by_dongle.items():
        total = sum(rows[i].total_packets_per_s for i in idx)
        n = sum(len(rows[i].uavs) for i in idx)
        if total > limit:
            msg = (
                f"radio {dongle}: {n} UAVs need {total:.0f} packets/s, over its budget of {limit:.0f} "
                f"(radio.budget_packets_per_s; about {fit} UAVs fit at these rates): "
                f"move some UAVs to another Crazyradio"
            )
            warn[idx[0]].append(msg)
    limited = [i for i in range(len(rows)) if rows[i].limited]
    for a_pos, a in enumerate(limited):
        for b in limited[a_pos + 1 :]:
            ra, rb = rows[a], rows[b]
            if ra.radio == rb.radio:
                continue
            gap = abs(ra.channel - rb.channel)
            min_gap = 2 if "2M" in (ra.datarate, rb.datarate) else 1
            if gap < min_gap:
                warn[b].append(
                    f"{ra.label} and {rb.label}: different radios on channels {gap} apart "
                    f"(need >= {min_gap} at {'2M' if min_gap == 2 else ra.datarate}): they interfere"
                )
    return [RadioBudget(**{**r.__dict__, "warnings": tuple(warn[i])}) for i, r in enumerate(rows)]


def warnings(rows: list[RadioBudget]) -> list[str]:
    """Every warning of a budget, in order."""
    return [w for r in rows for w in r.warnings]


def format_budget(rows: list[RadioBudget]) -> str:
    """A small table (one line per group) and the warnings, for printing before takeoff."""
    lines = [f"{'radio group':<28} {'UAVs':>4} {'up/s':>7} {'down/s':>7} {'total/s':>8} {'budget/s':>8} {'load':>6}"]
    for r in rows:
        budget_s = f"{r.budget_packets_per_s:.0f}" if r.limited else "-"
        load = f"{100 * r.load_ratio:.0f} %" if r.limited else "-"
        lines.append(
            f"{r.label:<28} {len(r.uavs):>4} {r.up_packets_per_s:>7.0f} {r.down_packets_per_s:>7.0f} "
            f"{r.total_packets_per_s:>8.0f} {budget_s:>8} {load:>6}"
        )
    lines += [f"WARNING: {w}" for w in warnings(rows)]
    return "\n".join(lines)
