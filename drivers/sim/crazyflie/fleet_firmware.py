"""The firmware parts of `CrazyflieFleet`: its supervisor, commander priorities and Kalman variances.

Kept apart from model.py so the fleet's flight code stays readable: `init_firmware` gives a fleet
its `supervisor` (firmware.supervisor), `commander` (priorities and setpoint stamps) and `kvar`
(estimator variances) for the configured release (`sim.firmware`) and platform (`sim.platform`);
`supervise(fleet, t)` runs the supervisor's 25 Hz ticks due by t and imposes what it decides on the
fleet's arrays (motors, source, locked, the level-out mask). `fleet` is the CrazyflieFleet.
"""

from __future__ import annotations

import numpy as np

from gs_drivers.sim.crazyflie.firmware import supervisor as fw_supervisor
from gs_drivers.sim.crazyflie.firmware.commander import Commander
from gs_drivers.sim.crazyflie.firmware.kalman_var import KalmanVariance
from gs_drivers.sim.crazyflie.firmware.versions import firmware_release, requires_arming

_NONE, _HL, _LOW = 0, 1, 2  # model.Source


def init_firmware(fleet, cfg, t0_s: float) -> None:
    """The supervisor, the commander's priorities and the estimator's variances (firmware package).

    The Crazyflie was switched on before the ground station connects: the supervisor is run
    through its boot transitions (NotInitialized .. ReadyToFly, 0.2 s) ending at t0_s."""
    n = fleet.n
    rel = firmware_release(getattr(cfg, "firmware", None))
    fleet.firmware = rel
    fleet.supervisor = fw_supervisor.Supervisor(
        n,
        require_arming=requires_arming(getattr(cfg, "platform", "cf2")),
        has_arming_state=rel.protocol >= 12,
        hl_info_bits=rel.protocol >= 10,
        wdt_warning_s=cfg.watchdog_level_s,
        wdt_timeout_s=cfg.watchdog_cutoff_s,
        compiled=fleet.compiled,
    )
    fleet.commander = Commander(n, t0_s)
    fleet.kvar = KalmanVariance(n, t0_s)
    fleet.hl_planner_enabled = np.zeros(n, bool)  # False until a HL command or a CRTP setpoint
    fleet._sup_next_t = float(t0_s) - 0.2
    fleet._sup_key = None  # the supervisor states the masks below were derived from (`supervise`)
    supervise(fleet, float(t0_s))


def supervise(fleet, t: float) -> np.ndarray:
    """The supervisor's 25 Hz ticks due by t, then what it imposes on every UAV; returns the mask of
    UAVs a streamed setpoint commands. Blocked (outside Arming..Landed): motors off; not allowed
    to fly: a high-level plan is stopped (crtpCommanderBlock); WarningLevelOut: level out
    (`_sup_level`); ExceptFreeFall / Locked: locked for good."""
    sup = fleet.supervisor
    while fleet._sup_next_t <= t:
        ts = fleet._sup_next_t
        fleet.commander.hl_tick(ts, fleet.hl_planner_enabled & (fleet.source != _LOW))
        on = fleet.motors_on
        acc_g = np.zeros((fleet.n, 3))
        acc_g[:, 2] = on | (fleet.pos[:, 2] <= 0.0)  # 1 g: thrust or the floor; 0: free fall
        if np.count_nonzero(fleet.tumbled):
            acc_g[fleet.tumbled, 2] = -1.0  # lying upside down
        sup.update(
            ts,
            on,
            acc_g,
            fleet.commander.age_s(ts),
            hl_active=fleet.source == _HL,
            hl_disabled=~fleet.hl_planner_enabled,
        )
        fleet._sup_next_t = ts + fw_supervisor.PERIOD_S
        key = sup.state.tobytes()
        if key != fleet._sup_key:  # the masks are functions of the states alone: kept while none moves
            fleet._sup_key = key
            fleet._sup_blocked = sup.motors_blocked
            fleet._sup_grounded = ~sup.can_fly
            fleet._sup_level = sup.level_out
            locks = sup.locks
            fleet._sup_locks = locks if np.count_nonzero(locks) else None
            fleet._sup_held = bool(np.count_nonzero(fleet._sup_blocked | fleet._sup_grounded))
        if fleet._sup_locks is not None:
            fleet.locked |= fleet._sup_locks
        fleet._sup_any = fleet._sup_held or bool(np.count_nonzero(fleet.locked))
    if not fleet._sup_any:  # nothing blocked (the usual case): skip the per-step masks
        return fleet.source == _LOW
    blocked = fleet._sup_blocked | fleet.locked
    if np.count_nonzero(blocked):
        fleet.motors_on[blocked] = False
        stop = blocked & (fleet.source != _LOW) | fleet.locked
        fleet.source[stop] = _NONE
    grounded = fleet._sup_grounded & (fleet.source == _HL)
    if np.count_nonzero(grounded):
        fleet.source[grounded] = _NONE
        fleet.motors_on[grounded] = False
    return fleet.source == _LOW
