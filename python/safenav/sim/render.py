"""Top-view rendering of the simulator for `OffroadEnv.render()`: a hillshaded terrain
(computed once per terrain), the course corridor and goal, the car and its recent
trajectory, drawn with matplotlib's Agg canvas into an RGB array. Only the car and the
trajectory change between frames."""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

import numpy as np

from safenav._conv import FloatArray

if TYPE_CHECKING:
    from safenav import _core
    from safenav.sim.scenarios import SimScenario

CAR_LENGTH_M = 4.6
CAR_WIDTH_M = 1.8
MAX_IMAGE_CELLS = 700


def hillshade(heights_m: FloatArray, resolution_m: float) -> FloatArray:
    """Lambertian shading in [0, 1] of a `(ny, nx)` height grid lit from the north-west
    at 45 degrees elevation."""
    gy, gx = np.gradient(heights_m.astype(np.float64), resolution_m)
    azimuth, altitude = math.radians(315.0), math.radians(45.0)
    light = np.array(
        [math.cos(altitude) * math.cos(azimuth), math.cos(altitude) * math.sin(azimuth)]
    )
    shade = (math.sin(altitude) - light[0] * gx - light[1] * gy) / np.sqrt(1.0 + gx**2 + gy**2)
    out: FloatArray = np.clip(shade, 0.0, 1.0).astype(np.float32)
    return out


class TopDownRenderer:
    def __init__(self, terrain: _core.Terrain, scenario: SimScenario) -> None:
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure

        self.scenario = scenario
        (nx, ny) = terrain.grid_shape_xy
        aspect = ny / nx
        width_in = 8.0
        self.figure = Figure(figsize=(width_in, max(2.0, width_in * aspect + 0.4)), dpi=80)
        self.canvas = FigureCanvasAgg(self.figure)
        self.ax = self.figure.add_axes((0.06, 0.08, 0.92, 0.88))
        self.terrain: Any = None
        self._image: Any = None
        path = scenario.reference_path
        self.ax.plot(path[:, 0], path[:, 1], "--", color="tab:blue", lw=0.8)
        gx, gy = scenario.goal_xy_m
        self.ax.add_patch(
            _circle((gx, gy), scenario.course.goal_radius_m, color="tab:green", alpha=0.5)
        )
        (self._trail,) = self.ax.plot([], [], color="tab:orange", lw=1.5)
        (self._car,) = self.ax.fill([0.0], [0.0], color="tab:red", zorder=5)
        self.ax.set_aspect("equal")
        self.ax.tick_params(labelsize=7)
        self.set_terrain(terrain)

    def set_terrain(self, terrain: _core.Terrain) -> None:
        self.terrain = terrain
        heights = terrain.heights_m()
        step = max(1, math.ceil(max(heights.shape) / MAX_IMAGE_CELLS))
        shade = hillshade(heights[::step, ::step], terrain.resolution_m * step)
        x0, y0 = terrain.origin_xy_m
        nx, ny = terrain.grid_shape_xy
        res = terrain.resolution_m
        extent = (x0, x0 + (nx - 1) * res, y0, y0 + (ny - 1) * res)
        if self._image is None:
            self._image = self.ax.imshow(
                shade, origin="lower", extent=extent, cmap="gray", vmin=0, vmax=1, zorder=0
            )
        else:
            self._image.set_data(shade)
            self._image.set_extent(extent)
        self.ax.set_xlim(extent[0], extent[1])
        self.ax.set_ylim(extent[2], extent[3])

    def draw(
        self, state: FloatArray, trajectory: FloatArray
    ) -> np.ndarray[Any, np.dtype[np.uint8]]:
        x, y, yaw = float(state[0]), float(state[1]), float(state[2])
        c, s = math.cos(yaw), math.sin(yaw)
        hl, hw = CAR_LENGTH_M / 2, CAR_WIDTH_M / 2
        corners = np.array([[hl, hw], [-hl, hw], [-hl, -hw], [hl, -hw]])
        world = corners @ np.array([[c, s], [-s, c]]) + (x, y)
        self._car.set_xy(world)
        if len(trajectory):
            self._trail.set_data(trajectory[:, 0], trajectory[:, 1])
        self.canvas.draw()  # type: ignore[no-untyped-call]
        rgba = np.asarray(self.canvas.buffer_rgba())  # type: ignore[no-untyped-call]
        return np.ascontiguousarray(rgba[:, :, :3])

    def close(self) -> None:
        self.figure.clear()


def _circle(center: tuple[float, float], radius: float, **kw: Any) -> Any:
    from matplotlib.patches import Circle

    return Circle(center, radius, **kw)
