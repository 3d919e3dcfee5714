"""The campaign's figures: the minimum-separation histogram and scatter, and the break map's heat maps.

matplotlib runs headless here (the Agg backend), so campaigns plot on machines without a display.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np


def _plt():
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


def plot_min_separation(rows: Sequence[Mapping], path: Path, collision_m: float, min_sep_m: float) -> Path:
    plt = _plt()
    ok = [r for r in rows if not r.get("error") and r["min_separation_m"] is not None]
    sep = np.array([r["min_separation_m"] for r in ok], float)
    fig, axes = plt.subplots(1, 3, figsize=(14, 4.2))
    ax = axes[0]
    if len(sep):
        ax.hist(sep, bins=np.linspace(0, max(1.0, sep.max() * 1.05), 60), color="tab:blue")
    ax.axvline(collision_m, color="tab:red", ls="-", label=f"collision {collision_m} m")
    ax.axvline(min_sep_m, color="tab:orange", ls="--", label=f"separation alarm {min_sep_m} m")
    ax.set(
        xlabel="minimum separation over the flight [m]",
        ylabel="runs",
        title=f"{len(sep)} runs: min {sep.min() if len(sep) else float('nan'):.3f} m",
    )
    ax.legend()
    colors = {"land": "tab:green", "motors": "tab:purple", "link": "tab:red"}
    for ax, key, xl in ((axes[1], "latency_ms", "extra one-way latency [ms]"), (axes[2], "n_uavs", "UAVs")):
        for mode, col in colors.items():
            rr = [r for r in ok if r["fail_mode"] == mode]
            x = np.array([float(r[key]) for r in rr])
            if key == "n_uavs":
                x = x + (list(colors).index(mode) - 1) * 0.15
            ax.scatter(x, [r["min_separation_m"] for r in rr], s=8, alpha=0.6, color=col, label=f"fails: {mode}")
        ax.axhline(collision_m, color="tab:red", lw=1)
        ax.set(xlabel=xl, ylabel="minimum separation [m]")
        ax.legend(fontsize=7)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_break_map(bm: Mapping, path: Path) -> Path:
    plt = _plt()
    from matplotlib.colors import TwoSlopeNorm

    panels = bm["panels"]
    cd = bm["collision_distance_m"]
    fig, axes = plt.subplots(1, len(panels), figsize=(5.2 * len(panels), 4.4), squeeze=False)
    for ax, p in zip(axes[0], panels):
        z = np.array(
            [
                [c["min_separation_m"] if c["min_separation_m"] is not None else np.nan for c in line]
                for line in p["cells"]
            ],
            float,
        )
        im = ax.imshow(
            z,
            origin="lower",
            cmap="RdYlGn",
            aspect="auto",
            norm=TwoSlopeNorm(vmin=0.0, vcenter=cd, vmax=max(0.6, np.nanmax(z) if np.isfinite(z).any() else 0.6)),
        )
        for yi, line in enumerate(p["cells"]):
            for xi, c in enumerate(line):
                txt = "—" if c["min_separation_m"] is None else f"{c['min_separation_m']:.2f}"
                txt += f"\n{c['collision_runs']}/{c['runs']}"
                ax.text(xi, yi, txt, ha="center", va="center", fontsize=7)
        ax.set_xticks(range(len(p["x"])), [f"{v:g}" for v in p["x"]])
        ax.set_yticks(range(len(p["y"])), [f"{v:g}" for v in p["y"]])
        dx, dy = bm["defaults"].get(p["x_key"]), bm["defaults"].get(p["y_key"])
        ax.set(xlabel=f"{p['x_key']} (default {dx:g})", ylabel=f"{p['y_key']} (default {dy:g})")
        fig.colorbar(im, ax=ax, label="worst min separation [m]")
    fig.suptitle(
        f"Break map: worst min separation over {bm['seeds']} campaign draws per cell "
        f"(cell text: metres, and runs closer than {cd} m / runs)",
        fontsize=10,
    )
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
