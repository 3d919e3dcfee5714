version: 1
name: matlab-s1
description: "Paper, MATLAB scenario 1: three UAVs track the target along a path with a small circle (60 s)."
uavs:
  cf1: {initial_pos_m: [-0.8, -0.6, 0.0]}
  cf2: {initial_pos_m: [0.1, -1.2, 0.0]}
  cf3: {initial_pos_m: [0.9, -0.5, 0.0]}
sim: {model: ideal}
controller: {max_speed_m_s: 0.8}  # the ideal model follows its reference exactly: the paper's runs keep 0.8 m/s
mission: {duration_s: 60.0}
target: {profile: paper}
