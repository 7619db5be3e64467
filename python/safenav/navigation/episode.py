"""One closed-loop drive of a `Navigator` in `OffroadEnv`, and Table II's motion
figures of it. The navigator sees only the observation; the episode records the
simulator's ground truth beside it, for evaluation only."""

from __future__ import annotations

import os
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from safenav.costmap import Costmap
from safenav.errors import ConfigError
from safenav.io import save_figure
from safenav.navigation.navigator import Navigator
from safenav.sim.env import TRUTH_COLUMNS, OffroadEnv

__all__ = ["MOTION_COLUMNS", "NavigationLog", "motion_summary", "plot_navigation", "run_episode"]

MOTION_COLUMNS: tuple[str, ...] = (
    "vertical_velocity_mps",
    "vertical_accel_mps2",
    "roll_accel_radps2",
    "pitch_accel_radps2",
)
"""Table II's quantities, columns of the ground truth."""

_F32 = npt.NDArray[np.float32]
_F64 = npt.NDArray[np.float64]


@dataclass
class NavigationLog:
    """A drive: `states` `(steps + 1, 6)` (CoM, the simulator's), `commands`
    `(steps, 2)`, `truth` `(physics_steps, len(TRUTH_COLUMNS))`, the navigator's
    per-cycle `timings_ms` (`perception`, `map`, `control`, `total`, each `(steps,)`),
    the faults it reported, how the episode ended and the env's steps per second;
    `adaptation`, for a perception that adapts online, its `adaptation_summary()`."""

    method: str
    scenario: str
    seed: int
    states: _F32
    commands: _F32
    truth: _F32
    timings_ms: dict[str, _F64]
    faults: list[str | None]
    termination: str | None
    truncated: bool
    wall_secs: float
    adaptation: dict[str, Any] | None = None

    @property
    def reached_goal(self) -> bool:
        return self.termination == "goal_reached"

    @property
    def outcome(self) -> str:
        """`goal_reached`, a failure's termination, or `time_limit`."""
        return self.termination or ("time_limit" if self.truncated else "max_steps")

    @property
    def duration_secs(self) -> float:
        column = TRUTH_COLUMNS.index("time_secs")
        return float(self.truth[-1, column]) if len(self.truth) else 0.0


def motion_summary(truth: Any) -> dict[str, tuple[float, float]]:
    """Mean and max of the absolute value of each of `MOTION_COLUMNS` over the ground
    truth rows `(physics_steps, len(TRUTH_COLUMNS))`."""
    rows = np.asarray(truth, np.float64)
    if rows.ndim != 2 or rows.shape[1] != len(TRUTH_COLUMNS):
        raise ConfigError(f"truth: expected (N, {len(TRUTH_COLUMNS)}), got {rows.shape}")
    out = {}
    for name in MOTION_COLUMNS:
        values = np.abs(rows[:, TRUTH_COLUMNS.index(name)])
        out[name] = (float(values.mean()), float(values.max())) if len(values) else (0.0, 0.0)
    return out


def run_episode(
    env: OffroadEnv,
    navigator: Navigator,
    *,
    seed: int,
    max_steps: int | None = None,
    on_step: Callable[[int, dict[str, Any]], None] | None = None,
) -> NavigationLog:
    """Resets `env` (`seed`) and `navigator` (the env's reference path and goal) and drives
    until the episode ends or `max_steps`. `on_step(step, info)` is called after each
    env step (progress bars)."""
    import time

    if max_steps is not None and max_steps < 1:
        raise ConfigError(f"max_steps: must be >= 1 or None, got {max_steps}")
    start = time.perf_counter()
    obs, info = env.reset(seed=seed)
    navigator.reset(reference_path=env.reference_path, goal_xy_m=env.scenario.goal_xy_m)
    states = [np.asarray(obs["state"], np.float32)]
    commands: list[_F32] = []
    truth: list[_F32] = []
    timings: dict[str, list[float]] = {"perception": [], "map": [], "control": [], "total": []}
    faults: list[str | None] = []
    termination: str | None = None
    truncated = False
    step = 0
    while max_steps is None or step < max_steps:
        action = navigator.act(obs)
        for name in timings:
            timings[name].append(navigator.last_timings_ms[name])
        faults.append(None if navigator.last_info is None else navigator.last_info.fault)
        obs, _, terminated, truncated, info = env.step(action)
        step += 1
        states.append(np.asarray(obs["state"], np.float32))
        commands.append(np.asarray(info["applied_action"], np.float32))
        truth.append(np.asarray(info["ground_truth"], np.float32))
        if on_step is not None:
            on_step(step, info)
        if terminated or truncated:
            termination = info["termination"]
            break
    summary = getattr(navigator.perception, "adaptation_summary", None)
    return NavigationLog(
        method=navigator.method,
        scenario=env.scenario.name,
        seed=seed,
        states=np.asarray(states, np.float32),
        commands=np.asarray(commands, np.float32).reshape(-1, 2),
        truth=(np.concatenate(truth) if truth else np.zeros((0, len(TRUTH_COLUMNS)), np.float32)),
        timings_ms={name: np.asarray(values) for name, values in timings.items()},
        faults=faults,
        termination=termination,
        truncated=bool(truncated),
        wall_secs=time.perf_counter() - start,
        adaptation=summary() if callable(summary) else None,
    )


def plot_navigation(
    log: NavigationLog,
    costmap: Costmap,
    path: str | os.PathLike[str],
    *,
    map_name: str = "final local map",
) -> Path:
    """The drive's path over `costmap`'s `stable` layer (the final fused local map,
    or the map `map_name` says), coloured by |vertical accel|, and the vertical
    acceleration over time."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (top, bottom) = plt.subplots(2, 1, figsize=(10, 7), height_ratios=(2, 1))
    top.imshow(
        costmap.layer("stable"),
        origin="lower",
        extent=costmap.extent,
        cmap="Greens",
        vmin=0.0,
        vmax=1.0,
        alpha=0.8,
    )
    track = np.ma.masked_less(costmap.layer("track"), 0.5)
    top.imshow(track, origin="lower", extent=costmap.extent, cmap="autumn", alpha=0.6)
    col = {name: i for i, name in enumerate(TRUTH_COLUMNS)}
    truth = log.truth
    if len(truth):
        scatter = top.scatter(
            truth[:, col["x_m"]],
            truth[:, col["y_m"]],
            c=np.abs(truth[:, col["vertical_accel_mps2"]]),
            s=1.5,
            cmap="inferno",
            vmin=0,
            vmax=10,
        )
        fig.colorbar(scatter, ax=top, label="|vertical acc.| [m/s^2]")
        bottom.plot(truth[:, col["time_secs"]], truth[:, col["vertical_accel_mps2"]], lw=0.6)
    top.set_title(
        f"{log.method} on {log.scenario} (seed {log.seed}): {log.outcome}; "
        f"{map_name}'s stable layer",
        fontsize=9,
    )
    top.set_xlabel("x [m]")
    top.set_ylabel("y [m]")
    bottom.set_xlabel("time [s]")
    bottom.set_ylabel("vertical acc. [m/s^2]")
    fig.tight_layout()
    return save_figure(fig, path)
