"""safenav: safe off-road navigation by minimising uncertainty in control and
perception (Seo, Mun, Kim). MPPI over a PENN ensemble with a Jensen-Renyi
disagreement term, on BEV traversability costmaps, with a Rust core."""

from typing import TYPE_CHECKING, Any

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
    "LocalMap",
    "LocalMapConfig",
    "Navigator",
    "NavigatorConfig",
    "RecordingError",
    "SafenavError",
    "ShapeError",
    "SimulationError",
    "Timings",
    "__version__",
    "jensen_renyi_divergence",
]

if TYPE_CHECKING:
    from safenav.navigation import LocalMap, LocalMapConfig, Navigator, NavigatorConfig

# The navigation layer sits on top of perception and the simulator's geometry helpers
# (gymnasium); it loads on first use so `import safenav` stays light (PEP 562).
_NAVIGATION = ("LocalMap", "LocalMapConfig", "Navigator", "NavigatorConfig")


def __getattr__(name: str) -> Any:
    if name in _NAVIGATION:
        from safenav import navigation

        return getattr(navigation, name)
    raise AttributeError(f"module 'safenav' has no attribute {name!r}")
