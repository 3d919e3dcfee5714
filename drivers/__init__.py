"""gs_drivers: the edges of the ground station (installed under this name from the folder drivers/).

* `cflib` — the only package that imports cflib: the swarm link, the link process, mailboxes;
* `rosbridge` — the target's odometry over rosbridge (the websocket client, ROS JSON);
* `sim` — simulated hardware: the in-process `sim://` backend, a Crazyflie served over CRTP,
  a Turtlebot3 served over rosbridge.

Drivers import groundstation.core and groundstation.config, never groundstation.apps.
"""
