"""The navigation loop: perception -> rolling local map -> MPPI, the paper's vehicle
(`Navigator`); one closed-loop drive of it (`episode.run_episode`) and the PRIVILEGED
ground-truth drive (`ground_truth`). The experiments built on it are in
`safenav.workflows`."""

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
