"""Applications: the `gs` command line (parsing only), the runner that wires one run, the bench,
campaigns, the terminal status, the Rerun live view, the radio budget and the hardware map.

The only layer that chooses drivers (by URI scheme, groundstation.apps.backends); may import anything.
"""
