"""Training the cost network (paper §II-B: Gaussian NLL on the labelled cells only) and
the PU anomaly model on a cost dataset, into one `CostmapPredictor` checkpoint.

Split (`split_samples`): by time within each recorded episode, never by random sweep,
since neighbouring sweeps see the same ground. Each episode's time span is cut into
train | validation | held-out blocks (in that order); the samples within `gap_secs`
after a block boundary are dropped, so with `gap_secs` >= the label horizon no
training label comes from driving inside a later block. The split is a pure
function of the samples and its settings (no randomness): `evaluate` recomputes it
from what the checkpoint stores. Early stopping watches the validation NLL; the
held-out block is only for `evaluation`.

Speed conditioning: each sample is fed the vehicle's speed when the sweep was taken
(`CostDatasetSample.speed_mps`), what the predictor gets at run time.

Sigma calibration (`fit_sigma_scale`): after early stopping the network's sigma is
multiplied by one factor `s` fitted on the validation cells, `s^2 = mean(r^2 / sigma^2)`
with `r = label - mu`: the Gaussian NLL of the validation labels under `(mu, s sigma)`
is `log s + r^2 / (2 s^2 sigma^2)` + terms free of `s` per cell, minimised there. Early
stopping picks an early epoch (the validation NLL rises as mu overfits). The scale is
stored in the checkpoint. It fits the NLL, not the coverage: with heavy-tailed
residuals (most |r| / sigma ~0.4, a few percent > 2) it can exceed 1 while +-1 sigma
already covers more than 68%.

Anomaly model: positives are the observed (>= 1 point) labelled cells of the
training samples; unlabeled are up to `anomaly_unlabeled_per_sample` other observed
cells of each training sample, drawn with the seed. Its `track` layer is calibrated
on the driven cells of the validation samples (`AnomalyModel.calibrate`).
"""

from __future__ import annotations

import copy
import dataclasses
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt
import torch
from tqdm.auto import tqdm

from safenav.errors import ConfigError, InvalidValueError, ShapeError
from safenav.perception.anomaly import AnomalyConfig, AnomalyModel, cell_features
from safenav.perception.dataset import CostDatasetSample
from safenav.perception.network import (
    CostNetwork,
    CostNetworkConfig,
    PillarBatch,
    collate_pillars,
    gaussian_nll,
)
from safenav.perception.pillars import PillarConfig, pillarize
from safenav.perception.predictor import CostmapPredictor

__all__ = [
    "CostTrainingConfig",
    "CostTrainingResult",
    "SampleSplit",
    "describe",
    "driven_and_other_cells",
    "fit_sigma_scale",
    "predict_batch",
    "split_samples",
    "train_anomaly",
    "train_cost_model",
]

_I64 = npt.NDArray[np.int64]


@dataclass(frozen=True)
class SampleSplit:
    """Indices into the sample list: `train`, `validation`, `held_out` `(n,)` int64."""

    train: _I64
    validation: _I64
    held_out: _I64


def split_samples(
    samples: Sequence[CostDatasetSample],
    *,
    validation_fraction: float = 0.15,
    held_out_fraction: float = 0.2,
    gap_secs: float = 3.0,
) -> SampleSplit:
    """The time-block split of every episode (module docs)."""
    if not (0 <= validation_fraction < 1 and 0 <= held_out_fraction < 1):
        raise ConfigError(
            "validation_fraction/held_out_fraction: must be in [0, 1), got "
            f"{validation_fraction}/{held_out_fraction}"
        )
    if validation_fraction + held_out_fraction >= 1:
        raise ConfigError("validation_fraction + held_out_fraction: must be < 1")
    if not (math.isfinite(gap_secs) and gap_secs >= 0):
        raise ConfigError(f"gap_secs: must be finite and >= 0, got {gap_secs}")
    parts: dict[str, list[int]] = {"train": [], "validation": [], "held_out": []}
    episodes: dict[str, list[int]] = {}
    for index, sample in enumerate(samples):
        episodes.setdefault(sample.episode or sample.scenario, []).append(index)
    for indices in episodes.values():
        times = np.asarray([samples[i].time_secs for i in indices])
        start, span = float(times.min()), float(np.ptp(times))
        first_val = start + (1 - validation_fraction - held_out_fraction) * span
        first_held = start + (1 - held_out_fraction) * span
        for i, t in zip(indices, times, strict=True):
            if t < first_val or validation_fraction == held_out_fraction == 0:
                parts["train"].append(i)
            elif first_val + gap_secs <= t < first_held and validation_fraction > 0:
                parts["validation"].append(i)
            elif t >= first_held + gap_secs and held_out_fraction > 0:
                parts["held_out"].append(i)
    return SampleSplit(**{k: np.asarray(v, np.int64) for k, v in parts.items()})


@dataclass(frozen=True, kw_only=True)
class CostTrainingConfig:
    """How `train_cost_model` trains.

    Attributes:
        epochs: maximum passes over the training samples.
        batch_size: sweeps per optimiser step.
        learning_rate, weight_decay: Adam's. The early stop at epoch 1-2 is not a
            too-high rate: 5e-4 with weight decay 1e-4 stopped at epoch 3 with a
            worse held-out NLL (-1.18 against -1.24 on the CLI's default dataset).
        patience: stop after this many epochs without a lower validation NLL and
            restore the best weights (None: every epoch, still restoring the best).
        seed: seeds the network initialisation, the shuffling and the anomaly model.
        network: the `CostNetwork` settings (its own `seed` is replaced by `seed`).
        anomaly: the PU model's settings (its `seed` too).
        anomaly_unlabeled_per_sample: unlabeled cells drawn per training sweep.
        anomaly_false_alarm_rate: `alpha` of the anomaly model's calibration on the
            validation drives (`AnomalyModel.calibrate`).
        calibrate_sigma: fit the predictor's `sigma_scale` on `validation` (module
            docs; 1 without validation cells).
        progress: a tqdm bar over epochs.
    """

    epochs: int = 30
    batch_size: int = 4
    learning_rate: float = 2e-3
    weight_decay: float = 1e-5
    patience: int | None = 6
    seed: int = 0
    network: CostNetworkConfig = field(default_factory=CostNetworkConfig)
    anomaly: AnomalyConfig = field(default_factory=AnomalyConfig)
    anomaly_unlabeled_per_sample: int = 300
    anomaly_false_alarm_rate: float = 0.05
    calibrate_sigma: bool = True
    progress: bool = True

    def __post_init__(self) -> None:
        if self.epochs < 1 or self.batch_size < 1:
            raise ConfigError(
                f"epochs/batch_size: must be >= 1, got {self.epochs}/{self.batch_size}"
            )
        if not (math.isfinite(self.learning_rate) and self.learning_rate > 0):
            raise ConfigError(f"learning_rate: must be > 0, got {self.learning_rate}")
        if self.patience is not None and self.patience < 1:
            raise ConfigError(f"patience: must be >= 1 or None, got {self.patience}")
        if self.anomaly_unlabeled_per_sample < 1:
            raise ConfigError("anomaly_unlabeled_per_sample: must be >= 1")
        if not 0.0 < self.anomaly_false_alarm_rate < 1.0:
            raise ConfigError(
                f"anomaly_false_alarm_rate: must be in (0, 1), got {self.anomaly_false_alarm_rate}"
            )


@dataclass
class CostTrainingResult:
    """The trained predictor and its curves: `train_nll` and `validation_nll` per
    epoch (the latter empty without validation samples; before the sigma scale), the
    epoch restored, and the fitted `sigma_scale` with the validation NLL after it."""

    predictor: CostmapPredictor
    train_nll: list[float]
    validation_nll: list[float]
    best_epoch: int
    stopped_early: bool
    network_secs: float
    anomaly_secs: float
    num_train_cells: int
    sigma_scale: float = 1.0
    calibrated_validation_nll: float = math.nan


def _batch(
    samples: Sequence[CostDatasetSample], config: PillarConfig
) -> tuple[PillarBatch, torch.Tensor, torch.Tensor]:
    pillars = [pillarize(s.points, **config.as_kwargs()) for s in samples]
    speed = torch.tensor([s.speed_mps for s in samples], dtype=torch.float32)
    cost = torch.from_numpy(np.stack([s.label_cost for s in samples]).astype(np.float32))
    return collate_pillars(pillars), speed, cost


def predict_batch(
    network: CostNetwork, samples: Sequence[CostDatasetSample], config: PillarConfig
) -> tuple[npt.NDArray[np.float32], npt.NDArray[np.float32]]:
    """`mu`, `sigma` `(B, rows, cols)` of the network (evaluation mode) on samples."""
    network.eval()
    with torch.no_grad():
        batch, speed, _ = _batch(samples, config)
        mu, sigma = network(batch, speed)
    return mu.numpy(), sigma.numpy()


def _mean_nll(
    network: CostNetwork,
    samples: Sequence[CostDatasetSample],
    config: PillarConfig,
    batch_size: int,
    *,
    sigma_scale: float = 1.0,
) -> float:
    """The NLL averaged over every labelled cell (not over batches), of sigma times
    `sigma_scale`."""
    network.eval()
    total, cells = 0.0, 0
    with torch.no_grad():
        for begin in range(0, len(samples), batch_size):
            chunk = samples[begin : begin + batch_size]
            batch, speed, cost = _batch(chunk, config)
            count = int(torch.isfinite(cost).sum())
            if count:
                mu, sigma = network(batch, speed)
                total += float(gaussian_nll(mu, sigma * sigma_scale, cost)) * count
                cells += count
    return total / cells if cells else math.nan


def fit_sigma_scale(
    network: CostNetwork,
    samples: Sequence[CostDatasetSample],
    config: PillarConfig,
    batch_size: int = 4,
) -> float:
    """`s = sqrt(mean(r^2 / sigma^2))` over the labelled cells of `samples` (`r` =
    label - mu; module docs): the one scale of sigma that minimises their Gaussian NLL.
    1 when there is no labelled cell."""
    total, cells = 0.0, 0
    for begin in range(0, len(samples), batch_size):
        chunk = samples[begin : begin + batch_size]
        mu, sigma = predict_batch(network, chunk, config)
        cost = np.stack([s.label_cost for s in chunk])
        labelled = np.isfinite(cost)
        z = (cost[labelled].astype(np.float64) - mu[labelled]) / sigma[labelled]
        total += float(np.sum(z * z))
        cells += int(labelled.sum())
    if cells == 0 or not math.isfinite(total) or total <= 0:
        return 1.0
    return math.sqrt(total / cells)


def _check_samples(samples: Sequence[CostDatasetSample], config: PillarConfig, name: str) -> None:
    shape = config.grid_shape
    for index, sample in enumerate(samples):
        if sample.label_cost.shape != shape:
            raise ShapeError(
                f"{name}[{index}]: labels of shape {sample.label_cost.shape}, grid {shape}"
            )


def driven_and_other_cells(
    samples: Sequence[CostDatasetSample],
    *,
    pillar_config: PillarConfig,
    window_cells: int,
    unlabeled_per_sample: int = 300,
    seed: int = 0,
) -> tuple[npt.NDArray[np.float32], npt.NDArray[np.float32]]:
    """The cell features `(P, 7)` of every observed driven (labelled) cell of
    `samples`, and `(U, 7)` of up to `unlabeled_per_sample` other observed cells per
    sample, drawn with `seed`."""
    rng = np.random.default_rng(seed)
    positive, unlabeled = [], []
    for sample in samples:
        features = cell_features(sample.points, grid=pillar_config, window_cells=window_cells)
        values = features.values.reshape(-1, features.values.shape[-1])
        observed = features.observed.reshape(-1)
        labelled = np.isfinite(sample.label_cost).reshape(-1)
        positive.append(values[observed & labelled])
        others = np.flatnonzero(observed & ~labelled)
        if others.size:
            pick = rng.choice(others, size=min(unlabeled_per_sample, others.size), replace=False)
            unlabeled.append(values[pick])
    pos = np.concatenate(positive) if positive else np.zeros((0, 7), np.float32)
    unl = np.concatenate(unlabeled) if unlabeled else np.zeros((0, 7), np.float32)
    return pos, unl


def train_anomaly(
    samples: Sequence[CostDatasetSample],
    *,
    pillar_config: PillarConfig,
    config: AnomalyConfig,
    unlabeled_per_sample: int = 300,
    seed: int = 0,
    calibration: Sequence[CostDatasetSample] = (),
    false_alarm_rate: float = 0.05,
) -> AnomalyModel:
    """The PU anomaly model on the samples' cells (module docs), calibrated
    (`AnomalyModel.calibrate`) on the driven cells of `calibration` (the validation
    drives), or of `samples` when `calibration` has none: the fitted cells score
    more familiar than new ones, so that flags more than `false_alarm_rate` of
    terrain like the driven terrain (the safe side)."""
    pos, unl = driven_and_other_cells(
        samples,
        pillar_config=pillar_config,
        window_cells=config.window_cells,
        unlabeled_per_sample=unlabeled_per_sample,
        seed=seed,
    )
    if pos.shape[0] == 0 or unl.shape[0] == 0:
        raise InvalidValueError(
            "samples: the anomaly model needs observed driven and undriven cells; got "
            f"{pos.shape[0]} positive and {unl.shape[0]} unlabeled"
        )
    model = AnomalyModel.fit(pos, unl, config=config)
    held_apart, _ = driven_and_other_cells(
        calibration,
        pillar_config=pillar_config,
        window_cells=config.window_cells,
        unlabeled_per_sample=0,  # only the driven cells calibrate
    )
    model.calibrate(held_apart if len(held_apart) else pos, false_alarm_rate=false_alarm_rate)
    return model


def train_cost_model(
    train: Sequence[CostDatasetSample],
    *,
    validation: Sequence[CostDatasetSample] = (),
    pillar_config: PillarConfig,
    config: CostTrainingConfig | None = None,
) -> CostTrainingResult:
    """Trains the cost network on `train` (Adam on the Gaussian NLL of the labelled
    cells), early-stopped on `validation`, then the anomaly model; returns the
    predictor holding both.

    Raises:
        InvalidValueError: no training sample has a labelled cell, or the loss
            diverged; ShapeError: a sample's grid is not `pillar_config`'s.
    """
    config = CostTrainingConfig() if config is None else config
    _check_samples(train, pillar_config, "train")
    _check_samples(validation, pillar_config, "validation")
    num_cells = sum(s.num_labelled for s in train)
    if num_cells == 0:
        raise InvalidValueError(
            f"train: {len(train)} samples and no labelled cell; build a dataset with drives"
        )
    torch.manual_seed(config.seed)
    network_config = dataclasses.replace(config.network, seed=config.seed)
    network = CostNetwork(network_config)
    optimiser = torch.optim.Adam(
        network.parameters(), lr=config.learning_rate, weight_decay=config.weight_decay
    )
    generator = np.random.default_rng(config.seed)
    train_nll: list[float] = []
    validation_nll: list[float] = []
    best_state: dict[str, torch.Tensor] | None = None
    best_epoch, best_value, stale, stopped_early = 0, math.inf, 0, False
    start = time.perf_counter()
    bar = tqdm(range(config.epochs), desc="cost network", unit="epoch", disable=not config.progress)
    for epoch in bar:
        network.train()
        order = generator.permutation(len(train))
        total, cells = 0.0, 0
        for begin in range(0, len(order), config.batch_size):
            chunk = [train[i] for i in order[begin : begin + config.batch_size]]
            batch, speed, cost = _batch(chunk, pillar_config)
            count = int(torch.isfinite(cost).sum())
            if count == 0 or batch.num_pillars == 0:
                continue
            mu, sigma = network(batch, speed)
            loss = gaussian_nll(mu, sigma, cost)
            optimiser.zero_grad(set_to_none=True)
            loss.backward()  # type: ignore[no-untyped-call]
            optimiser.step()
            total += float(loss.detach()) * count
            cells += count
        train_nll.append(total / max(cells, 1))
        if not math.isfinite(train_nll[-1]):
            raise InvalidValueError(
                f"training diverged in epoch {epoch} (NLL {train_nll[-1]}); try a lower "
                f"learning_rate than {config.learning_rate}"
            )
        postfix = {"train_nll": f"{train_nll[-1]:.3f}"}
        if validation:
            validation_nll.append(_mean_nll(network, validation, pillar_config, config.batch_size))
            postfix["val_nll"] = f"{validation_nll[-1]:.3f}"
            if validation_nll[-1] < best_value:
                best_value, best_epoch, stale = validation_nll[-1], epoch, 0
                best_state = copy.deepcopy(network.state_dict())
            else:
                stale += 1
        else:
            best_epoch = epoch
        bar.set_postfix(postfix)
        if config.patience is not None and stale >= config.patience:
            stopped_early = epoch + 1 < config.epochs
            break
    bar.close()
    if best_state is not None:
        network.load_state_dict(best_state)
    sigma_scale, calibrated = 1.0, math.nan
    if config.calibrate_sigma and validation:
        sigma_scale = fit_sigma_scale(network, validation, pillar_config, config.batch_size)
        calibrated = _mean_nll(
            network, validation, pillar_config, config.batch_size, sigma_scale=sigma_scale
        )
    network_secs = time.perf_counter() - start
    start = time.perf_counter()
    anomaly = train_anomaly(
        train,
        pillar_config=pillar_config,
        config=dataclasses.replace(config.anomaly, seed=config.seed),
        unlabeled_per_sample=config.anomaly_unlabeled_per_sample,
        seed=config.seed,
        calibration=validation,
        false_alarm_rate=config.anomaly_false_alarm_rate,
    )
    anomaly_secs = time.perf_counter() - start
    predictor = CostmapPredictor(
        network.eval(), pillar_config=pillar_config, anomaly=anomaly, sigma_scale=sigma_scale
    )
    return CostTrainingResult(
        predictor=predictor,
        train_nll=train_nll,
        validation_nll=validation_nll,
        best_epoch=best_epoch,
        stopped_early=stopped_early,
        network_secs=network_secs,
        anomaly_secs=anomaly_secs,
        num_train_cells=num_cells,
        sigma_scale=sigma_scale,
        calibrated_validation_nll=calibrated,
    )


def describe(config: CostTrainingConfig) -> dict[str, Any]:
    """The config as JSON-ready fields (for a checkpoint's `extra`)."""
    return dataclasses.asdict(config)
