"""Geometric costmap baselines from LiDAR sweeps (REFERENCE §5): a Kalman-fused
elevation map with Wermelinger's slope / step / roughness filters, and a slope-only
costmap. Both answer `predict(points, *, speed_mps, world_from_sensor) -> Costmap`,
the call shape of `CostmapPredictor`, so the controller consumes them unchanged.

Output grid: axis-aligned in the world frame, `2 * half_extent_m` on a side, centred
on the sensor with its origin snapped to whole cells (maps from successive sweeps
share cell boundaries). Layers: `stable` (cost in [0, 1]) and `track` (1 where the
cell is unknown or non-traversable, else 0); unknown cells read `stable` = 1.
`last_known` is the `(rows, cols)` bool mask of the latest costmap's known cells.

Elevation fusion (Fankhauser et al. 2014; Miki et al. 2022), per cell, in world z:

- measurement std of a point `sigma_m = base_std_m + range_std_per_m * range_m`
  (range from the sensor), `var_m = sigma_m^2`;
- within one sweep, the cell's points are gated against its highest point: a point
  is kept when `z >= z_max - gate_sigmas * sqrt(var_max + var_m)` (keep the upper
  surface: lower returns, e.g. through vegetation or from a step's foot, are
  dropped). This is the first step of fusing the points sequentially from the top
  down; the kept points are fused by precision weighting, which equals sequential
  Kalman fusion of them in any order;
- the sweep's measurement `(z, var_m)` meets the prior `(h, var_p)`: with
  `d = (z - h) / sqrt(var_p + var_m)`, `d > gate_sigmas` resets the cell to the
  measurement (something new and higher), `d < -gate_sigmas` is ignored (lower
  outlier), otherwise `h <- (var_p*h + var_m*z)/(var_m+var_p)`,
  `var <- var_m*var_p/(var_m+var_p)`.

Traversability (Wermelinger et al. 2016) from the fused heights over a square window
of `window_m` (3 x 3 cells at 0.2 m): a least-squares plane `z = a + b dx + c dy`
over the window's known cells gives the slope `theta = acos(n_z) = atan(|(b, c)|)`
and the roughness `rho` (std of the plane residuals); the step is the window's
`max - min`. `cost = 1 - mean(clip(1 - theta/theta_c), clip(1 - step/step_c),
clip(1 - rho/rho_c))` with `theta_c = 1.0 rad`, `step_c = 0.12 m`, `rho_c = 0.05 m`.
A term needs its data: slope and roughness need >= 3 non-collinear known cells in
the window and are left out of the mean otherwise. A known cell where any term
reaches its critical value is non-traversable: `track = 1`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

from safenav._conv import as_f32
from safenav.costmap import Costmap
from safenav.errors import ConfigError, InvalidValueError, ShapeError
from safenav.perception.labels import LabelGrid

__all__ = [
    "ElevationConfig",
    "ElevationCostmap",
    "ElevationMap",
    "SlopeCostmap",
    "SurfaceTerms",
    "SweepStats",
    "as_world_from_sensor",
    "checked_sweep",
    "planar_pose",
    "surface_terms",
    "world_grid_around",
]

_F32 = npt.NDArray[np.float32]
_F64 = npt.NDArray[np.float64]
_I64 = npt.NDArray[np.int64]

UNKNOWN_COST = 1.0
"""`stable` of unknown cells (the costmap's default `outside_value`)."""


@dataclass(frozen=True)
class SweepStats:
    """What became of a sweep's points: `num_points = num_non_finite + num_outside +
    num_used` (`num_outside`: finite points outside the grid or z window)."""

    num_points: int
    num_non_finite: int
    num_outside: int
    num_used: int


def checked_sweep(points: Any) -> tuple[_F32, int]:
    """`points` `(N, 4)` `[x_m, y_m, z_m, intensity]` as float32 with the rows holding
    any NaN / inf dropped; returns `(finite_points, num_non_finite)`.

    Raises:
        ShapeError: not a numeric `(N, 4)` array.
    """
    array = as_f32("points", points, (None, 4), describe="(N, 4) [x_m, y_m, z_m, intensity]")
    # One uint32 per row of the (N, 4) bool mask: all four finite <=> 0x01010101 (much
    # faster than `.all(axis=1)`, which reduces row by row).
    finite = np.isfinite(array).view(np.uint32)[:, 0] == 0x01010101
    num_non_finite = int(array.shape[0] - int(finite.sum()))
    if num_non_finite:
        array = np.ascontiguousarray(array[finite])
    return array, num_non_finite


def as_world_from_sensor(value: Any) -> _F64:
    """A `(4, 4)` world_from_sensor transform from a `(4, 4)` matrix or a `(7,)` pose
    `[x, y, z, qx, qy, qz, qw]` (the recorder's `sweep_poses` row).

    Raises:
        ShapeError: another shape; InvalidValueError: non-finite, a zero quaternion
            or a matrix whose last row is not `[0, 0, 0, 1]`.
    """
    array = np.asarray(value, dtype=np.float64)
    if not np.isfinite(array).all():
        raise InvalidValueError("world_from_sensor: must be finite")
    if array.shape == (7,):
        x, y, z, qx, qy, qz, qw = array
        norm = math.sqrt(qx * qx + qy * qy + qz * qz + qw * qw)
        if norm < 1e-9:
            raise InvalidValueError("world_from_sensor: zero quaternion")
        qx, qy, qz, qw = qx / norm, qy / norm, qz / norm, qw / norm
        matrix = np.eye(4)
        matrix[:3, :3] = [
            [1 - 2 * (qy * qy + qz * qz), 2 * (qx * qy - qz * qw), 2 * (qx * qz + qy * qw)],
            [2 * (qx * qy + qz * qw), 1 - 2 * (qx * qx + qz * qz), 2 * (qy * qz - qx * qw)],
            [2 * (qx * qz - qy * qw), 2 * (qy * qz + qx * qw), 1 - 2 * (qx * qx + qy * qy)],
        ]
        matrix[:3, 3] = (x, y, z)
        return matrix
    if array.shape == (4, 4):
        if not np.allclose(array[3], (0.0, 0.0, 0.0, 1.0)):
            raise InvalidValueError(
                f"world_from_sensor: the last row must be [0, 0, 0, 1], got {array[3]}"
            )
        return array
    raise ShapeError(
        f"world_from_sensor: expected shape (4, 4) or (7,) [x, y, z, qx, qy, qz, qw], "
        f"got {array.shape}"
    )


def planar_pose(world_from_sensor: Any) -> tuple[float, float, float]:
    """`(x_m, y_m, yaw_rad)` of the sensor: its position and the heading of its x
    axis projected onto the world xy plane (roll and pitch dropped)."""
    matrix = as_world_from_sensor(world_from_sensor)
    return (
        float(matrix[0, 3]),
        float(matrix[1, 3]),
        float(math.atan2(matrix[1, 0], matrix[0, 0])),
    )


def world_grid_around(
    center_xy_m: tuple[float, float], *, half_extent_m: float, resolution_m: float
) -> LabelGrid:
    """The axis-aligned world grid `2 * half_extent_m` on a side (rounded up to whole
    cells) around `center_xy_m`, its origin on a multiple of `resolution_m`."""
    res = float(resolution_m)
    if not (math.isfinite(res) and res > 0):
        raise InvalidValueError(f"resolution_m: must be finite and > 0, got {resolution_m}")
    if not (math.isfinite(half_extent_m) and half_extent_m > 0):
        raise InvalidValueError(f"half_extent_m: must be finite and > 0, got {half_extent_m}")
    cells = max(1, math.ceil(2 * half_extent_m / res - 1e-6))
    # Round to the nearest cell boundary: the centre stays within half a cell.
    i0 = math.floor((center_xy_m[1] - half_extent_m) / res + 0.5)
    j0 = math.floor((center_xy_m[0] - half_extent_m) / res + 0.5)
    return LabelGrid(shape=(cells, cells), resolution_m=res, origin_m=(j0 * res, i0 * res))


@dataclass(frozen=True)
class ElevationConfig:
    """Grid, sensor noise model, gate and Wermelinger filter parameters (module docs).
    `z_range_m` bounds the points used, in the sensor frame (as `PillarConfig`)."""

    half_extent_m: float = 20.0
    resolution_m: float = 0.2
    z_range_m: tuple[float, float] = (-3.0, 3.0)
    base_std_m: float = 0.03
    range_std_per_m: float = 0.001
    gate_sigmas: float = 2.5
    window_m: float = 0.6
    critical_slope_rad: float = 1.0
    critical_step_m: float = 0.12
    critical_roughness_m: float = 0.05

    def __post_init__(self) -> None:
        positive = {
            "half_extent_m": self.half_extent_m,
            "resolution_m": self.resolution_m,
            "base_std_m": self.base_std_m,
            "gate_sigmas": self.gate_sigmas,
            "window_m": self.window_m,
            "critical_slope_rad": self.critical_slope_rad,
            "critical_step_m": self.critical_step_m,
            "critical_roughness_m": self.critical_roughness_m,
        }
        for name, value in positive.items():
            if not (math.isfinite(value) and value > 0):
                raise ConfigError(f"{name}: must be finite and > 0, got {value}")
        if not (math.isfinite(self.range_std_per_m) and self.range_std_per_m >= 0):
            raise ConfigError(f"range_std_per_m: must be >= 0, got {self.range_std_per_m}")
        if not self.z_range_m[0] < self.z_range_m[1]:
            raise ConfigError(
                f"z_range_m: expected (min, max) with min < max, got {self.z_range_m}"
            )

    @property
    def window_cells(self) -> int:
        """Odd window width in cells (at least 3)."""
        cells = max(3, round(self.window_m / self.resolution_m))
        return cells if cells % 2 == 1 else cells + 1

    def measurement_variance(self, range_m: Any) -> _F64:
        """`var_m` (m^2) of a point at `range_m`."""
        sigma = self.base_std_m + self.range_std_per_m * np.asarray(range_m, dtype=np.float64)
        return np.asarray(sigma * sigma, dtype=np.float64)


@dataclass(frozen=True, eq=False)
class SurfaceTerms:
    """Per-cell geometry of a height map, `(rows, cols)` float32, NaN where unavailable:
    `slope_rad`, `step_m`, `roughness_m`, and the window's known-cell count."""

    slope_rad: _F32
    step_m: _F32
    roughness_m: _F32
    num_known: _I64


def surface_terms(height_m: Any, *, resolution_m: float, window_cells: int) -> SurfaceTerms:
    """Plane-fit slope, roughness and step over a `window_cells`-wide square window of
    each cell of `height_m` `(rows, cols)` (NaN = unknown). Terms are NaN at unknown
    cells; slope and roughness also where the window has < 3 known cells or they are
    collinear.

    Sliding-window sums of per-cell statistics in float32: heights are taken relative
    to each window's centre cell (slope, roughness and step do not change under a
    constant offset), which keeps the float32 moment sums well conditioned; against a
    float64 evaluation slope agrees to ~1e-5 rad, roughness and step to ~1e-5 m for
    heights within a few metres."""
    height = np.asarray(height_m, dtype=np.float32)
    if height.ndim != 2:
        raise ShapeError(f"height_m: expected shape (rows, cols), got {height.shape}")
    rows, cols = height.shape
    half = window_cells // 2
    known = np.isfinite(height)
    centre = np.where(known, height, np.float32(0.0))
    padded = np.pad(centre, half)
    k = np.pad(known.astype(np.float32), half)
    # Unknown neighbours never win the window's max / min.
    above = np.pad(np.where(known, height, np.float32(-np.inf)), half, constant_values=-np.inf)
    below = np.pad(np.where(known, height, np.float32(np.inf)), half, constant_values=np.inf)
    shape = (rows, cols)
    n, sx, sy, sz = (np.zeros(shape, np.float32) for _ in range(4))
    sxx, sxy, syy, sxz, syz = (np.zeros(shape, np.float32) for _ in range(5))
    zmax = np.full(shape, -np.inf, np.float32)
    zmin = np.full(shape, np.inf, np.float32)
    res = float(resolution_m)
    for di in range(-half, half + 1):
        for dj in range(-half, half + 1):
            window = (slice(half + di, half + di + rows), slice(half + dj, half + dj + cols))
            kk = k[window]
            zz = (padded[window] - centre) * kk
            dx, dy = np.float32(dj * res), np.float32(di * res)
            n += kk
            sz += zz
            if dj:
                sx += kk * dx
                sxx += kk * (dx * dx)
                sxz += zz * dx
            if di:
                sy += kk * dy
                syy += kk * (dy * dy)
                syz += zz * dy
            if di and dj:
                sxy += kk * (dx * dy)
            np.maximum(zmax, above[window], out=zmax)
            np.minimum(zmin, below[window], out=zmin)
    with np.errstate(invalid="ignore", divide="ignore"):
        safe_n = np.maximum(n, np.float32(1.0))
        mx, my, mz = sx / safe_n, sy / safe_n, sz / safe_n
        cxx, cxy, cyy = sxx - n * mx * mx, sxy - n * mx * my, syy - n * my * my
        cxz, cyz = sxz - n * mx * mz, syz - n * my * mz
        det = cxx * cyy - cxy * cxy
        fit = known & (n >= 3) & (det > 1e-6 * res**4)
        safe_det = np.where(fit, det, np.float32(1.0))
        b = np.where(fit, (cyy * cxz - cxy * cyz) / safe_det, np.float32(np.nan))
        c = np.where(fit, (cxx * cyz - cxy * cxz) / safe_det, np.float32(np.nan))
        slope = np.arctan(np.hypot(b, c))
        # Residuals in a second pass: `czz - b cxz - c cyz` cancels badly in float32
        # on a clean plane (~3e-5 m of false roughness).
        bb, cc = np.where(fit, b, np.float32(0.0)), np.where(fit, c, np.float32(0.0))
        offset = mz - bb * mx - cc * my
        ssr = np.zeros(shape, np.float32)
        for di in range(-half, half + 1):
            for dj in range(-half, half + 1):
                window = (slice(half + di, half + di + rows), slice(half + dj, half + dj + cols))
                kk = k[window]
                dx, dy = np.float32(dj * res), np.float32(di * res)
                residual = (padded[window] - centre) - offset - bb * dx - cc * dy
                ssr += kk * residual * residual
        roughness = np.where(fit, np.sqrt(ssr / safe_n), np.float32(np.nan))
    step = np.where(known, zmax - zmin, np.float32(np.nan))
    return SurfaceTerms(
        slope_rad=np.asarray(slope, np.float32),
        step_m=np.asarray(step, np.float32),
        roughness_m=np.asarray(roughness, np.float32),
        num_known=n.astype(np.int64),
    )


class ElevationMap:
    """A rolling world-frame elevation map fused over sweeps (module docs): call
    `update(points, world_from_sensor=...)` per sweep, then `costmap()`.

    The grid follows the sensor: each update re-centres it (by whole cells, keeping
    the overlap). `heights_m` / `variances_m2` are `(rows, cols)` float64, NaN where
    nothing was measured.
    """

    def __init__(self, config: ElevationConfig | None = None) -> None:
        self.config = ElevationConfig() if config is None else config
        self._grid: LabelGrid | None = None
        cells = world_grid_around(
            (0.0, 0.0),
            half_extent_m=self.config.half_extent_m,
            resolution_m=self.config.resolution_m,
        ).shape
        self.heights_m: _F64 = np.full(cells, np.nan)
        self.variances_m2: _F64 = np.full(cells, np.nan)

    @property
    def grid(self) -> LabelGrid:
        """The current world grid (around the origin before the first update)."""
        if self._grid is None:
            return world_grid_around(
                (0.0, 0.0),
                half_extent_m=self.config.half_extent_m,
                resolution_m=self.config.resolution_m,
            )
        return self._grid

    def reset(self) -> None:
        self._grid = None
        self.heights_m[:] = np.nan
        self.variances_m2[:] = np.nan

    def _recentre(self, center_xy_m: tuple[float, float]) -> LabelGrid:
        cfg = self.config
        new = world_grid_around(
            center_xy_m, half_extent_m=cfg.half_extent_m, resolution_m=cfg.resolution_m
        )
        old = self._grid
        self._grid = new
        if old is None or old.origin_m == new.origin_m:
            return new
        res = cfg.resolution_m
        shift_i = round((new.origin_m[1] - old.origin_m[1]) / res)
        shift_j = round((new.origin_m[0] - old.origin_m[0]) / res)
        rows, cols = new.shape
        heights, variances = np.full((rows, cols), np.nan), np.full((rows, cols), np.nan)
        # new[i, j] = old[i + shift_i, j + shift_j] where that is inside the old grid.
        src_i = slice(max(0, shift_i), min(rows, rows + shift_i))
        src_j = slice(max(0, shift_j), min(cols, cols + shift_j))
        dst_i = slice(max(0, -shift_i), min(rows, rows - shift_i))
        dst_j = slice(max(0, -shift_j), min(cols, cols - shift_j))
        if src_i.start < src_i.stop and src_j.start < src_j.stop:
            heights[dst_i, dst_j] = self.heights_m[src_i, src_j]
            variances[dst_i, dst_j] = self.variances_m2[src_i, src_j]
        self.heights_m, self.variances_m2 = heights, variances
        return new

    def update(self, points: Any, *, world_from_sensor: Any) -> SweepStats:
        """Fuses one sweep `(N, 4)` (sensor frame) into the map; NaN / inf points are
        dropped and counted. Returns what became of the points."""
        cfg = self.config
        sweep, num_non_finite = checked_sweep(points)
        matrix = as_world_from_sensor(world_from_sensor)
        grid = self._recentre((float(matrix[0, 3]), float(matrix[1, 3])))
        rows, cols = grid.shape
        xyz = sweep[:, :3].astype(np.float64)
        in_z = (xyz[:, 2] >= cfg.z_range_m[0]) & (xyz[:, 2] < cfg.z_range_m[1])
        world = xyz @ matrix[:3, :3].T + matrix[:3, 3]
        res = cfg.resolution_m
        col = np.floor((world[:, 0] - grid.origin_m[0]) / res)
        row = np.floor((world[:, 1] - grid.origin_m[1]) / res)
        inside = in_z & (col >= 0) & (col < cols) & (row >= 0) & (row < rows)
        cell = (row[inside] * cols + col[inside]).astype(np.int64)
        z = world[inside, 2]
        var = cfg.measurement_variance(np.linalg.norm(xyz[inside], axis=1))
        stats = SweepStats(
            num_points=int(sweep.shape[0]) + num_non_finite,
            num_non_finite=num_non_finite,
            num_outside=int(sweep.shape[0] - cell.size),
            num_used=int(cell.size),
        )
        if cell.size == 0:
            return stats
        # Per cell: its highest point and that point's variance.
        order = np.lexsort((-z, cell))
        cell_s, z_s, var_s = cell[order], z[order], var[order]
        first = np.r_[True, cell_s[1:] != cell_s[:-1]]
        starts = np.flatnonzero(first)
        group = np.cumsum(first) - 1
        top_z, top_var = z_s[starts][group], var_s[starts][group]
        kept = z_s >= top_z - cfg.gate_sigmas * np.sqrt(top_var + var_s)
        weight = np.where(kept, 1.0 / var_s, 0.0)
        precision = np.add.reduceat(weight, starts)
        meas_z = np.add.reduceat(weight * z_s, starts) / precision
        meas_var = 1.0 / precision
        self._fuse(cell_s[starts], meas_z, meas_var)
        return stats

    def _fuse(self, cells: _I64, meas_z: _F64, meas_var: _F64) -> None:
        """Kalman fusion of one measurement per cell into the prior (module docs)."""
        h = self.heights_m.reshape(-1)
        v = self.variances_m2.reshape(-1)
        prior_h, prior_v = h[cells], v[cells]
        empty = ~np.isfinite(prior_h)
        with np.errstate(invalid="ignore"):
            d = (meas_z - prior_h) / np.sqrt(prior_v + meas_var)
        reset = empty | (d > self.config.gate_sigmas)
        fuse = ~reset & (d >= -self.config.gate_sigmas)
        new_h = np.where(reset, meas_z, prior_h)
        new_v = np.where(reset, meas_var, prior_v)
        total = prior_v + meas_var
        new_h = np.where(fuse, (prior_v * meas_z + meas_var * prior_h) / total, new_h)
        new_v = np.where(fuse, meas_var * prior_v / total, new_v)
        h[cells], v[cells] = new_h, new_v

    def terms(self) -> SurfaceTerms:
        """Slope, step and roughness of the current heights."""
        return surface_terms(
            self.heights_m,
            resolution_m=self.config.resolution_m,
            window_cells=self.config.window_cells,
        )

    def costmap(self) -> Costmap:
        """`stable` (Wermelinger cost) and `track` (unknown / non-traversable)."""
        cfg = self.config
        terms = self.terms()
        known = np.isfinite(self.heights_m)
        with np.errstate(invalid="ignore"):
            scores = np.stack(
                [
                    np.clip(1.0 - terms.slope_rad / cfg.critical_slope_rad, 0.0, 1.0),
                    np.clip(1.0 - terms.step_m / cfg.critical_step_m, 0.0, 1.0),
                    np.clip(1.0 - terms.roughness_m / cfg.critical_roughness_m, 0.0, 1.0),
                ]
            )
        available = np.isfinite(scores)
        count = available.sum(axis=0)
        mean_score = np.where(available, scores, 0.0).sum(axis=0) / np.maximum(count, 1)
        stable = np.where(known & (count > 0), 1.0 - mean_score, UNKNOWN_COST)
        blocked = (available & (scores <= 0.0)).any(axis=0)
        track = np.where(known & ~blocked, 0.0, 1.0)
        return _costmap({"stable": stable, "track": track}, self.grid)


def _costmap(layers: dict[str, Any], grid: LabelGrid) -> Costmap:
    return Costmap(
        {name: np.asarray(value, np.float32) for name, value in layers.items()},
        resolution_m=grid.resolution_m,
        origin_m=grid.origin_m,
    )


@dataclass
class ElevationCostmap:
    """The elevation-map baseline behind the predictor's call shape. `persistent`
    fuses successive `predict` calls into one rolling map (else each sweep starts a
    fresh map). `last_stats` holds the `SweepStats` of the latest sweep."""

    config: ElevationConfig = field(default_factory=ElevationConfig)
    persistent: bool = False
    last_stats: SweepStats | None = field(default=None, init=False)
    last_known: npt.NDArray[np.bool_] | None = field(default=None, init=False, repr=False)
    _map: ElevationMap | None = field(default=None, init=False, repr=False)

    @property
    def elevation_map(self) -> ElevationMap:
        if self._map is None:
            self._map = ElevationMap(self.config)
        return self._map

    def predict(self, points: Any, *, speed_mps: float, world_from_sensor: Any) -> Costmap:
        """World-frame costmap `stable`, `track` from one sweep `(N, 4)` (sensor frame);
        `speed_mps` is accepted for the common call shape and not used."""
        del speed_mps
        elevation = self.elevation_map
        if not self.persistent:
            elevation.reset()
        self.last_stats = elevation.update(points, world_from_sensor=world_from_sensor)
        self.last_known = np.isfinite(elevation.heights_m)
        return elevation.costmap()


@dataclass
class SlopeCostmap:
    """The slope-based baseline (Sock et al. 2016; Kim et al. 2017): one sweep's
    Kalman-fused heights (as `ElevationMap`), then `stable = clip(theta /
    critical_slope_rad, 0, 1)` from the local plane slope alone; `track` = 1 where
    the cell is unknown, the slope is unavailable (< 3 known cells in the window) or
    `theta >= critical_slope_rad`. The default critical slope is 30 degrees, a usual
    limit for a wheeled vehicle (an assumption of this baseline, not a paper value)."""

    config: ElevationConfig = field(default_factory=ElevationConfig)
    critical_slope_rad: float = math.radians(30.0)
    last_stats: SweepStats | None = field(default=None, init=False)
    last_known: npt.NDArray[np.bool_] | None = field(default=None, init=False, repr=False)

    def __post_init__(self) -> None:
        if not (math.isfinite(self.critical_slope_rad) and self.critical_slope_rad > 0):
            raise ConfigError(f"critical_slope_rad: must be > 0, got {self.critical_slope_rad}")

    def predict(self, points: Any, *, speed_mps: float, world_from_sensor: Any) -> Costmap:
        """World-frame costmap `stable`, `track` from one sweep `(N, 4)` (sensor frame)."""
        del speed_mps
        elevation = ElevationMap(self.config)
        self.last_stats = elevation.update(points, world_from_sensor=world_from_sensor)
        slope = elevation.terms().slope_rad
        with np.errstate(invalid="ignore"):
            cost = np.clip(slope / self.critical_slope_rad, 0.0, 1.0)
        known = np.isfinite(cost)
        stable = np.where(known, cost, UNKNOWN_COST)
        track = np.where(known & (cost < 1.0), 0.0, 1.0)
        # Cells with heights but no slope (too few neighbours) are not "observed":
        # their track = 1 says unknown, not blocked.
        self.last_known = known
        return _costmap({"stable": stable, "track": track}, elevation.grid)
