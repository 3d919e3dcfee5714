"""The Crazyflie supervisor: its state machine, arming, the is-flying/tumble checks, supervisor.info.

Re-implemented from the firmware's supervisor.c and supervisor_state_machine.c (2026.08 and 2025.12)
and its supervisor documentation (functional-areas/supervisor). Vectorised over N UAVs: one array
per field of the firmware's SupervisorMem_t. `update(t_s, ...)` is supervisorUpdate, which the stabilizer runs at 25 Hz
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

from gs_drivers.sim.crazyflie.firmware import supervisor_kernel as K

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
_CAN_FLY_LUT = np.isin(np.arange(len(State)), CAN_FLY_STATES)  # indexed by state: fast per-tick masks
_MOTORS_ALLOWED_LUT = np.isin(np.arange(len(State)), MOTORS_ALLOWED_STATES)


def pack_table(table: dict) -> tuple[np.ndarray, np.ndarray]:
    """The transition lists as int64 rows (n_states, max transitions, 7) and their lengths."""
    rows = np.zeros((len(State), 5, 7), np.int64)
    lengths = np.zeros(len(State), np.int64)
    for state, transitions in table.items():
        lengths[state] = len(transitions)
        rows[state, : len(transitions)] = [[int(v) for v in tr] for tr in transitions]
    return rows, lengths


# Per-state masks as look-up tables (an ndarray compared with an IntEnum member costs ~8 us).
_IS_FLYING_LUT = np.isin(np.arange(len(State)), (State.FLYING, State.WARNING_LEVEL_OUT))
_LEVEL_OUT_LUT = np.arange(len(State)) == State.WARNING_LEVEL_OUT
_LOCKED_LUT = np.arange(len(State)) == State.LOCKED
_LOCKS_LUT = np.isin(np.arange(len(State)), (State.LOCKED, State.EXCEPT_FREE_FALL))  # locked for good
_LUT = np.array([_CAN_FLY_LUT, _MOTORS_ALLOWED_LUT, np.isin(np.arange(len(State)), _ARMED_STATES)])


class Supervisor:
    """The supervisors of N UAVs (all fields arrays of shape (N,); times in seconds, NaN = never).

    The fields are views into packed arrays (`tm` times, `fl` flags, `par` parameters) that the
    kernel `supervisor_kernel.update` steps; assign to their elements, never rebind them. `compiled`:
    that kernel compiled by numba (for many UAVs) or run as plain Python (no numba to load)."""

    def __init__(
        self,
        n: int,
        *,
        require_arming: bool = False,
        has_arming_state: bool = True,
        hl_info_bits: bool = True,
        wdt_warning_s: float = WDT_STABILIZE_S,
        wdt_timeout_s: float = WDT_SHUTDOWN_S,
        compiled: bool = True,
    ):
        self.n = n
        self._compiled = K.compiled_update() if compiled else None  # else the same kernel as plain Python
        self.auto_arming = not require_arming
        self.table, self.ntrans = pack_table(_TABLE_2026 if has_arming_state else _TABLE_2025)
        self._consts = None if compiled else K.const_lists(self.table, self.ntrans, _LUT)
        self.hl_info_bits = hl_info_bits
        self.state = np.zeros(n, np.int64)
        self.tm = np.full((n, 6), np.nan)
        self.fl = np.zeros((n, 6), bool)
        self.par = np.zeros((n, 6))
        self.par[:, K.P_PREFLIGHT] = PREFLIGHT_TIMEOUT_S
        self.par[:, K.P_LANDED] = LANDED_TIMEOUT_S
        self.par[:, K.P_SPINUP] = SPINUP_TIMEOUT_S
        self.par[:, K.P_WDT_WARN] = wdt_warning_s
        self.par[:, K.P_WDT_TIMEOUT] = wdt_timeout_s
        self.fl[:, K.F_TUMBLE_CHECK] = True  # supervisor.tmblChckEn
        self.conditions = np.zeros(n, np.int64)
        self.info = np.zeros(n, np.int64)
        self._hl = np.zeros((n, 3), bool)
        # Named views (parameters: supervisor.prefltTimeout/landedTimeout [s], crashDetectGs, stabilizer.stop).
        self.armed, self.crashed, self.tumbled = self.fl[:, K.F_ARMED], self.fl[:, K.F_CRASHED], self.fl[:, K.F_TUMBLED]
        self.estop_requested, self.param_stop = self.fl[:, K.F_ESTOP], self.fl[:, K.F_PARAM_STOP]
        self.tumble_check = self.fl[:, K.F_TUMBLE_CHECK]
        self.estop_wdt_t, self.latest_thrust_t = self.tm[:, K.T_ESTOP_WDT], self.tm[:, K.T_THRUST]
        self.preflight_timeout_s, self.landed_timeout_s = self.par[:, K.P_PREFLIGHT], self.par[:, K.P_LANDED]
        self.crash_detect_g = self.par[:, K.P_CRASH_G]

    def reboot(self, idx) -> None:
        """The UAVs `idx` (re)start: NotInitialized, disarmed, every timer and request cleared."""
        self.state[idx] = S.NOT_INITIALIZED
        self.tm[idx] = np.nan
        self.fl[idx, : K.F_TUMBLE_CHECK] = False
        self.conditions[idx] = 0
        self.info[idx] = 0

    # --- what the rest of the firmware reads -------------------------------------------------

    @property
    def can_fly(self) -> np.ndarray:
        return _CAN_FLY_LUT[self.state]

    @property
    def motors_allowed(self) -> np.ndarray:
        return _MOTORS_ALLOWED_LUT[self.state]

    @property
    def motors_blocked(self) -> np.ndarray:
        return ~self.motors_allowed

    @property
    def can_arm(self) -> np.ndarray:
        return self.state == S.PRE_FL_CHECKS_PASSED

    @property
    def is_flying(self) -> np.ndarray:
        return _IS_FLYING_LUT[self.state]

    @property
    def level_out(self) -> np.ndarray:
        return _LEVEL_OUT_LUT[self.state]

    @property
    def locked(self) -> np.ndarray:
        return _LOCKED_LUT[self.state]

    @property
    def locks(self) -> np.ndarray:
        """Locked or ExceptFreeFall: the UAV is locked until it reboots."""
        return _LOCKS_LUT[self.state]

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

    def update(
        self, t_s: float, thrust_over_idle, acc_g, setpoint_age_s, hl_active=None, hl_finished=None, hl_disabled=None
    ) -> None:
        """supervisorUpdate for every UAV at time t_s.

        thrust_over_idle (N,) bool: a motor runs above the idle thrust; acc_g (N, 3): the body-frame
        accelerometer [g]; setpoint_age_s (N,): age of the commander's setpoint; hl_*: the planner's
        state for supervisor.info bits 8-10 (None: 0)."""
        flags = (hl_active, hl_finished, hl_disabled)
        thrust, acc = np.asarray(thrust_over_idle, bool), np.asarray(acc_g, float)
        age = np.asarray(setpoint_age_s, float)
        state = (self.state, self.tm, self.fl, self.par, self.conditions, self.info)
        if self._compiled is not None:
            hl = self._hl
            for col, f in enumerate(flags):
                hl[:, col] = False if f is None else f
            self._compiled(float(t_s), thrust, acc, age, hl, *state, self.table, self.ntrans, self.auto_arming,
                           self.hl_info_bits, _LUT)  # fmt: skip
            return
        # Plain Python on lists: the planner's bits as rows of bools (only read when info carries them).
        hl_rows = None
        if self.hl_info_bits:
            n = self.n
            hl_rows = list(zip(*([False] * n if f is None else np.asarray(f, bool).tolist() for f in flags)))
        K.update_lists(float(t_s), thrust, acc, age, hl_rows, *state, self._consts, self.auto_arming, self.hl_info_bits)
