"""Packed float32 rows the firmware modules exchange: one row per UAV, columns named here.

The firmware passes C structs (`setpoint_t`, `state_t`, `sensorData_t`, `control_t`); numba kernels
want flat arrays. Each struct is a row of a float32 array of width `*_WIDTH`, column indices below.
Units and frames are the firmware's (see the golden data's README): world frame z up, metres,
attitude in degrees with the legacy CF2 pitch (positive = nose up), gyro in deg/s after the
sensor low-pass, accelerometer in g, quaternion (x, y, z, w) body to world, thrust on the PWM
scale (0..65535), control roll/pitch/yaw as int16 values held in floats.
"""

from __future__ import annotations

# Setpoint modes (stabilizer_types.h: stab_mode_t).
MODE_DISABLE = 0
MODE_ABS = 1
MODE_VELOCITY = 2

# Controllers (stabilizer.controller: ControllerType).
CONTROLLER_AUTO = 0  # the firmware picks PID for cf2
CONTROLLER_PID = 1
CONTROLLER_MELLINGER = 2

# setpoint_t
SP_MODE_X, SP_MODE_Y, SP_MODE_Z = 0, 1, 2
SP_MODE_ROLL, SP_MODE_PITCH, SP_MODE_YAW, SP_MODE_QUAT = 3, 4, 5, 6
SP_POS = 7  # x, y, z: columns 7, 8, 9
SP_VEL = 10
SP_ACC = 13
SP_JERK = 16
SP_ATT = 19  # roll, pitch, yaw [deg]
SP_ATT_RATE = 22  # roll, pitch, yaw [deg/s]
SP_QUAT = 25  # x, y, z, w
SP_THRUST = 29
SP_VEL_BODY = 30  # 1.0 when velocity is in the body frame (velocity_body)
SP_WIDTH = 31

# state_t and sensorData_t, as one row
ST_POS = 0
ST_VEL = 3
ST_ATT = 6  # roll, pitch (legacy sign), yaw [deg]
ST_QUAT = 9  # x, y, z, w
ST_ACC = 13  # state.acc [g], world frame, gravity removed
ST_GYRO = 16  # sensorData.gyro [deg/s], body, after the sensor low-pass
ST_SENS_ACC = 19  # sensorData.acc [g], body
ST_WIDTH = 22

# control_t (controlModeLegacy)
CT_THRUST = 0  # PWM-scale float
CT_ROLL, CT_PITCH, CT_YAW = 1, 2, 3  # int16 values
CT_WIDTH = 4
