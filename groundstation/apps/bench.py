"""`gs bench`: check a swarm on the bench, motors off, before it flies.

    code = run_bench(cfg, duration_s=5.0, out_dir="runs/bench")   # 0: every UAV met every threshold

For every configured UAV (its `radio://`/`udp://` URI, or a simulated Crazyflie started for it,
see groundstation/apps/hardware.py) this connects through the cflib driver, waits up to
`preflight.timeout_s` for the pre-flight checks to pass (the estimator converges after the reset
that connecting does), then measures for `duration_s` (`link.bench_probe`, see
drivers/cflib/bench_probe.py for what goes over the air), as many UAVs at once per Crazyradio as
its `radio.budget_packets_per_s` carries, round after round (radio_budget.bench_rounds; loopback
UAVs all at once):

* link echo latency, median and p99, and the share of echo requests answered (packet loss);
* the log rate achieved against the rate requested, over every log block of the UAV;
* the setpoint round trip: a setpoint sent → the same value read back through the Crazyflie's
  own `ctrltarget` log (median and p99 latency, share read back, every value read back one sent);
* battery, Flow deck, estimator and supervisor facts through `groundstation.core.safety.preflight_checks`,
  and a finite state estimate.

Motors off: the round-trip setpoints are zero-thrust attitude setpoints (what cflib's close_link
sends; the firmware's controller outputs nothing for thrust 0 but still takes the roll angle as its
target). Nothing here arms, takes off or sends a position setpoint. The probe watches the
Crazyflie's own `stabilizer.thrust` and flying bit and stops everything if either shows up.

Thresholds are the `bench:` config section (defaults from Crazyswarm2's warning engine: latency
≤ 10 ms, ack/receive rate ≥ 0.9). A UAV that misses one is named with the threshold's key. The
table goes to `stream`, the full result to `out_dir/bench.json`; the return value is the exit code.
"""

from __future__ import annotations

import json
import logging
import math
import sys
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from groundstation import __version__
from groundstation.apps.radio_budget import bench_rounds
from groundstation.core.errors import ConfigError, NotSupportedError
from groundstation.core.safety import preflight_checks

log = logging.getLogger(__name__)

EXIT_OK, EXIT_FAILED = 0, 1
PREFLIGHT_POLL_S = 0.05


@dataclass(frozen=True)
class Miss:
    """One threshold a UAV missed: the config key, what was measured, the limit."""

    threshold: str
    value: object
    limit: object
    text: str


@dataclass
class UavBench:
    name: str
    uri: str
    metrics: dict = field(default_factory=dict)
    checks: list = field(default_factory=list)  # pre-flight checks: {name, ok, detail}
    misses: list[Miss] = field(default_factory=list)

    @property
    def passed(self) -> bool:
        return not self.misses


# --- pure evaluation ---------------------------------------------------------------------------


def _pct_ms(values_s, q: float) -> float | None:
    return float(np.percentile(np.asarray(values_s, float), q) * 1e3) if len(values_s) else None


def _ratio(num: float, den: float) -> float | None:
    return float(num) / float(den) if den > 0 else None


def probe_metrics(probe: dict) -> dict:
    """The bench's numbers from one UAV's raw `bench_probe` result."""
    return {
        "window_s": probe["window_s"],
        "latency_ms_median": _pct_ms(probe["echo_rtt_s"], 50),
        "latency_ms_p99": _pct_ms(probe["echo_rtt_s"], 99),
        "echo_sent": probe["echo_sent"],
        "echo_answered": len(probe["echo_rtt_s"]),
        "echo_ratio": _ratio(len(probe["echo_rtt_s"]), probe["echo_sent"]),
        "log_received": probe["log_received"],
        "log_expected": probe["log_expected"],
        "log_rate_ratio": _ratio(probe["log_received"], probe["log_expected"]),
        "state_rate_hz": probe["state_rate_hz"],
        "roundtrip_ms_median": _pct_ms(probe["roundtrip_s"], 50),
        "roundtrip_ms_p99": _pct_ms(probe["roundtrip_s"], 99),
        "setpoints_sent": probe["setpoints_sent"],
        "setpoints_seen": probe["setpoints_seen"],
        "setpoint_seen_ratio": _ratio(probe["setpoints_seen"], probe["setpoints_sent"]),
        "ctrltarget_samples": probe["ctrl_samples"],
        "ctrltarget_mismatches": probe["ctrl_mismatches"],
        "has_ctrltarget": probe["has_ctrltarget"],
        "max_thrust": probe["max_thrust"],
        "flying_seen": probe["flying_seen"],
        "aborted": probe["aborted"],
    }


def evaluate(
    name: str,
    uri: str,
    cfg,
    connect_error: str | None,
    probe: dict | None,
    facts: dict | None,
    estimate_finite: bool | None,
) -> UavBench:
    """Apply the `bench:` thresholds (and, if enabled, the pre-flight checks) to one UAV."""
    r = UavBench(name, uri)
    if connect_error is not None:
        r.misses.append(Miss("connect", connect_error, None, f"{name}: not connected: {connect_error}"))
        return r
    if probe is None or probe.get("error"):
        why = (probe or {}).get("error") or "not measured"
        r.misses.append(Miss("probe", why, None, f"{name}: could not be measured: {why}"))
        return r
    r.metrics = probe_metrics(probe)
    r.misses += _link_misses(name, r.metrics, cfg.bench)
    facts = dict(facts or {})
    var = facts.get("kalman_var_m2")
    r.metrics.update(
        {
            "battery_v": facts.get("battery_v"),
            "flow_deck": facts.get("flow_deck"),
            "protocol_version": facts.get("protocol_version"),
            "kalman_var_max_m2": float(np.max(var)) if var is not None else None,
            "can_fly": facts.get("can_fly"),
            "estimate_finite": estimate_finite,
        }
    )
    if cfg.bench.preflight:
        checks = preflight_checks(facts, cfg, cfg.uav_type(name))
        r.checks = [{"name": c.name, "ok": c.ok, "detail": c.detail} for c in checks]
        r.misses += _preflight_misses(name, checks, estimate_finite)
    return r


def _link_misses(name: str, m: dict, b) -> list[Miss]:
    """The link, log and setpoint thresholds of `bench:` that the measured metrics `m` miss."""
    misses = []

    def miss(key, value, limit, text):
        misses.append(Miss(f"bench.{key}", value, limit, f"{name}: {text} (bench.{key})"))

    def upper(key, value, limit, what, unit):
        if value is None or not value <= limit:
            shown = "none" if value is None else f"{value:.1f} {unit}"
            miss(key, value, limit, f"{what} {shown} > {limit:g} {unit}")

    def lower(key, value, limit, what):
        if value is None or not value >= limit:
            shown = "none" if value is None else f"{value:.2f}"
            miss(key, value, limit, f"{what} {shown} < {limit:g}")

    upper("max_latency_ms", m["latency_ms_median"], b.max_latency_ms, "echo latency median", "ms")
    upper("max_latency_p99_ms", m["latency_ms_p99"], b.max_latency_p99_ms, "echo latency p99", "ms")
    lower("min_echo_ratio", m["echo_ratio"], b.min_echo_ratio, "echo answered ratio (packet loss)")
    lower("min_log_rate_ratio", m["log_rate_ratio"], b.min_log_rate_ratio, "log rate achieved/requested")
    if not m["has_ctrltarget"]:
        text = "no ctrltarget.roll in the log TOC: the setpoint round trip cannot be measured"
        miss("min_setpoint_seen_ratio", None, b.min_setpoint_seen_ratio, text)
    else:
        upper("max_roundtrip_ms", m["roundtrip_ms_median"], b.max_roundtrip_ms, "setpoint round trip median", "ms")
        upper("max_roundtrip_p99_ms", m["roundtrip_ms_p99"], b.max_roundtrip_p99_ms, "setpoint round trip p99", "ms")
        seen = "setpoints read back in ctrltarget"
        lower("min_setpoint_seen_ratio", m["setpoint_seen_ratio"], b.min_setpoint_seen_ratio, seen)
        if m["ctrltarget_mismatches"]:
            text = (
                f"{name}: {m['ctrltarget_mismatches']} ctrltarget samples hold a value never sent "
                f"(the firmware replaced the setpoint: not ready to fly?)"
            )
            misses.append(Miss("setpoint_value", m["ctrltarget_mismatches"], 0, text))
    if m["max_thrust"] > 0 or m["flying_seen"] or m["aborted"]:
        text = (
            f"{name}: motors not off during the bench (thrust {m['max_thrust']:g}, flying "
            f"{m['flying_seen']}): {m['aborted'] or 'check the rig'}"
        )
        misses.append(Miss("motors_off", m["max_thrust"], 0.0, text))
    return misses


def _preflight_misses(name: str, checks, estimate_finite: bool | None) -> list[Miss]:
    """The failed pre-flight checks (bench.preflight), and a NaN state estimate."""
    misses = [
        Miss(
            f"preflight.{c.name}",
            c.detail,
            None,
            f"{name}: pre-flight check '{c.name}' failed: {c.detail} (bench.preflight)",
        )
        for c in checks
        if not c.ok
    ]
    if not estimate_finite:
        text = f"{name}: pre-flight check 'estimate finite' failed: the state estimate is NaN (bench.preflight)"
        misses.append(Miss("preflight.estimate finite", estimate_finite, True, text))
    return misses


# --- output ------------------------------------------------------------------------------------


def _f(v, fmt="{:.1f}") -> str:
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "-"
    if isinstance(v, bool):
        return "yes" if v else "NO"
    return fmt.format(v)


TABLE_COLUMNS = (
    "uav",
    "echo ms p50/p99",
    "answered",
    "log rate",
    "round trip ms p50/p99",
    "read back",
    "battery V",
    "Flow deck",
    "est. var m²",
    "can fly",
    "result",
)


def format_table(results: list[UavBench]) -> str:
    rows = [TABLE_COLUMNS]
    for r in results:
        m = r.metrics
        rows.append(
            (
                r.name,
                f"{_f(m.get('latency_ms_median'))}/{_f(m.get('latency_ms_p99'))}",
                _f(m.get("echo_ratio"), "{:.2f}"),
                _f(m.get("log_rate_ratio"), "{:.2f}"),
                f"{_f(m.get('roundtrip_ms_median'))}/{_f(m.get('roundtrip_ms_p99'))}",
                _f(m.get("setpoint_seen_ratio"), "{:.2f}"),
                _f(m.get("battery_v"), "{:.2f}"),
                _f(m.get("flow_deck")),
                _f(m.get("kalman_var_max_m2"), "{:.0e}"),
                _f(m.get("can_fly")),
                "pass" if r.passed else "FAIL",
            )
        )
    widths = [max(len(row[k]) for row in rows) for k in range(len(TABLE_COLUMNS))]
    lines = ["  ".join(c.ljust(w) for c, w in zip(row, widths)).rstrip() for row in rows]
    lines.insert(1, "  ".join("-" * w for w in widths))
    return "\n".join(lines)


def bench_json(results: list[UavBench], cfg, duration_s: float) -> dict:
    return {
        "version": __version__,
        "config_sources": list(cfg.sources),
        "duration_s": duration_s,
        "thresholds": asdict(cfg.bench),
        "passed": all(r.passed for r in results),
        "failures": [m.text for r in results for m in r.misses],
        "uavs": {
            r.name: {
                "uri": r.uri,
                "passed": r.passed,
                "metrics": r.metrics,
                "preflight": r.checks,
                "misses": [asdict(m) for m in r.misses],
            }
            for r in results
        },
    }


# --- orchestration -------------------------------------------------------------------------------


def _wait_preflight(link, names, cfg, clock) -> None:
    """Until every UAV's pre-flight checks pass (the estimator converging), or preflight.timeout_s."""
    deadline = clock.now() + cfg.preflight.timeout_s
    pending = list(names)
    while pending and clock.now() < deadline:
        info = link.preflight_info(pending)
        pending = [n for n in pending if not all(c.ok for c in preflight_checks(info.get(n, {}), cfg, cfg.uav_type(n)))]
        if pending:
            clock.sleep_until(min(deadline, clock.now() + PREFLIGHT_POLL_S))


def run_bench(cfg, duration_s: float | None = None, out_dir=None, quiet: bool = False, stream=sys.stdout) -> int:
    """Bench-check every configured UAV with the motors off; 0 if all met every threshold, else 1."""
    from groundstation.apps.backends import RunContext, open_swarm
    from groundstation.apps.hardware import cflib_uris
    from groundstation.core.clock import RealClock

    duration = cfg.bench.duration_s if duration_s is None else float(duration_s)
    if not (math.isfinite(duration) and duration > 0):
        raise ConfigError(f"bench: duration {duration_s!r} must be a number of seconds > 0")
    out = Path(out_dir) if out_dir is not None else Path("runs") / "bench"
    out.mkdir(parents=True, exist_ok=True)
    clock = RealClock()
    ctx = RunContext(cfg, clock)
    with cflib_uris(cfg, ctx) as uris:
        link = open_swarm(uris, ctx)
        if not hasattr(link, "bench_probe"):
            raise NotSupportedError(
                f"gs bench measures a radio link; {sorted(set(uris.values()))} have none "
                f"(use radio:// or udp:// URIs, or none for simulated Crazyflies)"
            )
        shown_uris = dict(uris)  # simulated UAVs' URIs are already their mock's udp:// ones
        if not quiet:
            print(
                f"gs bench: {len(uris)} UAVs, motors off, {duration:g} s: "
                + ", ".join(f"{n} {u}" for n, u in shown_uris.items()),
                file=stream,
                flush=True,
            )
        try:
            errors, probes, facts, finite = _measure(link, cfg, clock, duration)
        finally:
            link.close()
    results = [
        evaluate(n, shown_uris[n], cfg, errors.get(n), probes.get(n), facts.get(n), finite.get(n)) for n in link.names
    ]
    report = bench_json(results, cfg, duration)
    path = out / "bench.json"
    path.write_text(json.dumps(report, indent=2, default=str) + "\n")
    failures = report["failures"]
    if not quiet:
        print(format_table(results), file=stream)
    for text in failures:
        print(f"FAIL {text}", file=stream)
    if not quiet:
        verdict = "every UAV passed" if not failures else f"{sum(not r.passed for r in results)} UAV(s) failed"
        print(f"gs bench: {verdict}; wrote {path}", file=stream, flush=True)
    log.info("bench: %s", "pass" if not failures else "; ".join(failures))
    return EXIT_OK if not failures else EXIT_FAILED


def _measure(link, cfg, clock, duration_s: float):
    """Connect, wait for the pre-flight facts, probe the connected UAVs for `duration_s`:
    (connect errors, probes, pre-flight facts, whether each estimate is finite), by UAV name."""
    b = cfg.bench
    errors = link.connect(cfg.mission.connect_timeout_s)
    up = [n for n in link.names if errors.get(n) is None]
    if not up:
        return errors, {}, {}, {}
    _wait_preflight(link, up, cfg, clock)
    rounds, per_radio = bench_rounds(cfg, up)
    if len(rounds) > 1:
        log.info(
            "bench: %d rounds within each radio's budget (UAVs probed at once per radio: %s)", len(rounds), per_radio
        )
    probes: dict = {}
    for names in rounds:
        probes.update(
            link.bench_probe(
                names,
                duration_s,
                echo_hz=b.echo_rate_hz,
                setpoint_hz=b.setpoint_rate_hz,
                answer_timeout_s=b.answer_timeout_s,
            )
        )
    facts = link.preflight_info(up)
    snap = link.read(clock.now())
    finite = {
        n: bool(np.isfinite(snap.pos_m[i]).all() and np.isfinite(snap.vel_m_s[i]).all())
        for i, n in enumerate(snap.names)
    }
    return errors, probes, facts, finite
