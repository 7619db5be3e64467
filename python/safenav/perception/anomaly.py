"""Unfamiliar-terrain detection by positive-unlabeled learning (Seo et al., ScaTE-like;
REFERENCE §5): cells the vehicle drove over are positive, every other observed cell is
unlabeled; a small classifier on per-cell geometry, trained with the non-negative PU
risk (nnPU, Kiryo et al. 2017), scores how much a cell looks like driven terrain.
Cells with no points read 1 in the `track` layer (nothing seen).

Per-cell features (`FEATURE_NAMES`) from one sweep, in the sweep's own (sensor) grid:
the cell's mean, std and `max - min` of point z, the slope and plane-residual
roughness of a least-squares plane over the 3 x 3 window of cell-top heights, the
window's step (`max - min` of cell-top heights) and `log(1 + point count)`.

The nnPU risk with the sigmoid loss `l(z, y) = sigmoid(-y z)` and class prior `pi`
(the share of positives among the unlabeled cells):
`R = pi E_p[l(g, +1)] + max(0, E_u[l(g, -1)] - pi E_p[l(g, -1)])`; when the negative
part drops below `-beta` the step instead descends `-gamma` times it (Kiryo et al.'s
Algorithm 1), which stops the flexible model from overfitting the positives. The score
`s = sigmoid(g)` ranks cells; it is not a calibrated probability.

**Calibration (the `track` layer).** Uncalibrated, `track = 1 - s`. On the shipped
model that put `track` near 0.5 on much ordinary ground: half of the driven cells of
the validation drives score above 0.9998, but 5 % score below 0.68 and 1 % below 0.03
(`results/pretrain/manifest.json`), so a controller weighing `track` steered around
terrain like what it had driven, towards banks.
`calibrate` keeps the sorted scores of driven cells held apart from the fit (the
validation drives) and turns a cell's score into a conformal p-value, `p` = the share
of those cells that score at most `s`; `track = clip(1 - p / alpha, 0, 1)`. A cell as
familiar as the driven cells' `alpha` quantile or more reads 0, so at most a share
`alpha` (`false_alarm_rate`, default 0.05) of terrain like the driven terrain is
flagged at all, and a cell less familiar than every driven cell reads 1. More than
4096 scores are kept as 4096 quantiles.

Checkpoints: one safetensors file (float32 tensors, JSON metadata, a sha256 of the
tensors), written atomically; `AnomalyModel.load` raises `CheckpointError` for a
truncated, corrupted or foreign file.
"""

from __future__ import annotations

import dataclasses
import itertools
import json
import math
import os
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import torch
from torch import Tensor, nn

from safenav import _core
from safenav._conv import as_f32
from safenav.errors import CheckpointError, ConfigError, ShapeError
from safenav.io import config_from, decoded_field, load_safetensors, save_safetensors
from safenav.perception.baselines import SweepStats, surface_terms
from safenav.perception.pillars import PillarConfig

__all__ = [
    "FEATURE_NAMES",
    "AnomalyConfig",
    "AnomalyModel",
    "CellFeatures",
    "auroc",
    "cell_features",
    "nnpu_risk",
]

FEATURE_NAMES: tuple[str, ...] = (
    "mean_z_m",
    "std_z_m",
    "cell_step_m",
    "slope_rad",
    "roughness_m",
    "window_step_m",
    "log_count",
)
NUM_CELL_FEATURES = len(FEATURE_NAMES)
KIND = "safenav.anomaly"
FORMAT_VERSION = "1"
_SCORES, _ALPHA = "calibration.scores", "calibration.false_alarm_rate"
_CALIBRATION_SCORES = 4096

_F32 = npt.NDArray[np.float32]
_F64 = npt.NDArray[np.float64]
_BOOL = npt.NDArray[np.bool_]


@dataclass(frozen=True, eq=False)
class CellFeatures:
    """`values` `(rows, cols, 7)` float32 (`FEATURE_NAMES`; 0 where unobserved),
    `observed` `(rows, cols)` bool (cells with at least one point), and the sweep's
    point accounting."""

    values: _F32
    observed: _BOOL
    stats: SweepStats


_CHUNK_POINTS = 1 << 20
"""Points per pass of `cell_features`: its per-point scratch (~20 bytes a point) is
bounded by this, whatever the sweep's size."""


def cell_features(
    points: Any, *, grid: PillarConfig | None = None, window_cells: int = 3
) -> CellFeatures:
    """Per-cell geometric features of one sweep `(N, 4)` on `grid` (its frame; the
    `PillarConfig` window and z range). NaN / inf points are dropped and counted.

    Points are binned exactly as `pillarize` bins them (float32, the pillar module's
    cell convention), so track cells are the network's pillars, in chunks of
    `_CHUNK_POINTS`, each reduced to per-cell sums (count, z, z^2 in float64), max and
    min; the window terms then run on the grid (`surface_terms`, float32). Against
    the former float64 per-point computation the features agree to 2e-5 (m, rad;
    tests/test_anomaly.py), except that a point within float32 rounding (~4e-6 m) of
    a cell edge may fall in the neighbouring cell.

    Raises:
        ShapeError: `points` is not `(N, 4)`.
    """
    grid = PillarConfig() if grid is None else grid
    sweep = as_f32("points", points, (None, 4), describe="(N, 4) [x_m, y_m, z_m, intensity]")
    num_non_finite = 0
    rows, cols = grid.grid_shape
    size = rows * cols
    res = np.float32(grid.resolution_m)
    inv_res = np.float32(1.0) / res
    x0, y0 = (np.float32(v) for v in grid.origin_m)
    z_low, z_high = (np.float32(v) for v in grid.z_range_m)
    # Sums of z about the window's middle keep E[z^2] - E[z]^2 well conditioned.
    z_shift = 0.5 * (float(z_low) + float(z_high))
    count = np.zeros(size, np.float64)
    total = np.zeros(size, np.float64)
    total_sq = np.zeros(size, np.float64)
    top = np.full(size, -np.inf, np.float32)
    bottom = np.full(size, np.inf, np.float32)
    num_used = 0
    for begin in range(0, sweep.shape[0], _CHUNK_POINTS):
        chunk = sweep[begin : begin + _CHUNK_POINTS]
        # `pillarize`'s cell: a truncating cast is the floor once u, v >= 0.
        # Non-finite rows are counted here, chunk by chunk, not compacted out first
        # (a copy of the sweep); the uint32 view tests a row's 4 finite flags at once.
        finite = np.isfinite(chunk).view(np.uint32)[:, 0] == 0x01010101
        num_non_finite += int(finite.size - np.count_nonzero(finite))
        with np.errstate(invalid="ignore", over="ignore"):
            col = (chunk[:, 0] - x0) * inv_res
            row = (chunk[:, 1] - y0) * inv_res
            z = chunk[:, 2]
            inside = finite & (col >= 0) & (col < np.float32(cols))
            inside &= (row >= 0) & (row < np.float32(rows)) & (z >= z_low) & (z < z_high)
        cell = row[inside].astype(np.intp) * cols + col[inside].astype(np.intp)
        z = z[inside]
        num_used += int(cell.size)
        shifted = z.astype(np.float64) - z_shift
        count += np.bincount(cell, minlength=size)
        total += np.bincount(cell, weights=shifted, minlength=size)
        total_sq += np.bincount(cell, weights=shifted * shifted, minlength=size)
        np.maximum.at(top, cell, z)
        np.minimum.at(bottom, cell, z)
    observed = count > 0
    safe = np.maximum(count, 1.0)
    mean = total / safe
    variance = np.maximum(total_sq / safe - mean * mean, 0.0)
    heights = np.where(observed, top, np.float32(np.nan)).reshape(rows, cols)
    terms = surface_terms(heights, resolution_m=float(res), window_cells=window_cells)
    features = np.zeros((size, NUM_CELL_FEATURES), np.float32)
    features[:, 0] = mean + z_shift
    features[:, 1] = np.sqrt(variance)
    features[:, 2] = np.where(observed, top - bottom, 0.0)
    features[:, 3] = terms.slope_rad.reshape(-1)
    features[:, 4] = terms.roughness_m.reshape(-1)
    features[:, 5] = terms.step_m.reshape(-1)
    features[:, 6] = np.log1p(count)
    # Slope / roughness need 3 known neighbours; an isolated cell reads as flat there.
    features[~(observed[:, None] & np.isfinite(features))] = 0.0
    stats = SweepStats(
        num_points=int(sweep.shape[0]),
        num_non_finite=num_non_finite,
        num_outside=int(sweep.shape[0]) - num_non_finite - num_used,
        num_used=num_used,
    )
    return CellFeatures(
        values=features.reshape(rows, cols, NUM_CELL_FEATURES),
        observed=observed.reshape(rows, cols),
        stats=stats,
    )


def auroc(scores: Any, labels: Any) -> float:
    """Area under the ROC curve of `scores` `(N,)` for binary `labels` `(N,)` (1 =
    positive): the Mann-Whitney probability that a positive outscores a negative,
    ties counting one half. NaN if either class is empty."""
    s = np.asarray(scores, dtype=np.float64).reshape(-1)
    y = np.asarray(labels).reshape(-1).astype(bool)
    if s.shape != y.shape:
        raise ShapeError(f"scores/labels: expected one shape, got {s.shape} and {y.shape}")
    num_pos, num_neg = int(y.sum()), int((~y).sum())
    if num_pos == 0 or num_neg == 0:
        return float("nan")
    order = np.argsort(s, kind="stable")
    sorted_s = s[order]
    ranks = np.empty(s.size)
    # Average ranks (1-based) over ties.
    boundaries = np.r_[0, np.flatnonzero(np.diff(sorted_s)) + 1, s.size]
    for start, stop in itertools.pairwise(boundaries):
        ranks[order[start:stop]] = 0.5 * (start + 1 + stop)
    u = ranks[y].sum() - num_pos * (num_pos + 1) / 2
    return float(u / (num_pos * num_neg))


def nnpu_risk(
    positive_logits: Tensor,
    unlabeled_logits: Tensor,
    *,
    class_prior: float,
    beta: float = 0.0,
    gamma: float = 1.0,
) -> tuple[Tensor, Tensor]:
    """`(risk, objective)`: the nnPU risk (sigmoid loss) and what to descend, which
    is `-gamma * (negative part)` when the negative part is below `-beta` (Kiryo et
    al.), else the risk itself."""
    risk_positive = class_prior * torch.sigmoid(-positive_logits).mean()
    negative = (
        torch.sigmoid(unlabeled_logits).mean() - class_prior * torch.sigmoid(positive_logits).mean()
    )
    risk = risk_positive + torch.clamp(negative, min=0.0)
    objective = -gamma * negative if bool(negative < -beta) else risk_positive + negative
    return risk, objective


@dataclass(frozen=True)
class AnomalyConfig:
    """Classifier and training settings. `hidden_units = 0` is logistic regression;
    `class_prior` is the share of familiar cells among the unlabeled ones."""

    hidden_units: int = 16
    class_prior: float = 0.5
    num_steps: int = 400
    batch_size: int = 1024
    learning_rate: float = 1e-2
    weight_decay: float = 1e-4
    beta: float = 0.0
    gamma: float = 1.0
    window_cells: int = 3
    seed: int = 0

    def __post_init__(self) -> None:
        if not 0.0 < self.class_prior < 1.0:
            raise ConfigError(f"class_prior: must be in (0, 1), got {self.class_prior}")
        if self.hidden_units < 0 or self.num_steps < 0 or self.batch_size < 1:
            raise ConfigError(
                "hidden_units, num_steps must be >= 0 and batch_size >= 1, got "
                f"{self.hidden_units}, {self.num_steps}, {self.batch_size}"
            )
        if self.window_cells < 3 or self.window_cells % 2 == 0:
            raise ConfigError(f"window_cells: must be odd and >= 3, got {self.window_cells}")


class _Classifier(nn.Module):
    feature_mean: Tensor
    feature_std: Tensor

    def __init__(self, hidden_units: int) -> None:
        super().__init__()
        if hidden_units > 0:
            self.net: nn.Module = nn.Sequential(
                nn.Linear(NUM_CELL_FEATURES, hidden_units),
                nn.ReLU(),
                nn.Linear(hidden_units, 1),
            )
        else:
            self.net = nn.Linear(NUM_CELL_FEATURES, 1)
        self.register_buffer("feature_mean", torch.zeros(NUM_CELL_FEATURES))
        self.register_buffer("feature_std", torch.ones(NUM_CELL_FEATURES))

    def forward(self, features: Tensor) -> Tensor:
        """`(N, 7)` -> logits `(N,)` (positive: familiar)."""
        out: Tensor = self.net((features - self.feature_mean) / self.feature_std)
        return out[:, 0]


def _features(name: str, value: Any) -> Tensor:
    array = np.asarray(value, dtype=np.float32)
    if array.ndim != 2 or array.shape[1] != NUM_CELL_FEATURES:
        raise ShapeError(f"{name}: expected shape (N, {NUM_CELL_FEATURES}), got {array.shape}")
    if not np.isfinite(array).all():
        raise ShapeError(f"{name}: must be finite")
    return torch.from_numpy(np.ascontiguousarray(array))


class AnomalyModel:
    """The PU classifier: `fit` on positive and unlabeled cell features, then
    `unfamiliar(features)` or `track_layer(points)`."""

    def __init__(self, config: AnomalyConfig | None = None) -> None:
        self.config = AnomalyConfig() if config is None else config
        torch.manual_seed(self.config.seed)
        self._classifier = _Classifier(self.config.hidden_units).eval()
        self.history: list[float] = []
        """The nnPU risk at each training step."""
        self.calibration: _F32 | None = None
        """Sorted `p(familiar)` of held-apart driven cells (module docs), or None."""
        self.false_alarm_rate: float | None = None
        """`alpha` of the calibration, or None."""

    @classmethod
    def fit(
        cls, positive: Any, unlabeled: Any, *, config: AnomalyConfig | None = None
    ) -> AnomalyModel:
        """Trains on positive `(P, 7)` and unlabeled `(U, 7)` cell features (e.g.
        `CellFeatures.values[mask]`): Adam on mini-batches drawn from both sets."""
        model = cls(config)
        cfg = model.config
        xp, xu = _features("positive", positive), _features("unlabeled", unlabeled)
        if xp.shape[0] == 0 or xu.shape[0] == 0:
            raise ShapeError("positive/unlabeled: need at least one cell of each")
        classifier = model._classifier
        both = torch.cat([xp, xu])
        classifier.feature_mean.copy_(both.mean(dim=0))
        if both.shape[0] > 1:
            classifier.feature_std.copy_(both.std(dim=0).clamp_min(1e-6))
        generator = torch.Generator().manual_seed(cfg.seed)
        optimiser = torch.optim.Adam(
            classifier.parameters(), lr=cfg.learning_rate, weight_decay=cfg.weight_decay
        )
        classifier.train()
        # A tiny model: thread hand-offs cost more than they save, and on a busy
        # machine far more, so it trains on one thread (restored afterwards).
        threads = torch.get_num_threads()
        torch.set_num_threads(1)
        try:
            model._train(xp, xu, generator, optimiser)
        finally:
            torch.set_num_threads(threads)
        classifier.eval()
        return model

    def _train(
        self, xp: Tensor, xu: Tensor, generator: torch.Generator, optimiser: torch.optim.Optimizer
    ) -> None:
        cfg, classifier = self.config, self._classifier
        for _ in range(cfg.num_steps):
            bp = torch.randint(
                0, xp.shape[0], (min(cfg.batch_size, xp.shape[0]),), generator=generator
            )
            bu = torch.randint(
                0, xu.shape[0], (min(cfg.batch_size, xu.shape[0]),), generator=generator
            )
            risk, objective = nnpu_risk(
                classifier(xp[bp]),
                classifier(xu[bu]),
                class_prior=cfg.class_prior,
                beta=cfg.beta,
                gamma=cfg.gamma,
            )
            optimiser.zero_grad()
            objective.backward()  # type: ignore[no-untyped-call]
            optimiser.step()
            self.history.append(float(risk.detach()))

    def familiar(self, features: Any) -> _F32:
        """`p(familiar)` `(N,)` float32 of cell features `(N, 7)`."""
        x = _features("features", features)
        with torch.no_grad():
            return torch.sigmoid(self._classifier(x)).numpy().astype(np.float32)

    def calibrate(self, positive: Any, *, false_alarm_rate: float = 0.05) -> None:
        """Calibrates `unfamiliar` on the features `(P, 7)` of driven cells that the
        model was not fitted on (module docs)."""
        if not (isinstance(false_alarm_rate, int | float) and 0.0 < false_alarm_rate < 1.0):
            raise ConfigError(f"false_alarm_rate: must be in (0, 1), got {false_alarm_rate!r}")
        scores = np.sort(self.familiar(positive))
        if scores.size == 0:
            raise ShapeError("positive: need at least one driven cell to calibrate on")
        if scores.size > _CALIBRATION_SCORES:
            scores = np.quantile(scores, np.linspace(0.0, 1.0, _CALIBRATION_SCORES))
        self.calibration = np.ascontiguousarray(scores, dtype=np.float32)
        # float32 as the checkpoint stores it, so a loaded model reads the same.
        self.false_alarm_rate = float(np.float32(false_alarm_rate))

    def unfamiliar(self, features: Any) -> _F32:
        """The `track` value `(N,)` float32 of cell features `(N, 7)`: calibrated
        (module docs), else `1 - p(familiar)`."""
        familiar = self.familiar(features)
        if self.calibration is None or self.false_alarm_rate is None:
            return np.asarray(1.0 - familiar, dtype=np.float32)
        p = np.searchsorted(self.calibration, familiar, side="right") / self.calibration.size
        return np.clip(1.0 - p / self.false_alarm_rate, 0.0, 1.0).astype(np.float32)

    def track_layer(
        self, points: Any, *, grid: PillarConfig | None = None
    ) -> tuple[_F32, SweepStats]:
        """The `(rows, cols)` unfamiliar-terrain probability of one sweep on `grid`
        (unobserved cells: 1) and the sweep's point accounting."""
        track, _, stats = self.track_layer_observed(points, grid=grid)
        return track, stats

    def track_layer_observed(
        self, points: Any, *, grid: PillarConfig | None = None
    ) -> tuple[_F32, npt.NDArray[np.bool_], SweepStats]:
        """`track_layer` with the `(rows, cols)` mask of the cells it observed (the
        others read 1 for want of points, not because they look unfamiliar)."""
        features = cell_features(points, grid=grid, window_cells=self.config.window_cells)
        rows, cols = features.observed.shape
        out = np.ones(rows * cols, dtype=np.float32)
        observed = features.observed.reshape(-1)
        if observed.any():
            out[observed] = self.unfamiliar(
                features.values.reshape(-1, NUM_CELL_FEATURES)[observed]
            )
        return out.reshape(rows, cols), features.observed.copy(), features.stats

    # Checkpoints ------------------------------------------------------------------

    def tensors(self) -> dict[str, npt.NDArray[np.float32]]:
        """The classifier's state dict as float32 numpy arrays, and the calibration
        (`calibration.scores`, `calibration.false_alarm_rate`) where there is one."""
        out = {
            name: np.ascontiguousarray(value.detach().cpu().numpy(), dtype=np.float32)
            for name, value in self._classifier.state_dict().items()
        }
        if self.calibration is not None and self.false_alarm_rate is not None:
            out[_SCORES] = self.calibration.copy()
            out[_ALPHA] = np.array([self.false_alarm_rate], np.float32)
        return out

    @classmethod
    def from_tensors(
        cls, tensors: Mapping[str, npt.NDArray[Any]], config: AnomalyConfig, *, path: Path
    ) -> AnomalyModel:
        model = cls(config)
        tensors = dict(tensors)
        # Absent from checkpoints written before calibration: those read uncalibrated.
        scores, alpha = tensors.pop(_SCORES, None), tensors.pop(_ALPHA, None)
        if (scores is None) != (alpha is None):
            raise CheckpointError(f"{path}: {_SCORES} and {_ALPHA} come together")
        if scores is not None and alpha is not None:
            scores = np.asarray(scores, np.float32)
            rate = float(np.asarray(alpha).reshape(-1)[0]) if np.size(alpha) == 1 else math.nan
            if (
                scores.ndim != 1
                or scores.size == 0
                or not np.isfinite(scores).all()
                or np.any(np.diff(scores) < 0)
                or not 0.0 < rate < 1.0
            ):
                raise CheckpointError(
                    f"{path}: invalid anomaly calibration (sorted finite scores and a "
                    "false-alarm rate in (0, 1) expected)"
                )
            model.calibration, model.false_alarm_rate = scores, rate
        state = model._classifier.state_dict()
        if set(tensors) != set(state) or any(
            tuple(tensors[name].shape) != tuple(state[name].shape) for name in state
        ):
            raise CheckpointError(
                f"{path}: anomaly tensors {sorted((k, v.shape) for k, v in tensors.items())} "
                f"do not match the config {config}"
            )
        model._classifier.load_state_dict(
            {name: torch.from_numpy(np.array(value)) for name, value in tensors.items()}
        )
        model._classifier.eval()
        return model

    def save(self, path: str | os.PathLike[str], *, extra: Mapping[str, Any] | None = None) -> Path:
        """Writes the model atomically to a safetensors file; returns `path`."""
        tensors = self.tensors()
        metadata = {
            "kind": KIND,
            "format_version": FORMAT_VERSION,
            "safenav_version": _core.__version__,
            "config": _json(dataclasses.asdict(self.config), name="config"),
            "feature_names": _json(list(FEATURE_NAMES), name="feature_names"),
            "extra": _json(None if extra is None else dict(extra), name="extra"),
        }
        return save_safetensors(path, tensors, metadata)

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> AnomalyModel:
        """Reads a model written by `save`.

        Raises:
            FileNotFoundError: no file; CheckpointError: truncated, corrupted, not an
                anomaly model, or an unknown format version.
        """
        tensors, metadata, where = load_safetensors(path, kind=KIND, format_version=FORMAT_VERSION)
        names = decoded_field(metadata, "feature_names", path=where)
        if names != list(FEATURE_NAMES):
            raise CheckpointError(f"{where}: feature names {names} are not {list(FEATURE_NAMES)}")
        config = config_from(
            AnomalyConfig, decoded_field(metadata, "config", path=where), path=where
        )
        return cls.from_tensors(tensors, config, path=where)


def _json(value: Any, *, name: str) -> str:
    try:
        return json.dumps(value, sort_keys=True, allow_nan=False)
    except (TypeError, ValueError) as error:
        raise ConfigError(f"{name}: must be JSON-serialisable ({error})") from None
