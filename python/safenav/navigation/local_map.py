"""`LocalMap`: an ego-centred rolling BEV map that fuses successive costmap predictions.

One sweep's window leaves the cells under the wheels and in a bend empty; the local
map keeps what earlier sweeps saw (REFERENCE §6b, after elevation_mapping):

- **Grid.** A square of `size_m` at `resolution_m`, axis-aligned in the world frame,
  its origin on a multiple of the resolution (the predictors' world grids share those
  cell boundaries, so a prediction is fused cell to cell, nearest, without
  resampling). When the vehicle is more than `recentre_m` from the centre the map
  moves by whole cells; what leaves it is forgotten, what enters is unknown.
- **Mean and std (`stable`, `stable_std`).** Per cell, a scalar Kalman filter over
  the predicted traverse cost: a new prediction `(mu_m, var_m)` with
  `var_m = max(std_m, min_std)^2` meets `(mu, var)` as
  `mu <- (var_m mu + var mu_m) / (var + var_m)`, `var <- var var_m / (var + var_m)`;
  a cell's first prediction is taken as it is. Between predictions every known
  cell's variance grows by `std_growth_per_sec^2` per second, so cells that are not
  re-observed lose confidence and consecutive, correlated predictions of one network
  cannot make a cell certain. Predictions without a `stable_std` layer (the geometric
  baselines) count with `default_std`.
- **Anomaly (`track`).** Conservative: a higher value is taken at once; a lower one
  only moves the cell `track_decay` of the way down per prediction, so one sweep that
  missed an obstacle does not clear it.
- **Unknown cells** are neither free nor walls: `stable = prior_mean`,
  `stable_std = prior_std`, `track = 0`, so the controller's `stable_std` weight
  decides how much it fears them. Outside the map every layer reads
  `outside_value` (1: as costly as the worst known cell).

Which cells a prediction observed: the perception's `last_known` mask (the
`(rows, cols)` bool array of its latest costmap, which `CostmapPredictor`,
`ElevationCostmap` and `SlopeCostmap` set), else every cell of the costmap; for
`track`, its `last_track_known` where it has one (`CostmapPredictor`: the cells the
anomaly model scored; a cell without LiDAR points reads track 1 in the prediction,
and fusing that "unknown" as "unfamiliar" at once would carpet the map with the gaps
between distant rings).

Fusion is numpy on the covered cells only (about 1 ms for a 38 m x 32 m window on
2 cores, measured by `benches/bench_navigator.py`): not worth a Rust kernel.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from safenav.costmap import Costmap
from safenav.errors import ConfigError, InvalidValueError, ShapeError

__all__ = ["LocalMap", "LocalMapConfig"]

_F32 = npt.NDArray[np.float32]


@dataclass(frozen=True, kw_only=True)
class LocalMapConfig:
    """Settings of `LocalMap` (module docs)."""

    size_m: float = 80.0
    resolution_m: float = 0.2
    recentre_m: float = 8.0
    prior_mean: float = 0.5
    prior_std: float = 0.5
    min_std: float = 0.03
    default_std: float = 0.15
    std_growth_per_sec: float = 0.05
    track_decay: float = 0.3
    outside_value: float = 1.0

    def __post_init__(self) -> None:
        for name in (
            "size_m",
            "resolution_m",
            "recentre_m",
            "prior_std",
            "min_std",
            "default_std",
        ):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
                raise ConfigError(f"{name}: must be a finite number > 0, got {value!r}")
        for name in ("prior_mean", "std_growth_per_sec", "outside_value"):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value >= 0):
                raise ConfigError(f"{name}: must be a finite number >= 0, got {value!r}")
        if not 0.0 < self.track_decay <= 1.0:
            raise ConfigError(f"track_decay: must be in (0, 1], got {self.track_decay!r}")
        cells = self.size_m / self.resolution_m
        if cells > 4096:
            raise ConfigError(f"size_m / resolution_m: at most 4096 cells a side, got {cells:.0f}")
        if self.recentre_m >= self.size_m / 2:
            raise ConfigError(
                f"recentre_m: must be below half of size_m ({self.size_m / 2}), "
                f"got {self.recentre_m}"
            )

    @property
    def cells(self) -> int:
        """Cells a side."""
        return max(1, round(self.size_m / self.resolution_m))


class LocalMap:
    """The rolling fused map (module docs). `fuse` one prediction per sweep, `advance`
    the clock every control cycle, read the controller's map with `costmap()`."""

    def __init__(self, config: LocalMapConfig | None = None) -> None:
        self.config = LocalMapConfig() if config is None else config
        n = self.config.cells
        # Unknown cells hold the prior (mean, variance) and track 0, so the layers are
        # the arrays themselves and fusion and reads touch no cell they need not.
        self._mean = np.empty((n, n), np.float32)
        self._var = np.empty((n, n), np.float32)
        self._track = np.empty((n, n), np.float32)
        self._known = np.empty((n, n), bool)
        self._clear(np.s_[:, :])
        self._origin_cells = (0, 0)  # (column, row) of cell (0, 0) in world cells
        self._centred = False

    def _clear(self, where: Any) -> None:
        self._mean[where] = self.config.prior_mean
        self._var[where] = self.config.prior_std**2
        self._track[where] = 0.0
        self._known[where] = False

    # Geometry ---------------------------------------------------------------------

    @property
    def origin_m(self) -> tuple[float, float]:
        res = self.config.resolution_m
        return (self._origin_cells[0] * res, self._origin_cells[1] * res)

    @property
    def shape(self) -> tuple[int, int]:
        rows, cols = self._mean.shape
        return (rows, cols)

    @property
    def known(self) -> npt.NDArray[np.bool_]:
        """`(rows, cols)`: cells with at least one fused prediction (a copy)."""
        return self._known.copy()

    def reset(self) -> None:
        """Forgets everything; the next `follow` centres the map."""
        self._clear(np.s_[:, :])
        self._centred = False

    def follow(self, xy_m: Any) -> None:
        """Keeps the map centred on `xy_m` (world), moving it by whole cells when the
        vehicle is more than `recentre_m` from the centre."""
        x, y = (float(v) for v in np.asarray(xy_m, np.float64).reshape(-1)[:2])
        if not (math.isfinite(x) and math.isfinite(y)):
            raise InvalidValueError(f"xy_m: must be finite, got {(x, y)}")
        cfg = self.config
        n = cfg.cells
        res = cfg.resolution_m
        if self._centred:
            cx = (self._origin_cells[0] + n / 2) * res
            cy = (self._origin_cells[1] + n / 2) * res
            if max(abs(x - cx), abs(y - cy)) <= cfg.recentre_m:
                return
        new = (math.floor(x / res) - n // 2, math.floor(y / res) - n // 2)
        if self._centred:
            self._shift(new[0] - self._origin_cells[0], new[1] - self._origin_cells[1])
        self._origin_cells = new
        self._centred = True

    def _shift(self, d_cols: int, d_rows: int) -> None:
        n = self.config.cells
        if abs(d_cols) >= n or abs(d_rows) >= n:
            self.reset()
            self._centred = True
            return
        # New cell (r, c) is old cell (r + d_rows, c + d_cols).
        src_r = slice(max(d_rows, 0), n + min(d_rows, 0))
        dst_r = slice(max(-d_rows, 0), n + min(-d_rows, 0))
        src_c = slice(max(d_cols, 0), n + min(d_cols, 0))
        dst_c = slice(max(-d_cols, 0), n + min(-d_cols, 0))
        for array in (self._mean, self._var, self._track, self._known):
            array[dst_r, dst_c] = array[src_r, src_c].copy()
        # What entered the map is unknown: the strips the shift uncovered.
        if d_rows > 0:
            self._clear(np.s_[n - d_rows :, :])
        elif d_rows < 0:
            self._clear(np.s_[:-d_rows, :])
        if d_cols > 0:
            self._clear(np.s_[:, n - d_cols :])
        elif d_cols < 0:
            self._clear(np.s_[:, :-d_cols])

    # Updates ----------------------------------------------------------------------

    def advance(self, dt_secs: float) -> None:
        """Inflates the variance of every known cell for `dt_secs` of time."""
        dt = float(dt_secs)
        if not (math.isfinite(dt) and dt >= 0):
            raise InvalidValueError(f"dt_secs: must be finite and >= 0, got {dt_secs}")
        growth = self.config.std_growth_per_sec**2 * dt
        if growth > 0:
            np.add(self._var, np.float32(growth), out=self._var, where=self._known)

    def fuse(self, costmap: Costmap, *, observed: Any = None, track_observed: Any = None) -> int:
        """Fuses one prediction (a `Costmap` with `stable` and `track`, optionally
        `stable_std`) on the cells `observed` (`(rows, cols)` bool, default all), its
        `track` only on those of them in `track_observed` (default: the same);
        returns how many map cells it updated. The costmap must be on this map's
        resolution with its origin on a whole cell."""
        cfg = self.config
        res = cfg.resolution_m
        if not math.isclose(costmap.resolution_m, res, rel_tol=1e-5):
            raise ConfigError(
                f"costmap: resolution {costmap.resolution_m} m, the local map's is {res} m"
            )
        if not self._centred:
            raise ConfigError("fuse: call follow() first to place the map")
        ox, oy = costmap.origin_m
        col0, row0 = round(ox / res), round(oy / res)
        if abs(col0 * res - ox) > 1e-3 * res or abs(row0 * res - oy) > 1e-3 * res:
            raise ConfigError(f"costmap: origin {costmap.origin_m} is not on a whole cell")
        names = costmap.layer_names
        missing = {"stable", "track"} - set(names)
        if missing:
            raise ConfigError(f"costmap: missing layers {sorted(missing)}")
        rows, cols = costmap.shape
        mask = np.ones((rows, cols), bool) if observed is None else np.asarray(observed)
        if mask.shape != (rows, cols) or mask.dtype != np.bool_:
            raise ShapeError(
                f"observed: expected a bool array {(rows, cols)}, got {mask.dtype} {mask.shape}"
            )
        track_mask = mask if track_observed is None else np.asarray(track_observed)
        if track_mask.shape != (rows, cols) or track_mask.dtype != np.bool_:
            raise ShapeError(
                f"track_observed: expected a bool array {(rows, cols)}, got "
                f"{track_mask.dtype} {track_mask.shape}"
            )
        # The overlap, in the prediction's cells and the map's.
        n = cfg.cells
        r0 = row0 - self._origin_cells[1]
        c0 = col0 - self._origin_cells[0]
        pr = slice(max(0, -r0), min(rows, n - r0))
        pc = slice(max(0, -c0), min(cols, n - c0))
        if pr.start >= pr.stop or pc.start >= pc.stop:
            return 0
        mr = slice(pr.start + r0, pr.stop + r0)
        mc = slice(pc.start + c0, pc.stop + c0)
        # Dense arithmetic on the overlap, then written where observed: cheaper than
        # gathering the observed cells first.
        seen = mask[pr, pc]
        mu_m = costmap.layer("stable")[pr, pc]
        if "stable_std" in names:
            std_m = np.maximum(costmap.layer("stable_std")[pr, pc], np.float32(cfg.min_std))
        else:
            std_m = np.full(mu_m.shape, max(cfg.default_std, cfg.min_std), np.float32)
        track_m = costmap.layer("track")[pr, pc]
        var_m = std_m * std_m
        mean = self._mean[mr, mc]
        var = self._var[mr, mc]
        track = self._track[mr, mc]
        known = self._known[mr, mc]
        total = var + var_m
        fused_mu = np.where(known, (var_m * mean + var * mu_m) / total, mu_m)
        fused_var = np.where(known, var * var_m / total, var_m)
        lowered = track + np.float32(cfg.track_decay) * (track_m - track)
        fused_track = np.where(known & (track_m < track), lowered, track_m)
        np.copyto(mean, fused_mu, where=seen)
        np.copyto(var, fused_var, where=seen)
        np.copyto(track, fused_track, where=seen & track_mask[pr, pc])
        known |= seen
        return int(np.count_nonzero(seen))

    # Output -----------------------------------------------------------------------

    def layers(self) -> dict[str, _F32]:
        """`stable`, `stable_std`, `track` `(rows, cols)` float32 copies (module docs)."""
        return {
            "stable": self._mean.copy(),
            "stable_std": np.sqrt(self._var),
            "track": self._track.copy(),
        }

    def costmap(self) -> Costmap:
        """The fused map as a `Costmap` for the controller."""
        if not self._centred:
            raise ConfigError("costmap: call follow() first to place the map")
        # The Costmap copies the layers into the core: no copies here.
        layers = {"stable": self._mean, "stable_std": np.sqrt(self._var), "track": self._track}
        return Costmap(
            layers,
            resolution_m=self.config.resolution_m,
            origin_m=self.origin_m,
            outside_value=self.config.outside_value,
        )
