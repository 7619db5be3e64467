"""Perception: one LiDAR sweep to an uncertainty-aware traversability costmap.

- `pillarize` / `pillars_numpy`: the sweep to pillars (Rust core / numpy reference).
- `labels`: self-supervised traverse-cost labels from IMU z-acceleration, on the
  cells under the wheels.
- `network`: the PointNet / U-Net / Fourier-speed cost network and its Gaussian NLL.
- `dataset`: recorded episodes to (sweep, labelled cells) samples.
- `anomaly`: PU-learned unfamiliar-terrain probability (the `track` layer).
- `predictor`: `CostmapPredictor`, a sweep to a world-frame `Costmap`.
- `baselines`: elevation-map and slope costmaps behind the same `predict` call.
"""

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
    "label_cells",
    "load_cost_dataset",
    "pillarize",
    "pillars_numpy",
    "resample_to_world",
    "save_cost_dataset",
    "synthetic_os1_sweep",
    "traverse_cost",
]
