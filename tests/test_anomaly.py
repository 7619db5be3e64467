"""PU anomaly detection: AUROC on a synthetic scene with known terrain, the AUROC
function itself, the nnPU risk, and the checkpoint round trip."""

from __future__ import annotations

import itertools
from pathlib import Path

import numpy as np
import pytest
import torch

from safenav.errors import CheckpointError, ConfigError, ShapeError
from safenav.perception.anomaly import (
    FEATURE_NAMES,
    AnomalyConfig,
    AnomalyModel,
    auroc,
    cell_features,
    nnpu_risk,
)
from safenav.perception.pillars import PillarConfig, pillarize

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


def test_calibrated_track_is_the_conformal_p_value_ramp_and_flags_alpha_of_driven_cells(
    trained: Trained, tmp_path: Path
) -> None:
    model, points, _, _ = trained
    features = cell_features(points, grid=GRID).values
    # Held apart from the fit: driven cells of another scene.
    other_points, _, other_driven = synthetic_scene(seed=5)
    held_apart = cell_features(other_points, grid=GRID).values[other_driven]
    calibrated = AnomalyModel.load(model.save(tmp_path / "a.safetensors"))
    calibrated.calibrate(held_apart, false_alarm_rate=0.1)
    # Brute force: p = share of the held-apart driven cells scoring at most s.
    reference_scores = model.familiar(held_apart).astype(np.float64)
    cells = features.reshape(-1, len(FEATURE_NAMES))
    scores = model.familiar(cells).astype(np.float64)
    p = (reference_scores[None, :] <= scores[:, None]).mean(axis=1)
    expected = np.clip(1.0 - p / 0.1, 0.0, 1.0)
    np.testing.assert_allclose(calibrated.unfamiliar(cells), expected, atol=1e-6)
    # On the calibration cells themselves at most alpha is flagged (ties aside).
    flagged = float(np.mean(calibrated.unfamiliar(held_apart) > 0))
    assert flagged <= 0.1 + 1.0 / len(held_apart)
    # The ranking is kept: a less familiar cell never reads a lower track.
    order = np.argsort(scores)
    assert np.all(np.diff(calibrated.unfamiliar(cells)[order]) <= 1e-7)
    # The calibration travels with the checkpoint; an old one reads uncalibrated.
    loaded = AnomalyModel.load(calibrated.save(tmp_path / "b.safetensors"))
    assert loaded.false_alarm_rate == pytest.approx(0.1)
    np.testing.assert_array_equal(loaded.unfamiliar(cells), calibrated.unfamiliar(cells))
    np.testing.assert_allclose(
        AnomalyModel.load(tmp_path / "a.safetensors").unfamiliar(cells), 1.0 - scores, atol=1e-6
    )
    with pytest.raises(ConfigError, match="false_alarm_rate"):
        calibrated.calibrate(held_apart, false_alarm_rate=1.0)
    with pytest.raises(ShapeError):
        calibrated.calibrate(np.zeros((0, len(FEATURE_NAMES))))


def test_a_corrupt_calibration_is_a_checkpoint_error(trained: Trained, tmp_path: Path) -> None:
    model, points, _, driven = trained
    calibrated = AnomalyModel.load(model.save(tmp_path / "a.safetensors"))
    calibrated.calibrate(cell_features(points, grid=GRID).values[driven])
    tensors = calibrated.tensors()
    unsorted = dict(tensors, **{"calibration.scores": tensors["calibration.scores"][::-1].copy()})
    with pytest.raises(CheckpointError, match="calibration"):
        AnomalyModel.from_tensors(unsorted, model.config, path=tmp_path / "x")
    lone = {k: v for k, v in tensors.items() if k != "calibration.false_alarm_rate"}
    with pytest.raises(CheckpointError, match="together"):
        AnomalyModel.from_tensors(lone, model.config, path=tmp_path / "x")


def test_bad_features_raise() -> None:
    with pytest.raises(ShapeError):
        AnomalyModel.fit(np.zeros((4, 3)), np.zeros((4, 7)))
    with pytest.raises(ShapeError):
        AnomalyModel.fit(np.zeros((0, 7)), np.zeros((4, 7)))
    with pytest.raises(ShapeError):
        cell_features(np.zeros((5, 3)), grid=GRID)


def reference_cell_features(points: np.ndarray, grid: PillarConfig) -> np.ndarray:
    """The former float64 per-point implementation (`cell_features` and the plane fit
    of `baselines.surface_terms` before they went float32 / per-cell), kept as the
    reference: `(rows, cols, 7)` float64."""
    rows, cols = grid.grid_shape
    res = float(grid.resolution_m)
    x0, y0 = grid.origin_m
    xyz = points[np.isfinite(points).all(axis=1), :3].astype(np.float64)
    col, row, z = np.floor((xyz[:, 0] - x0) / res), np.floor((xyz[:, 1] - y0) / res), xyz[:, 2]
    inside = (col >= 0) & (col < cols) & (row >= 0) & (row < rows)
    inside &= (z >= grid.z_range_m[0]) & (z < grid.z_range_m[1])
    cell = (row[inside] * cols + col[inside]).astype(np.int64)
    z = z[inside]
    size = rows * cols
    count = np.bincount(cell, minlength=size).astype(np.float64)
    observed = count > 0
    mean = np.bincount(cell, weights=z, minlength=size) / np.maximum(count, 1.0)
    second = np.bincount(cell, weights=(z - mean[cell]) ** 2, minlength=size)
    top, bottom = np.full(size, -np.inf), np.full(size, np.inf)
    np.maximum.at(top, cell, z)
    np.minimum.at(bottom, cell, z)
    height = np.where(observed, top, np.nan).reshape(rows, cols)
    # The 3 x 3 plane fit, one cell at a time (lstsq on the known neighbours).
    slope, rough, step = (np.full((rows, cols), np.nan) for _ in range(3))
    for i, j in itertools.product(range(rows), range(cols)):
        if not np.isfinite(height[i, j]):
            continue
        window = [
            (dj * res, di * res, height[i + di, j + dj])
            for di, dj in itertools.product((-1, 0, 1), repeat=2)
            if 0 <= i + di < rows and 0 <= j + dj < cols and np.isfinite(height[i + di, j + dj])
        ]
        w = np.array(window)
        step[i, j] = w[:, 2].max() - w[:, 2].min()
        design = np.c_[np.ones(len(w)), w[:, :2]]
        centred = w[:, :2] - w[:, :2].mean(axis=0)
        if len(w) < 3 or np.linalg.det(centred.T @ centred) <= 1e-6 * res**4:
            continue
        coef, *_ = np.linalg.lstsq(design, w[:, 2], rcond=None)
        slope[i, j] = np.arctan(np.hypot(coef[1], coef[2]))
        rough[i, j] = np.sqrt(np.mean((w[:, 2] - design @ coef) ** 2))
    features = np.stack(
        [
            mean,
            np.sqrt(second / np.maximum(count, 1.0)),
            np.where(observed, top - bottom, 0.0),
            slope.reshape(-1),
            rough.reshape(-1),
            step.reshape(-1),
            np.log1p(count),
        ],
        axis=1,
    )
    features = np.where(observed[:, None] & np.isfinite(features), features, 0.0)
    return features.reshape(rows, cols, len(FEATURE_NAMES))


def test_float32_per_cell_features_match_the_float64_per_point_reference() -> None:
    """Features agree with the float64 brute force to 2e-5 (m, rad; log count
    exactly): a sloped, bumpy scene with holes, NaN rows and points outside the
    window. Points are kept >= 1e-4 m from cell edges, where float32 and float64
    binning could disagree (documented in `cell_features`)."""
    grid = PillarConfig(x_range_m=(-2.0, 2.0), y_range_m=(-1.6, 2.0))
    rng = np.random.default_rng(3)
    n = 6000
    x = rng.uniform(-2.4, 2.4, n)
    y = rng.uniform(-2.0, 2.4, n)
    # Away from the cell edges (float32 binning); bigger offsets also push z out.
    frac_x, frac_y = np.modf((x + 2.0) / 0.2)[0], np.modf((y + 1.6) / 0.2)[0]
    keep = (np.abs(frac_x - 0.5) < 0.49) & (np.abs(frac_y - 0.5) < 0.49)
    keep &= ~((np.abs(x - 0.7) < 0.5) & (np.abs(y) < 0.5))  # a hole
    x, y = x[keep], y[keep]
    z = -1.8 + 0.3 * x - 0.1 * y + 0.2 * np.sin(3 * x * y) + rng.normal(0, 0.02, x.size)
    points = np.stack([x, y, z, rng.uniform(0, 1, x.size)], axis=1).astype(np.float32)
    points[::97, 2] = np.nan
    points[::89, 2] = 40.0  # above the z window
    got = cell_features(points, grid=grid)
    want = reference_cell_features(points, grid)
    assert got.values.dtype == np.float32
    assert not got.observed.all() and got.observed.sum() > 300
    np.testing.assert_array_equal(got.observed, want[..., 6] > 0)
    np.testing.assert_allclose(got.values, want, rtol=0, atol=2e-5)
    assert got.stats.num_used == round(float(np.expm1(want[..., 6]).sum()))


def test_features_bin_points_into_the_network_pillars() -> None:
    """Points on and next to cell edges land in `pillarize`'s cells (bit for bit)."""
    rng = np.random.default_rng(5)
    edges = (-8.0 + 0.2 * np.arange(81)).astype(np.float32)
    # Edges and their float32 neighbours a few ulps away, where binning in float64
    # (or with a divide) would disagree.
    near, down, up = [edges], edges, edges
    for _ in range(3):
        down, up = np.nextafter(down, np.float32(-9)), np.nextafter(up, np.float32(9))
        near += [down, up]
    candidates = np.concatenate(near)
    x = rng.choice(candidates, 4000)
    y = rng.choice(candidates, 4000)
    z = rng.uniform(-2.0, 0.0, 4000)
    points = np.stack([x, y, z, np.zeros(4000)], axis=1).astype(np.float32)
    counts = np.zeros(GRID.grid_shape)
    pillars = pillarize(points, **GRID.as_kwargs())
    rows, cols = pillars.pillar_coords.astype(np.int64).T
    counts[rows, cols] = pillars.pillar_num_points
    features = cell_features(points, grid=GRID)
    assert features.stats.num_used == pillars.num_kept
    np.testing.assert_array_equal(np.expm1(features.values[..., 6]).round(), counts)
