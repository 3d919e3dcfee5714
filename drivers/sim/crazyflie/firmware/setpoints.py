"""setpoint_t rows from a fleet's command state, as the firmware's commander decodes each packet.

crtp_commander_generic.c zeroes the setpoint and fills it per packet type; the high-level
commander fills its own (crtp_commander_high_level.c). For every UAV, from what last commanded it:
- position packet: modeAbs x/y/z, modeAbs yaw (attitude.yaw);
- full-state packet: modeAbs x/y/z with position, velocity, acceleration, the attitude quaternion
  (modeAbs quat; roll/pitch/yaw modeDisable) and rates (0: gs sends none);
- velocity-world packet: modeVelocity x/y/z, modeVelocity yaw (rate 0);
- high-level planner: modeAbs x/y/z with position, velocity, acceleration, modeAbs yaw;
- the commander's watchdog after 0.5 s without a setpoint ("level"): x/y modeDisable with roll =
  pitch = 0 (modeAbs), yaw modeVelocity at rate 0, z as it was;
- nothing (motors off): the null setpoint, all zero.
Command sources and kinds use the codes below (the fleet model's Source / LowKind).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from . import layout as L

SRC_NONE, SRC_HL, SRC_LOW = 0, 1, 2
KIND_POSITION, KIND_FULL_STATE, KIND_VELOCITY = 0, 1, 2


@njit(cache=True)
def fill_setpoints(S, sp_p, sp_v, sp_a, level, on, source, kind, yaw_deg):
    """Write every UAV's setpoint_t row into S (N, SP_WIDTH) float32."""
    n = S.shape[0]
    for i in range(n):
        row = S[i]
        row[:] = 0.0
        for k in range(3):
            row[L.SP_POS + k] = sp_p[i, k]
        src = source[i] if on[i] else SRC_NONE
        if src == SRC_NONE:
            continue
        kd = kind[i] if src == SRC_LOW else KIND_FULL_STATE
        if kd == KIND_VELOCITY:
            for k in range(3):
                row[L.SP_MODE_X + k] = L.MODE_VELOCITY
                row[L.SP_VEL + k] = sp_v[i, k]
            row[L.SP_MODE_YAW] = L.MODE_VELOCITY
        else:
            for k in range(3):
                row[L.SP_MODE_X + k] = L.MODE_ABS
            if kd == KIND_FULL_STATE:
                for k in range(3):
                    row[L.SP_VEL + k] = sp_v[i, k]
                    row[L.SP_ACC + k] = sp_a[i, k]
            if src == SRC_LOW and kd == KIND_FULL_STATE:  # the packet's quaternion: yaw only
                half = np.radians(yaw_deg[i]) / 2.0
                row[L.SP_MODE_QUAT] = L.MODE_ABS
                row[L.SP_QUAT + 2] = np.sin(half)
                row[L.SP_QUAT + 3] = np.cos(half)
            else:
                row[L.SP_MODE_YAW] = L.MODE_ABS
                row[L.SP_ATT + 2] = yaw_deg[i]
        if level[i]:
            row[L.SP_MODE_X] = L.MODE_DISABLE
            row[L.SP_MODE_Y] = L.MODE_DISABLE
            row[L.SP_MODE_ROLL] = L.MODE_ABS
            row[L.SP_MODE_PITCH] = L.MODE_ABS
            row[L.SP_ATT] = 0.0
            row[L.SP_ATT + 1] = 0.0
            row[L.SP_MODE_YAW] = L.MODE_VELOCITY
            row[L.SP_MODE_QUAT] = L.MODE_DISABLE
            row[L.SP_ATT_RATE + 2] = 0.0
