"""Obstacle encounters, for evaluation only: for each bump of a course (Q3 by default)
and each lap, the window in which the car's centre of mass was over it and the peak
jolt it felt there. It reads the course's bump list, which a navigator must never see.

A pass is a run of ground-truth rows whose centre of mass lies within the bump's
rectangle (`_core.bump_half_extents_m`, in the bump's own frame) grown by `margin_m`;
its lap comes from the progress along the course's reference path (`PathProgress`),
counted from half a lap before the bump so a pass never straddles two laps.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from safenav import _core
from safenav._conv import FloatArray
from safenav.errors import ConfigError, ShapeError
from safenav.sim.courses import UNSEEN_SHAPES
from safenav.sim.env import TRUTH_COLUMNS, PathProgress
from safenav.sim.scenarios import SimScenario, get_scenario

__all__ = ["ObstacleEncounter", "q3_obstacle_encounters"]

_NEEDED = (
    "time_secs",
    "x_m",
    "y_m",
    "vertical_accel_mps2",
    "roll_accel_radps2",
    "pitch_accel_radps2",
)


@dataclass(frozen=True)
class ObstacleEncounter:
    """One bump on one lap. `met` is False when the car's centre of mass never came
    within the bump's extent + margin on that lap; its times and peaks are then NaN."""

    obstacle_index: int
    """Index into `scenario.terrain.bumps`."""
    shape: str
    unseen: bool
    """The shape is in `safenav.sim.courses.UNSEEN_SHAPES` (no training course has it)."""
    lap: int
    """1 .. `scenario.laps`."""
    center_xy_m: tuple[float, float]
    met: bool
    start_secs: float
    end_secs: float
    peak_vertical_accel_mps2: float
    """max |vertical_accel_mps2| in the window."""
    peak_rotational_accel_radps2: float
    """max sqrt(roll_accel^2 + pitch_accel^2) in the window."""


def _progress_m(path: FloatArray, xy: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
    """Arc length along `path` `(M, 2)` of each row of `xy` `(N, 2)`, tracked
    monotonically (`PathProgress`)."""
    progress = PathProgress(path)
    out = np.empty(len(xy))
    if len(xy):
        out[0] = progress.reset(xy[0])
        for i in range(1, len(xy)):
            out[i] = progress.update(xy[i])
    return out


def q3_obstacle_encounters(
    scenario: str | SimScenario,
    truth: npt.ArrayLike,
    *,
    truth_columns: tuple[str, ...] | list[str] = TRUTH_COLUMNS,
    margin_m: float = 1.5,
) -> list[ObstacleEncounter]:
    """One `ObstacleEncounter` per bump of `scenario` (a built-in name, usually "q3", or
    a `SimScenario`) and per lap, bumps in the scenario's order, laps 1 .. `laps`.

    Args:
        truth: ground truth of one episode, `(num_rows, len(truth_columns))`, rows in
            time order (`info["ground_truth"]` of successive steps stacked, or a
            recorded episode's `truth`).
        truth_columns: the names of `truth`'s columns (default `TRUTH_COLUMNS`);
            needs `time_secs`, `x_m`, `y_m`, `vertical_accel_mps2`,
            `roll_accel_radps2` and `pitch_accel_radps2`.
        margin_m: how far beyond a bump's extent the centre of mass still counts as
            over it (1.5 m: the axles are 1.3 m and 1.4 m from it).

    Raises:
        ShapeError: `truth` is not 2-D with one column per name.
        ConfigError: a needed column is missing, or an unknown scenario name.
    """
    spec = get_scenario(scenario) if isinstance(scenario, str) else scenario
    table = np.asarray(truth, np.float64)
    columns = list(truth_columns)
    if table.ndim != 2 or table.shape[1] != len(columns):
        raise ShapeError(
            f"truth: expected (num_rows, {len(columns)}) for {len(columns)} truth_columns, "
            f"got {table.shape}"
        )
    missing = [name for name in _NEEDED if name not in columns]
    if missing:
        raise ConfigError(f"truth_columns: missing {missing}")
    if not (math.isfinite(margin_m) and margin_m >= 0):
        raise ConfigError(f"margin_m: must be >= 0, got {margin_m}")
    col = {name: table[:, columns.index(name)] for name in _NEEDED}
    xy = np.stack([col["x_m"], col["y_m"]], axis=1)
    vertical = np.abs(col["vertical_accel_mps2"])
    rotational = np.hypot(col["roll_accel_radps2"], col["pitch_accel_radps2"])

    lap_line = np.asarray(spec.course.centreline_xy_m, np.float64)
    lap_m = float(np.hypot(*np.diff(lap_line, axis=0).T).sum())
    travelled = _progress_m(spec.reference_path, xy)
    encounters: list[ObstacleEncounter] = []
    for index, bump in enumerate(spec.terrain.bumps):
        half_along, half_across = _core.bump_half_extents_m(bump.to_dict())
        c, s = math.cos(bump.yaw_rad), math.sin(bump.yaw_rad)
        d = xy - np.asarray(bump.center_xy_m)
        along = c * d[:, 0] + s * d[:, 1]
        across = -s * d[:, 0] + c * d[:, 1]
        inside = (np.abs(along) <= half_along + margin_m) & (
            np.abs(across) <= half_across + margin_m
        )
        # The bump's arc position on one lap, and each row's lap counted from half a
        # lap before it.
        position = PathProgress(lap_line.astype(np.float32), window=len(lap_line)).reset(
            np.asarray(bump.center_xy_m, np.float64)
        )
        laps = np.floor((travelled - position + lap_m / 2.0) / lap_m).astype(int) + 1
        for lap in range(1, spec.laps + 1):
            rows = np.flatnonzero(inside & (laps == lap))
            met = len(rows) > 0
            nan = float("nan")
            encounters.append(
                ObstacleEncounter(
                    obstacle_index=index,
                    shape=bump.shape,
                    unseen=bump.shape in UNSEEN_SHAPES,
                    lap=lap,
                    center_xy_m=bump.center_xy_m,
                    met=met,
                    start_secs=float(col["time_secs"][rows[0]]) if met else nan,
                    end_secs=float(col["time_secs"][rows[-1]]) if met else nan,
                    peak_vertical_accel_mps2=float(vertical[rows].max()) if met else nan,
                    peak_rotational_accel_radps2=float(rotational[rows].max()) if met else nan,
                )
            )
    return encounters
