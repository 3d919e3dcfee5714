"""What a Turtlebot3 Burger's `/odom` looks like: the truth model plus a sensor and network model.

`SimOdometry` wraps the unicycle (gs_drivers.sim.turtlebot.model) and produces odometry the way
turtlebot3_node does: preset `tb3` (encoders, wheel-radius error, slip, gyro bias, the control
table's read beat, network delay and stalls; the parameters are in docs/design.md) or `ideal` (the
exact truth, no latency). The odom frame is the robot's start pose. Everything runs on one time
axis given by the caller (`advance_to(t)`), so the real-time server and fast offline runs
(`simulate_odometry`) share it.
"""

from __future__ import annotations

import bisect
import collections
import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from groundstation.core.types import TargetState, frozen_array
from gs_drivers.rosbridge.ros_json import OdomSample
from gs_drivers.sim.turtlebot.model import Turtlebot3


@dataclass(frozen=True)
class SensorParams:
    rate_hz: float = 20.0  # host read rate (ROS 2 TB3: 20 Hz)
    exact: bool = False  # True: truth at exact read times (preset `ideal`)
    read_jitter_s: float = 0.002  # half-normal σ of each read's delay
    refresh_s: float = 0.020  # OpenCR control-table refresh period
    ticks_per_rev: int = 4096
    wheel_radius_m: float = 0.033
    wheel_separation_m: float = 0.160
    distance_lag: bool = True
    gyro_bias_walk_rad_s_sqrt_s: float = 1e-4
    imu_noise_rad: float = 5e-4
    scale_left: float = 0.997  # true radius / nominal radius
    scale_right: float = 1.004
    slip_sigma: float = 0.01
    slip_corr_s: float = 1.0
    latency_s: float = 0.003  # network: fixed part
    jitter_mean_s: float = 0.004  # ... plus an exponential part with this mean
    spike_prob: float = 0.01  # ... and now and then a Wi-Fi stall
    spike_s: float = 0.080


PRESETS = {
    "tb3": SensorParams(),
    "ideal": SensorParams(exact=True, read_jitter_s=0.0, latency_s=0.0, jitter_mean_s=0.0, spike_prob=0.0),
}


def sensor_params(noise: str, rate_hz: float = 20.0, extra_latency_s: float = 0.0) -> SensorParams:
    base = PRESETS[noise]
    return dataclasses.replace(base, rate_hz=rate_hz, latency_s=base.latency_s + extra_latency_s)


class NetworkModel:
    """Delivery times of one in-order stream: latency + exponential jitter + rare stalls."""

    def __init__(self, params: SensorParams, rng: np.random.Generator):
        self.p = params
        self.rng = rng
        self._last_s = -math.inf

    def deliver_at(self, t_sent_s: float) -> float:
        p = self.p
        d = p.latency_s
        if p.jitter_mean_s > 0:
            d += self.rng.exponential(p.jitter_mean_s)
        if p.spike_prob > 0 and self.rng.random() < p.spike_prob:
            d += p.spike_s
        self._last_s = max(self._last_s, t_sent_s + d)  # TCP: one late frame delays the rest
        return self._last_s


class SimOdometry:
    """A simulated TB3 and its odometry on the caller's time axis."""

    HISTORY_S = 60.0

    def __init__(self, robot: Turtlebot3, params: SensorParams, rng: np.random.Generator, t0_s: float):
        self.robot = robot
        self.p = params
        self.rng = rng
        self.robot.substep_s = min(self.robot.substep_s, 0.005)
        self.world_from_odom = (robot.x, robot.y, robot.yaw)
        self.t_s = float(t0_s)
        robot.t_s = float(t0_s)
        self.period_s = 1.0 / params.rate_hz
        self._read_nominal_s = t0_s
        self._next_read_s = t0_s + self.period_s
        self._next_refresh_s = t0_s + (rng.uniform(0, params.refresh_s) if params.refresh_s > 0 else math.inf)
        self._enc_rad = [0.0, 0.0]  # true wheel rotation as the encoders see it
        self._slip = [0.0, 0.0]
        self._gyro_bias = 0.0
        self._gyro_err = 0.0
        self._latched = self._sense()
        self._reads: collections.deque = collections.deque([self._latched] * 3, maxlen=3)  # k-2, k-1, k
        self._pose = [0.0, 0.0, 0.0]  # odometry's own integration, odom frame
        self._last_stamp_s = t0_s
        self._last_yaw = 0.0
        self._hist_t: list[float] = []
        self._hist: list[tuple] = []
        self._record()

    @property
    def next_read_s(self) -> float:
        """When the next odometry read is due on this time axis."""
        return self._next_read_s

    # --- truth ---------------------------------------------------------------------------------

    def _record(self) -> None:
        r = self.robot
        self._hist_t.append(self.t_s)
        self._hist.append((r.x, r.y, r.yaw, r.v, r.omega, r.v_dot))
        if self.t_s - self._hist_t[0] > 2 * self.HISTORY_S:  # trim in bulk: bisect needs a list
            k = bisect.bisect_left(self._hist_t, self.t_s - self.HISTORY_S)
            del self._hist_t[:k], self._hist[:k]

    def true_state(self, t_s: float) -> TargetState:
        """Ground truth in the world frame at t_s ≤ the time advanced to (clamped to the history)."""
        x, y, yaw, v, w, vd = self.true_unicycle(t_s)
        c, s = math.cos(yaw), math.sin(yaw)
        return TargetState(
            t_s,
            frozen_array([x, y, 0.0]),
            frozen_array([v * c, v * s, 0.0]),
            frozen_array([vd * c - v * w * s, vd * s + v * w * c, 0.0]),
            age_s=0.0,
        )

    def true_unicycle(self, t_s: float) -> tuple[float, float, float, float, float, float]:
        """(x_m, y_m, yaw_rad, v_m_s, omega_rad_s, v_dot_m_s2) in the world frame at t_s, interpolated."""
        ts = self._hist_t
        k = bisect.bisect_left(ts, t_s)
        if k <= 0:
            x, y, yaw, v, w, vd = self._hist[0]
        elif k >= len(ts):
            x, y, yaw, v, w, vd = self._hist[-1]
        else:
            f = (t_s - ts[k - 1]) / (ts[k] - ts[k - 1])
            a, b = self._hist[k - 1], self._hist[k]
            x, y, yaw, v, w, vd = (ai + f * (bi - ai) for ai, bi in zip(a, b))
        return x, y, yaw, v, w, vd

    # --- sensing -------------------------------------------------------------------------------

    def _sense(self) -> tuple[float, float, float]:
        """What the control table holds now: encoder ticks (left, right) and IMU yaw (odom frame)."""
        p = self.p
        tick = 2 * math.pi / p.ticks_per_rev
        yaw = self.robot.yaw - self.world_from_odom[2] + self._gyro_err
        if p.imu_noise_rad > 0 and not p.exact:
            yaw += self.rng.normal(0, p.imu_noise_rad)
        return (math.floor(self._enc_rad[0] / tick) * tick, math.floor(self._enc_rad[1] / tick) * tick, yaw)

    def _integrate(self, h: float) -> None:
        r, p = self.robot, self.p
        v0, w0 = r.v, r.omega
        r.step_to(self.t_s + h)
        self.t_s += h
        if p.exact:
            self._record()
            return
        travel = 0.5 * (v0 + r.v) * h
        turn = 0.5 * (w0 + r.omega) * h
        half = 0.5 * p.wheel_separation_m * turn
        for i, (s, scale) in enumerate(((travel - half, p.scale_left), (travel + half, p.scale_right))):
            self._enc_rad[i] += s / (p.wheel_radius_m * scale) * (1.0 + self._slip[i])
            if p.slip_sigma > 0:
                k = h / p.slip_corr_s
                self._slip[i] += -self._slip[i] * k + p.slip_sigma * math.sqrt(2 * k) * self.rng.normal()
        if p.gyro_bias_walk_rad_s_sqrt_s > 0:
            self._gyro_bias += p.gyro_bias_walk_rad_s_sqrt_s * math.sqrt(h) * self.rng.normal()
        self._gyro_err += self._gyro_bias * h
        self._record()

    def _read(self) -> OdomSample:
        """One host read at self.t_s: what turtlebot3_node publishes."""
        p = self.p
        stamp = self.t_s
        if p.exact:
            r = self.robot
            tx, ty, th = self.world_from_odom
            dx, dy = r.x - tx, r.y - ty
            c, s = math.cos(th), math.sin(th)
            return OdomSample(stamp, c * dx + s * dy, -s * dx + c * dy, r.yaw - th, r.v, 0.0, r.omega)
        self._reads.append(self._latched)
        old, new = (self._reads[0], self._reads[1]) if p.distance_lag else (self._reads[1], self._reads[2])
        d_left, d_right = new[0] - old[0], new[1] - old[1]
        delta_s = p.wheel_radius_m * (d_left + d_right) / 2.0
        yaw = self._latched[2]
        delta_theta = yaw - self._last_yaw
        dt = stamp - self._last_stamp_s
        self._pose[0] += delta_s * math.cos(self._pose[2] + delta_theta / 2.0)
        self._pose[1] += delta_s * math.sin(self._pose[2] + delta_theta / 2.0)
        self._pose[2] += delta_theta
        self._last_yaw, self._last_stamp_s = yaw, stamp
        v = delta_s / dt if dt > 0 else 0.0
        w = delta_theta / dt if dt > 0 else 0.0
        return OdomSample(stamp, self._pose[0], self._pose[1], self._pose[2], v, 0.0, w)

    def advance_to(self, t_s: float) -> list[OdomSample]:
        """Step truth and sensor to t_s; the odometry samples read on the way (stamps on this axis)."""
        out = []
        while self.t_s < t_s - 1e-12:
            t_evt = min(self._next_read_s, self._next_refresh_s, t_s)
            while self.t_s < t_evt - 1e-12:
                self._integrate(min(self.robot.substep_s, t_evt - self.t_s))
            if self.t_s >= self._next_refresh_s - 1e-12:
                self._latched = self._sense()
                self._next_refresh_s += self.p.refresh_s
            if self.t_s >= self._next_read_s - 1e-12:
                out.append(self._read())
                self._read_nominal_s += self.period_s
                jitter = abs(self.rng.normal(0, self.p.read_jitter_s)) if self.p.read_jitter_s > 0 else 0.0
                self._next_read_s = max(self._read_nominal_s + self.period_s + jitter, self.t_s + 1e-6)
        return out


@dataclass
class OdomRun:
    """An offline run: every delivered sample with its arrival time, and the truth."""

    sim: SimOdometry
    deliveries: list[tuple[float, OdomSample]]  # (t_delivered_s, sample), in delivery order

    @property
    def world_from_odom(self) -> tuple[float, float, float]:
        return self.sim.world_from_odom

    def true_state(self, t_s: float) -> TargetState:
        return self.sim.true_state(t_s)


def simulate_odometry(
    profile: np.ndarray,
    duration_s: float,
    noise: str = "tb3",
    seed: int = 1,
    start_pose=(0.0, 0.0, 0.0),
    rate_hz: float = 20.0,
    loop: bool = True,
    wheel_tau_s: float = 0.06,
) -> OdomRun:
    """Drive the simulated robot along `profile` for duration_s (t from 0) and collect /odom."""
    rng = np.random.default_rng(seed)
    params = sensor_params(noise, rate_hz)
    robot = Turtlebot3(start_pose[:2], start_pose[2], profile, loop=loop, t0_s=0.0, wheel_tau_s=wheel_tau_s)
    sim = SimOdometry(robot, params, rng, 0.0)
    sim.HISTORY_S = duration_s + 1.0
    net = NetworkModel(params, rng)
    samples = sim.advance_to(duration_s)
    return OdomRun(sim, [(net.deliver_at(s.stamp_s), s) for s in samples])


def estimate_along(
    run: OdomRun, params, query_rate_hz: float = 20.0, t_start_s: float = 1.0, query_phase_s: float = 0.013
):
    """Feed a run's deliveries to a TargetEstimator and query it at `query_rate_hz` (station ticks).

    Returns (t_s, estimates, truths): the query times and the TargetStates estimated and true there.
    The station clock is the simulation's time axis (the robot clock offset is then the latency).
    """
    from groundstation.core.target_estimator import TargetEstimator
    from gs_drivers.rosbridge.ros_json import sample_world_from_odom

    est = TargetEstimator(params)
    t_end = run.deliveries[-1][0] if run.deliveries else 0.0
    times = np.arange(t_start_s + query_phase_s, t_end, 1.0 / query_rate_hz)
    out_est, out_true = [], []
    k = 0
    for t in times:
        while k < len(run.deliveries) and run.deliveries[k][0] <= t:
            t_recv, s = run.deliveries[k]
            est.update(sample_world_from_odom(s, run.world_from_odom), t_recv)
            k += 1
        out_est.append(est.state(float(t)))
        out_true.append(run.true_state(float(t)))
    return times, out_est, out_true
