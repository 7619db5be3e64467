"""A cost-model checkpoint from a cost dataset, and its evaluation and anomaly
calibration: what `safenav costmap train | evaluate | calibrate-anomaly` and
`safenav pretrain` run.

A checkpoint trained here records, beside the weights, the dataset it was trained on
(path and SHA-256), the split, the training settings and the curves
(`CostmapPredictor.save(extra=...)`); evaluation and calibration read that record back,
so a checkpoint is evaluated on the held-out block of the data it was split from.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from safenav.errors import ConfigError, InvalidValueError
from safenav.io import decoded_field, file_sha256, load_safetensors
from safenav.perception.dataset import CostDatasetSample, load_cost_dataset
from safenav.perception.evaluation import (
    EvaluationReport,
    evaluate_predictor,
    nan_to_none,
    plot_sample,
    write_report,
)
from safenav.perception.pillars import PillarConfig
from safenav.perception.predictor import FORMAT_VERSION, KIND, CostmapPredictor
from safenav.perception.training import (
    CostTrainingConfig,
    CostTrainingResult,
    SampleSplit,
    describe,
    driven_and_other_cells,
    split_samples,
    train_cost_model,
)

__all__ = [
    "AnomalyCalibration",
    "CheckpointEvaluation",
    "DatasetSplit",
    "TrainedCheckpoint",
    "calibrate_anomaly",
    "evaluate_checkpoint",
    "train_checkpoint",
]

Progress = Callable[[Iterable[Any]], Iterable[Any]]


@dataclass(frozen=True, kw_only=True)
class DatasetSplit:
    """The time-block split of a cost dataset (`perception.training.split_samples`)."""

    validation_fraction: float
    held_out_fraction: float
    gap_secs: float

    @classmethod
    def from_record(cls, record: Any, *, where: Path) -> DatasetSplit:
        """The split a checkpoint stores (`extra["split"]`)."""
        if not isinstance(record, Mapping):
            raise ConfigError(
                f"--checkpoint: {where} stores no split; train it with `costmap train`"
            )
        try:
            return cls(**{key: float(record[key]) for key in cls.__dataclass_fields__})
        except (KeyError, TypeError, ValueError) as error:
            raise ConfigError(f"--checkpoint: {where} stores a malformed split {record}") from error

    def record(self) -> dict[str, float]:
        return {key: getattr(self, key) for key in self.__dataclass_fields__}

    def apply(self, samples: Sequence[CostDatasetSample]) -> SampleSplit:
        return split_samples(samples, **self.record())


@dataclass(frozen=True)
class TrainedCheckpoint:
    path: Path
    result: CostTrainingResult
    split: SampleSplit
    training_secs: float  # the network and the anomaly model, not loading or saving


def train_checkpoint(
    data: str | Path,
    out: str | Path,
    *,
    split: DatasetSplit,
    training: CostTrainingConfig,
    made_by: str | None = None,
) -> TrainedCheckpoint:
    """Trains on the training block of `data`, early-stops and calibrates sigma on its
    validation block, and saves the predictor with its record to `out`."""
    samples, pillar_config = load_cost_dataset(data)
    if not samples:
        raise InvalidValueError(f"--data: {data} holds no samples; nothing to train on")
    blocks = split.apply(samples)
    train = [samples[i] for i in blocks.train]
    validation = [samples[i] for i in blocks.validation]
    start = time.perf_counter()
    result = train_cost_model(
        train, validation=validation, pillar_config=pillar_config, config=training
    )
    secs = time.perf_counter() - start
    data = Path(data).resolve()
    extra: dict[str, Any] = {
        "dataset": str(data),
        "dataset_sha256": file_sha256(data),
        "split": split.record(),
        "num_samples": {
            "train": len(blocks.train),
            "validation": len(blocks.validation),
            "held_out": len(blocks.held_out),
        },
        "training": describe(training),
        "train_nll": result.train_nll,
        "validation_nll": result.validation_nll,
        "best_epoch": result.best_epoch,
        "sigma_scale": result.sigma_scale,
        "calibrated_validation_nll": result.calibrated_validation_nll,
    }
    if made_by is not None:
        extra["made_by"] = made_by
    # NaN (an empty validation block's NLL) as None: the checkpoint's JSON is strict.
    path = result.predictor.save(out, extra=nan_to_none(extra))
    return TrainedCheckpoint(path=path, result=result, split=blocks, training_secs=secs)


def checkpoint_with_record(checkpoint: str | Path) -> tuple[CostmapPredictor, dict[str, Any], Path]:
    """The predictor of `checkpoint`, the record its training stored, and its path."""
    predictor = CostmapPredictor.from_checkpoint(checkpoint)
    _, metadata, where = load_safetensors(checkpoint, kind=KIND, format_version=FORMAT_VERSION)
    return predictor, dict(decoded_field(metadata, "extra", path=where) or {}), where


def _dataset_of(
    predictor: CostmapPredictor, record: Mapping[str, Any], data: str | Path | None
) -> tuple[Path, list[CostDatasetSample], PillarConfig]:
    """`(path, samples, grid)` of `data`, by default the dataset the checkpoint was
    trained on; its grid must be the checkpoint's."""
    path = Path(data) if data is not None else Path(str(record.get("dataset", "")))
    samples, config = load_cost_dataset(path)
    if config != predictor.pillar_config:
        raise ConfigError(
            f"--data: the dataset grid {config} is not the checkpoint's {predictor.pillar_config}"
        )
    return path, samples, config


@dataclass(frozen=True)
class CheckpointEvaluation:
    report: EvaluationReport
    csv_path: Path
    json_path: Path
    figures: list[Path]
    num_held_out: int
    dataset: Path
    other_dataset: bool  # `dataset` is not the one the checkpoint was trained on


def evaluate_checkpoint(
    checkpoint: str | Path,
    out: str | Path,
    *,
    data: str | Path | None = None,
    held_out_data: str | Path | None = None,
    max_samples: int | None = None,
    baseline_fit_samples: int | None = None,
    progress: Progress | None = None,
) -> CheckpointEvaluation:
    """The checkpoint against the elevation, slope and constant baselines on the
    held-out block of its dataset (or on every sweep of `held_out_data`, courses the
    training data does not hold), with one figure per course."""
    predictor, record, where = checkpoint_with_record(checkpoint)
    split = DatasetSplit.from_record(record.get("split"), where=where)
    path, samples, config = _dataset_of(predictor, record, data)
    other_dataset = record.get("dataset_sha256") not in (None, file_sha256(path))
    blocks = split.apply(samples)
    held_out = [int(i) for i in blocks.held_out]
    train = [samples[i] for i in blocks.train]
    if held_out_data is not None:
        # The baselines are still fitted on the training block of the checkpoint's data.
        evaluated, other_config = load_cost_dataset(held_out_data)
        if other_config != config:
            raise ConfigError(
                f"--held-out-data: its grid {other_config} is not the checkpoint's {config}"
            )
        shared = sorted({s.scenario for s in evaluated} & {s.scenario for s in samples})
        if shared:
            raise ConfigError(
                f"--held-out-data: courses {shared[:5]} are in the training dataset too"
            )
        samples, held_out = evaluated, list(range(len(evaluated)))
    if max_samples is not None:
        held_out = held_out[:: max(1, -(-len(held_out) // max_samples))]
    if not held_out:
        raise InvalidValueError(f"--data: {path} has no held-out samples under the split")

    # The figure per course: its held-out sweep with the most label mass (the sum of
    # the labelled costs: long drives over rough ground, not just long drives).
    def mass(i: int) -> float:
        return float(np.nansum(samples[i].label_cost))

    best: dict[str, int] = {}
    for i in held_out:
        s = samples[i]
        if s.scenario not in best or mass(i) > mass(best[s.scenario]):
            best[s.scenario] = i
    options: dict[str, Any] = {}
    if baseline_fit_samples is not None:
        options["baseline_fit_samples"] = baseline_fit_samples
    if progress is not None:
        options["progress"] = progress
    report = evaluate_predictor(
        predictor,
        samples,
        train=train,
        held_out=held_out,
        keep_predictions=list(best.values()),
        **options,
    )
    out = Path(out)
    csv_path, json_path = write_report(report, out)
    figures = [
        plot_sample(
            samples[i], report.predictions[i], config=config, path=out / "figures" / f"{name}.png"
        )
        for name, i in sorted(best.items())
    ]
    return CheckpointEvaluation(
        report=report,
        csv_path=csv_path,
        json_path=json_path,
        figures=figures,
        num_held_out=len(held_out),
        dataset=path,
        other_dataset=other_dataset,
    )


@dataclass(frozen=True)
class AnomalyCalibration:
    path: Path
    report: dict[str, Any]  # also stored as the checkpoint's `anomaly_calibration`


def calibrate_anomaly(
    checkpoint: str | Path,
    *,
    false_alarm_rate: float,
    out: str | Path | None = None,
    data: str | Path | None = None,
    split: DatasetSplit | None = None,
) -> AnomalyCalibration:
    """Sets the anomaly model's threshold so that `false_alarm_rate` of the driven
    cells of the validation block are flagged, and saves the checkpoint (to `out`,
    default in place). `split` defaults to the one the checkpoint was trained with."""
    if not 0.0 < false_alarm_rate < 1.0:
        raise ConfigError(f"--false-alarm-rate: must be in (0, 1), got {false_alarm_rate}")
    predictor, record, where = checkpoint_with_record(checkpoint)
    anomaly = predictor.anomaly
    if anomaly is None:
        raise ConfigError(f"--checkpoint: {checkpoint} holds no anomaly model")
    if split is None:
        if not isinstance(record.get("split"), Mapping):
            raise ConfigError(
                f"--checkpoint: {where} stores no split; give --validation-fraction, "
                "--held-out-fraction and --gap-secs (the split it was trained with)"
            )
        split = DatasetSplit.from_record(record["split"], where=where)
    path, samples, config = _dataset_of(predictor, record, data)
    validation = [samples[i] for i in split.apply(samples).validation]
    driven, other = driven_and_other_cells(
        validation, pillar_config=config, window_cells=anomaly.config.window_cells
    )
    if len(driven) == 0:
        raise InvalidValueError(f"--data: the validation block of {path} has no driven cell")
    raw_other = anomaly.unfamiliar(other) if anomaly.calibration is None else None
    anomaly.calibrate(driven, false_alarm_rate=false_alarm_rate)
    track_driven, track_other = anomaly.unfamiliar(driven), anomaly.unfamiliar(other)
    report = {
        "false_alarm_rate": false_alarm_rate,
        "dataset": str(path.resolve()),
        "split": split.record(),
        "validation_sweeps": len(validation),
        "driven_cells": len(driven),
        "familiar_quantiles": {
            str(q): float(np.quantile(anomaly.familiar(driven), q)) for q in (0.01, 0.05, 0.25, 0.5)
        },
        "flagged_driven": float(np.mean(track_driven > 0)),
        "mean_track_undriven": float(np.mean(track_other)) if len(other) else None,
        "mean_track_undriven_uncalibrated": (
            None if raw_other is None or not len(other) else float(np.mean(raw_other))
        ),
    }
    record["anomaly_calibration"] = report
    saved = predictor.save(out or checkpoint, extra=record)
    return AnomalyCalibration(path=saved, report=report)
