"""The paper's controller (eq. 3-5), a pure function vectorised over UAVs.

    u_i = -k1 (e_i + λ ė_i) + m ẍ_t - k2 Σ_{j≠i, j active} (1 - a / r_ij²) (x_i - x_j) / r_ij
    e_i = x_i - (x_t + altitude · ẑ)

Arrays in, arrays out: no I/O, no clock, no hidden state. Inactive (failed, landed) UAVs are out of
every other UAV's sum and get a zero command; the pairwise sum is one distance matrix (scipy's
cdist) and two matrix products. `planar` (the default) puts the potential on x-y distances and
leaves z to the PD term; `max_accel_m_s2` clamps each command (`terms.accel_limited` says when).
Why, and where this departs from the paper's proof: docs/design.md.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from groundstation.core.frozen import fast_init
from groundstation.core.kernels import count_nonzero, einsum, euclidean

Z_UP = np.array([0.0, 0.0, 1.0])
R_FLOOR_M = 0.01  # 1 cm: far inside a collision; keeps x_i·Σc - Σc·x_j well conditioned


@dataclass(frozen=True)
class ControlParams:
    k1: float
    k2: float
    lam: float
    a: float
    mass: float = 1.0
    altitude_m: float = 0.5
    max_accel_m_s2: float = 0.0  # 0: no limit
    planar: bool = True  # the potential acts in x-y; z is a plain PD loop to the formation altitude
    neighbour_radius_m: float = 0.0  # 0: every pair (the paper); else pairs fade out smoothly towards it

    @staticmethod
    def from_config(c, n_uavs: int = 0) -> ControlParams:
        return ControlParams(
            k1=c.k1,
            k2=c.k2,
            lam=c.lambda_,
            a=c.a,
            mass=c.mass,
            altitude_m=c.altitude_m,
            max_accel_m_s2=c.max_accel_m_s2,
            planar=c.planar,
            neighbour_radius_m=resolve_neighbour_radius(c.neighbour_radius_m, c.a, n_uavs),
        )


AUTO_ALL_PAIRS_UP_TO = 8  # the paper's scale: the formation keeps >= 0.5 m spacing with the defaults


def resolve_neighbour_radius(value, a: float, n_uavs: int) -> float:
    """`controller.neighbour_radius_m`: a number, or `auto` (every pair up to 8 UAVs, else 1.5 m·√a)."""
    if value == "auto":
        return 0.0 if n_uavs <= AUTO_ALL_PAIRS_UP_TO else 1.5 * float(np.sqrt(a))
    return float(value)


@fast_init
@dataclass(frozen=True)
class ControlTerms:
    """The command and its parts, for every UAV (zeros where inactive), plus H of eq. 9."""

    u_m_s2: np.ndarray  # (N, 3) commanded acceleration (after the limit)
    pd_m_s2: np.ndarray  # (N, 3) -k1 (e + λ ė)
    feedforward_m_s2: np.ndarray  # (N, 3) m ẍ_t
    avoidance_m_s2: np.ndarray  # (N, 3) -k2 h_i
    h: np.ndarray  # (N, 3) h_i = Σ ∇V_ij
    e_m: np.ndarray  # (N, 3) position error to the point above the target
    lyapunov: float  # H over the active UAVs
    accel_limited: np.ndarray  # (N,) bool


def neighbour_taper(r: np.ndarray, radius_m: float) -> np.ndarray:
    """Weight of a pair at distance r: 1 up to 0.6·radius, then a smoothstep down to 0 at radius."""
    x = np.clip((radius_m - r) / (0.4 * radius_m), 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


def pairwise_gradient(pos_m: np.ndarray, a: float, radius_m: float = 0.0) -> tuple[np.ndarray, float]:
    """h_i = Σ_{j≠i} (1 - a/r_ij²) p_ij for positions (M, 3), and Σ_i Σ_{j≠i} V_ij (V = r + a/r).

    With `radius_m` > 0 each pair's term is weighted by `neighbour_taper` (the sum stays pairwise
    antisymmetric, so Σ h_i = 0 still holds; V is then only reported for the untapered pairs)."""
    m = len(pos_m)
    if m < 2:
        return np.zeros_like(pos_m), 0.0
    r = euclidean(pos_m, pos_m)  # cdist(pos_m, pos_m), without its argument checks
    # Coincident UAVs (e.g. one exactly above another in the planar potential) have no defined
    # direction: floor the distance so the sum stays finite; the acceleration limit caps the rest.
    np.maximum(r, R_FLOOR_M, out=r)
    r_sum = float(np.add.reduce(r, None)) - m * R_FLOOR_M  # the diagonal holds the floor, not a distance
    r.flat[:: m + 1] = np.inf  # the diagonal (what np.fill_diagonal does, without its overhead)
    inv_r = np.reciprocal(r, out=r)  # in place (large N: fewer passes over N² memory); 0 on the diagonal
    coef = inv_r * inv_r
    coef *= -a
    coef += 1.0
    coef *= inv_r  # (1 - a/r²)/r, the weight of (x_i - x_j)
    if radius_m > 0:
        coef *= neighbour_taper(1.0 / np.where(inv_r > 0, inv_r, np.inf), radius_m)
    h = pos_m * coef.sum(axis=1, keepdims=True) - coef @ pos_m
    v_sum = r_sum + a * float(np.add.reduce(inv_r, None))  # inv_r.sum(), without its wrapper
    return h, v_sum


def obstacle_gradient(pos_m: np.ndarray, obstacles_m: np.ndarray, a: float) -> tuple[np.ndarray, float]:
    """Repulsion of UAVs (M, d) from fixed obstacles (K, d): the same potential V = r + a/r, but only
    its repulsive side (r < √a; V shifted to 0 at √a), so an obstacle pushes away and never pulls."""
    r = euclidean(pos_m, obstacles_m)
    np.maximum(r, R_FLOOR_M, out=r)
    close = r < np.sqrt(a)
    if not close.any():
        return np.zeros_like(pos_m), 0.0
    inv_r = np.where(close, 1.0 / r, 0.0)
    coef = (1.0 - a * inv_r * inv_r) * inv_r  # ≤ 0 where close, 0 elsewhere
    h = pos_m * coef.sum(axis=1, keepdims=True) - coef @ obstacles_m
    v = float(np.sum(np.where(close, r + a * inv_r - 2.0 * np.sqrt(a), 0.0)))
    return h, v


def control(
    pos_m: np.ndarray,
    vel_m_s: np.ndarray,
    active: np.ndarray,
    target_pos_m: np.ndarray,
    target_vel_m_s: np.ndarray,
    target_acc_m_s2: np.ndarray,
    p: ControlParams,
    obstacles_m: np.ndarray | None = None,
) -> ControlTerms:
    """Eq. 3 for every active UAV; see the module docstring.

    `obstacles_m` (K, 3): UAVs no longer in the formation but maybe still in the air (a failed UAV
    until it is down). They are not in the paper's sum (the formation re-forms without them), but
    the active UAVs are pushed away from them by the repulsive side of the same potential; the
    avoidance term includes that push, `h` (and the equilibrium residual) does not."""
    n = len(pos_m)
    active = np.asarray(active, bool)
    everyone = count_nonzero(active) == n
    if everyone:
        x, v = pos_m, vel_m_s
    else:
        idx = active.nonzero()[0]
        x, v = pos_m[idx], vel_m_s[idx]
    tgt = np.asarray(target_pos_m, float) + p.altitude_m * Z_UP
    e = x - tgt
    e_dot = v - np.asarray(target_vel_m_s, float)
    if p.planar:
        h2, v_sum = pairwise_gradient(x[:, :2], p.a, p.neighbour_radius_m)
        h = np.zeros(x.shape, x.dtype)  # np.zeros_like, without its overhead
        h[:, :2] = h2
    else:
        h, v_sum = pairwise_gradient(x, p.a, p.neighbour_radius_m)
    pd_a = -p.k1 * (e + p.lam * e_dot)
    ff_a = np.empty_like(x)
    ff_a[:] = p.mass * np.asarray(target_acc_m_s2, float)
    av_a = -p.k2 * h
    v_obs = 0.0
    if obstacles_m is not None and len(obstacles_m) and len(x):
        dims = 2 if p.planar else 3
        h_obs, v_obs = obstacle_gradient(x[:, :dims], np.asarray(obstacles_m, float)[:, :dims], p.a)
        av_a = av_a.copy()
        av_a[:, :dims] -= p.k2 * h_obs
    u_a = pd_a + ff_a + av_a
    lim = np.zeros(len(x), bool)
    if p.max_accel_m_s2 > 0 and len(x):
        norm = np.sqrt(einsum("ij,ij->i", u_a, u_a))
        lim = norm > p.max_accel_m_s2
        if count_nonzero(lim):
            u_a[lim] *= (p.max_accel_m_s2 / norm[lim])[:, None]
    lyap = (
        (
            0.5 * p.k2 * v_sum
            + p.k2 * v_obs
            + 0.5 * p.mass * float(einsum("ij,ij->", e_dot, e_dot))
            + 0.5 * p.k1 * float(einsum("ij,ij->", e, e))
        )
        if len(x)
        else 0.0
    )
    if everyone:
        return ControlTerms(u_a, pd_a, ff_a, av_a, h, e, lyap, lim)
    # Back to all N rows, zeros where inactive: one block and one assignment (six cost more).
    full = np.zeros((6, n, 3))
    full[:, idx] = (u_a, pd_a, ff_a, av_a, h, e)
    limited = np.zeros(n, bool)
    limited[idx] = lim
    return ControlTerms(*full, lyap, limited)


def control_loop_reference(
    pos_m, vel_m_s, active, target_pos_m, target_vel_m_s, target_acc_m_s2, p: ControlParams
) -> np.ndarray:
    """The same law written as a straightforward per-pair Python loop (benchmarks and tests only)."""
    n = len(pos_m)
    u = np.zeros((n, 3))
    tgt = np.asarray(target_pos_m, float) + p.altitude_m * Z_UP
    for i in range(n):
        if not active[i]:
            continue
        h = np.zeros(3)
        for j in range(n):
            if j == i or not active[j]:
                continue
            d = pos_m[i] - pos_m[j]
            if p.planar:
                d = np.array([d[0], d[1], 0.0])
            r = max(float(np.sqrt(d @ d)), R_FLOOR_M)
            h += (1.0 - p.a / (r * r)) * d / r
        ui = (
            -p.k1 * ((pos_m[i] - tgt) + p.lam * (vel_m_s[i] - target_vel_m_s))
            + p.mass * np.asarray(target_acc_m_s2)
            - p.k2 * h
        )
        if p.max_accel_m_s2 > 0:
            nrm = float(np.linalg.norm(ui))
            if nrm > p.max_accel_m_s2:
                ui = ui * (p.max_accel_m_s2 / nrm)
        u[i] = ui
    return u


def equilibrium_residual(terms: ControlTerms, active: np.ndarray, p: ControlParams) -> float:
    """max_i |K1 e_i + K2 h_i| over the active UAVs (zero at the paper's equilibrium, eq. 14)."""
    active = np.asarray(active, bool)
    if not active.any():
        return 0.0
    res = p.k1 * terms.e_m[active] + p.k2 * terms.h[active]
    return float(np.max(np.linalg.norm(res, axis=1)))
