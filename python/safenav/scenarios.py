"""Built-in costmap scenarios for the controller, until the simulator provides
terrain: a course with a wall of `track` cost across the reference path and rough
patches of `stable` cost."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from safenav._conv import FloatArray
from safenav.costmap import Costmap


@dataclass(frozen=True)
class Scenario:
    """A costmap, a reference path `(N, 2)` through it, and a start state `(6,)`."""

    name: str
    costmap: Costmap
    reference_path: FloatArray
    start_state: FloatArray

    @property
    def goal_xy(self) -> FloatArray:
        goal: FloatArray = self.reference_path[-1]
        return goal


def wall_course(*, seed: int = 0, resolution_m: float = 0.2) -> Scenario:
    """A 100 m gently curving course, 30 m wide, with a 12 m wall of `track` cost
    across the centreline at x = 45 m (a gap on either side) and random rough
    patches (Gaussian mounds of `stable` cost, 0..1). Banks outside |y| > 15 m
    are `track` too."""
    rng = np.random.default_rng(seed)
    x0, y0 = -10.0, -20.0
    cols, rows = round(120.0 / resolution_m), round(40.0 / resolution_m)
    xs = x0 + (np.arange(cols) + 0.5) * resolution_m
    ys = y0 + (np.arange(rows) + 0.5) * resolution_m
    grid_x, grid_y = np.meshgrid(xs, ys)  # (rows, cols): rows along y, cols along x

    def centreline(x: Any) -> Any:
        return 3.0 * np.sin(2.0 * np.pi * x / 100.0)

    offset = grid_y - centreline(grid_x)
    track = np.zeros((rows, cols), np.float32)
    track[np.abs(offset) > 15.0] = 1.0
    wall = (np.abs(grid_x - 45.0) < 1.0) & (np.abs(offset) < 6.0)
    track[wall] = 1.0

    stable = np.zeros((rows, cols), np.float64)
    for _ in range(40):
        cx, cy = rng.uniform(5.0, 100.0), rng.uniform(-12.0, 12.0)
        radius = rng.uniform(1.5, 4.0)
        height = rng.uniform(0.3, 1.0)
        stable += height * np.exp(
            -((grid_x - cx) ** 2 + (grid_y - centreline(cx) - cy) ** 2) / (2 * radius**2)
        )
    stable = np.clip(stable, 0.0, 1.0)

    path_x = np.linspace(0.0, 100.0, 201)
    path = np.stack([path_x, centreline(path_x)], axis=1).astype(np.float32)
    heading = float(np.arctan2(path[1, 1] - path[0, 1], path[1, 0] - path[0, 0]))
    start = np.array([0.0, 0.0, heading, 0.0, 0.0, 0.0], np.float32)
    costmap = Costmap(
        {"stable": stable.astype(np.float32), "track": track},
        resolution_m=resolution_m,
        origin_m=(x0, y0),
        outside_value=1.0,
    )
    return Scenario(name="wall_course", costmap=costmap, reference_path=path, start_state=start)


SCENARIOS = {"wall_course": wall_course}
