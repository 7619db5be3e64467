"""PU anomaly detection: AUROC on a synthetic scene with known terrain, the AUROC
function itself, the nnPU risk, and the checkpoint round trip."""

from __future__ import annotations

import itertools
from pathlib import Path

import numpy as np
import pytest
import torch

from safenav.errors import CheckpointError, ShapeError
from safenav.perception.anomaly import (
    FEATURE_NAMES,
    AnomalyConfig,
    AnomalyModel,
    auroc,
    cell_features,
    nnpu_risk,
)
from safenav.perception.pillars import PillarConfig

Trained = tuple[AnomalyModel, np.ndarray, np.ndarray, np.ndarray]
GRID = PillarConfig(x_range_m=(-8.0, 8.0), y_range_m=(-8.0, 8.0))
GROUND_Z = -1.9


def synthetic_scene(seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A sweep over flat ground with a rough patch and a wall; returns the points
    `(N, 4)`, the per-cell truth `(rows, cols)` (0 flat, 1 rough, 2 wall) and the
    driven-strip mask (flat cells with |y| < 1 m)."""
    rng = np.random.default_rng(seed)
    rows, cols = GRID.grid_shape
    res = GRID.resolution_m
    j, i = np.meshgrid(np.arange(cols), np.arange(rows))
    cx, cy = GRID.origin_m[0] + (j + 0.5) * res, GRID.origin_m[1] + (i + 0.5) * res
    truth = np.zeros((rows, cols), np.int64)
    truth[(cx > 3.0) & (cx < 7.0) & (cy > -6.0) & (cy < -2.0)] = 1
    truth[(cx > 5.0) & (cx < 5.4) & (cy > 2.0) & (cy < 6.0)] = 2
    bumps = rng.uniform(-0.15, 0.15, size=(rows, cols))
    chunks = []
    for (r, c), kind in np.ndenumerate(truth):
        n = 24 if kind == 2 else 6
        x = GRID.origin_m[0] + (c + rng.uniform(0, 1, n)) * res
        y = GRID.origin_m[1] + (r + rng.uniform(0, 1, n)) * res
        if kind == 0:
            z = GROUND_Z + rng.normal(0, 0.01, n)
        elif kind == 1:
            z = GROUND_Z + bumps[r, c] + rng.normal(0, 0.05, n)
        else:
            z = GROUND_Z + rng.uniform(0.0, 1.2, n)
        chunks.append(np.stack([x, y, z, rng.uniform(0, 1, n)], axis=1))
    driven = (truth == 0) & (np.abs(cy) < 1.0)
    return np.concatenate(chunks).astype(np.float32), truth, driven


@pytest.fixture(scope="module")
def trained() -> Trained:
    points, truth, driven = synthetic_scene()
    features = cell_features(points, grid=GRID)
    assert features.observed.all()
    unlabeled = ~driven
    prior = float((truth[unlabeled] == 0).mean())
    model = AnomalyModel.fit(
        features.values[driven],
        features.values[unlabeled],
        config=AnomalyConfig(class_prior=prior, num_steps=300, seed=1),
    )
    return model, points, truth, driven


def test_auroc_matches_the_pairwise_definition() -> None:
    rng = np.random.default_rng(0)
    scores = rng.integers(0, 5, 40).astype(float)  # many ties
    labels = rng.integers(0, 2, 40)
    pairs = [
        1.0 if p > n else 0.5 if p == n else 0.0
        for p, n in itertools.product(scores[labels == 1], scores[labels == 0])
    ]
    assert auroc(scores, labels) == pytest.approx(np.mean(pairs))
    assert auroc([0.1, 0.9], [0, 1]) == 1.0
    assert auroc([0.9, 0.1], [0, 1]) == 0.0
    assert np.isnan(auroc([0.1, 0.2], [1, 1]))


def test_walls_and_rough_cells_are_unfamiliar_flat_cells_familiar(trained: Trained) -> None:
    model, points, truth, driven = trained
    track, stats = model.track_layer(points, grid=GRID)
    assert track.shape == truth.shape and stats.num_used == len(points)
    unlabeled = ~driven
    score = auroc(track[unlabeled], truth[unlabeled] > 0)
    assert score > 0.9, score
    assert auroc(track[unlabeled], truth[unlabeled] == 2) > 0.95
    assert np.median(track[truth == 0]) < 0.5 < np.median(track[truth > 0])
    assert model.history[-1] < model.history[0]


def test_unobserved_cells_are_unfamiliar(trained: Trained) -> None:
    model, points, _, _ = trained
    keep = points[:, 0] < 0.0
    track, _ = model.track_layer(points[keep], grid=GRID)
    cols = GRID.grid_shape[1]
    assert (track[:, cols // 2 + 1 :] == 1.0).all()
    assert (track[:, : cols // 2 - 1] < 1.0).any()


def test_nnpu_risk_is_non_negative_and_switches_to_the_corrective_step() -> None:
    p = torch.tensor([5.0, 6.0])
    u = torch.tensor([-1.0, -1.0, -1.0])  # fewer "negatives" than the prior allows
    risk, objective = nnpu_risk(p, u, class_prior=0.9)
    sig = torch.sigmoid
    negative = sig(u).mean() - 0.9 * sig(p).mean()
    assert float(negative) < 0
    assert float(risk) == pytest.approx(float(0.9 * sig(-p).mean()))
    assert float(objective) == pytest.approx(float(-negative))
    risk, objective = nnpu_risk(torch.tensor([3.0]), torch.tensor([3.0]), class_prior=0.3)
    assert float(objective) == pytest.approx(float(risk))


def test_checkpoint_round_trip_and_corruption(tmp_path: Path, trained: Trained) -> None:
    model, points, _, _ = trained
    path = model.save(tmp_path / "anomaly.safetensors", extra={"note": "test"})
    loaded = AnomalyModel.load(path)
    assert loaded.config == model.config
    features = cell_features(points, grid=GRID).values.reshape(-1, len(FEATURE_NAMES))
    np.testing.assert_array_equal(loaded.unfamiliar(features), model.unfamiliar(features))
    assert not list(tmp_path.glob(".*.tmp"))

    data = bytearray(path.read_bytes())
    corrupted = tmp_path / "corrupted.safetensors"
    data[-3] ^= 0xFF
    corrupted.write_bytes(bytes(data))
    with pytest.raises(CheckpointError, match="sha256"):
        AnomalyModel.load(corrupted)
    truncated = tmp_path / "truncated.safetensors"
    truncated.write_bytes(path.read_bytes()[:-40])
    with pytest.raises(CheckpointError):
        AnomalyModel.load(truncated)
    garbage = tmp_path / "garbage.safetensors"
    garbage.write_bytes(b"not a checkpoint")
    with pytest.raises(CheckpointError):
        AnomalyModel.load(garbage)
    with pytest.raises(FileNotFoundError):
        AnomalyModel.load(tmp_path / "missing.safetensors")


def test_bad_features_raise() -> None:
    with pytest.raises(ShapeError):
        AnomalyModel.fit(np.zeros((4, 3)), np.zeros((4, 7)))
    with pytest.raises(ShapeError):
        AnomalyModel.fit(np.zeros((0, 7)), np.zeros((4, 7)))
    with pytest.raises(ShapeError):
        cell_features(np.zeros((5, 3)), grid=GRID)
