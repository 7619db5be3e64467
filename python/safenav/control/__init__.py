"""MPPI control over learned or kinematic dynamics and BEV costmaps."""

from safenav.control.config import ControllerConfig, CostWeights
from safenav.control.controller import TERM_NAMES, CommandInfo, Controller, Timings

__all__ = ["TERM_NAMES", "CommandInfo", "Controller", "ControllerConfig", "CostWeights", "Timings"]
