version: 1
name: stationary
description: "Four UAVs settle into their ring above a target that does not move (30 s)."
sim: {model: ideal}
controller: {max_speed_m_s: 0.8}  # the ideal model follows its reference exactly: the paper's runs keep 0.8 m/s
mission: {duration_s: 30.0}
target: {profile: stationary}
