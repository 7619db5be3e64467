"""BEV costmaps: named float32 layers on one regular grid in the world frame.

Cell convention: each layer is a `(rows, cols)` array; row `i` runs along world +y,
column `j` along world +x. `origin_m` is the world position of the outer corner of
cell `(0, 0)`, so cell `(i, j)` covers `x in [x0 + j*res, x0 + (j+1)*res)`,
`y in [y0 + i*res, y0 + (i+1)*res)` and its value sits at the cell centre. Plot a
layer with `imshow(layer, origin="lower", extent=costmap.extent)`.

Sampling is bilinear between cell centres, clamped to the edge cells inside the
map; points outside the map read `outside_value` (for every layer present).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from safenav import _core
from safenav._conv import FloatArray, as_f32
from safenav.errors import ShapeError

LAYER_NAMES: tuple[str, ...] = tuple(_core.LAYER_NAMES)
"""Layers the controller reads: `stable` (traversability cost), `stable_std` (its
std), `track` (unknown / forbidden terrain)."""


class Costmap:
    """Named cost layers on one grid (see the module docs for the cell convention).

    Args:
        layers: layer name -> `(rows, cols)` array; names from `LAYER_NAMES`.
        resolution_m: cell size in metres.
        origin_m: world `(x, y)` of the outer corner of cell `(0, 0)`.
        outside_value: what every layer reads outside the map.
    """

    __slots__ = ("_inner",)

    def __init__(
        self,
        layers: Mapping[str, Any],
        *,
        resolution_m: float,
        origin_m: tuple[float, float] = (0.0, 0.0),
        outside_value: float = 1.0,
    ) -> None:
        if not isinstance(layers, Mapping):
            raise ShapeError(
                "layers: expected a mapping of name -> (rows, cols) array, "
                f"got {type(layers).__name__}"
            )
        arrays = {
            str(name): as_f32(f"layers[{name!r}]", value, (None, None), describe="(rows, cols)")
            for name, value in layers.items()
        }
        origin = as_f32("origin_m", origin_m, (2,))
        self._inner = _core.Costmap(
            arrays,
            resolution_m=float(resolution_m),
            origin_m=(float(origin[0]), float(origin[1])),
            outside_value=float(outside_value),
        )

    @property
    def shape(self) -> tuple[int, int]:
        """`(rows, cols)`."""
        return self._inner.shape

    @property
    def resolution_m(self) -> float:
        return self._inner.resolution_m

    @property
    def origin_m(self) -> tuple[float, float]:
        return self._inner.origin_m

    @property
    def outside_value(self) -> float:
        return self._inner.outside_value

    @property
    def layer_names(self) -> list[str]:
        return self._inner.layer_names

    @property
    def extent(self) -> tuple[float, float, float, float]:
        """`(x_min, x_max, y_min, y_max)` in metres, as matplotlib's `extent`."""
        rows, cols = self.shape
        x0, y0 = self.origin_m
        res = self.resolution_m
        return (x0, x0 + cols * res, y0, y0 + rows * res)

    def layer(self, name: str) -> FloatArray:
        """A copy of one layer, `(rows, cols)`."""
        return self._inner.layer(name)

    def cell_center_m(self, row: int, col: int) -> tuple[float, float]:
        """World `(x, y)` of the centre of cell `(row, col)`."""
        x0, y0 = self.origin_m
        return (x0 + (col + 0.5) * self.resolution_m, y0 + (row + 0.5) * self.resolution_m)

    def sample(self, points_xy: Any) -> FloatArray:
        """Bilinear samples at world points `(N, 2)` -> `(N, len(layer_names))`."""
        return self._inner.sample(as_f32("points_xy", points_xy, (None, 2)))

    def __repr__(self) -> str:
        rows, cols = self.shape
        return (
            f"Costmap(layers={self.layer_names}, shape=({rows}, {cols}), "
            f"resolution_m={self.resolution_m:g}, origin_m={self.origin_m})"
        )
