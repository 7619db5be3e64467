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
    from safenav.sim.drive import SimDriveLog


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


def plot_sim_drive(log: SimDriveLog, path: str | os.PathLike[str]) -> Path:
    """A simulator drive: top view of the ground-truth costmap (`stable` grey, `track`
    red), the reference path and the driven path coloured by |vertical acceleration|;
    below, the vertical acceleration over time."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from safenav.sim.env import TRUTH_COLUMNS

    costmap = log.costmap
    truth = log.truth
    column = {name: i for i, name in enumerate(TRUTH_COLUMNS)}
    fig, (top, bottom) = plt.subplots(2, 1, figsize=(13, 6.5), dpi=100, height_ratios=[2, 1])
    extent = costmap.extent
    top.imshow(
        costmap.layer("stable"), origin="lower", extent=extent, cmap="Greys", vmin=0, vmax=1.5
    )
    track = np.ma.masked_less(costmap.layer("track"), 0.5)
    top.imshow(track, origin="lower", extent=extent, cmap="autumn", vmin=0, vmax=1, alpha=0.7)
    ref = log.scenario.reference_path
    top.plot(ref[:, 0], ref[:, 1], "--", color="tab:blue", lw=1, label="reference path")
    if len(truth):
        accel = np.abs(truth[:, column["vertical_accel_mps2"]])
        points = top.scatter(
            truth[:, column["x_m"]],
            truth[:, column["y_m"]],
            c=accel,
            s=2,
            cmap="plasma",
            vmin=0,
            vmax=max(5.0, float(np.percentile(accel, 99))),
        )
        fig.colorbar(points, ax=top, label="|vertical acceleration| [m/s²]", fraction=0.03)
        bottom.plot(truth[:, column["time_secs"]], truth[:, column["vertical_accel_mps2"]], lw=0.6)
    bottom.set_xlabel("time [s]")
    bottom.set_ylabel("vertical accel [m/s²]")
    top.set_aspect("equal")
    top.set_xlabel("x [m]")
    top.set_ylabel("y [m]")
    top.set_title(
        f"safenav: MPPI in the simulator, scenario {log.scenario.name} ({log.termination})"
    )
    top.legend(loc="upper left", fontsize=8)
    fig.tight_layout()
    return save_figure(fig, path)
