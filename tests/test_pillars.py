"""Pillarisation: the Rust core against the numpy reference, and the boundary."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from fuzzing import fuzz
from safenav import _core
from safenav.errors import ConfigError, InvalidValueError, SafenavError, ShapeError
from safenav.perception import (
    FEATURE_NAMES,
    PillarConfig,
    Pillars,
    pillarize,
    pillars_numpy,
    synthetic_os1_sweep,
)


def assert_same(got: Pillars, want: Pillars) -> None:
    for name in ("point_pillar", "point_index", "pillar_coords", "pillar_num_points"):
        a, b = getattr(got, name), getattr(want, name)
        assert a.dtype == np.uint32 and a.shape == b.shape, name
        np.testing.assert_array_equal(a, b, err_msg=name)
    assert got.point_features.dtype == np.float32
    np.testing.assert_allclose(got.point_features, want.point_features, atol=1e-5, rtol=0)
    for name in ("grid_shape", "num_points", "num_non_finite", "num_outside", "num_capped"):
        assert getattr(got, name) == getattr(want, name), name
    assert got.num_points == got.num_kept + got.num_non_finite + got.num_outside + got.num_capped


def random_sweep(n: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    points = np.empty((n, 4), dtype=np.float32)
    points[:, :2] = rng.uniform(-30, 30, (n, 2))
    points[:, 2] = rng.uniform(-4, 4, n)
    points[:, 3] = rng.uniform(0, 1, n)
    return points


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_random_sweep_matches_numpy(seed: int) -> None:
    points = random_sweep(50_000, seed)
    # Points exactly on cell edges and window borders.
    points[:4, :2] = [[-6.4, -16.0], [31.8, 0.0], [32.0, 0.0], [0.2, -0.2]]
    assert_same(pillarize(points), pillars_numpy(points))


def test_os1_sweep_matches_numpy_on_other_windows() -> None:
    points = synthetic_os1_sweep(seed=3)
    for config in [
        PillarConfig(),
        PillarConfig(x_range_m=(0.0, 51.2), y_range_m=(-25.6, 25.6), resolution_m=0.16),
        PillarConfig(z_range_m=(-2.0, 0.0), max_points_per_pillar=2),
    ]:
        got = pillarize(points, **config.as_kwargs())
        assert got.grid_shape == config.grid_shape
        assert_same(got, pillars_numpy(points, **config.as_kwargs()))
    assert got.num_capped > 0


def test_features_are_documented_offsets() -> None:
    points = synthetic_os1_sweep()
    p = pillarize(points)
    f, q = p.point_features.astype(np.float64), p.point_pillar
    np.testing.assert_array_equal(p.point_features[:, :4], points[p.point_index])
    for d in range(3):
        mean = np.bincount(q, weights=f[:, d]) / p.pillar_num_points
        np.testing.assert_allclose(f[:, 4 + d], f[:, d] - mean[q], atol=1e-5)
    centre = (p.pillar_coords[:, ::-1] + 0.5) * 0.2 + np.array(p.origin_m)
    np.testing.assert_allclose(f[:, 7:9], f[:, :2] - centre[q], atol=1e-5)
    assert len(FEATURE_NAMES) == 9
    # Pillars sorted by cell, every point in its pillar's cell.
    cell = p.pillar_coords[:, 0].astype(np.int64) * p.grid_shape[1] + p.pillar_coords[:, 1]
    assert (np.diff(cell) > 0).all()
    assert (np.abs(f[:, 7:9]) <= 0.1 + 1e-6).all()


def test_empty_sweep() -> None:
    p = pillarize(np.zeros((0, 4), dtype=np.float32))
    assert p.point_features.shape == (0, 9) and p.pillar_coords.shape == (0, 2)
    assert (p.num_points, p.num_kept, p.num_pillars) == (0, 0, 0)
    assert_same(p, pillars_numpy(np.zeros((0, 4), dtype=np.float32)))


def test_non_finite_points_are_dropped_and_counted() -> None:
    points = random_sweep(1000, 5)
    points[[3, 10, 20, 30], [0, 1, 2, 3]] = [np.nan, np.inf, -np.inf, np.nan]
    p = pillarize(points)
    assert p.num_non_finite == 4
    assert not np.isin([3, 10, 20, 30], p.point_index).any()
    assert np.isfinite(p.point_features).all()
    assert_same(p, pillars_numpy(points))


def test_wrong_inputs_raise() -> None:
    good = random_sweep(10, 0)
    for bad in [
        good.astype(np.float64),
        good[:, :3].copy(),
        good.ravel(),
        good[::2],
        good.T,
        good.tolist(),
    ]:
        with pytest.raises(ShapeError, match="points"):
            pillarize(bad)  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match="x_range_m"):
        pillarize(good, x_range_m=(-20.0, 20.1))
    with pytest.raises(InvalidValueError, match="resolution_m"):
        pillarize(good, resolution_m=-0.2)
    with pytest.raises(InvalidValueError, match="max_points_per_pillar"):
        pillarize(good, max_points_per_pillar=0)
    with pytest.raises(SafenavError):
        _core.pillarize(good, x_range_m=(1, 0), y_range_m=(0, 1), z_range_m=(0, 1), resolution_m=1)


@pytest.mark.slow
def test_ten_million_points() -> None:
    """Bounded memory: O(N) scratch, no dense (pillars, max_points, features) tensor."""
    rng = np.random.default_rng(0)
    n = 10_000_000
    points = np.empty((n, 4), dtype=np.float32)
    points[:, :2] = rng.standard_normal((n, 2), dtype=np.float32) * np.float32(12)
    points[:, 2] = rng.standard_normal(n, dtype=np.float32)
    points[:, 3] = 0.5
    p = pillarize(points)
    assert p.num_points == n and p.num_kept > n // 2
    assert int(p.pillar_num_points.sum()) == p.num_kept
    assert_same(p, pillars_numpy(points))


FUZZ = fuzz(60)
# Each value is rounded to float32 first: hypothesis rejects array elements that the
# dtype cannot represent exactly (1e-45, 3e38 and 19.8 are not float32 values).
special = st.sampled_from(
    [
        float(np.float32(v))
        for v in (np.nan, np.inf, -np.inf, 0.0, -0.0, 1e-45, 3e38, -3e38, 19.8, 20.0)
    ]
)
sweeps = hnp.arrays(
    np.float32,
    st.tuples(st.integers(0, 300), st.just(4)),
    elements=st.one_of(st.floats(-40, 40, width=32), special),
)
windows = st.fixed_dictionaries(
    {
        "x_range_m": st.sampled_from([(-20.0, 20.0), (-6.4, 32.0), (0.0, 0.4), (1.0, -1.0)]),
        "y_range_m": st.sampled_from([(-20.0, 20.0), (-16.0, 16.0), (-0.2, 0.2), (0.0, np.inf)]),
        "z_range_m": st.sampled_from([(-3.0, 3.0), (-50.0, 50.0), (0.0, 0.0), (np.nan, 1.0)]),
        "resolution_m": st.sampled_from([0.2, 0.4, 1e-30, 0.0, -0.2, np.nan, 1e30]),
        "max_points_per_pillar": st.sampled_from([None, 1, 3, 0, -1, 2**40]),
    }
)


@FUZZ
@given(points=sweeps, window=windows)
def test_fuzz_pillarize_matches_numpy_or_raises_a_safenav_error(points, window) -> None:  # type: ignore[no-untyped-def]
    """Any float32 sweep (NaN, inf, huge, subnormal, cell edges) and any window: the
    Rust core and the numpy reference agree, or both raise a SafenavError."""
    try:
        want = pillars_numpy(points, **window)
    except SafenavError as expected:
        with pytest.raises(SafenavError) as got:
            pillarize(points, **window)
        assert type(got.value) is type(expected)
        return
    got = pillarize(points, **window)
    assert_same(got, want)


@FUZZ
@given(
    points=hnp.arrays(
        st.sampled_from([np.float32, np.float64, np.int32, np.uint8, np.bool_]),
        hnp.array_shapes(min_dims=0, max_dims=3, min_side=0, max_side=6),
    )
)
def test_fuzz_wrong_arrays_raise_shape_errors(points) -> None:  # type: ignore[no-untyped-def]
    if points.dtype == np.float32 and points.ndim == 2 and points.shape[1] == 4:
        assert pillarize(points).num_points == points.shape[0]
    else:
        with pytest.raises(ShapeError, match="points"):
            pillarize(points)
