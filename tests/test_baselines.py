"""Elevation-map and slope baselines: analytic surfaces, the Kalman posterior, the gate,
unknown cells and bad input."""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import pytest

from safenav.costmap import Costmap
from safenav.errors import InvalidValueError, ShapeError
from safenav.perception.baselines import (
    ElevationConfig,
    ElevationCostmap,
    ElevationMap,
    SlopeCostmap,
    as_world_from_sensor,
    planar_pose,
    world_grid_around,
)

# Exact heights: no range term, so the 4 x 4 points of a cell average to its centre.
CONFIG = ElevationConfig(
    half_extent_m=8.0, resolution_m=0.2, range_std_per_m=0.0, z_range_m=(-6.0, 6.0)
)
SENSOR = np.array([[1, 0, 0, 0.3], [0, 1, 0, 0.1], [0, 0, 1, 2.0], [0, 0, 0, 1]], float)


def surface_sweep(
    height: Callable[[np.ndarray, np.ndarray], np.ndarray],
    *,
    world_from_sensor: np.ndarray = SENSOR,
    half_m: float = 5.0,
    centre_x_m: float = 0.0,
    spacing_m: float = 0.05,
) -> np.ndarray:
    """Points on `z = height(x, y)` over a world square, 4 x 4 per 0.2 m cell placed
    symmetrically about its centre, in the sensor frame."""
    ticks = np.arange(-half_m + spacing_m / 2, half_m, spacing_m)
    x, y = np.meshgrid(ticks + centre_x_m, ticks)
    world = np.stack([x.ravel(), y.ravel(), height(x, y).ravel(), np.ones(x.size)], axis=1)
    sensor = world @ np.linalg.inv(world_from_sensor).T
    sensor[:, 3] = 0.5
    return sensor.astype(np.float32)


def cell_value(costmap: Costmap, layer: str, x: float, y: float) -> float:
    x0, y0 = costmap.origin_m
    res = costmap.resolution_m
    return float(costmap.layer(layer)[int((y - y0) // res), int((x - x0) // res)])


def interior(costmap: Costmap, half_m: float = 4.5) -> np.ndarray:
    rows, cols = costmap.shape
    centres = np.array([[costmap.cell_center_m(i, j) for j in range(cols)] for i in range(rows)])
    inside: np.ndarray = (np.abs(centres[..., 0]) < half_m) & (np.abs(centres[..., 1]) < half_m)
    return inside


def test_flat_plane_costs_nothing_where_observed_and_unknown_elsewhere() -> None:
    points = surface_sweep(lambda x, y: np.zeros_like(x))
    costmap = ElevationCostmap(CONFIG).predict(points, speed_mps=3.0, world_from_sensor=SENSOR)
    stable, track = costmap.layer("stable"), costmap.layer("track")
    observed = interior(costmap, 5.0 - 1e-6)
    assert observed.sum() == 50 * 50
    assert np.abs(stable[observed]).max() < 1e-4
    assert (track[observed] == 0).all()
    assert (track[~observed] == 1).all() and (stable[~observed] == 1).all()
    assert costmap.layer_names == ["stable", "track"]
    slope = SlopeCostmap(CONFIG).predict(points, speed_mps=3.0, world_from_sensor=SENSOR)
    assert np.abs(slope.layer("stable")[observed]).max() < 1e-4


def test_twenty_degree_slope_gives_the_analytic_costs() -> None:
    theta = math.radians(20.0)
    points = surface_sweep(lambda x, y: math.tan(theta) * x)
    elevation = ElevationMap(CONFIG)
    elevation.update(points, world_from_sensor=SENSOR)
    inner = interior(elevation.costmap(), 4.5)
    terms = elevation.terms()
    np.testing.assert_allclose(terms.slope_rad[inner], theta, atol=1e-4)
    np.testing.assert_allclose(terms.roughness_m[inner], 0.0, atol=1e-4)
    # The 3 x 3 window's centres span 0.4 m along the slope.
    np.testing.assert_allclose(terms.step_m[inner], 0.4 * math.tan(theta), atol=1e-4)
    costmap = elevation.costmap()
    expected = 1.0 - ((1.0 - theta / 1.0) + 0.0 + 1.0) / 3.0  # step 0.146 m > 0.12 m
    np.testing.assert_allclose(costmap.layer("stable")[inner], expected, atol=1e-4)
    assert (costmap.layer("track")[inner] == 1).all()  # the step filter blocks it

    slope = SlopeCostmap(CONFIG).predict(points, speed_mps=1.0, world_from_sensor=SENSOR)
    np.testing.assert_allclose(slope.layer("stable")[inner], theta / math.radians(30.0), atol=1e-4)
    assert (slope.layer("track")[inner] == 0).all()


def test_slope_does_not_depend_on_the_direction_or_the_sensor_yaw() -> None:
    theta, heading = math.radians(12.0), 0.7
    yaw = 1.1
    sensor = SENSOR.copy()
    sensor[:2, :2] = [[math.cos(yaw), -math.sin(yaw)], [math.sin(yaw), math.cos(yaw)]]
    points = surface_sweep(
        lambda x, y: math.tan(theta) * (math.cos(heading) * x + math.sin(heading) * y),
        world_from_sensor=sensor,
    )
    elevation = ElevationMap(CONFIG)
    elevation.update(points, world_from_sensor=sensor)
    inner = interior(elevation.costmap(), 4.5)
    np.testing.assert_allclose(elevation.terms().slope_rad[inner], theta, atol=1e-4)


def test_a_step_of_twenty_centimetres_is_flagged_along_its_line() -> None:
    points = surface_sweep(lambda x, y: np.where(x >= 2.0, 0.2, 0.0))
    costmap = ElevationCostmap(CONFIG).predict(points, speed_mps=3.0, world_from_sensor=SENSOR)
    for y in np.arange(-4.3, 4.4, 0.6):
        for x in (1.9, 2.1):
            assert cell_value(costmap, "track", x, y) == 1.0
            assert cell_value(costmap, "stable", x, y) > 0.33
        for x in (-3.0, 1.1, 2.9, 4.1):
            assert cell_value(costmap, "track", x, y) == 0.0
            assert cell_value(costmap, "stable", x, y) < 1e-4


def test_two_measurements_fuse_to_the_analytic_posterior() -> None:
    config = ElevationConfig(half_extent_m=5.0, base_std_m=0.03, range_std_per_m=0.01)
    first = np.array([[3.0, 0.05, -1.9, 1.0]], np.float32)
    second = np.array([[3.02, 0.07, -1.84, 1.0]], np.float32)
    var1 = float(config.measurement_variance(np.linalg.norm(first[0, :3].astype(float))))
    var2 = float(config.measurement_variance(np.linalg.norm(second[0, :3].astype(float))))
    z1, z2 = 2.0 + float(first[0, 2]), 2.0 + float(second[0, 2])
    expected_h = (var1 * z2 + var2 * z1) / (var1 + var2)
    expected_var = var1 * var2 / (var1 + var2)
    sensor = np.eye(4)
    sensor[2, 3] = 2.0

    sequential = ElevationMap(config)
    sequential.update(first, world_from_sensor=sensor)
    sequential.update(second, world_from_sensor=sensor)
    one_sweep = ElevationMap(config)
    one_sweep.update(np.concatenate([second, first]), world_from_sensor=sensor)
    for elevation in (sequential, one_sweep):
        known = np.isfinite(elevation.heights_m)
        assert known.sum() == 1
        np.testing.assert_allclose(elevation.heights_m[known], expected_h, rtol=1e-9)
        np.testing.assert_allclose(elevation.variances_m2[known], expected_var, rtol=1e-9)
    assert expected_h == pytest.approx(z1 + var1 / (var1 + var2) * (z2 - z1))


def test_the_gate_resets_on_higher_and_ignores_lower_outliers() -> None:
    config = ElevationConfig(half_extent_m=5.0, range_std_per_m=0.0)
    sensor = np.eye(4)
    elevation = ElevationMap(config)
    elevation.update(np.array([[2.0, 0.1, -1.0, 0.0]], np.float32), world_from_sensor=sensor)
    elevation.update(np.array([[2.0, 0.1, -1.5, 0.0]], np.float32), world_from_sensor=sensor)
    known = np.isfinite(elevation.heights_m)
    np.testing.assert_allclose(elevation.heights_m[known], -1.0, atol=1e-6)
    elevation.update(np.array([[2.0, 0.1, -0.5, 0.0]], np.float32), world_from_sensor=sensor)
    np.testing.assert_allclose(elevation.heights_m[known], -0.5, atol=1e-6)
    np.testing.assert_allclose(elevation.variances_m2[known], 0.03**2, rtol=1e-6)
    # Within one sweep the lower point of a cell is dropped, the upper one kept.
    single = ElevationMap(config)
    single.update(np.array([[2.0, 0.1, -1.5, 0], [2.0, 0.1, -1.0, 0]], np.float32),
                  world_from_sensor=sensor)  # fmt: skip
    np.testing.assert_allclose(single.heights_m[known], -1.0, atol=1e-6)


def test_the_rolling_map_keeps_heights_at_their_world_position() -> None:
    elevation = ElevationMap(ElevationConfig(half_extent_m=4.0))
    sensor = np.eye(4)
    elevation.update(np.array([[1.1, 0.5, -1.0, 0.0]], np.float32), world_from_sensor=sensor)
    moved = sensor.copy()
    moved[:2, 3] = (1.0, -0.6)
    elevation.update(np.zeros((0, 4), np.float32), world_from_sensor=moved)
    row, col = np.argwhere(np.isfinite(elevation.heights_m))[0]
    x0, y0 = elevation.grid.origin_m
    assert x0 + col * 0.2 <= 1.1 < x0 + (col + 1) * 0.2
    assert y0 + row * 0.2 <= 0.5 < y0 + (row + 1) * 0.2
    assert np.isfinite(elevation.heights_m).sum() == 1


def test_persistent_costmap_fuses_sweeps() -> None:
    left = surface_sweep(lambda x, y: np.zeros_like(x), half_m=2.0)
    right_pose = SENSOR.copy()
    right_pose[0, 3] += 3.0
    right = surface_sweep(
        lambda x, y: np.zeros_like(x), half_m=2.0, centre_x_m=3.0, world_from_sensor=right_pose
    )
    baseline = ElevationCostmap(CONFIG, persistent=True)
    baseline.predict(left, speed_mps=1.0, world_from_sensor=SENSOR)
    costmap = baseline.predict(right, speed_mps=1.0, world_from_sensor=right_pose)
    # `left` covers the world square |x|, |y| < 2 m, `right` 1 m < x < 5 m.
    assert cell_value(costmap, "track", -1.5, 0.0) == 0.0
    assert cell_value(costmap, "track", 4.5, 0.0) == 0.0
    fresh = ElevationCostmap(CONFIG).predict(right, speed_mps=1.0, world_from_sensor=right_pose)
    assert cell_value(fresh, "track", -1.5, 0.0) == 1.0
    assert cell_value(fresh, "track", 4.5, 0.0) == 0.0


def test_bad_input_and_empty_sweeps() -> None:
    baseline = ElevationCostmap(CONFIG)
    with pytest.raises(ShapeError, match=r"\(N, 4\)"):
        baseline.predict(np.zeros((10, 3)), speed_mps=1.0, world_from_sensor=SENSOR)
    with pytest.raises(ShapeError, match="world_from_sensor"):
        baseline.predict(np.zeros((1, 4)), speed_mps=1.0, world_from_sensor=np.eye(3))
    with pytest.raises(InvalidValueError):
        as_world_from_sensor([0, 0, 0, 0, 0, 0, 0])
    empty = baseline.predict(np.zeros((0, 4)), speed_mps=1.0, world_from_sensor=SENSOR)
    assert (empty.layer("track") == 1).all() and (empty.layer("stable") == 1).all()
    points = surface_sweep(lambda x, y: np.zeros_like(x), half_m=1.0)
    points[::7, 2] = np.nan
    points[3, 0] = np.inf
    baseline.predict(points, speed_mps=1.0, world_from_sensor=SENSOR)
    stats = baseline.last_stats
    assert stats is not None
    expected_bad = len(range(0, len(points), 7)) + 1
    assert stats.num_non_finite == expected_bad
    assert stats.num_used == len(points) - expected_bad and stats.num_points == len(points)


def test_poses_and_grids() -> None:
    yaw = 0.4
    pose = [1.0, 2.0, 3.0, 0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2)]
    matrix = as_world_from_sensor(pose)
    np.testing.assert_allclose(matrix[:3, 3], [1, 2, 3])
    assert planar_pose(pose) == pytest.approx((1.0, 2.0, yaw))
    grid = world_grid_around((0.33, -0.05), half_extent_m=2.0, resolution_m=0.2)
    assert grid.shape == (20, 20)
    assert grid.origin_m == pytest.approx((-1.6, -2.0))
