"""Pillarisation of one LiDAR sweep (PointPillars, dynamic/scatter layout): the Rust
`pillarize` and `pillars_numpy`, the plain numpy reference it is tested against.

Cell convention (as in `safenav.costmap`, here in the sensor/vehicle frame): the window
`x in [x_min, x_max)`, `y in [y_min, y_max)` is cut into `(rows, cols)` cells of
`resolution_m`; row `i` runs along +y, column `j` along +x. A point's cell is
`(floor((y - y_min) * r), floor((x - x_min) * r))` with `r = float32(1 / res)`, in
float32; it is kept when that cell is in the grid and `z in [z_min, z_max)`.

Dropped points are counted, never silent: non-finite points (any of x, y, z, intensity
NaN/inf) in `num_non_finite`, finite points outside the window in `num_outside`, points
over the optional per-pillar cap (the first points of a pillar in input order are kept)
in `num_capped`. Per-point features, in `FEATURE_NAMES` order: x, y, z, intensity,
offsets to the mean of the pillar's kept points (3), offsets to the pillar centre (x, y).
Pillars are sorted by cell index `row * cols + col`; kept points stay in input order.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

from safenav import _core
from safenav.errors import ConfigError, InvalidValueError, ShapeError

__all__ = ["FEATURE_NAMES", "NUM_FEATURES", "PillarConfig", "Pillars", "pillarize", "pillars_numpy"]

FEATURE_NAMES: tuple[str, ...] = tuple(_core.PILLAR_FEATURE_NAMES)
"""Columns of `Pillars.point_features`."""
NUM_FEATURES = len(FEATURE_NAMES)
MAX_CELLS = 1 << 24
"""The most cells a grid may have (the Rust core's limit: 4096 x 4096)."""

_F32 = npt.NDArray[np.float32]
_U32 = npt.NDArray[np.uint32]


@dataclass(frozen=True)
class PillarConfig:
    """The BEV window (sensor frame, `[min, max)` in metres) and grid.

    The default (the Rust core's too) is the paper's 0.2 m grid over a window sized
    for the controller: x from 6.4 m behind to 32 m ahead of the sensor (the 3 s
    horizon at the 8.33 m/s target speed reaches 25 m, plus the footprint and a
    margin), y within 16 m to either side: 160 rows x 192 columns (30 720 cells, 23%
    fewer than the earlier centred 40 m x 40 m window, which saw only 20 m ahead);
    z from 3 m below to 3 m above the sensor, no cap.
    """

    x_range_m: tuple[float, float] = (-6.4, 32.0)
    y_range_m: tuple[float, float] = (-16.0, 16.0)
    z_range_m: tuple[float, float] = (-3.0, 3.0)
    resolution_m: float = 0.2
    max_points_per_pillar: int | None = None

    @property
    def grid_shape(self) -> tuple[int, int]:
        """`(rows, cols)`; each span must be a whole number of cells (and the z range
        finite with min < max: this is the config's validation, as in the Rust core)."""
        # In the Rust core's order, so both raise the same error first.
        cols = _cells("x_range_m", self.x_range_m, self.resolution_m)
        rows = _cells("y_range_m", self.y_range_m, self.resolution_m)
        z_lo, z_hi = (float(np.float32(v)) for v in self.z_range_m)
        if not (math.isfinite(z_lo) and math.isfinite(z_hi) and z_lo < z_hi):
            raise InvalidValueError(
                f"z_range_m: expected finite (min, max) with min < max, got {self.z_range_m}"
            )
        if rows * cols > MAX_CELLS:
            raise ConfigError(
                f"x_range_m/y_range_m: at most {MAX_CELLS} cells, got {rows} x {cols}"
            )
        shape = (rows, cols)
        return shape

    @property
    def origin_m(self) -> tuple[float, float]:
        """Sensor-frame `(x, y)` of the outer corner of cell `(0, 0)`."""
        return (float(self.x_range_m[0]), float(self.y_range_m[0]))

    def as_kwargs(self) -> dict[str, Any]:
        return {
            "x_range_m": self.x_range_m,
            "y_range_m": self.y_range_m,
            "z_range_m": self.z_range_m,
            "resolution_m": self.resolution_m,
            "max_points_per_pillar": self.max_points_per_pillar,
        }


def _checked_cap(max_points_per_pillar: int | None) -> int | None:
    if max_points_per_pillar is None:
        return None
    cap = int(max_points_per_pillar)
    if cap != max_points_per_pillar or not 1 <= cap <= 2**32 - 1:
        raise InvalidValueError(
            "max_points_per_pillar: must be an integer in [1, 2^32 - 1] (or None for no "
            f"cap), got {max_points_per_pillar}"
        )
    return cap


def _cells(name: str, span: tuple[float, float], resolution_m: float) -> int:
    # The same float32 -> float64 arithmetic as the Rust core's check.
    lo, hi, res = (float(np.float32(v)) for v in (span[0], span[1], resolution_m))
    if not (np.isfinite(res) and res > 0):
        raise InvalidValueError(f"resolution_m: must be finite and > 0, got {resolution_m}")
    if not (np.isfinite(lo) and np.isfinite(hi) and lo < hi):
        raise InvalidValueError(f"{name}: expected finite (min, max) with min < max, got {span}")
    n = (hi - lo) / res
    if not math.isfinite(n) or abs(n - round(n)) > 1e-3 or round(n) < 1:
        raise ConfigError(
            f"{name}: the span {hi - lo} m must be a whole number of cells of "
            f"resolution_m = {resolution_m} m, got {n} cells"
        )
    return round(n)


@dataclass(frozen=True, eq=False)
class Pillars:
    """One pillarised sweep: M kept points, P non-empty pillars.

    Attributes:
        point_features: `(M, 9)` float32, columns `FEATURE_NAMES`.
        point_pillar: `(M,)` uint32 index into the pillars of each kept point.
        point_index: `(M,)` uint32 index of each kept point in the input sweep.
        pillar_coords: `(P, 2)` uint32 `[row, col]` of each pillar, sorted by
            `row * cols + col`.
        pillar_num_points: `(P,)` uint32 kept points per pillar.
        grid_shape: `(rows, cols)`.
        resolution_m, origin_m: the grid (sensor frame).
        num_points: input points; `num_points = num_kept + num_non_finite +
            num_outside + num_capped`.
    """

    point_features: _F32
    point_pillar: _U32
    point_index: _U32
    pillar_coords: _U32
    pillar_num_points: _U32
    grid_shape: tuple[int, int]
    resolution_m: float
    origin_m: tuple[float, float]
    num_points: int
    num_non_finite: int
    num_outside: int
    num_capped: int
    config: PillarConfig = field(repr=False, default_factory=PillarConfig)

    @property
    def num_kept(self) -> int:
        return int(self.point_pillar.shape[0])

    @property
    def num_pillars(self) -> int:
        return int(self.pillar_coords.shape[0])


def pillarize(
    points: _F32,
    *,
    x_range_m: tuple[float, float] = PillarConfig.x_range_m,
    y_range_m: tuple[float, float] = PillarConfig.y_range_m,
    z_range_m: tuple[float, float] = PillarConfig.z_range_m,
    resolution_m: float = PillarConfig.resolution_m,
    max_points_per_pillar: int | None = None,
) -> Pillars:
    """Pillarises one sweep in the Rust core (threads for large sweeps, GIL released).

    Args:
        points: `(N, 4)` float32 C-contiguous `[x_m, y_m, z_m, intensity]` in the
            sensor/vehicle frame; read in place (no copy), so other dtypes or strided
            views raise `ShapeError` rather than being converted silently
            (`np.ascontiguousarray(points, dtype=np.float32)` converts).
        x_range_m, y_range_m, z_range_m: the window, `[min, max)` in metres.
        resolution_m: cell size; the x and y spans must be whole numbers of cells.
        max_points_per_pillar: keep at most this many points per pillar (the first in
            input order) and count the rest in `num_capped`; None: no cap.

    Dropped and counted, never an error: points with any NaN / inf value
    (`num_non_finite`), finite points outside the window or z range (`num_outside`,
    huge values included), points over the cap (`num_capped`). An empty `(0, 4)`
    sweep, or one where every point is dropped, gives zero pillars. Memory is O(N):
    the output (44 bytes per kept point) plus ~8 bytes per point of scratch; a
    10-million-point sweep needs nothing special. Nothing here panics.

    Raises:
        ShapeError: `points` is not a float32 C-contiguous `(N, 4)` array (wrong
            dtype, ndim, width, strides, or not an array).
        ConfigError, InvalidValueError: an inconsistent or invalid window or cap.
    """
    config = PillarConfig(
        x_range_m=(float(x_range_m[0]), float(x_range_m[1])),
        y_range_m=(float(y_range_m[0]), float(y_range_m[1])),
        z_range_m=(float(z_range_m[0]), float(z_range_m[1])),
        resolution_m=float(resolution_m),
        max_points_per_pillar=_checked_cap(max_points_per_pillar),
    )
    out = _core.pillarize(points, **config.as_kwargs())
    rows, cols = out["grid_shape"]
    return Pillars(
        point_features=out["point_features"],
        point_pillar=out["point_pillar"],
        point_index=out["point_index"],
        pillar_coords=out["pillar_coords"],
        pillar_num_points=out["pillar_num_points"],
        grid_shape=(int(rows), int(cols)),
        resolution_m=config.resolution_m,
        origin_m=config.origin_m,
        num_points=int(out["num_points"]),
        num_non_finite=int(out["num_non_finite"]),
        num_outside=int(out["num_outside"]),
        num_capped=int(out["num_capped"]),
        config=config,
    )


def pillars_numpy(
    points: Any,
    *,
    x_range_m: tuple[float, float] = PillarConfig.x_range_m,
    y_range_m: tuple[float, float] = PillarConfig.y_range_m,
    z_range_m: tuple[float, float] = PillarConfig.z_range_m,
    resolution_m: float = PillarConfig.resolution_m,
    max_points_per_pillar: int | None = None,
) -> Pillars:
    """The straightforward numpy implementation of `pillarize` (same conventions, same
    results): the reference for tests and the benchmark baseline."""
    config = PillarConfig(
        x_range_m=(float(x_range_m[0]), float(x_range_m[1])),
        y_range_m=(float(y_range_m[0]), float(y_range_m[1])),
        z_range_m=(float(z_range_m[0]), float(z_range_m[1])),
        resolution_m=float(resolution_m),
        max_points_per_pillar=_checked_cap(max_points_per_pillar),
    )
    rows, cols = config.grid_shape
    pts = np.asarray(points, dtype=np.float32)
    if pts.ndim != 2 or pts.shape[1] != 4:
        raise ShapeError(f"points: expected shape (N, 4), got {pts.shape}")
    f32 = np.float32
    x0, y0 = f32(config.x_range_m[0]), f32(config.y_range_m[0])
    z0, z1 = f32(config.z_range_m[0]), f32(config.z_range_m[1])
    res = f32(config.resolution_m)
    inv_res = f32(1.0) / res
    finite = np.isfinite(pts).all(axis=1)
    with np.errstate(invalid="ignore", over="ignore"):
        u = (pts[:, 0] - x0) * inv_res
        v = (pts[:, 1] - y0) * inv_res
        z = pts[:, 2]
        inside = (u >= 0) & (u < f32(cols)) & (v >= 0) & (v < f32(rows)) & (z >= z0) & (z < z1)
    keep = finite & inside
    index = np.flatnonzero(keep)
    cell = v[index].astype(np.int64) * cols + u[index].astype(np.int64)
    num_capped = 0
    if max_points_per_pillar is not None and index.size:
        order = np.argsort(cell, kind="stable")
        sorted_cell = cell[order]
        position = np.arange(sorted_cell.size)
        group_start = np.r_[True, sorted_cell[1:] != sorted_cell[:-1]]
        first = np.maximum.accumulate(np.where(group_start, position, 0))
        within_cap = np.empty(index.size, dtype=bool)
        within_cap[order] = (position - first) < max_points_per_pillar
        num_capped = int(index.size - within_cap.sum())
        index, cell = index[within_cap], cell[within_cap]
    unique, inverse, counts = np.unique(cell, return_inverse=True, return_counts=True)
    kept = pts[index]
    sums = np.stack(
        [
            np.bincount(inverse, weights=kept[:, d].astype(np.float64), minlength=unique.size)
            for d in range(3)
        ],
        axis=1,
    )
    mean = (sums / np.maximum(counts, 1)[:, None]).astype(np.float32)
    pillar_row = (unique // cols).astype(np.uint32)
    pillar_col = (unique % cols).astype(np.uint32)
    centre_x = x0 + (pillar_col.astype(np.float32) + f32(0.5)) * res
    centre_y = y0 + (pillar_row.astype(np.float32) + f32(0.5)) * res
    features = np.empty((index.size, NUM_FEATURES), dtype=np.float32)
    features[:, :4] = kept
    features[:, 4:7] = kept[:, :3] - mean[inverse]
    features[:, 7] = kept[:, 0] - centre_x[inverse]
    features[:, 8] = kept[:, 1] - centre_y[inverse]
    num_finite = int(finite.sum())
    return Pillars(
        point_features=features,
        point_pillar=inverse.astype(np.uint32),
        point_index=index.astype(np.uint32),
        pillar_coords=np.stack([pillar_row, pillar_col], axis=1).reshape(-1, 2),
        pillar_num_points=counts.astype(np.uint32),
        grid_shape=(rows, cols),
        resolution_m=config.resolution_m,
        origin_m=config.origin_m,
        num_points=int(pts.shape[0]),
        num_non_finite=int(pts.shape[0] - num_finite),
        num_outside=int(num_finite - keep.sum()),
        num_capped=num_capped,
        config=config,
    )
