"""Evaluation metrics against independent computations: AUROC vs a brute-force pairwise
count, sigma coverage of calibrated and miscalibrated Gaussians, the baseline map fit,
and the time-block split."""

from __future__ import annotations

import numpy as np
import pytest

from safenav.errors import ConfigError, ShapeError
from safenav.perception.anomaly import auroc
from safenav.perception.dataset import CostDatasetSample
from safenav.perception.evaluation import fit_baseline_map, sigma_coverage
from safenav.perception.training import split_samples


def brute_force_auroc(scores: np.ndarray, labels: np.ndarray) -> float:
    pos, neg = scores[labels], scores[~labels]
    greater = (pos[:, None] > neg[None, :]).sum()
    ties = (pos[:, None] == neg[None, :]).sum()
    return float((greater + 0.5 * ties) / (pos.size * neg.size))


@pytest.mark.parametrize("seed", range(5))
def test_auroc_equals_the_pairwise_count(seed: int) -> None:
    rng = np.random.default_rng(seed)
    n = int(rng.integers(2, 400))
    labels = rng.random(n) < rng.uniform(0.1, 0.9)
    labels[:2] = [True, False]
    # Coarse scores: many ties, as a track layer of a few distinct values has.
    scores = np.round(rng.normal(labels * rng.uniform(0, 2), 1.0), 1)
    assert auroc(scores, labels) == pytest.approx(brute_force_auroc(scores, labels), abs=1e-12)
    assert auroc(-scores, labels) == pytest.approx(1 - brute_force_auroc(scores, labels), abs=1e-12)


def test_auroc_edge_cases() -> None:
    assert np.isnan(auroc([0.1, 0.2], [True, True]))
    assert auroc([0.0, 1.0], [False, True]) == 1.0
    assert auroc([0.5, 0.5], [False, True]) == 0.5


def test_sigma_coverage_of_a_calibrated_gaussian_is_68_and_95_percent() -> None:
    rng = np.random.default_rng(0)
    n = 200_000
    mu = rng.uniform(0, 1, n)
    sigma = rng.uniform(0.01, 0.3, n)
    labels = mu + sigma * rng.standard_normal(n)
    one, two = sigma_coverage(labels, mu, sigma)
    assert one == pytest.approx(0.6827, abs=0.005)
    assert two == pytest.approx(0.9545, abs=0.003)
    # Overconfident (sigma halved): P(|z| <= 0.5) = 0.383, P(|z| <= 1) = 0.683.
    one, two = sigma_coverage(labels, mu, sigma / 2)
    assert one == pytest.approx(0.3829, abs=0.005)
    assert two == pytest.approx(0.6827, abs=0.005)
    assert all(np.isnan(v) for v in sigma_coverage([], [], []))
    with pytest.raises(ShapeError):
        sigma_coverage([0.0], [0.0, 1.0], [1.0])


def test_baseline_map_recovers_an_affine_relation_and_the_no_cost_mean() -> None:
    rng = np.random.default_rng(1)
    stable = rng.uniform(0, 1, 5000)
    missing = rng.random(5000) < 0.2
    labels = np.where(missing, 0.7, 0.1 + 0.5 * stable) + rng.normal(0, 0.01, 5000)
    fit = fit_baseline_map(np.where(missing, 1.0, stable), missing, labels)
    assert fit.intercept == pytest.approx(0.1, abs=0.005)
    assert fit.slope == pytest.approx(0.5, abs=0.01)
    assert fit.no_cost == pytest.approx(0.7, abs=0.005)
    np.testing.assert_allclose(
        fit(np.array([0.2, 1.0]), np.array([False, True])), [0.2, 0.7], atol=0.01
    )


def _samples(times: list[float], episode: str) -> list[CostDatasetSample]:
    grid = np.zeros((2, 2), np.float32)
    return [
        CostDatasetSample(
            points=np.zeros((1, 4), np.float32),
            label_cost=grid,
            label_speed=grid,
            speed_mps=1.0,
            env_family="f",
            scenario="s",
            time_secs=t,
            episode=episode,
        )
        for t in times
    ]


def test_split_is_ordered_time_blocks_per_episode_with_gaps() -> None:
    times = [0.1 * k for k in range(101)]  # 0 .. 10 s
    samples = _samples(times, "a") + _samples(times[:51], "b")  # b: 0 .. 5 s
    split = split_samples(samples, validation_fraction=0.2, held_out_fraction=0.2, gap_secs=0.5)
    parts = [set(split.train), set(split.validation), set(split.held_out)]
    assert not (parts[0] & parts[1] or parts[0] & parts[2] or parts[1] & parts[2])
    for name, lo, hi in (("a", 0, 101), ("b", 101, 152)):
        span = samples[hi - 1].time_secs
        t = {
            k: [samples[i].time_secs for i in p if lo <= i < hi]
            for k, p in zip("tvh", parts, strict=True)
        }
        assert t["t"] and t["v"] and t["h"], name
        # Blocks in time order, each boundary followed by a gap of >= gap_secs.
        tol = 1e-9
        assert max(t["t"]) <= 0.6 * span + tol <= min(t["v"]) - 0.5 + 2 * tol
        assert max(t["v"]) <= 0.8 * span + tol <= min(t["h"]) - 0.5 + 2 * tol
    again = split_samples(samples, validation_fraction=0.2, held_out_fraction=0.2, gap_secs=0.5)
    np.testing.assert_array_equal(again.held_out, split.held_out)
    with pytest.raises(ConfigError):
        split_samples(samples, validation_fraction=0.6, held_out_fraction=0.5)
    with pytest.raises(ConfigError):
        split_samples(samples, gap_secs=-1.0)
