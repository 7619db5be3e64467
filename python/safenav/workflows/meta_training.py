"""Meta-training the cost network (Algorithm 1) into a checkpoint, what
`safenav costmap meta-train` runs; its settings and helpers are shared with Table I
(`workflows.table1`), which meta-trains one model per seed the same way.

The checkpoint is a `CostmapPredictor` (the `costmap train` format) holding the
meta-parameters; its `extra["meta"]` holds the inner loop (`inner`: steps,
learning_rate, support_sweeps, query_sweeps), `adapted_parameters`, `first_order`,
the outer rate and tasks per batch, and the dataset's label horizon.
`meta.read_inner_loop_config` / `meta.CostAdapter.from_checkpoint` read it back.
"""

from __future__ import annotations

import dataclasses
import json
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from safenav.errors import InvalidValueError
from safenav.perception.anomaly import AnomalyConfig
from safenav.perception.dataset import CostDatasetSample, load_cost_dataset
from safenav.perception.meta import (
    ADAPTED_PARAMETERS,
    InnerLoopConfig,
    MetaTrainingConfig,
    MetaTrainingResult,
    meta_train_cost_model,
)
from safenav.perception.network import CostNetworkConfig
from safenav.perception.predictor import CostmapPredictor
from safenav.perception.training import split_samples, train_anomaly

__all__ = [
    "MetaTrainingSettings",
    "checkpoint_extra",
    "dataset_horizon_secs",
    "meta_train",
    "split_for_training",
]


_INNER = InnerLoopConfig()
_TRAINING = MetaTrainingConfig()


@dataclass(frozen=True, kw_only=True)
class MetaTrainingSettings:
    """What decides a meta-trained model besides its data and seed. The field names are
    the command's flags (`--inner-steps` is `inner_steps`) and the keys of the settings
    Table I records beside its models; the defaults are the commands'.

    Attributes:
        inner_steps: N_A, inner gradient steps.
        inner_learning_rate: alpha, the inner step size.
        support_sweeps: M, past sweeps adapted on.
        query_sweeps: K, next sweeps the outer loss is taken on.
        tasks_per_batch: N, tasks per outer step.
        learning_rate: beta, the outer rate (and Table I's Baseline's rate).
        first_order: FOMAML (the inner gradients detached).
        epochs, patience: the most epochs; the early stop's patience.
        pillar_channels, head_channels, unet_depth: the `CostNetwork`'s sizes.
        validation_fraction: of each drive, the time-block validation split.
        anomaly_steps: the anomaly model's training steps.
    """

    # Algorithm 1's settings default to the perception layer's own defaults; the
    # network is the commands' smaller one.
    inner_steps: int = _INNER.steps
    inner_learning_rate: float = _INNER.learning_rate
    support_sweeps: int = _INNER.support_sweeps
    query_sweeps: int = _INNER.query_sweeps
    tasks_per_batch: int = _TRAINING.tasks_per_batch
    learning_rate: float = _TRAINING.learning_rate
    first_order: bool = _TRAINING.first_order
    epochs: int = _TRAINING.epochs
    patience: int = 4
    pillar_channels: int = 8
    head_channels: int = 16
    unet_depth: int = 2
    validation_fraction: float = 0.15
    anomaly_steps: int = AnomalyConfig().num_steps

    def inner_loop(self) -> InnerLoopConfig:
        return InnerLoopConfig(
            steps=self.inner_steps,
            learning_rate=self.inner_learning_rate,
            support_sweeps=self.support_sweeps,
            query_sweeps=self.query_sweeps,
        )

    def network_config(self) -> CostNetworkConfig:
        return CostNetworkConfig(
            pillar_channels=self.pillar_channels,
            unet_depth=self.unet_depth,
            head_channels=self.head_channels,
        )

    def training_config(
        self, *, seed: int, init: Mapping[str, Any] | None = None, progress: bool = True
    ) -> MetaTrainingConfig:
        """`meta_train_cost_model`'s config; `init`: a `CostNetwork` state dict to start from."""
        return MetaTrainingConfig(
            inner=self.inner_loop(),
            epochs=self.epochs,
            tasks_per_batch=self.tasks_per_batch,
            learning_rate=self.learning_rate,
            first_order=self.first_order,
            patience=self.patience,
            seed=seed,
            network=self.network_config(),
            init=init,
            progress=progress,
        )


def dataset_horizon_secs(path: str | Path) -> float:
    """The label horizon a cost dataset (`costmap build-dataset`) was built with."""
    with np.load(path, allow_pickle=False) as data:
        manifest = json.loads(bytes(data["manifest"]).decode("utf-8"))
    return float(manifest["horizon_secs"])


def split_for_training(
    samples: Sequence[CostDatasetSample], *, validation_fraction: float, horizon_secs: float
) -> tuple[list[CostDatasetSample], list[CostDatasetSample]]:
    """`(train, validation)`: the time-block split of every drive, a label horizon apart."""
    split = split_samples(
        samples,
        validation_fraction=validation_fraction,
        held_out_fraction=0.0,
        gap_secs=horizon_secs,
    )
    return [samples[i] for i in split.train], [samples[i] for i in split.validation]


def checkpoint_extra(
    settings: MetaTrainingSettings,
    config: MetaTrainingConfig,
    result: MetaTrainingResult,
    *,
    horizon_secs: float,
    data: str | Path,
) -> dict[str, Any]:
    """A meta-trained checkpoint's `extra` (module docs): the split, the meta settings
    and the training's outcome, and the dataset's path."""
    return {
        "split": {
            "validation_fraction": settings.validation_fraction,
            "held_out_fraction": 0.0,
            "gap_secs": horizon_secs,
        },
        "meta": {
            "inner": dataclasses.asdict(config.inner),
            "adapted_parameters": list(ADAPTED_PARAMETERS),
            "first_order": config.first_order,
            "outer_learning_rate": config.learning_rate,
            "tasks_per_batch": config.tasks_per_batch,
            "horizon_secs": horizon_secs,
            "epochs": config.epochs,
            "best_epoch": result.best_epoch,
            "train_query_nll": result.train_nll,
            "validation_adapted_nll": result.validation_nll,
            "num_tasks": result.num_tasks,
            "seed": config.seed,
        },
        "dataset": str(Path(data).resolve()),
    }


def meta_train(
    data: str | Path,
    *,
    out: str | Path,
    seed: int = 0,
    settings: MetaTrainingSettings | None = None,
    init: str | Path | None = None,
    quiet: bool = False,
) -> Path:
    """Meta-trains on the cost dataset at `data` and an anomaly model beside it, both
    on its training split; writes the checkpoint to `out` and returns its path.
    `init`: a checkpoint whose network to start from (None: random, as Algorithm 1)."""
    settings = MetaTrainingSettings() if settings is None else settings
    start = time.perf_counter()
    samples, pillar_config = load_cost_dataset(data)
    if not samples:
        raise InvalidValueError(f"--data: {data} holds no samples")
    horizon = dataset_horizon_secs(data)
    train, validation = split_for_training(
        samples, validation_fraction=settings.validation_fraction, horizon_secs=horizon
    )
    init_state = (
        None if init is None else CostmapPredictor.from_checkpoint(init).network.state_dict()
    )
    config = settings.training_config(seed=seed, init=init_state, progress=not quiet)
    result = meta_train_cost_model(
        train,
        validation=validation,
        pillar_config=pillar_config,
        horizon_secs=horizon,
        config=config,
    )
    anomaly = train_anomaly(
        train,
        pillar_config=pillar_config,
        config=AnomalyConfig(num_steps=settings.anomaly_steps, seed=seed),
        seed=seed,
        calibration=validation,
    )
    predictor = CostmapPredictor(result.network, pillar_config=pillar_config, anomaly=anomaly)
    extra = checkpoint_extra(settings, config, result, horizon_secs=horizon, data=data)
    path = predictor.save(out, extra=extra)
    print(
        f"meta-train      {len(train)} train sweeps ({result.num_tasks} tasks), "
        f"{len(validation)} validation; {len(result.train_nll)} epochs (best {result.best_epoch})"
    )
    if result.validation_nll:
        print(f"validation NLL  {result.validation_nll[result.best_epoch]:.4f} after adaptation")
    print(f"checkpoint      {path} ({time.perf_counter() - start:.1f} s)")
    return path
