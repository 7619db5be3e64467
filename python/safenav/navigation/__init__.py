"""The navigation loop: perception -> rolling local map -> MPPI, the paper's vehicle
(`Navigator`), and the closed-loop drives and experiments built on it."""

from safenav.navigation.local_map import LocalMap, LocalMapConfig
from safenav.navigation.navigator import (
    METHODS,
    NAVIGATION_WEIGHTS,
    Navigator,
    NavigatorConfig,
    NavigatorInfo,
    Perception,
)

__all__ = [
    "METHODS",
    "NAVIGATION_WEIGHTS",
    "LocalMap",
    "LocalMapConfig",
    "Navigator",
    "NavigatorConfig",
    "NavigatorInfo",
    "Perception",
]
