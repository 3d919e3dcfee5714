"""gs: a ground station that flies Crazyflies to track a moving Turtlebot3 without collisions.

Layers, each importing only those before it: `core` (pure maths and types) → `config` →
`mission`, `record` → `analysis` → `apps` (the `gs` command). The drivers (cflib, rosbridge, the
simulated hardware) install as the package `gs_drivers`; only `apps` chooses them, by URI.
"""

__version__ = "0.1.0"
