"""Simulated hardware: `backend` (the in-process `sim://` swarm and target, virtual time),
`crazyflie` (the model, served over CRTP for cflib: `gs mock`), `turtlebot` (the model, its
odometry, a rosbridge server). Imports groundstation.core and groundstation.config.
"""
