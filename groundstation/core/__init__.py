"""The pure core: types, errors, the interfaces (SwarmLink, TargetSource, RunContext), clocks and the
fixed-rate scheduler, the controller (eq. 3-5) and formation maths, setpoints, safety limits,
target profiles and estimator, filtering, tick records.

Imports nothing of the project above it (numpy and scipy only): no config, no drivers, no I/O.
"""
