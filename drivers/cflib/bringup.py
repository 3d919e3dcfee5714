"""Connecting a swarm: every UAV moves through its own stages, none waits for another.

TOC and param download ("fully connected") → the onboard controller (`stabilizer.controller` from
`controller.onboard`, its echo must read back what was written) and the estimator in the world
frame (`kalman.initialX/Y/Z`, `kalman.initialYaw`, then `kalman.resetEstimation` 1 → 0), done at
the echoes of those writes → the state and status log blocks → the first state sample. cflib's callbacks only set events and
mailboxes; `bring_up` polls the events until every UAV is through or the deadline passes.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable

from gs_drivers.cflib.mailboxes import Uav
from gs_drivers.cflib.radios import explain_link_failure
from gs_drivers.cflib.units import hl_yaw_rad_from_deg
from gs_drivers.cflib.wire import (
    LEGACY_SUPERVISOR_VARS,
    ONBOARD_CONTROLLER_CODE,
    POSITION_VAR_VARS,
    SB_CAN_FLY,
    SB_IS_FLYING,
    SB_IS_TUMBLED,
    STATE_LOG_PERIOD_MS,
    STATE_VARS,
    STATUS_LOG_PERIOD_MS,
    STATUS_VARS,
    VELOCITY_VAR_VARS,
    first_line,
)

log = logging.getLogger(__name__)

TOC = "TOC and param download"
RESET = "controller choice and estimator reset (stabilizer.controller, kalman.resetEstimation echoes)"
FIRST_STATE = "first state estimate"


def bring_up(uavs: list[Uav], deadline: float, start_logging: Callable[[Uav], None]) -> None:
    """Move every UAV through the stages on its own: a UAV that never answers holds up nobody but
    itself, and fails at the deadline (its `error` says at which stage)."""
    stage = {u.name: TOC for u in uavs}
    pending = list(uavs)
    while pending:
        for u in list(pending):
            if u.error is None and u.lost is not None:
                u.error = u.lost
            if u.error is not None:
                pending.remove(u)
                continue
            if stage[u.name] == TOC and u.fully_connected.is_set():
                start_controller_choice(u)
                start_estimator_reset(u)
                stage[u.name] = RESET
            if stage[u.name] == RESET and u.reset_acked.is_set() and u.controller_acked.is_set():
                start_logging(u)
                stage[u.name] = FIRST_STATE
            if stage[u.name] == FIRST_STATE and u.first_state.is_set():
                pending.remove(u)
        if not pending:
            break
        left = deadline - time.monotonic()
        if left <= 0:
            for u in pending:
                if u.error is None:
                    u.error = f"no answer during {stage[u.name]} before the connect timeout"
            break
        time.sleep(min(0.01, left))  # connect only; callbacks set the events


def attach_link_callbacks(u: Uav) -> None:
    cf = u.cf

    def failed(uri, msg, u=u):
        u.error = u.error or f"connection failed: {explain_link_failure(msg) or first_line(msg)}"
        u.fully_connected.set()
        u.reset_acked.set()
        u.controller_acked.set()
        u.first_state.set()

    def lost(uri, msg, u=u):
        u.lost = f"connection lost: {first_line(msg)}"
        log.warning("%s: %s", u.name, u.lost)

    cf.connection_failed.add_callback(failed)
    cf.connection_lost.add_callback(lost)
    cf.fully_connected.add_callback(lambda uri, u=u: u.fully_connected.set())


def start_controller_choice(u: Uav) -> None:
    """stabilizer.controller := the code of `u.onboard_controller`, checked on its echo: the firmware's
    default is 0 (auto: PID on a Crazyflie 2.1), so gs never flies on whatever the UAV booted with.
    A firmware without the parameter, or an echo with another value, fails the UAV's connect."""
    want = u.onboard_controller
    if want is None:
        u.controller_acked.set()
        return
    code = ONBOARD_CONTROLLER_CODE.get(want)
    if code is None:
        u.error = f"controller.onboard {want!r}: not one of {sorted(ONBOARD_CONTROLLER_CODE)}"
        u.controller_acked.set()
        return

    def echoed(name, value, u=u, code=code, want=want):
        try:
            got = int(float(value))
        except (TypeError, ValueError):
            got = value
        if got != code:
            u.error = u.error or (
                f"stabilizer.controller reads back {got!r} after writing {code} ({want}): "
                f"this firmware does not run the {want} controller"
            )
        u.controller_acked.set()

    p = u.cf.param
    try:
        p.add_update_callback(group="stabilizer", name="controller", cb=echoed)
        p.set_value("stabilizer.controller", str(code))
    except (KeyError, AttributeError) as exc:
        u.error = f"controller choice: this firmware has no parameter stabilizer.controller ({exc})"
        u.controller_acked.set()


def start_estimator_reset(u: Uav) -> None:
    """World frame: kalman.initialX/Y/Z/Yaw = the configured start, then resetEstimation 1 → 0."""

    def echoed(name, value, u=u):
        u.reset_echoes += 1
        if u.reset_echoes >= 2:
            u.reset_acked.set()

    p = u.cf.param
    x, y, z = u.initial_pos_m
    try:
        p.add_update_callback(group="kalman", name="resetEstimation", cb=echoed)
        p.set_value("kalman.initialX", repr(float(x)))
        p.set_value("kalman.initialY", repr(float(y)))
        p.set_value("kalman.initialZ", repr(float(z)))
        p.set_value("kalman.initialYaw", repr(hl_yaw_rad_from_deg(u.initial_yaw_deg)))
        p.set_value("kalman.resetEstimation", "1")
        p.set_value("kalman.resetEstimation", "0")
    except (KeyError, AttributeError) as exc:
        u.error = f"estimator setup: {exc}"
        u.reset_acked.set()


def start_logging(u: Uav, clock_now: Callable[[], float], mirror=None, i: int = 0) -> None:
    """The state and status log blocks; each sample replaces its mailbox (and its mirror row)."""
    from cflib.crazyflie.log import LogConfig

    def on_state(ts, data, conf, u=u):
        u.state = (
            data["stateEstimate.x"],
            data["stateEstimate.y"],
            data["stateEstimate.z"],
            data["stateEstimate.vx"],
            data["stateEstimate.vy"],
            data["stateEstimate.vz"],
            clock_now(),
        )
        u.state_rx += 1
        u.state_stamps.append(u.state[6])
        if mirror is not None:
            mirror.state(i, u.state)
        u.first_state.set()

    def on_status(ts, data, conf, u=u):
        g = data.get
        var_names = VELOCITY_VAR_VARS if u.variance_kind == "velocity" else POSITION_VAR_VARS
        u.status = (
            g("pm.vbat", math.nan),
            g("pm.state", -1),
            info_bits(data),
            g(var_names[0], math.nan),
            g(var_names[1], math.nan),
            g(var_names[2], math.nan),
            clock_now(),
        )
        u.status_rx += 1
        if mirror is not None:
            mirror.status(i, u.status)

    def on_error(conf, msg, u=u):
        u.error = u.error or f"log block {conf.name}: {msg}"
        u.first_state.set()

    try:
        for conf, cb in zip(_log_configs(u, LogConfig), (on_state, on_status)):
            if not conf.variables:
                continue
            u.cf.log.add_config(conf)
            conf.data_received_cb.add_callback(cb)
            conf.error_cb.add_callback(on_error)
            conf.start()
            u.log_configs.append(conf)
    except (KeyError, AttributeError) as exc:
        u.error = f"logging setup: {exc}"
        u.first_state.set()


def info_bits(data: dict) -> int:
    """supervisor.info, or on firmware without it (before 2023.06) the same bits made from
    sys.canfly / sys.isFlying / sys.isTumbled; -1 when the firmware offers neither (can fly unknown)."""
    if "supervisor.info" in data:
        return int(data["supervisor.info"])
    if "sys.canfly" not in data:
        return -1
    return (
        (int(bool(data["sys.canfly"])) << SB_CAN_FLY)
        | (int(bool(data.get("sys.isFlying", 0))) << SB_IS_FLYING)
        | (int(bool(data.get("sys.isTumbled", 0))) << SB_IS_TUMBLED)
    )


def _log_configs(u: Uav, LogConfig) -> tuple:
    """The state block (every variable) and the status block (the variables this firmware offers;
    sets `u.variance_kind` and `u.supervisor_source` from what it found)."""
    state = LogConfig(name="gs_state", period_in_ms=STATE_LOG_PERIOD_MS)
    for v, fetch_as in STATE_VARS:
        state.add_variable(v, fetch_as)
    toc = u.cf.log.toc
    offered = [(v, t) for v, t in STATUS_VARS if toc.get_element_by_complete_name(v) is not None]
    names = {v for v, _ in offered}
    if "supervisor.info" not in names:
        legacy = [(v, t) for v, t in LEGACY_SUPERVISOR_VARS if toc.get_element_by_complete_name(v) is not None]
        u.supervisor_source = "sys" if legacy else None
        log.warning(
            "%s: no supervisor.info (firmware before 2023.06): %s",
            u.name,
            "can fly / flying / tumbled from sys.canfly, sys.isFlying, sys.isTumbled"
            if legacy
            else "nor sys.canfly: the 'supervisor can fly' check cannot pass",
        )
        offered += legacy
    if not set(POSITION_VAR_VARS) <= names:
        velocity = [(v, "float") for v in VELOCITY_VAR_VARS if toc.get_element_by_complete_name(v) is not None]
        offered = [(v, t) for v, t in offered if v not in POSITION_VAR_VARS] + velocity
        u.variance_kind = "velocity" if velocity else None
        log.warning(
            "%s: no kalman.varX/Y/Z in the log TOC: the estimator check %s",
            u.name,
            "falls back to the velocity variances kalman.varPX/PY/PZ, which pass right after a reset"
            if velocity
            else "cannot pass",
        )
    status = LogConfig(name="gs_status", period_in_ms=STATUS_LOG_PERIOD_MS)
    for v, fetch_as in offered:
        status.add_variable(v, fetch_as)
    return state, status
