"""The Crazyflie supervisor: its state machine, arming, the is-flying/tumble checks, supervisor.info.

Re-implemented from the firmware's supervisor.c and supervisor_state_machine.c (2026.08 and 2025.12)
and docs/functional-areas/supervisor. Vectorised over N UAVs: one array per field of the firmware's
SupervisorMem_t. `update(t_s, ...)` is supervisorUpdate, which the stabilizer runs at 25 Hz
(RATE_SUPERVISOR): it gathers the condition bits, takes the first matching transition of the
current state's list (triggers met and blockers not met, in the firmware's order), runs the
post-transition actions (arming/landing times, disarm outside the flight states, auto-arm) and
refreshes the info bitfield that `supervisor.info` logs and the supervisor port answers.

What the rest of the firmware reads from it:
- `can_fly`: ReadyToFly, Flying, WarningLevelOut, Landed. Outside these the stabilizer blocks the
  high-level commander (its commands answer EBUSY and a running plan is stopped) and zeroes the
  setpoint.
- `motors_allowed`: `can_fly` or Arming; else the motors are stopped (`motors_blocked`).
- `level_out`: WarningLevelOut (a streamed setpoint older than 500 ms while flying): roll and
  pitch 0, height kept. A setpoint older than 2 s while flying: ExceptFreeFall, then Locked.
- Locked is final (reboot required): emergency stop (supervisor port, or localization port before
  protocol 12), the emergency-stop watchdog not renewed within 1 s, or the param stabilizer.stop.

Arming: platforms with CONFIG_MOTORS_REQUIRE_ARMING (CF 2.1 Brushless, Bolt) wait in
PreFlChecksPassed for an arming request; the cf2 (Crazyflie 2.1/2.1+) arms itself on entering it
(AUTO_ARMING, bit 2 of supervisor.info). Arming is refused unless in PreFlChecksPassed. The
pre-flight timeout (supervisor.prefltTimeout, 30 s) in ReadyToFly without flying goes back to
PreFlChecksNotPassed and disarms: an auto-arming cf2 re-arms within 3 supervisor ticks (~120 ms,
during which the motors are blocked and high-level commands are refused); a Brushless must be
armed again. After landing, supervisor.landedTimeout (3 s) resets the same way.
"Is flying" is thrust-based: any motor above the idle thrust within the last 2 s (hysteresis).
Tumble: accelerometer z below 0.5 g for over 1 s, or below -0.2 g (upside down) for over 0.1 s;
free fall (all axes below 0.1 g) restarts the clock. Crash detection (supervisor.crashDetectGs) is
off by default. The RPM checks of bidirectional DSHOT (Brushless) are not simulated: the arming
spin-up passes at once, as in builds without DSHOT telemetry.

Firmware before 2026.04 (protocol < 12, e.g. 2025.12) has no Arming state (PreFlChecksPassed goes
straight to ReadyToFly) and no deck-fault condition; before 2025.09 (protocol < 10) supervisor.info
has no high-level bits (8-10). `Supervisor(n, has_arming_state=..., hl_info_bits=...)` selects it.
"""

from __future__ import annotations

import enum

import numpy as np

RATE_HZ = 25.0  # RATE_SUPERVISOR
PERIOD_S = 1.0 / RATE_HZ
IS_FLYING_HYSTERESIS_S = 2.0
WDT_STABILIZE_S = 0.5  # COMMANDER_WDT_TIMEOUT_STABILIZE
WDT_SHUTDOWN_S = 2.0  # COMMANDER_WDT_TIMEOUT_SHUTDOWN
ESTOP_WATCHDOG_S = 1.0  # DEFAULT_EMERGENCY_STOP_WATCHDOG_TIMEOUT
PREFLIGHT_TIMEOUT_S = 30.0  # supervisor.prefltTimeout default (ms in the firmware)
LANDED_TIMEOUT_S = 3.0  # supervisor.landedTimeout
SPINUP_TIMEOUT_S = 2.0  # supervisor.spinupTimeout
TUMBLE_TILT_ACC_Z_G = 0.5
TUMBLE_TILT_S = 1.0
TUMBLE_UPSIDE_DOWN_ACC_Z_G = -0.2
TUMBLE_UPSIDE_DOWN_S = 0.1
FREE_FALL_G = 0.1


class State(enum.IntEnum):
    NOT_INITIALIZED = 0
    PRE_FL_CHECKS_NOT_PASSED = 1
    PRE_FL_CHECKS_PASSED = 2
    ARMING = 3
    READY_TO_FLY = 4
    FLYING = 5
    LANDED = 6
    RESET = 7
    WARNING_LEVEL_OUT = 8
    EXCEPT_FREE_FALL = 9
    LOCKED = 10
    CRASHED = 11


# Condition bits (supervisorConditions_t).
ARMED = 1 << 0
IS_FLYING = 1 << 1
IS_TUMBLED = 1 << 2
WDT_WARNING = 1 << 3
WDT_TIMEOUT = 1 << 4
EMERGENCY_STOP = 1 << 5
CRASHED = 1 << 6
PREFLIGHT_TIMEOUT = 1 << 7
LANDING_TIMEOUT = 1 << 8
DECK_FAULT = 1 << 9
RPM_AT_ARMING_VALID = 1 << 10
SPINUP_TIMEOUT = 1 << 11
MOTORS_NOT_RESPONDING = 1 << 12

# supervisor.info bits
INFO_CAN_BE_ARMED, INFO_IS_ARMED, INFO_AUTO_ARM, INFO_CAN_FLY = 0, 1, 2, 3
INFO_IS_FLYING, INFO_IS_TUMBLED, INFO_IS_LOCKED, INFO_IS_CRASHED = 4, 5, 6, 7
INFO_HL_ACTIVE, INFO_HL_FINISHED, INFO_HL_DISABLED = 8, 9, 10

_ALL, _ANY, _ALWAYS, _NEVER = 0, 1, 2, 3
S = State
# One transition: (new state, triggers, negated triggers, trigger combiner, blockers, negated blockers,
# blocker combiner), as supervisor_state_machine.c lists them (2026.08), first match wins.
_ESTOP = (S.EXCEPT_FREE_FALL, EMERGENCY_STOP, 0, _ANY, 0, 0, _NEVER)
_TABLE_2026 = {
    S.NOT_INITIALIZED: [(S.PRE_FL_CHECKS_NOT_PASSED, 0, 0, _ALWAYS, 0, 0, _NEVER)],
    S.PRE_FL_CHECKS_NOT_PASSED: [_ESTOP, (S.PRE_FL_CHECKS_PASSED, 0, 0, _ALWAYS, IS_TUMBLED | DECK_FAULT, 0, _ANY)],
    S.PRE_FL_CHECKS_PASSED: [
        _ESTOP,
        (S.PRE_FL_CHECKS_NOT_PASSED, IS_TUMBLED | DECK_FAULT, 0, _ANY, 0, 0, _NEVER),
        (S.ARMING, ARMED, 0, _ALL, IS_TUMBLED, 0, _ANY),
    ],
    S.ARMING: [
        _ESTOP,
        (S.PRE_FL_CHECKS_NOT_PASSED, IS_TUMBLED | SPINUP_TIMEOUT, ARMED, _ANY, 0, 0, _NEVER),
        (S.READY_TO_FLY, RPM_AT_ARMING_VALID, 0, _ALL, 0, 0, _NEVER),
    ],
    S.READY_TO_FLY: [
        (S.EXCEPT_FREE_FALL, EMERGENCY_STOP | MOTORS_NOT_RESPONDING, 0, _ANY, 0, 0, _NEVER),
        (S.PRE_FL_CHECKS_NOT_PASSED, IS_TUMBLED | PREFLIGHT_TIMEOUT | DECK_FAULT, ARMED, _ANY, 0, 0, _NEVER),
        (S.FLYING, IS_FLYING, 0, _ALL, 0, 0, _NEVER),
    ],
    S.FLYING: [
        (S.EXCEPT_FREE_FALL, WDT_TIMEOUT | EMERGENCY_STOP | DECK_FAULT | MOTORS_NOT_RESPONDING, 0, _ANY, 0, 0, _NEVER),
        (S.CRASHED, IS_TUMBLED, 0, _ANY, 0, 0, _NEVER),
        (S.RESET, 0, ARMED, _ALL, 0, 0, _NEVER),
        (S.WARNING_LEVEL_OUT, WDT_WARNING, 0, _ALL, 0, 0, _NEVER),
        (S.LANDED, 0, IS_FLYING, _ALL, 0, 0, _NEVER),
    ],
    S.LANDED: [
        (S.RESET, LANDING_TIMEOUT, ARMED, _ANY, 0, 0, _NEVER),
        (S.EXCEPT_FREE_FALL, MOTORS_NOT_RESPONDING, 0, _ALL, 0, 0, _NEVER),
        (S.FLYING, IS_FLYING, 0, _ALL, 0, 0, _NEVER),
    ],
    S.RESET: [(S.PRE_FL_CHECKS_NOT_PASSED, 0, 0, _ALWAYS, 0, 0, _NEVER)],
    S.WARNING_LEVEL_OUT: [
        (S.EXCEPT_FREE_FALL, WDT_TIMEOUT | IS_TUMBLED | EMERGENCY_STOP | DECK_FAULT, 0, _ANY, 0, 0, _NEVER),
        (S.EXCEPT_FREE_FALL, MOTORS_NOT_RESPONDING, 0, _ALL, 0, 0, _NEVER),
        (S.FLYING, 0, WDT_WARNING | WDT_TIMEOUT, _ALL, 0, 0, _NEVER),
    ],
    S.EXCEPT_FREE_FALL: [(S.LOCKED, 0, 0, _ALWAYS, 0, 0, _NEVER)],
    S.LOCKED: [(S.LOCKED, 0, 0, _NEVER, 0, 0, _ALWAYS)],
    S.CRASHED: [
        (S.PRE_FL_CHECKS_NOT_PASSED, 0, CRASHED | IS_TUMBLED, _ALL, 0, 0, _NEVER),
        (S.LOCKED, EMERGENCY_STOP, 0, _ALL, 0, 0, _NEVER),
    ],
}
# 2025.12 (protocol 10): no Arming state; PreFlChecksPassed -> ReadyToFly on ARMED; no deck fault.
_TABLE_2025 = {k: list(v) for k, v in _TABLE_2026.items()}
_TABLE_2025[S.PRE_FL_CHECKS_PASSED] = [
    _ESTOP,
    (S.PRE_FL_CHECKS_NOT_PASSED, IS_TUMBLED, 0, _ANY, 0, 0, _NEVER),
    (S.READY_TO_FLY, ARMED, 0, _ALL, IS_TUMBLED, 0, _ANY),
]
del _TABLE_2025[S.ARMING]

CAN_FLY_STATES = (S.READY_TO_FLY, S.FLYING, S.WARNING_LEVEL_OUT, S.LANDED)
MOTORS_ALLOWED_STATES = (S.ARMING, *CAN_FLY_STATES)
_ARMED_STATES = MOTORS_ALLOWED_STATES  # entering any other state disarms


def _met(cond: np.ndarray, req: int, neg: int, combiner: int) -> np.ndarray:
    """areConditionsMet for an array of condition words."""
    if combiner == _ALWAYS:
        return np.ones(len(cond), bool)
    if combiner == _NEVER:
        return np.zeros(len(cond), bool)
    all_req = (~cond & req) == 0
    any_neg = (cond & neg) != 0
    if combiner == _ALL:
        return all_req & ~any_neg
    all_neg = (~cond & neg) == 0
    return ((cond & req) != 0) | ~all_neg


def next_states(table: dict, states: np.ndarray, cond: np.ndarray) -> np.ndarray:
    """supervisorStateUpdate for every UAV: the first transition whose triggers match and blockers do not."""
    new = states.copy()
    for s in np.unique(states):
        idx = np.flatnonzero(states == s)
        undecided = np.ones(len(idx), bool)
        c = cond[idx]
        for target, trig, ntrig, tcomb, block, nblock, bcomb in table[State(int(s))]:
            take = undecided & _met(c, trig, ntrig, tcomb) & ~_met(c, block, nblock, bcomb)
            new[idx[take]] = target
            undecided &= ~take
    return new


class Supervisor:
    """The supervisors of N UAVs (all fields arrays of shape (N,); times in seconds, NaN = never)."""

    def __init__(
        self,
        n: int,
        *,
        require_arming: bool = False,
        has_arming_state: bool = True,
        hl_info_bits: bool = True,
        wdt_warning_s: float = WDT_STABILIZE_S,
        wdt_timeout_s: float = WDT_SHUTDOWN_S,
    ):
        self.n = n
        self.wdt_warning_s, self.wdt_timeout_s = wdt_warning_s, wdt_timeout_s
        self.auto_arming = not require_arming
        self.table = _TABLE_2026 if has_arming_state else _TABLE_2025
        self.hl_info_bits = hl_info_bits
        self.preflight_timeout_s = np.full(n, PREFLIGHT_TIMEOUT_S)
        self.landed_timeout_s = np.full(n, LANDED_TIMEOUT_S)
        self.tumble_check = np.ones(n, bool)  # supervisor.tmblChckEn
        self.crash_detect_g = np.zeros(n)  # supervisor.crashDetectGs (0: off)
        self.param_stop = np.zeros(n, bool)  # stabilizer.stop
        self.reboot(np.arange(n))

    def reboot(self, idx) -> None:
        """The UAVs `idx` (re)start: NotInitialized, disarmed, every timer and request cleared."""
        if not hasattr(self, "state"):
            n = self.n
            self.state = np.zeros(n, int)
            self.armed = np.zeros(n, bool)
            self.crashed = np.zeros(n, bool)
            self.tumbled = np.zeros(n, bool)
            self.estop_requested = np.zeros(n, bool)
            self.estop_wdt_t = np.full(n, np.nan)
            self.latest_thrust_t = np.full(n, np.nan)
            self.tumble_start_t = np.full(n, np.nan)
            self.latest_arming_t = np.full(n, np.nan)
            self.latest_landing_t = np.full(n, np.nan)
            self.arming_start_t = np.full(n, np.nan)
            self.conditions = np.zeros(n, np.int64)
            self.info = np.zeros(n, np.int64)
        self.state[idx] = S.NOT_INITIALIZED
        for a in (self.armed, self.crashed, self.tumbled, self.estop_requested, self.param_stop):
            a[idx] = False
        for a in (self.estop_wdt_t, self.latest_thrust_t, self.tumble_start_t, self.latest_arming_t):
            a[idx] = np.nan
        self.latest_landing_t[idx] = np.nan
        self.arming_start_t[idx] = np.nan
        self.conditions[idx] = 0
        self.info[idx] = 0

    # --- what the rest of the firmware reads -------------------------------------------------

    @property
    def can_fly(self) -> np.ndarray:
        return np.isin(self.state, CAN_FLY_STATES)

    @property
    def motors_allowed(self) -> np.ndarray:
        return np.isin(self.state, MOTORS_ALLOWED_STATES)

    @property
    def motors_blocked(self) -> np.ndarray:
        return ~self.motors_allowed

    @property
    def can_arm(self) -> np.ndarray:
        return self.state == S.PRE_FL_CHECKS_PASSED

    @property
    def is_flying(self) -> np.ndarray:
        return (self.state == S.FLYING) | (self.state == S.WARNING_LEVEL_OUT)

    @property
    def level_out(self) -> np.ndarray:
        return self.state == S.WARNING_LEVEL_OUT

    @property
    def locked(self) -> np.ndarray:
        return self.state == S.LOCKED

    # --- requests (CRTP commands, params) ------------------------------------------------------

    def request_arming(self, i: int, do_arm: bool) -> bool:
        """supervisorRequestArming: True if done (or already so); arming only from PreFlChecksPassed."""
        if bool(do_arm) == bool(self.armed[i]):
            return True
        if do_arm and self.state[i] != S.PRE_FL_CHECKS_PASSED:
            return False
        self.armed[i] = bool(do_arm)
        return True

    def request_crash_recovery(self, i: int) -> bool:
        if not self.crashed[i]:
            return True
        if not self.tumbled[i]:
            self.crashed[i] = False
            return True
        return False

    def emergency_stop(self, i: int) -> None:
        self.estop_requested[i] = True  # latched: the firmware never clears it

    def notify_estop_watchdog(self, i: int, t_s: float) -> None:
        self.estop_wdt_t[i] = t_s

    # --- the 25 Hz update -------------------------------------------------------------------

    def _tumble(self, t_s: float, acc_g: np.ndarray) -> np.ndarray:
        norm = np.sqrt((acc_g * acc_g).sum(axis=1))
        crash = (self.crash_detect_g > 0) & (np.abs(norm - 1.0) > self.crash_detect_g)
        free_fall = np.all(np.abs(acc_g) < FREE_FALL_G, axis=1)
        self.tumble_start_t[free_fall] = np.nan
        tilted = acc_g[:, 2] < TUMBLE_TILT_ACC_Z_G
        start = tilted & np.isnan(self.tumble_start_t)
        self.tumble_start_t[start] = t_s
        self.tumble_start_t[~tilted] = np.nan
        held = np.where(tilted, t_s - np.nan_to_num(self.tumble_start_t, nan=t_s), 0.0)
        upside_down = tilted & (acc_g[:, 2] < TUMBLE_UPSIDE_DOWN_ACC_Z_G) & (held > TUMBLE_UPSIDE_DOWN_S)
        return crash | upside_down | (tilted & (held > TUMBLE_TILT_S))

    def _conditions(self, t_s, thrust_over_idle, acc_g, setpoint_age_s) -> np.ndarray:
        c = np.where(self.armed, ARMED, 0)
        self.latest_thrust_t[thrust_over_idle] = t_s
        flying = ~np.isnan(self.latest_thrust_t) & (t_s - self.latest_thrust_t < IS_FLYING_HYSTERESIS_S)
        c |= np.where(flying, IS_FLYING, 0)
        c |= np.where(self._tumble(t_s, acc_g) & self.tumble_check, IS_TUMBLED, 0)
        c |= np.where(setpoint_age_s > self.wdt_warning_s, WDT_WARNING, 0)
        c |= np.where(setpoint_age_s > self.wdt_timeout_s, WDT_TIMEOUT, 0)
        wdt_late = ~np.isnan(self.estop_wdt_t) & ~(t_s < self.estop_wdt_t + ESTOP_WATCHDOG_S)
        c |= np.where(wdt_late | self.estop_requested | self.param_stop, EMERGENCY_STOP, 0)
        c |= np.where(self.crashed, CRASHED, 0)
        ready = self.state == S.READY_TO_FLY
        c |= np.where(ready & (t_s - self.latest_arming_t > self.preflight_timeout_s), PREFLIGHT_TIMEOUT, 0)
        c |= np.where(t_s - self.latest_landing_t > self.landed_timeout_s, LANDING_TIMEOUT, 0)  # NaN: False
        c |= RPM_AT_ARMING_VALID  # no DSHOT telemetry simulated: the spin-up check passes
        arming = self.state == S.ARMING
        c |= np.where(arming & (t_s - self.arming_start_t > SPINUP_TIMEOUT_S), SPINUP_TIMEOUT, 0)
        return c.astype(np.int64)

    def update(
        self, t_s: float, thrust_over_idle, acc_g, setpoint_age_s, hl_active=None, hl_finished=None, hl_disabled=None
    ) -> None:
        """supervisorUpdate for every UAV at time t_s.

        thrust_over_idle (N,) bool: a motor runs above the idle thrust; acc_g (N, 3): the body-frame
        accelerometer [g]; setpoint_age_s (N,): age of the commander's setpoint; hl_*: the planner's
        state for supervisor.info bits 8-10 (None: 0)."""
        cond = self._conditions(t_s, np.asarray(thrust_over_idle, bool), np.asarray(acc_g, float), setpoint_age_s)
        new = next_states(self.table, self.state, cond)
        for i in np.flatnonzero(new != self.state):
            self._post_transition(int(i), int(new[i]), t_s)
        self.conditions = cond
        self.tumbled = (cond & IS_TUMBLED) != 0
        self._info(hl_active, hl_finished, hl_disabled)

    def _post_transition(self, i: int, new: int, t_s: float) -> None:
        self.state[i] = new
        self.arming_start_t[i] = t_s if new == S.ARMING else np.nan
        if new == S.READY_TO_FLY:
            self.latest_arming_t[i] = t_s
        elif new == S.LANDED:
            self.latest_landing_t[i] = t_s
        elif new == S.CRASHED:
            self.crashed[i] = True  # supervisorRequestCrashRecovery(false)
        if new not in _ARMED_STATES:
            self.armed[i] = False
        if self.auto_arming and new == S.PRE_FL_CHECKS_PASSED:
            self.request_arming(i, True)

    def _info(self, hl_active, hl_finished, hl_disabled) -> None:
        bits = self.can_arm.astype(np.int64) << INFO_CAN_BE_ARMED
        bits |= self.armed.astype(np.int64) << INFO_IS_ARMED
        if self.auto_arming:
            bits |= 1 << INFO_AUTO_ARM
        bits |= self.can_fly.astype(np.int64) << INFO_CAN_FLY
        bits |= self.is_flying.astype(np.int64) << INFO_IS_FLYING
        bits |= self.tumbled.astype(np.int64) << INFO_IS_TUMBLED
        bits |= self.locked.astype(np.int64) << INFO_IS_LOCKED
        bits |= self.crashed.astype(np.int64) << INFO_IS_CRASHED
        if self.hl_info_bits:
            for flags, bit in (
                (hl_active, INFO_HL_ACTIVE),
                (hl_finished, INFO_HL_FINISHED),
                (hl_disabled, INFO_HL_DISABLED),
            ):
                if flags is not None:
                    bits |= np.asarray(flags, bool).astype(np.int64) << bit
        self.info = bits
