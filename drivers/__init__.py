"""Edges of the system: cflib links, target sources, and the simulated hardware behind them."""
