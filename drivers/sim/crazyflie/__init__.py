"""Simulated Crazyflies: one model (`model.py`) served in-process (`sim://`) or over CRTP on UDP.

Over CRTP (`gs mock`), `server.CrtpServer` composes `transport` (sockets, link faults, serving
loop), `services/` (one class per CRTP port), `timers` (the firmware's periodic work), `faults`
and `state` (per-UAV firmware state); `crtp` and `toc` are the packet layouts and tables, `mock`
starts a server in process or in a child process. docs/crtp-sim.md lists the protocol simulated.
Imports groundstation.core and groundstation.config.
"""
