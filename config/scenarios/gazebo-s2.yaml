version: 1
name: gazebo-s2
description: "Paper, Gazebo scenario 2: four UAVs, one fails (drops) at 30 s, three re-form (100 s)."
uavs:
  cf1: {initial_pos_m: [-0.7, -0.8, 0.0]}
  cf2: {initial_pos_m: [0.0, -1.2, 0.0]}
  cf3: {initial_pos_m: [0.7, -0.8, 0.0]}
  cf4: {initial_pos_m: [0.0, -1.8, 0.0]}
sim: {model: crazyflie}
mission: {duration_s: 100.0}
failure: {at_s: 30.0, mode: motors}
target: {profile: gazebo}
