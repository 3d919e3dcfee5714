"""gs: a ground station that flies Crazyflies to track a moving Turtlebot3 without collisions.

The package `groundstation` is the pure core (config, controller, scheduler, mission, metrics,
recording); the package `drivers` holds the edges (cflib, rosbridge) and the simulated hardware.
"""

__version__ = "0.1.0"
