"""Perception: one LiDAR sweep to an uncertainty-aware traversability costmap.

- `pillarize` / `pillars_numpy`: the sweep to pillars (Rust core / numpy reference).
- `labels`: self-supervised traverse-cost labels from IMU z-acceleration, on the
  cells under the wheels.
- `network`: the PointNet / U-Net / Fourier-speed cost network and its Gaussian NLL.
"""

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
from safenav.perception.synthetic import synthetic_os1_sweep

__all__ = [
    "FEATURE_NAMES",
    "NUM_FEATURES",
    "CellLabels",
    "CwtCost",
    "LabelGrid",
    "PillarConfig",
    "Pillars",
    "WelchCost",
    "band_power_welch",
    "cwt_power",
    "label_cells",
    "pillarize",
    "pillars_numpy",
    "synthetic_os1_sweep",
    "traverse_cost",
]
