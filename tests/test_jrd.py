"""The public JRD against brute-force numerical integration (numpy only)."""

from __future__ import annotations

import numpy as np
import pytest

import safenav


def renyi2_entropy_1d(density: np.ndarray, dx: float) -> float:
    return float(-np.log(np.sum(density**2) * dx))


def gaussian_1d(x: np.ndarray, mean: float, var: float) -> np.ndarray:
    return np.exp(-((x - mean) ** 2) / (2 * var)) / np.sqrt(2 * np.pi * var)


@pytest.mark.parametrize("seed", range(4))
def test_jrd_1d_matches_quadrature(seed: int) -> None:
    rng = np.random.default_rng(seed)
    members = 5
    means = rng.normal(0, 1.0, members)
    variances = rng.uniform(0.05, 1.5, members)
    x = np.linspace(-15, 15, 200_001)
    dx = float(x[1] - x[0])
    densities = [gaussian_1d(x, m, v) for m, v in zip(means, variances, strict=True)]
    mixture = np.mean(densities, axis=0)
    expected = renyi2_entropy_1d(mixture, dx) - np.mean(
        [renyi2_entropy_1d(d, dx) for d in densities]
    )
    got = safenav.jensen_renyi_divergence(
        means.reshape(members, 1, 1), variances.reshape(members, 1, 1)
    )
    assert got.shape == (1,)
    assert got[0] == pytest.approx(expected, rel=1e-4, abs=1e-5)


def test_jrd_2d_matches_quadrature() -> None:
    rng = np.random.default_rng(11)
    members = 3
    means = rng.normal(0, 0.8, (members, 2))
    variances = rng.uniform(0.1, 1.0, (members, 2))
    axis = np.linspace(-9, 9, 1201)
    gx, gy = np.meshgrid(axis, axis)
    area = float(axis[1] - axis[0]) ** 2
    densities = [
        gaussian_1d(gx, m[0], v[0]) * gaussian_1d(gy, m[1], v[1])
        for m, v in zip(means, variances, strict=True)
    ]
    mixture = np.mean(densities, axis=0)

    def h2(d: np.ndarray) -> float:
        return float(-np.log(np.sum(d**2) * area))

    expected = h2(mixture) - np.mean([h2(d) for d in densities])
    got = safenav.jensen_renyi_divergence(means[:, None, :], variances[:, None, :])
    assert got[0] == pytest.approx(expected, rel=1e-4, abs=1e-5)


def test_jrd_is_zero_for_identical_members_and_positive_otherwise() -> None:
    rng = np.random.default_rng(0)
    means = np.repeat(rng.normal(size=(1, 50, 3)), 5, axis=0)
    variances = np.repeat(rng.uniform(0.1, 2.0, size=(1, 50, 3)), 5, axis=0)
    np.testing.assert_allclose(safenav.jensen_renyi_divergence(means, variances), 0.0, atol=1e-5)
    means[0] += 1.0
    assert np.all(safenav.jensen_renyi_divergence(means, variances) > 0.01)


@pytest.mark.parametrize(
    ("means", "variances", "error", "match"),
    [
        (np.zeros((2, 3, 1)), np.ones((2, 3, 2)), safenav.ShapeError, "shape of means"),
        (np.zeros((2, 3)), np.ones((2, 3)), safenav.ShapeError, "num_members, num_points, dim"),
        (np.zeros((2, 3, 1)), np.zeros((2, 3, 1)), safenav.InvalidValueError, "variances"),
        (np.zeros((2, 3, 1)), -np.ones((2, 3, 1)), safenav.InvalidValueError, "variances"),
        (np.full((2, 3, 1), np.nan), np.ones((2, 3, 1)), safenav.InvalidValueError, "means"),
    ],
)
def test_jrd_bad_input(means, variances, error, match) -> None:
    with pytest.raises(error, match=match):
        safenav.jensen_renyi_divergence(means, variances)
