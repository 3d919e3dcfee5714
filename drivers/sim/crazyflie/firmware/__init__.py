"""The Crazyflie firmware's flight algorithms, re-implemented in our own code from reading its source.

Pure numeric code (numpy, numba), no I/O: the stabilizer's controllers (PID cascade, Mellinger),
power distribution and motors, a rigid-body quadrotor, the high-level planner, the commander and
the supervisor. `layout` fixes the packed arrays they exchange. Tests compare these modules with
golden data computed by the firmware's own C code. Imports nothing of the project but `layout`.
"""
