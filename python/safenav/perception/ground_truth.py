"""PRIVILEGED perception: costmaps from the simulator's true terrain heights, not from
a sensor. A reference for the controller and the dynamics models (`safenav demo
--method ground_truth`, the dynamics experiments' closed-loop drives) and a map for
data collection and labels; never a result of the paper's method, which perceives
from the LiDAR alone.

`geometry_costmap` builds the map once per terrain on a `resolution_m` grid in the
world frame:

- `track` = 1 where the slope of the ~1 m-smoothed surface exceeds `max_slope` (banks,
  walls), dilated by `body_overhang_m`, else 0;
- `stable` = `clip(0.5 * slope / max_slope + 0.5 * roughness / max_roughness_m, 0, 1)`,
  roughness being the std of the heights about their local mean over a ~1 m window
  (the grid_map / Wermelinger slope-and-roughness filter, REFERENCE §5).

`GroundTruthCostmap` serves it as a perception (`Navigator`'s `predict` call shape):
each sweep gets the `window_m` square of the map around the sensor; the points are
not read.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from safenav import _core
from safenav.costmap import Costmap
from safenav.errors import ConfigError
from safenav.perception.baselines import planar_pose

__all__ = ["GroundTruthCostmap", "geometry_costmap"]


def _box_mean(a: np.ndarray[Any, Any], k: int) -> np.ndarray[Any, Any]:
    """Mean over a (2k+1)^2 window (edges clamped) via summed-area tables."""
    p = np.pad(a, k + 1, mode="edge")
    s = p.cumsum(0).cumsum(1)
    w = 2 * k + 1
    out: np.ndarray[Any, Any] = s[w:, w:] - s[:-w, w:] - s[w:, :-w] + s[:-w, :-w]
    return out[: a.shape[0], : a.shape[1]] / (w * w)


def _dilate(a: np.ndarray[Any, Any], radius_cells: int) -> np.ndarray[Any, Any]:
    """Max over a disc of `radius_cells` (edges clamped)."""
    k = radius_cells
    out: np.ndarray[Any, Any] = a.copy()
    padded = np.pad(a, k, mode="edge")
    rows, cols = a.shape
    for dy in range(-k, k + 1):
        for dx in range(-k, k + 1):
            if dx * dx + dy * dy <= k * k:
                np.maximum(out, padded[k + dy : k + dy + rows, k + dx : k + dx + cols], out=out)
    return out


def geometry_costmap(
    terrain: _core.Terrain,
    *,
    resolution_m: float = 0.2,
    max_slope: float = 0.8,
    max_roughness_m: float = 0.05,
    roughness_window_m: float = 1.0,
    body_overhang_m: float = 1.0,
) -> Costmap:
    """`track` and `stable` layers from the terrain's true heights (module docs).

    `body_overhang_m`: how far the chassis reaches beyond the wheels the controller
    samples (the default car's front overhang: 2.3 m half length - 1.3 m CoM to front
    axle). `track` is dilated by it, so a bank the bumper would hit is already lethal
    under the wheels; without it MPPI drove the bumper into Q3's banks at the bends."""
    heights = terrain.heights_m().astype(np.float64)
    res_t = terrain.resolution_m
    stride = max(1, round(resolution_m / res_t))
    k = max(1, round(roughness_window_m / 2 / res_t))
    mean = _box_mean(heights, k)
    # Slope of the window-smoothed surface: banks keep theirs, sub-metre texture
    # (rough patches, washboard) shows up as roughness instead.
    gy, gx = np.gradient(mean, res_t)
    slope = np.hypot(gx, gy)
    rough = np.sqrt(np.maximum(_box_mean((heights - mean) ** 2, k), 0.0))
    # Coarsen by max-pooling so a thin bank or a sharp rock is not averaged away.
    ny, nx = (heights.shape[0] // stride) * stride, (heights.shape[1] // stride) * stride

    def pool(a: np.ndarray[Any, Any]) -> np.ndarray[Any, Any]:
        blocks = a[:ny, :nx].reshape(ny // stride, stride, nx // stride, stride)
        pooled: np.ndarray[Any, Any] = blocks.max(axis=(1, 3))
        return pooled

    slope_c, rough_c = pool(slope), pool(rough)
    track = _dilate(
        (slope_c > max_slope).astype(np.float32), round(body_overhang_m / (res_t * stride))
    )
    stable = np.clip(0.5 * slope_c / max_slope + 0.5 * rough_c / max_roughness_m, 0.0, 1.0)
    x0, y0 = terrain.origin_xy_m
    return Costmap(
        {"track": track, "stable": stable.astype(np.float32)},
        resolution_m=res_t * stride,
        origin_m=(x0, y0),
        outside_value=1.0,
    )


class GroundTruthCostmap:
    """PRIVILEGED perception (module docs): `predict` returns the `window_m` square of
    `geometry_costmap(terrain)` around the sensor, whatever the points. The map is the
    truth a real vehicle never has: use it for references and data collection only.

    Args:
        terrain: the simulator's `Terrain` (`OffroadEnv.terrain`).
        window_m: side of the square each `predict` returns.
    """

    def __init__(self, terrain: _core.Terrain, *, window_m: float = 40.0) -> None:
        if not (isinstance(window_m, int | float) and math.isfinite(window_m) and window_m > 0):
            raise ConfigError(f"window_m: must be a finite number > 0, got {window_m!r}")
        self.window_m = float(window_m)
        self.costmap = geometry_costmap(terrain)
        """The whole map, `Costmap` with `track` and `stable`."""
        # Read once: `Costmap.layer` copies out of the core.
        self._layers = {name: self.costmap.layer(name) for name in self.costmap.layer_names}

    def window(self, xy_m: Any, *, half_m: float | None = None) -> Costmap:
        """The square of the map `2 * half_m` on a side (default `window_m / 2`) around
        world `xy_m`, cut on the map's cells and clipped to its edges."""
        half = self.window_m / 2 if half_m is None else float(half_m)
        x, y = (float(v) for v in np.asarray(xy_m, np.float64).reshape(-1)[:2])
        res = self.costmap.resolution_m
        x0, y0 = self.costmap.origin_m
        rows, cols = self.costmap.shape
        c0 = int(np.clip((x - half - x0) // res, 0, cols - 1))
        c1 = int(np.clip((x + half - x0) // res + 1, c0 + 1, cols))
        r0 = int(np.clip((y - half - y0) // res, 0, rows - 1))
        r1 = int(np.clip((y + half - y0) // res + 1, r0 + 1, rows))
        return Costmap(
            {name: np.ascontiguousarray(a[r0:r1, c0:c1]) for name, a in self._layers.items()},
            resolution_m=res,
            origin_m=(x0 + c0 * res, y0 + r0 * res),
            outside_value=1.0,
        )

    def predict(self, points: Any, *, speed_mps: float, world_from_sensor: Any) -> Costmap:
        """The window around the sensor's position in `world_from_sensor` (`(4, 4)` or
        `(7,)` `[x, y, z, qx, qy, qz, qw]`); `points` and `speed_mps` are not read."""
        x, y, _ = planar_pose(world_from_sensor)
        return self.window((x, y))

    def __repr__(self) -> str:
        return f"GroundTruthCostmap(PRIVILEGED, window_m={self.window_m}, {self.costmap!r})"
