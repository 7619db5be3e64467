"""Plots (matplotlib, headless). Figures are written atomically."""

from __future__ import annotations

import os
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from safenav.io import save_figure

if TYPE_CHECKING:
    from safenav.control.closed_loop import DriveLog
    from safenav.scenarios import Scenario


def plot_drive(scenario: Scenario, log: DriveLog, path: str | os.PathLike[str]) -> Path:
    """Top view of a closed-loop drive: the `stable` layer (grey), `track` (red),
    the reference path, sampled rollouts and the chosen trajectory at a few
    snapshots, and the driven path coloured by speed."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    costmap = scenario.costmap
    fig, ax = plt.subplots(figsize=(14, 5.5), dpi=110)
    extent = costmap.extent
    if "stable" in costmap.layer_names:
        ax.imshow(
            costmap.layer("stable"), origin="lower", extent=extent, cmap="Greys", vmin=0, vmax=1.5
        )
    if "track" in costmap.layer_names:
        track = np.ma.masked_less(costmap.layer("track"), 0.5)
        ax.imshow(track, origin="lower", extent=extent, cmap="autumn", vmin=0, vmax=1, alpha=0.8)
    ref = scenario.reference_path
    ax.plot(ref[:, 0], ref[:, 1], "--", color="tab:blue", lw=1, label="reference path")
    for i, (_, sampled, optimal) in enumerate(log.snapshots):
        for rollout in sampled:
            ax.plot(rollout[:, 0], rollout[:, 1], color="tab:cyan", lw=0.3, alpha=0.35)
        ax.plot(
            optimal[:, 0],
            optimal[:, 1],
            color="tab:green",
            lw=1.6,
            label="chosen trajectory" if i == 0 else None,
        )
    driven = log.states
    scatter = ax.scatter(driven[:, 0], driven[:, 1], c=driven[:, 3], s=4, cmap="viridis", zorder=3)
    fig.colorbar(scatter, ax=ax, label="speed [m/s]", fraction=0.03)
    ax.plot([], [], color="tab:cyan", lw=0.8, label="sampled rollouts")
    ax.set_xlim(extent[0], extent[1])
    ax.set_ylim(extent[2], extent[3])
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title(f"safenav demo: {scenario.name}")
    ax.legend(loc="upper left", fontsize=8)
    fig.tight_layout()
    return save_figure(fig, path)
