"""Simulated Crazyflies: one model (`model.py`) served in-process (`sim://`) or over CRTP."""
