"""safenav: safe off-road navigation by minimising uncertainty in control and
perception (Seo, Mun, Kim). MPPI over a PENN ensemble with a Jensen-Renyi
disagreement term, on BEV traversability costmaps, with a Rust core."""

from safenav._core import __version__
from safenav.control import (
    BODY_FOOTPRINT_M,
    CENTRE_FOOTPRINT_M,
    TERM_NAMES,
    WHEEL_FOOTPRINT_M,
    CommandInfo,
    Controller,
    ControllerConfig,
    CostWeights,
    Timings,
)
from safenav.costmap import LAYER_NAMES, Costmap
from safenav.dynamics import EnsembleDynamics, KinematicBicycle, jensen_renyi_divergence
from safenav.errors import (
    CheckpointError,
    ConfigError,
    InvalidValueError,
    RecordingError,
    SafenavError,
    ShapeError,
    SimulationError,
)

__all__ = [
    "BODY_FOOTPRINT_M",
    "CENTRE_FOOTPRINT_M",
    "LAYER_NAMES",
    "TERM_NAMES",
    "WHEEL_FOOTPRINT_M",
    "CheckpointError",
    "CommandInfo",
    "ConfigError",
    "Controller",
    "ControllerConfig",
    "CostWeights",
    "Costmap",
    "EnsembleDynamics",
    "InvalidValueError",
    "KinematicBicycle",
    "RecordingError",
    "SafenavError",
    "ShapeError",
    "SimulationError",
    "Timings",
    "__version__",
    "jensen_renyi_divergence",
]
