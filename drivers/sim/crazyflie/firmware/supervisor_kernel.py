"""The supervisor's 25 Hz update as one kernel over N UAVs (see `supervisor` for the rules): plain
Python, or compiled by numba (`compiled_update`, the same code; see `jit`).

Elements are read as `a[i][j]`, which numba compiles as it does `a[i, j]` and which plain Python
runs on nested lists too: `update_lists` steps the same kernel on the arrays' values as lists (a
numpy scalar read costs several times a list's, and the arithmetic on numpy scalars too), the same
IEEE operations on the same doubles, and writes the results back (~20 instead of ~35 us an update
at 5 UAVs).

Scalar code per UAV, as supervisor.c runs it: gather the condition bits (from the state before the
transition), take the first transition of the state's list whose triggers are met and blockers are
not, run the post-transition actions, then refresh the info bitfield. The transition tables arrive
packed as int64 rows (target, triggers, negated triggers, combiner, blockers, negated blockers,
combiner); `supervisor.pack_table` builds them.
"""

from __future__ import annotations

import functools
import math
import sys

import numpy as np

from gs_drivers.sim.crazyflie.firmware.jit import compile_kernels

# Condition bits, states and combiners: the same numbers as in `supervisor` (numba wants literals).
ARMED, IS_FLYING, IS_TUMBLED, WDT_WARNING, WDT_TIMEOUT = 1, 2, 4, 8, 16
EMERGENCY_STOP, CRASHED, PREFLIGHT_TIMEOUT, LANDING_TIMEOUT = 32, 64, 128, 256
RPM_AT_ARMING_VALID, SPINUP_TIMEOUT = 1024, 2048
ST_PASSED, ST_ARMING, ST_READY, ST_FLYING, ST_LANDED = 2, 3, 4, 5, 6
ST_LEVEL_OUT, ST_LOCKED, ST_CRASHED = 8, 10, 11
ALL, ANY, ALWAYS = 0, 1, 2


def _met(c, req, neg, comb):
    if comb == ALWAYS:
        return True
    if comb == ALL:
        return (~c & req) == 0 and (c & neg) == 0
    if comb == ANY:
        return (c & req) != 0 or (~c & neg) != 0
    return False  # NEVER


def _tumbled(i, t, acc, par, tm):
    ax, ay, az = acc[i][0], acc[i][1], acc[i][2]
    if par[i][P_CRASH_G] > 0.0 and abs(math.sqrt(ax * ax + ay * ay + az * az) - 1.0) > par[i][P_CRASH_G]:
        return True
    if abs(ax) < 0.1 and abs(ay) < 0.1 and abs(az) < 0.1:
        tm[i][T_TUMBLE] = np.nan  # free fall is a valid flight mode
    if az < 0.5:
        if math.isnan(tm[i][T_TUMBLE]):
            tm[i][T_TUMBLE] = t
        held = t - tm[i][T_TUMBLE]
        return (az < -0.2 and held > 0.1) or held > 1.0
    tm[i][T_TUMBLE] = np.nan
    return False


# Columns of the packed per-UAV arrays the kernel reads and writes.
T_THRUST, T_TUMBLE, T_ARMING, T_LANDING, T_ARM_START, T_ESTOP_WDT = 0, 1, 2, 3, 4, 5  # times [s], NaN: never
F_ARMED, F_CRASHED, F_TUMBLED, F_ESTOP, F_PARAM_STOP, F_TUMBLE_CHECK = 0, 1, 2, 3, 4, 5  # flags
P_PREFLIGHT, P_LANDED, P_CRASH_G, P_SPINUP, P_WDT_WARN, P_WDT_TIMEOUT = 0, 1, 2, 3, 4, 5  # parameters
H_ACTIVE, H_FINISHED, H_DISABLED = 0, 1, 2  # planner state for the info bits


def _conditions(i, t, thrust, acc, age, state, tm, fl, par):
    c = ARMED if fl[i][F_ARMED] else 0
    if thrust[i]:
        tm[i][T_THRUST] = t
    if not math.isnan(tm[i][T_THRUST]) and t - tm[i][T_THRUST] < 2.0:
        c |= IS_FLYING
    if _tumbled(i, t, acc, par, tm) and fl[i][F_TUMBLE_CHECK]:
        c |= IS_TUMBLED
    if age[i] > par[i][P_WDT_WARN]:
        c |= WDT_WARNING
    if age[i] > par[i][P_WDT_TIMEOUT]:
        c |= WDT_TIMEOUT
    wdt = tm[i][T_ESTOP_WDT]
    if (not math.isnan(wdt) and not t < wdt + 1.0) or fl[i][F_ESTOP] or fl[i][F_PARAM_STOP]:
        c |= EMERGENCY_STOP
    if fl[i][F_CRASHED]:
        c |= CRASHED
    if state[i] == ST_READY and t - tm[i][T_ARMING] > par[i][P_PREFLIGHT]:
        c |= PREFLIGHT_TIMEOUT
    if t - tm[i][T_LANDING] > par[i][P_LANDED]:  # NaN (never landed): False
        c |= LANDING_TIMEOUT
    c |= RPM_AT_ARMING_VALID  # no DSHOT telemetry simulated: the spin-up check passes
    if state[i] == ST_ARMING and t - tm[i][T_ARM_START] > par[i][P_SPINUP]:
        c |= SPINUP_TIMEOUT
    return c


def _post_transition(i, new, t, tm, fl, auto_arm, armed_states):
    tm[i][T_ARM_START] = t if new == ST_ARMING else np.nan
    if new == ST_READY:
        tm[i][T_ARMING] = t
    elif new == ST_LANDED:
        tm[i][T_LANDING] = t
    elif new == ST_CRASHED:
        fl[i][F_CRASHED] = True
    if not armed_states[new]:
        fl[i][F_ARMED] = False
    if auto_arm and new == ST_PASSED:
        fl[i][F_ARMED] = True  # supervisorRequestArming(true) succeeds in PreFlChecksPassed


def _target(c, s, table, ntrans):
    """The state a UAV in state s with conditions c moves to: the first transition of s's list whose
    triggers are met and blockers are not; s itself if none is (a function of (s, c) alone)."""
    for k in range(ntrans[s]):
        r = table[s][k]
        if _met(c, r[1], r[2], r[3]) and not _met(c, r[4], r[5], r[6]):
            return r[0]
    return s


def _finish(i, c, state, fl, hl, cond_out, info_out, auto_arm, hl_bits, lut):
    """After the transition: the tumble flag, the conditions and the info bitfield of UAV i."""
    fl[i][F_TUMBLED] = (c & IS_TUMBLED) != 0
    cond_out[i] = c
    s = state[i]
    b = 1 if s == ST_PASSED else 0
    b |= 2 if fl[i][F_ARMED] else 0
    b |= 4 if auto_arm else 0
    b |= 8 if lut[0][s] else 0
    b |= 16 if (s == ST_FLYING or s == ST_LEVEL_OUT) else 0
    b |= 32 if fl[i][F_TUMBLED] else 0
    b |= 64 if s == ST_LOCKED else 0
    b |= 128 if fl[i][F_CRASHED] else 0
    if hl_bits:
        b |= 256 if hl[i][H_ACTIVE] else 0
        b |= 512 if hl[i][H_FINISHED] else 0
        b |= 1024 if hl[i][H_DISABLED] else 0
    info_out[i] = b


def update(t, thrust, acc, age, hl, state, tm, fl, par, cond_out, info_out, table, ntrans, auto_arm, hl_bits, lut):
    """One supervisor tick for every UAV (arrays packed as the T_/F_/P_/H_ columns above; `state`,
    `tm`, `fl`, `cond_out`, `info_out` are updated in place). lut (3, n_states) bool, indexed by
    state: can fly, motors allowed, stays armed."""
    for i in range(len(state)):
        c = _conditions(i, t, thrust, acc, age, state, tm, fl, par)
        s = state[i]
        new = _target(c, s, table, ntrans)
        if new != s:
            state[i] = new
            _post_transition(i, new, t, tm, fl, auto_arm, lut[2])
        _finish(i, c, state, fl, hl, cond_out, info_out, auto_arm, hl_bits, lut)


def _update_memo(t, thrust, acc, age, hl, state, tm, fl, par, cond_out, info_out, consts, auto_arm, hl_bits):
    """`update` with each (state, conditions) pair's transition looked up in `consts`' memo (a dict,
    filled on first sight: `_target` depends on nothing else), as plain Python only: the usual tick
    (flying, the same conditions as the last) then runs no transition search."""
    table, ntrans, lut, memo = consts
    for i in range(len(state)):
        c = _conditions(i, t, thrust, acc, age, state, tm, fl, par)
        s = state[i]
        key = (s, c)
        new = memo.get(key)
        if new is None:
            new = memo[key] = _target(c, s, table, ntrans)
        if new != s:
            state[i] = new
            _post_transition(i, new, t, tm, fl, auto_arm, lut[2])
        _finish(i, c, state, fl, hl, cond_out, info_out, auto_arm, hl_bits, lut)


def update_lists(t, thrust, acc, age, hl, state, tm, fl, par, cond_out, info_out, consts, auto_arm, hl_bits) -> None:
    """`update` in plain Python on lists: the arrays' values are taken as lists, stepped, and written
    back into `state`, `tm`, `fl`, `cond_out`, `info_out`; `hl` arrives as rows already (a list of
    (active, finished, disabled) bools, or None when `hl_bits` is off: then it is not read).
    `consts`: (table, ntrans, lut, memo) (`const_lists`), made once per supervisor."""
    st, tml, fll, co, io = state.tolist(), tm.tolist(), fl.tolist(), cond_out.tolist(), info_out.tolist()
    _update_memo(t, thrust.tolist(), acc.tolist(), age.tolist(), hl, st, tml, fll, par.tolist(), co, io,
                 consts, auto_arm, hl_bits)  # fmt: skip
    state[:], tm[:], fl[:], cond_out[:], info_out[:] = st, tml, fll, co, io


def const_lists(table, ntrans, lut) -> tuple[list, list, list, dict]:
    """The transition table, its lengths and the look-up tables as nested lists, and an empty memo of
    transitions by (state, conditions), for `update_lists` (one per supervisor: its table's)."""
    return table.tolist(), ntrans.tolist(), lut.tolist(), {}


@functools.cache
def compiled_update():
    """`update` compiled by numba (loaded from numba's cache after the first run)."""
    return compile_kernels(
        sys.modules[__name__], ("_met", "_tumbled", "_conditions", "_post_transition", "_target", "_finish", "update")
    ).update
