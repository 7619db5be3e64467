"""Vehicle dynamics models: the kinematic bicycle and the PENN ensemble (its torch
module `PENN`, and `EnsembleDynamics`, its Rust evaluation for the controller)."""

from safenav.dynamics.ensemble import PROPAGATIONS, EnsembleDynamics
from safenav.dynamics.jrd import jensen_renyi_divergence
from safenav.dynamics.kinematic import KinematicBicycle

__all__ = ["PROPAGATIONS", "EnsembleDynamics", "KinematicBicycle", "jensen_renyi_divergence"]


# Lazily exported names -> their module; torch is imported only when a module that
# needs it is asked for (data and checkpoint reading need numpy only).
_LAZY = {
    "PENN": "safenav.dynamics.penn",
    "Episode": "safenav.dynamics.data",
    "TransitionDataset": "safenav.dynamics.data",
    "build_transitions": "safenav.dynamics.data",
    "split_episodes": "safenav.dynamics.data",
    "CheckpointMetadata": "safenav.dynamics.checkpoint",
    "load_checkpoint": "safenav.dynamics.checkpoint",
    "read_checkpoint": "safenav.dynamics.checkpoint",
    "save_checkpoint": "safenav.dynamics.checkpoint",
    "MultiStepMetrics": "safenav.dynamics.training",
    "OneStepMetrics": "safenav.dynamics.training",
    "TrainingConfig": "safenav.dynamics.training",
    "TrainingResult": "safenav.dynamics.training",
    "evaluate_multi_step": "safenav.dynamics.training",
    "evaluate_one_step": "safenav.dynamics.training",
    "train_penn": "safenav.dynamics.training",
}


def __getattr__(name: str) -> object:
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'safenav.dynamics' has no attribute {name!r}")
