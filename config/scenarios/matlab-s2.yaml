version: 1
name: matlab-s2
description: "Paper, MATLAB scenario 2: five UAVs, one fails (drops) at 20 s, four re-form (60 s)."
uavs:
  cf1: {initial_pos_m: [-1.0, -0.8, 0.0]}
  cf2: {initial_pos_m: [-0.4, -1.3, 0.0]}
  cf3: {initial_pos_m: [0.3, -1.0, 0.0]}
  cf4: {initial_pos_m: [1.0, -0.6, 0.0]}
  cf5: {initial_pos_m: [0.2, -1.8, 0.0]}
sim: {model: ideal}
controller: {max_speed_m_s: 0.8}  # the ideal model follows its reference exactly: the paper's runs keep 0.8 m/s
mission: {duration_s: 60.0}
failure: {at_s: 20.0, mode: motors}
target: {profile: paper}
