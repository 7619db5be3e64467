"""Perception: one LiDAR sweep to an uncertainty-aware traversability costmap.

- `pillarize` / `pillars_numpy`: the sweep to pillars (Rust core / numpy reference).
- `labels`: self-supervised traverse-cost labels from IMU z-acceleration, on the
  cells under the wheels.
- `network`: the PointNet / U-Net / Fourier-speed cost network and its Gaussian NLL.
- `dataset`: recorded episodes to (sweep, labelled cells) samples.
- `anomaly`: PU-learned unfamiliar-terrain probability (the `track` layer).
- `predictor`: `CostmapPredictor`, a sweep to a world-frame `Costmap`.
- `baselines`: elevation-map and slope costmaps behind the same `predict` call.
- `ground_truth`: PRIVILEGED costmaps from the simulator's true terrain (references
  and data collection, never a result), behind the same call.

Names load lazily (PEP 562): importing `safenav.perception` (e.g. for the CLI's
`safenav costmap` commands) does not import torch; the first access to a name
imports its submodule.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from safenav.perception.anomaly import (
        AnomalyConfig,
        AnomalyModel,
        CellFeatures,
        auroc,
        cell_features,
    )
    from safenav.perception.baselines import (
        ElevationConfig,
        ElevationCostmap,
        ElevationMap,
        SlopeCostmap,
        SweepStats,
    )
    from safenav.perception.dataset import (
        CostDatasetSample,
        build_cost_dataset,
        load_cost_dataset,
        save_cost_dataset,
    )
    from safenav.perception.ground_truth import GroundTruthCostmap, geometry_costmap
    from safenav.perception.labels import (
        CellLabels,
        CwtCost,
        LabelGrid,
        WelchCost,
        band_power_welch,
        cwt_power,
        label_cells,
        traverse_cost,
    )
    from safenav.perception.pillars import (
        FEATURE_NAMES,
        NUM_FEATURES,
        PillarConfig,
        Pillars,
        pillarize,
        pillars_numpy,
    )
    from safenav.perception.predictor import CostmapPredictor, SensorPrediction, resample_to_world
    from safenav.perception.synthetic import synthetic_os1_sweep

_MODULE_OF: dict[str, str] = {
    "AnomalyConfig": "safenav.perception.anomaly",
    "AnomalyModel": "safenav.perception.anomaly",
    "CellFeatures": "safenav.perception.anomaly",
    "CellLabels": "safenav.perception.labels",
    "CostDatasetSample": "safenav.perception.dataset",
    "CostmapPredictor": "safenav.perception.predictor",
    "CwtCost": "safenav.perception.labels",
    "ElevationConfig": "safenav.perception.baselines",
    "ElevationCostmap": "safenav.perception.baselines",
    "ElevationMap": "safenav.perception.baselines",
    "FEATURE_NAMES": "safenav.perception.pillars",
    "GroundTruthCostmap": "safenav.perception.ground_truth",
    "LabelGrid": "safenav.perception.labels",
    "NUM_FEATURES": "safenav.perception.pillars",
    "PillarConfig": "safenav.perception.pillars",
    "Pillars": "safenav.perception.pillars",
    "SensorPrediction": "safenav.perception.predictor",
    "SlopeCostmap": "safenav.perception.baselines",
    "SweepStats": "safenav.perception.baselines",
    "WelchCost": "safenav.perception.labels",
    "auroc": "safenav.perception.anomaly",
    "band_power_welch": "safenav.perception.labels",
    "build_cost_dataset": "safenav.perception.dataset",
    "cell_features": "safenav.perception.anomaly",
    "cwt_power": "safenav.perception.labels",
    "geometry_costmap": "safenav.perception.ground_truth",
    "label_cells": "safenav.perception.labels",
    "load_cost_dataset": "safenav.perception.dataset",
    "pillarize": "safenav.perception.pillars",
    "pillars_numpy": "safenav.perception.pillars",
    "resample_to_world": "safenav.perception.predictor",
    "save_cost_dataset": "safenav.perception.dataset",
    "synthetic_os1_sweep": "safenav.perception.synthetic",
    "traverse_cost": "safenav.perception.labels",
}


def __getattr__(name: str) -> Any:
    module = _MODULE_OF.get(name)
    if module is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value  # later look-ups skip this hook
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))


__all__ = [
    "FEATURE_NAMES",
    "NUM_FEATURES",
    "AnomalyConfig",
    "AnomalyModel",
    "CellFeatures",
    "CellLabels",
    "CostDatasetSample",
    "CostmapPredictor",
    "CwtCost",
    "ElevationConfig",
    "ElevationCostmap",
    "ElevationMap",
    "GroundTruthCostmap",
    "LabelGrid",
    "PillarConfig",
    "Pillars",
    "SensorPrediction",
    "SlopeCostmap",
    "SweepStats",
    "WelchCost",
    "auroc",
    "band_power_welch",
    "build_cost_dataset",
    "cell_features",
    "cwt_power",
    "geometry_costmap",
    "label_cells",
    "load_cost_dataset",
    "pillarize",
    "pillars_numpy",
    "resample_to_world",
    "save_cost_dataset",
    "synthetic_os1_sweep",
    "traverse_cost",
]
