version: 1
name: lab-s1
description: "Paper, lab scenario 1: three Crazyflies with Flow decks track a Turtlebot3 Burger (40 s)."
uavs:
  cf1: {initial_pos_m: [-0.6, -0.9, 0.0]}
  cf2: {initial_pos_m: [0.0, -1.3, 0.0]}
  cf3: {initial_pos_m: [0.6, -0.9, 0.0]}
sim: {model: crazyflie}
mission: {duration_s: 40.0}
target: {profile: lab}
