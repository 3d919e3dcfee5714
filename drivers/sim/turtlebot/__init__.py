"""Simulated Turtlebot3 Burger: a unicycle model driven by a (v, ω) profile or /cmd_vel, its odometry
as turtlebot3_node publishes it, and a rosbridge-compatible server.

Imports groundstation.core and gs_drivers.rosbridge.ros_json; `server` imports websockets.
"""
