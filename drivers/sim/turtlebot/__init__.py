"""Simulated Turtlebot3 Burger: a unicycle model driven by a (v, ω) profile or /cmd_vel."""
