"""The Crazyflie driver over cflib (`radio://`, `udp://`, `usb://`): the only package that imports
cflib. factory (in-process link or link process) → link (CflibSwarmLink: bringup, keepalive,
mailboxes, bench_probe, units, wire) and linkproc (the parent side) → linkchild (the child) → shm.
Imports groundstation.core and gs_drivers.spawn only; knows nothing of the simulated Crazyflies.
"""
