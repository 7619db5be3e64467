"""MPPI control over learned or kinematic dynamics and BEV costmaps."""

from safenav.control.config import (
    BODY_FOOTPRINT_M,
    CENTRE_FOOTPRINT_M,
    WHEEL_FOOTPRINT_M,
    ControllerConfig,
    CostWeights,
)
from safenav.control.controller import TERM_NAMES, CommandInfo, Controller, Timings

__all__ = [
    "BODY_FOOTPRINT_M",
    "CENTRE_FOOTPRINT_M",
    "TERM_NAMES",
    "WHEEL_FOOTPRINT_M",
    "CommandInfo",
    "Controller",
    "ControllerConfig",
    "CostWeights",
    "Timings",
]
