"""How the Kalman estimator's logged variances evolve on a Crazyflie with a Flow deck v2.

A small, documented approximation of kalman_core.c's covariance (not the full 9-state filter),
enough for what a ground station reads: `kalman.varX/varY/varZ` are position variances [m²],
`kalman.varPX/varPY/varPZ` body-frame VELOCITY variances [(m/s)²].

From the firmware (kalman_core.c, kalman_core_params_defaults.h, mm_flow.c, mm_tof.c, flowdeck,
zranger2): after a reset the variances are stdDevInitialPosition_xy² = 1e4 (x, y),
stdDevInitialPosition_z² = 1 (z), stdDevInitialVelocity² = 1e-4 (each velocity); every covariance
is clipped to [1e-6, 100] (MAX_COVARIANCE) at each process-noise step, so x and y read 100 from the
first step on. Process noise (1 kHz): velocity (procNoiseAcc·dt)² with procNoiseAcc_xy 0.5,
procNoiseAcc_z 1.0 (procNoiseVel = procNoisePos = 0); the 100 Hz prediction carries velocity
variance into position (z += vz dt). Measurements: the flow sensor (100 Hz) observes the body
velocity x/y with gain Npix·dt/thetapix / z (35 px, 0.71674 rad, height floored at 0.1 m) and noise
flowStdFixed·0.1 = 0.2 px; the ToF sensor (40 Hz) observes z with std 0.0025·(1 + e^(k(z - 2.5)))
m, k = ln(80)/1.5. Nothing observes x or y: varX/varY stay at 100, never "converge".

Approximation: each axis on its own (no attitude coupling, no cross terms between axes), body
velocity treated as world velocity; stepped at 10 ms with the ToF update spread over the steps
(its noise scaled by 2.5 so the information rate is the firmware's 40 Hz). So varPX/PY start at
1e-4 (below cflib's 1e-3 threshold at once) and settle within about a second near sqrt(q·R):
~6e-5 on the floor, ~3e-4 hovering at 0.5 m; varPZ and varZ fall from the reset values as the
ToF pins z.
"""

from __future__ import annotations

import numpy as np

MAX_COV = 100.0
MIN_COV = 1e-6
INIT_VAR_POS_XY = 100.0**2
INIT_VAR_POS_Z = 1.0**2
INIT_VAR_VEL = 0.01**2
PROC_ACC_XY = 0.5
PROC_ACC_Z = 1.0
STEP_S = 0.01  # prediction and flow rate (100 Hz)
IMU_DT_S = 0.001  # process noise is added every stabilizer tick
TOF_PERIOD_S = 0.025
FLOW_NOISE_PX = 2.0 * 0.1
FLOW_GAIN_PX_PER_M = 35.0 * STEP_S / 0.71674  # times 1/z: pixels per (m/s)
MAX_STEPS = 400  # a longer gap has settled anyway


def tof_std_m(z_m: np.ndarray) -> np.ndarray:
    k = np.log(0.2 / 0.0025) / (4.0 - 2.5)
    return 0.0025 * (1.0 + np.exp(k * (z_m - 2.5)))


class KalmanVariance:
    """Variances of N UAVs' estimators; `advance(t_s, height_m)` steps them, `reset(i, t_s)` restarts one."""

    def __init__(self, n: int, t0_s: float = 0.0):
        self.n = n
        self.t_s = float(t0_s)
        self.p_xy = np.full((n, 2), INIT_VAR_POS_XY)
        self.p_vxy = np.full((n, 2), INIT_VAR_VEL)
        self.p_z = np.full((n, 3), (INIT_VAR_POS_Z, 0.0, INIT_VAR_VEL))  # [zz, z-vz, vzvz]
        self.reset_t = np.full(n, float(t0_s))

    def reset(self, i, t_s: float) -> None:
        self.p_xy[i] = INIT_VAR_POS_XY
        self.p_vxy[i] = INIT_VAR_VEL
        self.p_z[i] = (INIT_VAR_POS_Z, 0.0, INIT_VAR_VEL)
        self.reset_t[i] = t_s

    def advance(self, t_s: float, height_m: np.ndarray) -> None:
        steps = int((t_s - self.t_s) / STEP_S)
        if steps <= 0:
            return
        self.t_s += steps * STEP_S
        z = np.maximum(np.asarray(height_m, float), 0.1)
        r_flow = (FLOW_NOISE_PX * z / FLOW_GAIN_PX_PER_M) ** 2
        r_tof = tof_std_m(z) ** 2 * (TOF_PERIOD_S / STEP_S)
        ticks = STEP_S / IMU_DT_S
        q_vxy = ticks * (PROC_ACC_XY * IMU_DT_S) ** 2
        q_vz = ticks * (PROC_ACC_Z * IMU_DT_S) ** 2
        q_xy = ticks * (PROC_ACC_XY * IMU_DT_S**2) ** 2
        q_z = ticks * (PROC_ACC_Z * IMU_DT_S**2) ** 2
        for _ in range(min(steps, MAX_STEPS)):
            self._step(r_flow, r_tof, q_vxy, q_vz, q_xy, q_z)

    def _step(self, r_flow, r_tof, q_vxy, q_vz, q_xy, q_z) -> None:
        dt = STEP_S
        # Predict: position gains velocity variance (x, y unobserved), process noise, clip.
        self.p_xy += dt * dt * self.p_vxy + q_xy
        zz, zv, vv = self.p_z[:, 0], self.p_z[:, 1], self.p_z[:, 2]
        zz += 2 * dt * zv + dt * dt * vv + q_z
        zv += dt * vv
        vv += q_vz
        self.p_vxy += q_vxy
        np.clip(self.p_xy, MIN_COV, MAX_COV, out=self.p_xy)
        np.clip(self.p_vxy, MIN_COV, MAX_COV, out=self.p_vxy)
        # Flow: a scalar update of each body velocity.
        self.p_vxy *= r_flow[:, None] / (self.p_vxy + r_flow[:, None])
        # ToF: a scalar update of z, carried into vz through the z-vz covariance.
        s = zz + r_tof
        k_z, k_v = zz / s, zv / s
        vv -= k_v * zv
        zv -= k_v * zz
        zz -= k_z * zz
        np.clip(self.p_z, MIN_COV, MAX_COV, out=self.p_z)

    def pos_var_m2(self) -> np.ndarray:
        """(N, 3) kalman.varX/varY/varZ."""
        out = np.empty((self.n, 3))
        out[:, :2] = np.minimum(self.p_xy, MAX_COV)
        out[:, 2] = self.p_z[:, 0]
        return out

    def vel_var(self) -> np.ndarray:
        """(N, 3) kalman.varPX/varPY/varPZ [(m/s)²]."""
        out = np.empty((self.n, 3))
        out[:, :2] = self.p_vxy
        out[:, 2] = self.p_z[:, 2]
        return out
