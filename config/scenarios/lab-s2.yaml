version: 1
name: lab-s2
description: "Paper, lab scenario 2: four Crazyflies, one lands at 15 s, three keep tracking (40 s)."
uavs:
  cf1: {initial_pos_m: [-0.6, -0.9, 0.0]}
  cf2: {initial_pos_m: [0.0, -0.9, 0.0]}
  cf3: {initial_pos_m: [0.6, -0.9, 0.0]}
  cf4: {initial_pos_m: [0.0, -1.5, 0.0]}
sim: {model: crazyflie}
mission: {duration_s: 40.0}
failure: {at_s: 15.0, mode: land}
target: {profile: lab}
