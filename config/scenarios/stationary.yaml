version: 1
name: stationary
description: "Four UAVs settle into their ring above a target that does not move (30 s)."
sim: {model: ideal}
mission: {duration_s: 30.0}
target: {profile: stationary}
