"""The high-level commander's planner: 7th-order takeoff/land/go-to segments and uploaded poly4d trajectories.

Re-implemented from the firmware's planner.c and pptraj.c (read, not copied). Everything is float32, as
the firmware's `float`, evaluated in the same order of operations, so a sample matches the firmware's
own output to a few float32 ulps (tests/unit/test_fw_planner.py against the golden planner.json).

Behaviour kept from the firmware:
- states IDLE (motors off), FLYING (follow, then hover at the end), LANDING (follow, then IDLE),
  DISABLED; `takeoff` is refused (1) unless IDLE, `land` only while LANDING; FLYING never returns to
  IDLE by itself; when a landing is over, the first `current_goal` still returns its final sample and
  switches to IDLE, later calls return the invalid sample (pos NaN);
- takeoff/land/go-to aim for `curr + shortest_signed_angle(curr, target)` and the yaw is not wrapped;
  a relative go-to counts from the current *goal* (`current_goal` at t); `go_to` on an IDLE planner
  starts from NaN (the HL commander calls `go_to_from` with the state instead);
- a piece is used while `t <= duration * timescale`; after the end the last piece is evaluated at its
  unscaled duration with vel/acc/jerk/omega zeroed; omega comes from differential flatness;
  `relative_yaw` rotates pos/vel/acc (not jerk, omega) and offsets the yaw.
Times are float32 seconds (the HL commander passes usecTimestamp()/1e6), so precision drops with uptime.
"""

from __future__ import annotations

import ctypes
import enum
import functools
import math
import sys
from dataclasses import dataclass, field

import numpy as np

from gs_drivers.sim.crazyflie.firmware.jit import compile_kernels

F = np.float32
GRAV = F(9.81)
PI_F = F(math.pi)
TWO_PI_F = F(2.0) * PI_F
PP_SIZE = 8  # 7th-order polynomials, coefficients in ascending powers of t


class PlanState(enum.IntEnum):
    IDLE = 0
    FLYING = 1
    LANDING = 3
    DISABLED = 4


def _v(x) -> np.ndarray:
    return np.asarray(x, dtype=np.float32).reshape(3)


def normalize_radians(a) -> np.float32:
    a = F(a)
    signed_pi = F(math.copysign(PI_F, a))
    return F(np.fmod(a + signed_pi, TWO_PI_F) - signed_pi)


def shortest_signed_angle(start, goal) -> np.float32:
    diff = F(goal) - F(start)
    x = diff + PI_F
    return F(x - np.floor(x / TWO_PI_F) * TWO_PI_F - PI_F)


@dataclass
class TrajEval:
    pos: np.ndarray
    vel: np.ndarray
    acc: np.ndarray
    jerk: np.ndarray
    omega: np.ndarray
    yaw: np.float32

    @property
    def valid(self) -> bool:
        p = self.pos
        return not (p[0] != p[0] or p[1] != p[1] or p[2] != p[2])  # is_traj_eval_valid: no NaN in pos


def traj_eval_invalid() -> TrajEval:
    nan = np.full(3, np.nan, np.float32)
    return TrajEval(nan, nan.copy(), nan.copy(), nan.copy(), nan.copy(), F(np.nan))


@dataclass
class Trajectory:
    """A piecewise poly4d trajectory: coeffs (n, 4, 8) for x, y, z, yaw; durations (n,) [s]."""

    coeffs: np.ndarray
    durations: np.ndarray
    t_begin: np.float32 = F(0.0)
    timescale: np.float32 = F(1.0)
    shift: np.ndarray = field(default_factory=lambda: np.zeros(3, np.float32))
    shift_yaw: np.float32 = F(0.0)

    def __post_init__(self):
        self.coeffs = np.asarray(self.coeffs, np.float32).reshape(-1, 4, PP_SIZE)
        self.durations = np.asarray(self.durations, np.float32).reshape(-1)
        total = F(0.0)
        for d in self.durations:  # summed in order, in float32, as piecewise_duration
            total = F(total + d)
        self._total = total

    @property
    def duration(self) -> np.float32:
        return F(self._total * F(self.timescale))

    def is_finished(self, t) -> bool:
        return bool(F(F(t) - self.t_begin) >= self.duration)


# --- polynomials -------------------------------------------------------------------------------


def _poly7_nojerk(T, x0, dx0, ddx0, xf, dxf, ddxf) -> np.ndarray:
    """Coefficients of the 7th-order polynomial from (x, dx, ddx) at 0 to (xf, dxf, ddxf) at T, zero
    jerk at both ends (pptraj.c poly7_nojerk, evaluated left to right in float32)."""
    T, x0, dx0, ddx0, xf, dxf, ddxf = (F(v) for v in (T, x0, dx0, ddx0, xf, dxf, ddxf))
    p = np.zeros(PP_SIZE, np.float32)
    if T <= 0:
        p[0], p[1], p[2] = xf, dxf, ddxf / F(2)
        return p
    T2 = T * T
    T3 = T2 * T
    T4 = T3 * T
    T5 = T4 * T
    T6 = T5 * T
    T7 = T6 * T
    p[0], p[1], p[2] = x0, dx0, ddx0 / F(2)
    a = F(14) * x0 - F(14) * xf + F(8) * T * dx0 + F(6) * T * dxf + F(2) * T2 * ddx0 - T2 * ddxf
    p[4] = -(F(5) * a) / (F(2) * T4)
    b = F(84) * x0 - F(84) * xf + F(45) * T * dx0 + F(39) * T * dxf + F(10) * T2 * ddx0 - F(7) * T2 * ddxf
    p[5] = b / T5
    c = F(140) * x0 - F(140) * xf + F(72) * T * dx0 + F(68) * T * dxf + F(15) * T2 * ddx0 - F(13) * T2 * ddxf
    p[6] = -c / (F(2) * T6)
    d = F(10) * x0 - F(10) * xf + F(5) * T * dx0 + F(5) * T * dxf + T2 * ddx0 - T2 * ddxf
    p[7] = (F(2) * d) / T7
    return p


def plan_7th_order_no_jerk(duration, p0, y0, v0, dy0, a0, p1, y1, v1, dy1, a1) -> Trajectory:
    """A one-piece trajectory (piecewise_plan_7th_order_no_jerk); the yaw has zero acceleration at both ends."""
    p0, v0, a0, p1, v1, a1 = (_v(x) for x in (p0, v0, a0, p1, v1, a1))
    coeffs = np.stack(
        [_poly7_nojerk(duration, p0[k], v0[k], a0[k], p1[k], v1[k], a1[k]) for k in range(3)]
        + [_poly7_nojerk(duration, y0, dy0, 0.0, y1, dy1, 0.0)]
    )
    return Trajectory(coeffs[None], np.array([duration], np.float32))


def _eval_piece(c, t, out):
    """One (4, 8) piece at t into out (pos 0:3, vel 3:6, acc 6:9, jerk 9:12, omega 12:15, yaw 15), float32,
    in the firmware's order of operations (Horner, derivative in place, differential flatness)."""
    d = c.copy()
    dyaw = np.float32(0.0)
    for k in range(4):  # value, then three derivatives
        for j in range(4 if k < 3 else 3):
            x = np.float32(0.0)
            for i in range(7, -1, -1):
                x = x * t + d[j, i]
            if k == 0 and j == 3:
                out[15] = x
            elif k == 1 and j == 3:
                dyaw = x
            elif j < 3:
                out[3 * k + j] = x
        for j in range(4):
            for i in range(1, 8):
                d[j, i - 1] = np.float32(i) * d[j, i]
            d[j, 7] = np.float32(0.0)
    ax, ay, az = out[6], out[7], out[8] + np.float32(9.81)
    mag = np.float32(np.sqrt(ax * ax + ay * ay + az * az))
    inv = np.float32(1.0) / mag
    zx, zy, zz = inv * ax, inv * ay, inv * az
    yaw = out[15]
    wx, wy = np.float32(np.cos(yaw)), np.float32(np.sin(yaw))
    cx, cy, cz = zy * np.float32(0.0) - zz * wy, zz * wx - zx * np.float32(0.0), zx * wy - zy * wx
    inv = np.float32(1.0) / np.float32(np.sqrt(cx * cx + cy * cy + cz * cz))
    yx, yy, yz = inv * cx, inv * cy, inv * cz
    xx, xy, xz = yy * zz - yz * zy, yz * zx - yx * zz, yx * zy - yy * zx
    jx, jy, jz = out[9], out[10], out[11]
    dot = jx * zx + jy * zy + jz * zz
    ox, oy, oz = jx - dot * zx, jy - dot * zy, jz - dot * zz
    inv = np.float32(1.0) / mag
    hx, hy, hz = inv * ox, inv * oy, inv * oz
    out[12] = -(hx * yx + hy * yy + hz * yz)
    out[13] = hx * xx + hy * xy + hz * xz
    out[14] = zz * dyaw


def _stretched(c, s):
    out = c.copy()
    recip = np.float32(1.0) / s
    scale = recip
    for i in range(1, 8):
        for j in range(4):
            out[j, i] *= scale
        scale = scale * recip
    return out


def _normalize_radians(a):
    signed_pi = np.float32(-np.pi) if np.signbit(a) else np.float32(np.pi)
    return np.float32(np.fmod(a + signed_pi, np.float32(2.0) * np.float32(np.pi))) - signed_pi


def _transform(out, shift, rotation):
    rot = _normalize_radians(rotation)
    s, c1 = np.float32(np.sin(rot)), np.float32(1.0) - np.float32(np.cos(rot))
    # mrotz by Rodrigues (I + s K + (1 - cos) K K), K the cross matrix of z: [[1-c1, -s, 0], [s, 1-c1, 0], [0, 0, 1]]
    m00 = np.float32(1.0) + np.float32(0.0) + c1 * np.float32(-1.0)
    m01 = np.float32(0.0) + s * np.float32(-1.0) + c1 * np.float32(0.0)
    m10 = np.float32(0.0) + s + c1 * np.float32(0.0)
    for b in (0, 3, 6):
        x, y, z = out[b], out[b + 1], out[b + 2]
        out[b] = m00 * x + m01 * y + np.float32(0.0) * z
        out[b + 1] = m10 * x + m00 * y + np.float32(0.0) * z
        out[b + 2] = np.float32(0.0) * x + np.float32(0.0) * y + np.float32(1.0) * z
    out[15] = out[15] + rot
    for k in range(3):
        out[k] = out[k] + shift[k]


def _piecewise_eval(coeffs, durations, params, out):
    """piecewise_eval / piecewise_eval_reversed of the firmware into out (layout of `_eval_piece`); params:
    t_begin, timescale, shift x/y/z, shift_yaw, reversed (0/1), t (few arguments: numba's dispatch is slow)."""
    t_begin, timescale, shift, shift_yaw = params[0], params[1], params[2:5], params[5]
    reversed_, t = params[6] != 0, params[7]
    t = t - t_begin
    n = len(durations)
    for m in range(n):
        k = n - 1 - m if reversed_ else m
        scaled = durations[k] * timescale
        if t <= scaled:
            if reversed_:
                c = coeffs[k].copy()
                for j in range(3):
                    c[j, 0] += shift[j]
                c = _stretched(c, timescale)
                for j in range(4):
                    for i in range(1, 8, 2):
                        c[j, i] = -c[j, i]
                _eval_piece(c, t - scaled, out)
            else:
                _eval_piece(_stretched(coeffs[k], timescale), t, out)
                _transform(out, shift, shift_yaw)
            return
        t = t - scaled
    if reversed_:
        _eval_piece(coeffs[0], np.float32(0.0), out)
        for j in range(3):
            out[j] = out[j] + shift[j]
    else:
        _eval_piece(coeffs[n - 1], durations[n - 1], out)
        _transform(out, shift, shift_yaw)
    out[3:15] = np.float32(0.0)


@functools.cache
def _compiled():
    """The scalar kernels above compiled by numba (loaded from its cache after the first run)."""
    names = ("_eval_piece", "_stretched", "_normalize_radians", "_transform", "_piecewise_eval")
    return compile_kernels(sys.modules[__name__], names)


# --- the same kernels in numpy, for a planner without numba ----------------------------------------
# Run as plain Python the scalar kernels above cost ~0.3 ms an evaluation; these evaluate the four axes
# as float32 arrays, element by element the very operations in the very order of the scalar code (no
# fused multiply-add, as numba compiles it), and sin/cos by libm's sinf/cosf, which the compiled kernels
# call (numpy's float32 sin/cos are its own SIMD code and differ in the last bit). Bit for bit the
# compiled kernels' results (tests/unit/test_fw_planner.py).


def _libm():
    try:  # the process's own symbols hold libm's (Python links it); else look it up (a subprocess)
        lib = ctypes.CDLL(None)
        lib.sinf, lib.cosf  # noqa: B018 - present?
    except (OSError, AttributeError):
        from ctypes.util import find_library

        lib = ctypes.CDLL(find_library("m"))
    for name in ("sinf", "cosf"):
        fn = getattr(lib, name)
        fn.argtypes, fn.restype = [ctypes.c_float], ctypes.c_float
    return lib.sinf, lib.cosf


_SINF, _COSF = _libm()
_DERIV = np.arange(1, PP_SIZE, dtype=np.float32)  # d/dt of ascending powers: coefficient i times i
_ZERO, _ONE = np.float32(0.0), np.float32(1.0)
_G_F = np.float32(9.81)


def _eval_piece_np(c, t, out):
    # The value and three derivatives of the four axes at once: each derivative's coefficients as the
    # scalar code makes them (i * d[i], shifted down), then one Horner pass over the (4, 4) values.
    d = np.empty((4, 4, PP_SIZE), np.float32)
    d[0] = c
    for k in range(1, 4):
        d[k, :, :-1] = _DERIV * d[k - 1, :, 1:]
        d[k, :, -1] = _ZERO
    x = np.zeros((4, 4), np.float32)
    for i in range(PP_SIZE - 1, -1, -1):
        x = x * t + d[:, :, i]
    out[0:12] = x[:, :3].reshape(12)  # pos, vel, acc, jerk (the yaw's third derivative is not used)
    out[15] = x[0, 3]
    dyaw = x[1, 3]
    ax, ay, az = out[6], out[7], out[8] + _G_F
    mag = np.float32(np.sqrt(ax * ax + ay * ay + az * az))
    inv = _ONE / mag
    zx, zy, zz = inv * ax, inv * ay, inv * az
    yaw = out[15]
    wx, wy = np.float32(_COSF(float(yaw))), np.float32(_SINF(float(yaw)))
    cx, cy, cz = zy * _ZERO - zz * wy, zz * wx - zx * _ZERO, zx * wy - zy * wx
    inv = _ONE / np.float32(np.sqrt(cx * cx + cy * cy + cz * cz))
    yx, yy, yz = inv * cx, inv * cy, inv * cz
    xx, xy, xz = yy * zz - yz * zy, yz * zx - yx * zz, yx * zy - yy * zx
    jx, jy, jz = out[9], out[10], out[11]
    dot = jx * zx + jy * zy + jz * zz
    ox, oy, oz = jx - dot * zx, jy - dot * zy, jz - dot * zz
    inv = _ONE / mag
    hx, hy, hz = inv * ox, inv * oy, inv * oz
    out[12] = -(hx * yx + hy * yy + hz * yz)
    out[13] = hx * xx + hy * xy + hz * xz
    out[14] = zz * dyaw


def _stretched_np(c, s):
    recip = _ONE / s
    scales = np.empty(PP_SIZE - 1, np.float32)
    scale = recip
    for i in range(PP_SIZE - 1):
        scales[i] = scale
        scale = scale * recip
    out = c.copy()
    out[:, 1:] *= scales
    return out


def _transform_np(out, shift, rotation):
    rot = _normalize_radians(rotation)  # scalar numpy float32 already
    s, c1 = np.float32(_SINF(float(rot))), _ONE - np.float32(_COSF(float(rot)))
    m00 = _ONE + _ZERO + c1 * np.float32(-1.0)
    m01 = _ZERO + s * np.float32(-1.0) + c1 * _ZERO
    m10 = _ZERO + s + c1 * _ZERO
    x, y, z = out[0:9:3].copy(), out[1:9:3].copy(), out[2:9:3].copy()
    out[0:9:3] = m00 * x + m01 * y + _ZERO * z
    out[1:9:3] = m10 * x + m00 * y + _ZERO * z
    out[2:9:3] = _ZERO * x + _ZERO * y + _ONE * z
    out[15] = out[15] + rot
    out[0:3] = out[0:3] + shift


def _piecewise_eval_np(coeffs, durations, params, out):
    """`_piecewise_eval` in numpy (same arguments, same result)."""
    t_begin, timescale, shift, shift_yaw = params[0], params[1], params[2:5], params[5]
    reversed_, t = params[6] != 0, params[7]
    t = t - t_begin
    n = len(durations)
    for m in range(n):
        k = n - 1 - m if reversed_ else m
        scaled = durations[k] * timescale
        if t <= scaled:
            if reversed_:
                c = coeffs[k].copy()
                c[:3, 0] += shift
                c = _stretched_np(c, timescale)
                c[:, 1::2] = -c[:, 1::2]
                _eval_piece_np(c, t - scaled, out)
            else:
                _eval_piece_np(_stretched_np(coeffs[k], timescale), t, out)
                _transform_np(out, shift, shift_yaw)
            return
        t = t - scaled
    if reversed_:
        _eval_piece_np(coeffs[0], _ZERO, out)
        out[0:3] = out[0:3] + shift
    else:
        _eval_piece_np(coeffs[n - 1], durations[n - 1], out)
        _transform_np(out, shift, shift_yaw)
    out[3:15] = _ZERO


def _kernel(compiled: bool):
    return _compiled()._piecewise_eval if compiled else _piecewise_eval_np


def _eval_out(out: np.ndarray) -> TrajEval:
    return TrajEval(out[0:3], out[3:6], out[6:9], out[9:12], out[12:15], out[15])  # views of a fresh array


def poly4d_eval(coeffs: np.ndarray, t, compiled: bool = True) -> TrajEval:
    """Position, derivatives, yaw and body rates (differential flatness) of one (4, 8) piece at t."""
    out = np.empty(16, np.float32)
    (_compiled()._eval_piece if compiled else _eval_piece_np)(np.ascontiguousarray(coeffs, np.float32), F(t), out)
    return _eval_out(out)


def _traj_eval(traj: Trajectory, t, reversed_: bool, compiled: bool = True) -> TrajEval:
    out = np.empty(16, np.float32)
    sh = traj.shift
    params = np.array(
        (traj.t_begin, traj.timescale, sh[0], sh[1], sh[2], traj.shift_yaw, 1.0 if reversed_ else 0.0, t), np.float32
    )
    _kernel(compiled)(traj.coeffs, traj.durations, params, out)
    return _eval_out(out)


def piecewise_eval(traj: Trajectory, t, compiled: bool = True) -> TrajEval:
    return _traj_eval(traj, t, False, compiled)


def piecewise_eval_reversed(traj: Trajectory, t, compiled: bool = True) -> TrajEval:
    """The trajectory backwards in time (position shift only; shift_yaw is not applied, as the firmware)."""
    return _traj_eval(traj, t, True, compiled)


# --- the planner state machine ----------------------------------------------------------------


class Planner:
    """One UAV's planner (struct planner). Times are seconds on the firmware's clock."""

    def __init__(self, compiled: bool = True):
        self.compiled = compiled  # the kernels compiled by numba, or their numpy twins (no numba to load)
        self.state = PlanState.IDLE
        self.reversed = False
        self.trajectory: Trajectory | None = None

    def stop(self) -> None:
        self.state = PlanState.IDLE

    def disable(self) -> None:
        self.state = PlanState.DISABLED

    @property
    def is_stopped(self) -> bool:
        return self.state == PlanState.IDLE

    @property
    def is_disabled(self) -> bool:
        return self.state == PlanState.DISABLED

    def is_finished(self, t) -> bool:
        return True if self.trajectory is None else self.trajectory.is_finished(t)

    def _eval(self, t) -> TrajEval:
        return _traj_eval(self.trajectory, t, self.reversed, self.compiled)

    def current_goal(self, t) -> TrajEval:
        """The setpoint at t; a landing that is over switches to IDLE here (its final sample still returned)."""
        if self.state == PlanState.LANDING and self.is_finished(t):
            self.state = PlanState.IDLE
            return self._eval(t)
        if self.state in (PlanState.FLYING, PlanState.LANDING):
            return self._eval(t)
        return traj_eval_invalid()

    def _vertical(self, curr_pos, curr_yaw, hover_height, hover_yaw, duration, t, state) -> None:
        hover_pos = _v(curr_pos).copy()
        hover_pos[2] = F(hover_height)
        hover_yaw = normalize_radians(hover_yaw)
        curr_yaw = normalize_radians(curr_yaw)
        goal_yaw = F(curr_yaw + shortest_signed_angle(curr_yaw, hover_yaw))
        z = np.zeros(3, np.float32)
        self._start(
            plan_7th_order_no_jerk(duration, curr_pos, curr_yaw, z, 0.0, z, hover_pos, goal_yaw, z, 0.0, z), t, state
        )

    def _start(self, traj: Trajectory, t, state) -> None:
        traj.t_begin = F(t)
        self.trajectory = traj
        self.reversed = False
        self.state = state

    def takeoff(self, curr_pos, curr_yaw, hover_height, hover_yaw, duration, t) -> int:
        """0 when accepted, 1 when refused (the planner is not IDLE)."""
        if self.state != PlanState.IDLE:
            return 1
        self._vertical(curr_pos, curr_yaw, hover_height, hover_yaw, duration, t, PlanState.FLYING)
        return 0

    def land(self, curr_pos, curr_yaw, hover_height, hover_yaw, duration, t) -> int:
        """0 when accepted, 1 when refused (already LANDING)."""
        if self.state == PlanState.LANDING:
            return 1
        self._vertical(curr_pos, curr_yaw, hover_height, hover_yaw, duration, t, PlanState.LANDING)
        return 0

    def go_to_from(self, curr: TrajEval, relative, linear, hover_pos, hover_yaw, duration, t) -> int:
        hover_pos, hover_yaw, duration = _v(hover_pos), F(hover_yaw), F(duration)
        if relative:
            hover_pos = hover_pos + curr.pos
            hover_yaw = F(hover_yaw + curr.yaw)
        curr_yaw = normalize_radians(curr.yaw)
        hover_yaw = normalize_radians(hover_yaw)
        delta_yaw = shortest_signed_angle(curr_yaw, hover_yaw)
        goal_yaw = F(curr_yaw + delta_yaw)
        if linear:
            vel = (F(1.0) / duration) * (hover_pos - curr.pos)
            omz = F(delta_yaw / duration)
            z = np.zeros(3, np.float32)
            traj = plan_7th_order_no_jerk(duration, curr.pos, curr_yaw, vel, omz, z, hover_pos, goal_yaw, vel, omz, z)
        else:
            z = np.zeros(3, np.float32)
            traj = plan_7th_order_no_jerk(
                duration, curr.pos, curr_yaw, curr.vel, curr.omega[2], curr.acc, hover_pos, goal_yaw, z, 0.0, z
            )
        self._start(traj, t, PlanState.FLYING)
        return 0

    def go_to(self, relative, linear, hover_pos, hover_yaw, duration, t) -> int:
        return self.go_to_from(self.current_goal(t), relative, linear, hover_pos, hover_yaw, duration, t)

    def start_trajectory(
        self, traj: Trajectory, reversed_, relative_position, relative_yaw, start_from, start_yaw
    ) -> int:
        """Fly an uploaded trajectory (its t_begin and timescale already set), shifted to start_from if relative."""
        self.reversed = bool(reversed_)
        self.state = PlanState.FLYING
        self.trajectory = traj
        traj.shift = np.zeros(3, np.float32)
        traj.shift_yaw = F(0.0)
        if relative_position:
            init = _traj_eval(traj, traj.t_begin, bool(reversed_), self.compiled)
            traj.shift = _v(start_from) - init.pos
            if relative_yaw:
                traj_yaw = normalize_radians(init.yaw)
                traj.shift_yaw = shortest_signed_angle(traj_yaw, normalize_radians(start_yaw))
        return 0

    def spiral_from(self, curr: TrajEval, sideways, clockwise, angle, r0, rf, ascent, duration, t) -> int:
        """A spiral segment from the current setpoint (plan_spiral_from): angle capped to ±2π, radii to >= 0."""
        angle, r0, rf = F(min(max(F(angle), -TWO_PI_F), TWO_PI_F)), F(max(F(r0), F(0))), F(max(F(rf), F(0)))
        ascent, duration = F(ascent), F(duration)
        sense = F(1.0 if clockwise else -1.0)
        omz = (-sense * angle) / duration
        dz, dr = ascent / duration, (rf - r0) / duration
        pos0 = _v(curr.pos)
        phi0 = normalize_radians(curr.yaw)
        yaw_f = phi_f = F(phi0 - sense * angle)
        c0, s0, cf, sf = F(np.cos(phi0)), F(np.sin(phi0)), F(np.cos(phi_f)), F(np.sin(phi_f))
        if sideways:
            center = (pos0[0] + sense * r0 * c0, pos0[1] + sense * r0 * s0)
            dx0, ddx0 = sense * (r0 * s0 * omz - dr * c0), sense * (r0 * c0 * omz * omz + F(2) * dr * s0 * omz)
            xf, dxf = -sense * rf * cf, sense * (rf * sf * omz - dr * cf)
            ddxf = sense * (rf * cf * omz * omz + F(2) * dr * sf * omz)
            dy0, ddy0 = sense * (-r0 * c0 * omz - dr * s0), sense * (r0 * s0 * omz * omz - F(2) * dr * c0 * omz)
            yf, dyf = -sense * rf * sf, sense * (-rf * cf * omz - dr * sf)
            ddyf = sense * (rf * sf * omz * omz - F(2) * dr * cf * omz)
        else:
            center = (pos0[0] + sense * r0 * s0, pos0[1] - sense * r0 * c0)
            dx0, ddx0 = -sense * (r0 * c0 * omz + dr * s0), sense * (r0 * s0 * omz * omz - F(2) * dr * c0 * omz)
            xf, dxf = -sense * rf * sf, -sense * (rf * cf * omz + dr * sf)
            ddxf = sense * (rf * sf * omz * omz - F(2) * dr * cf * omz)
            dy0, ddy0 = sense * (-r0 * s0 * omz + dr * c0), sense * (-r0 * c0 * omz * omz - F(2) * dr * s0 * omz)
            yf, dyf = sense * rf * cf, sense * (-rf * sf * omz + dr * cf)
            ddyf = sense * (-rf * cf * omz * omz - F(2) * dr * sf * omz)
        pos_f = (center[0] + xf, center[1] + yf, pos0[2] + ascent)
        traj = plan_7th_order_no_jerk(
            duration,
            pos0,
            phi0,
            (dx0, dy0, dz),
            omz,
            (ddx0, ddy0, 0),
            pos_f,
            yaw_f,
            (dxf, dyf, dz),
            omz,
            (ddxf, ddyf, 0),
        )
        self._start(traj, t, PlanState.FLYING)
        return 0


def warm_up() -> None:
    """Load (or compile) the numba kernels now: their first call costs about a second, which must not fall
    on a flying simulated Crazyflie's first high-level tick."""
    pl = Planner()
    pl.takeoff((0.0, 0.0, 0.0), 0.0, 1.0, 0.0, 1.0, F(0.0))
    pl.current_goal(F(0.5))
    pl.reversed = True
    pl.current_goal(F(0.5))
