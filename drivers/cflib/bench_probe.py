"""Bench measurements of each UAV's link for `gs bench`, with the motors off.

Run on the caller's thread: echo packets (15/0, header 0xB5, so cflib's own latency callback ignores
them), zero-thrust legacy RPYT setpoints whose roll angle encodes a sequence number, read back
through a temporary 100 Hz log block (`ctrltarget.roll`, `stabilizer.thrust`). Thrust 0 is what
cflib's `close_link` sends and what the firmware's PID turns into zero output (it zeroes the attitude
terms when the thrust setpoint is 0), yet the roll setpoint still reaches `ctrltarget`. A position
setpoint would not do: the position controller never commands less than its minimum thrust, so the
propellers would spin. If the UAV nevertheless reports thrust or flying, the probe stops at once and
sends the stop setpoint.
"""

from __future__ import annotations

import logging
import math
import struct
import threading
import time
from dataclasses import dataclass

from gs_drivers.cflib.mailboxes import Uav
from gs_drivers.cflib.wire import (
    BENCH_ECHO_HEADER,
    BENCH_LOG_PERIOD_MS,
    BENCH_VARS,
    ECHO_CHANNEL,
    LINKCTRL_PORT,
    SB_IS_FLYING,
    STATE_LOG_PERIOD_MS,
    STATUS_LOG_PERIOD_MS,
    init_cflib,
)

log = logging.getLogger(__name__)

BENCH_ROLL0_DEG, BENCH_ROLL_STEP_DEG, BENCH_ROLL_CODES = 0.5, 0.01, 400  # 0.50 .. 4.49 deg, thrust 0


@dataclass(frozen=True)
class ProbeTiming:
    """The probe's rates and waits (the keyword arguments of `bench_probe`)."""

    echo_hz: float = 50.0
    setpoint_hz: float = 20.0
    answer_timeout_s: float = 0.5
    start_timeout_s: float = 2.0

    def longest_s(self, duration_s: float) -> float:
        """The longest a probe of `duration_s` can take."""
        return duration_s + self.answer_timeout_s + self.start_timeout_s


def bench_probe(ready: list[Uav], not_ready: list[str], clock, duration_s: float, timing: ProbeTiming) -> dict:
    """Measure each ready UAV's link for `duration_s` (module docstring): raw numbers per UAV.

    Keys: window_s; echo_sent, echo_rtt_s (one per answered echo); setpoints_sent,
    setpoints_seen, roundtrip_s (send → first ctrltarget.roll sample with that value),
    ctrl_samples, ctrl_mismatches (samples after the first match with a value never sent);
    log_received / log_expected (every log block of this UAV during the window: the state
    and status blocks and the probe's own); state_rate_hz; max_thrust, flying_seen;
    aborted (None, or why the probe stopped early); error (a UAV that could not be probed).
    """
    init_cflib()
    out: dict[str, dict] = {n: {"error": "not connected"} for n in not_ready}
    states = _start_probes(ready, clock, timing.start_timeout_s, out)
    t0 = clock.now()
    for st in states:
        st.begin(t0)
    aborted = _probe_window(states, clock, t0, duration_s, timing)
    t_stop = clock.now()
    for st in states:
        st.close(t_stop)
    # Late answers to requests sent in the window still count, up to the answer timeout.
    if aborted is None:
        clock.sleep_until(t_stop + timing.answer_timeout_s)
    for st in states:
        _stop_probe_block(st)
        out[st.u.name] = _result(st, t_stop - t0, aborted, timing.answer_timeout_s)
    return out


def _start_probes(ready: list[Uav], clock, start_timeout_s: float, out: dict) -> list[ProbeState]:
    """Each UAV's probe log block, started; a UAV whose block fails goes into `out` with its error."""
    from cflib.crazyflie.log import LogConfig

    states: list[ProbeState] = []
    for u in ready:
        st = ProbeState(u)
        if _start_probe_block(st, clock, LogConfig):
            states.append(st)
        else:
            out[u.name] = {"error": st.error}
    deadline = time.monotonic() + start_timeout_s
    for st in states:
        if not st.started.wait(max(0.0, deadline - time.monotonic())):
            st.error = st.error or "the bench log block did not start"
    for st in [s for s in states if s.error]:
        out[st.u.name] = {"error": st.error}
    return [s for s in states if not s.error]


def _probe_window(states: list[ProbeState], clock, t0: float, duration_s: float, timing: ProbeTiming) -> str | None:
    """Echoes and setpoints on their own grids until the window ends; why it stopped early, or None."""
    from cflib.crtp.crtpstack import CRTPPacket

    echo_dt, sp_dt = 1.0 / timing.echo_hz, 1.0 / timing.setpoint_hz
    k_echo = k_sp = 0
    t_end = t0 + duration_s
    while True:
        t_echo, t_sp = t0 + k_echo * echo_dt, t0 + k_sp * sp_dt
        t_next = min(t_echo, t_sp)
        if t_next >= t_end:
            return None
        clock.sleep_until(t_next)
        unsafe = [s for s in states if s.unsafe]
        if unsafe:
            aborted = "motors reported running: " + ", ".join(
                f"{s.u.name} (thrust {s.max_thrust:g}{', flying' if s.flying_seen else ''})" for s in unsafe
            )
            log.error("bench: %s; stopping every UAV", aborted)
            for s in states:
                s.u.cf.commander.send_stop_setpoint()
            return aborted
        if t_echo <= t_sp:
            for st in states:
                pk = CRTPPacket()
                pk.set_header(LINKCTRL_PORT, ECHO_CHANNEL)
                pk.data = struct.pack("<Bd", BENCH_ECHO_HEADER, float(k_echo))
                st.echo_sent_s[k_echo] = clock.now()
                st.u.cf.send_packet(pk)
            k_echo += 1
        else:
            roll = bench_roll_deg(k_sp)
            for st in states:
                st.roll_sent_s[roll] = clock.now()
                st.sent_values.add(roll)
                st.seen_values.discard(roll)  # the codes wrap after BENCH_ROLL_CODES setpoints
                st.u.cf.commander.send_setpoint(roll, 0.0, 0.0, 0)  # thrust 0: motors off
                st.setpoints_sent += 1
            k_sp += 1


def _result(st: ProbeState, window_s: float, aborted: str | None, answer_timeout_s: float) -> dict:
    expected = window_s * (
        1000.0 / STATE_LOG_PERIOD_MS
        + 1000.0 / STATUS_LOG_PERIOD_MS
        + (1000.0 / BENCH_LOG_PERIOD_MS if st.has_ctrl else 0.0)
    )
    rtts = [
        st.echo_rx_s[k] - st.echo_sent_s[k]
        for k in st.echo_rx_s
        if k in st.echo_sent_s and st.echo_rx_s[k] - st.echo_sent_s[k] <= answer_timeout_s
    ]
    return {
        "window_s": window_s,
        "echo_sent": len(st.echo_sent_s),
        "echo_rtt_s": sorted(rtts),
        "setpoints_sent": st.setpoints_sent,
        "setpoints_seen": len(st.roundtrip_s),
        "roundtrip_s": sorted(st.roundtrip_s),
        "ctrl_samples": st.ctrl_samples,
        "ctrl_mismatches": st.ctrl_mismatches,
        "has_ctrltarget": st.has_ctrl,
        "log_received": (st.state_rx_end - st.state_rx0) + (st.status_rx_end - st.status_rx0) + st.ctrl_in_window,
        "log_expected": expected,
        "state_rate_hz": (st.state_rx_end - st.state_rx0) / window_s if window_s > 0 else math.nan,
        "max_thrust": st.max_thrust,
        "flying_seen": st.flying_seen,
        "aborted": aborted,
        "error": None,
    }


def _start_probe_block(st: ProbeState, clock, LogConfig) -> bool:
    from cflib.crtp.crtpstack import CRTPPort

    u = st.u
    if u.echo_cb is None:

        def on_echo(pk, u=u):
            p = u.probe
            if p is None or len(pk.data) != 9:
                return
            header, seq = struct.unpack("<Bd", pk.data)
            if header == BENCH_ECHO_HEADER:
                p.echo_rx_s.setdefault(int(seq), clock.now())

        u.echo_cb = on_echo
        u.cf.add_header_callback(on_echo, CRTPPort.LINKCTRL, ECHO_CHANNEL)
    toc = u.cf.log.toc
    conf = LogConfig(name="gs_bench", period_in_ms=BENCH_LOG_PERIOD_MS)
    for v, fetch_as in BENCH_VARS:
        if toc.get_element_by_complete_name(v) is not None:
            conf.add_variable(v, fetch_as)
    st.has_ctrl = any(v.name == "ctrltarget.roll" for v in conf.variables)
    if not conf.variables:
        st.started.set()
        return True
    clock_now = clock.now

    def on_data(ts, data, conf, st=st):
        st.on_ctrl(clock_now(), data.get("ctrltarget.roll"), data.get("stabilizer.thrust", 0.0))

    def on_started(conf, started, st=st):
        if started:
            st.started.set()

    def on_error(conf, msg, st=st):
        st.error = f"bench log block: {msg}"
        st.started.set()

    try:
        u.cf.log.add_config(conf)
        conf.data_received_cb.add_callback(on_data)
        conf.started_cb.add_callback(on_started)
        conf.error_cb.add_callback(on_error)
        u.probe = st
        conf.start()
    except (KeyError, AttributeError) as exc:
        st.error = f"bench log block: {exc}"
        u.probe = None
        return False
    st.conf = conf
    return True


def _stop_probe_block(st: ProbeState) -> None:
    u = st.u
    u.probe = None
    if st.conf is not None and u.cf.link is not None:
        try:
            st.conf.delete()
        except (KeyError, AttributeError) as exc:
            log.debug("%s: bench log block delete: %s", u.name, exc)


def bench_roll_deg(k: int) -> float:
    """The roll angle coding bench setpoint k, as the float32 the Crazyflie logs back."""
    v = BENCH_ROLL0_DEG + (k % BENCH_ROLL_CODES) * BENCH_ROLL_STEP_DEG
    return struct.unpack("<f", struct.pack("<f", v))[0]


class ProbeState:
    """One UAV's bench probe; `on_ctrl` and the echo callback run on cflib's threads (append only)."""

    def __init__(self, u: Uav):
        self.u = u
        self.started = threading.Event()
        self.error: str | None = None
        self.conf = None
        self.has_ctrl = False
        self.t0 = math.inf
        self.t_stop = math.inf
        self.echo_sent_s: dict[int, float] = {}
        self.echo_rx_s: dict[int, float] = {}
        self.roll_sent_s: dict[float, float] = {}
        self.sent_values: set[float] = set()
        self.seen_values: set[float] = set()
        self.roundtrip_s: list[float] = []
        self.setpoints_sent = 0
        self.ctrl_samples = 0
        self.ctrl_in_window = 0
        self.ctrl_mismatches = 0
        self.matched_once = False
        self.max_thrust = 0.0
        self.flying_seen = False
        self.state_rx0 = self.status_rx0 = self.state_rx_end = self.status_rx_end = 0

    @property
    def unsafe(self) -> bool:
        return self.max_thrust > 0.0 or self.flying_seen

    def begin(self, t0: float) -> None:
        self.t0 = t0
        self.state_rx0, self.status_rx0 = self.u.state_rx, self.u.status_rx

    def close(self, t_stop: float) -> None:
        self.t_stop = t_stop
        self.state_rx_end, self.status_rx_end = self.u.state_rx, self.u.status_rx
        info = int(self.u.status[2])
        self.flying_seen |= bool((info >> SB_IS_FLYING) & 1)

    def on_ctrl(self, t: float, roll, thrust) -> None:
        if t < self.t0:
            return
        if t <= self.t_stop:
            self.ctrl_in_window += 1
        if thrust is not None and math.isfinite(thrust):
            self.max_thrust = max(self.max_thrust, float(thrust))
        if (int(self.u.status[2]) >> SB_IS_FLYING) & 1:
            self.flying_seen = True
        if roll is None:
            return
        self.ctrl_samples += 1
        sent = self.roll_sent_s.get(roll)
        if sent is not None:
            self.matched_once = True
            if roll not in self.seen_values:
                self.seen_values.add(roll)
                self.roundtrip_s.append(t - sent)
        elif self.matched_once and roll not in self.sent_values:
            self.ctrl_mismatches += 1
