"""Costmap cell convention and bilinear sampling against a numpy reference."""

from __future__ import annotations

import numpy as np
import pytest

import safenav


def numpy_bilinear(
    layer: np.ndarray, x: np.ndarray, y: np.ndarray, res: float, origin, outside: float
):
    """Independent reference: cell centres at integer (u, v), clamp to the edge
    cells inside the map, `outside` beyond its edges."""
    rows, cols = layer.shape
    u = (x - origin[0]) / res - 0.5
    v = (y - origin[1]) / res - 0.5
    inside = (u >= -0.5) & (u < cols - 0.5) & (v >= -0.5) & (v < rows - 0.5)
    u = np.clip(u, 0, cols - 1)
    v = np.clip(v, 0, rows - 1)
    j0 = np.minimum(np.floor(u).astype(int), max(cols - 2, 0))
    i0 = np.minimum(np.floor(v).astype(int), max(rows - 2, 0))
    j1 = np.minimum(j0 + 1, cols - 1)
    i1 = np.minimum(i0 + 1, rows - 1)
    fu, fv = u - j0, v - i0
    value = (
        layer[i0, j0] * (1 - fu) * (1 - fv)
        + layer[i0, j1] * fu * (1 - fv)
        + layer[i1, j0] * (1 - fu) * fv
        + layer[i1, j1] * fu * fv
    )
    return np.where(inside, value, outside)


@pytest.mark.parametrize("shape", [(37, 53), (2, 2), (1, 9), (8, 1)])
def test_bilinear_matches_numpy(shape) -> None:
    rng = np.random.default_rng(sum(shape))
    stable = rng.uniform(0, 1, size=shape).astype(np.float32)
    track = rng.uniform(0, 1, size=shape).astype(np.float32)
    res, origin = 0.25, (-3.0, 4.0)
    costmap = safenav.Costmap(
        {"stable": stable, "track": track}, resolution_m=res, origin_m=origin, outside_value=7.0
    )
    width, height = shape[1] * res, shape[0] * res
    points = np.stack(
        [
            rng.uniform(origin[0] - 1, origin[0] + width + 1, 5000),
            rng.uniform(origin[1] - 1, origin[1] + height + 1, 5000),
        ],
        axis=1,
    ).astype(np.float32)
    got = costmap.sample(points)
    assert costmap.layer_names == ["stable", "track"]
    for i, layer in enumerate([stable, track]):
        ref = numpy_bilinear(
            layer.astype(np.float64),
            points[:, 0].astype(np.float64),
            points[:, 1].astype(np.float64),
            res,
            origin,
            7.0,
        )
        np.testing.assert_allclose(got[:, i], ref, atol=2e-5)


def test_cell_convention_rows_along_y_cols_along_x() -> None:
    layer = np.zeros((10, 20), np.float32)
    layer[3, 7] = 1.0  # row 3 (y), column 7 (x)
    costmap = safenav.Costmap({"track": layer}, resolution_m=0.5, origin_m=(100.0, -50.0))
    x, y = costmap.cell_center_m(3, 7)
    assert (x, y) == (100.0 + 7.5 * 0.5, -50.0 + 3.5 * 0.5)
    assert costmap.sample([[x, y]])[0, 0] == pytest.approx(1.0)
    # Swapping the axes reads a different cell.
    assert costmap.sample([[100.0 + 3.5 * 0.5, -50.0 + 7.5 * 0.5]])[0, 0] == 0.0
    assert costmap.extent == (100.0, 110.0, -50.0, -45.0)
    np.testing.assert_array_equal(costmap.layer("track"), layer)


def test_outside_value_and_nan_points_raise() -> None:
    costmap = safenav.Costmap(
        {"stable": np.zeros((4, 4), np.float32)}, resolution_m=1.0, outside_value=3.5
    )
    got = costmap.sample([[-0.01, 1.0], [4.0, 1.0], [2.0, 2.0]])
    np.testing.assert_array_equal(got[:, 0], [3.5, 3.5, 0.0])
    # A NaN point has no place on the map: an error naming it, not the outside value.
    with pytest.raises(safenav.InvalidValueError, match=r"points_xy.*finite"):
        costmap.sample([[1.0, np.nan], [2.0, 2.0]])


@pytest.mark.parametrize(
    ("layers", "kwargs", "error", "match"),
    [
        ({"stable": np.zeros((3,), np.float32)}, {}, safenav.ShapeError, "rows, cols"),
        ({"stable": np.zeros((2, 3, 4), np.float32)}, {}, safenav.ShapeError, "rows, cols"),
        ({"stable": np.zeros((0, 3), np.float32)}, {}, safenav.ShapeError, "non-empty"),
        ({"stable": np.full((2, 2), np.nan, np.float32)}, {}, safenav.InvalidValueError, "finite"),
        (
            {"stable": np.zeros((2, 2)), "track": np.zeros((3, 2))},
            {},
            safenav.ShapeError,
            "like the other",
        ),
        (
            {"stable": np.zeros((2, 2))},
            {"resolution_m": 0.0},
            safenav.InvalidValueError,
            "resolution_m",
        ),
        (
            {"stable": np.zeros((2, 2))},
            {"resolution_m": -1.0},
            safenav.InvalidValueError,
            "resolution_m",
        ),
        ({"bumpiness": np.zeros((2, 2))}, {}, safenav.ConfigError, "unknown layer"),
        ({}, {}, safenav.ConfigError, "at least one layer"),
        ({"stable": "not an array"}, {}, safenav.ShapeError, "stable"),
    ],
)
def test_bad_layers_raise_named_errors(layers, kwargs, error, match) -> None:
    args = {"resolution_m": 0.2, **kwargs}
    with pytest.raises(error, match=match):
        safenav.Costmap(layers, **args)
