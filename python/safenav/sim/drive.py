"""Closed-loop driving of the MPPI controller in the simulator, with costmaps from the
ground-truth terrain geometry (until the learned ones exist):

- `track` = 1 where the slope of the ~1 m-smoothed surface exceeds `max_slope` (banks,
  walls), dilated by `body_overhang_m`, else 0;
- `stable` = `clip(0.5 * slope / max_slope + 0.5 * roughness / max_roughness_m, 0, 1)`,
  roughness being the std of the heights about their local mean over a ~1 m window
  (the grid_map / Wermelinger slope-and-roughness filter, REFERENCE §5).

The map is computed once per terrain on a `resolution_m` grid in the world frame; every
control step the controller gets the `window_m` square around the car as a
`safenav.Costmap`. The controller's state reference is the rear axle, the simulator's
the centre of mass: states are converted at the boundary.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from safenav import _core
from safenav._conv import FloatArray
from safenav.control import WHEEL_FOOTPRINT_M, Controller, ControllerConfig, CostWeights
from safenav.costmap import Costmap
from safenav.dynamics import KinematicBicycle
from safenav.errors import ConfigError
from safenav.sim.env import OffroadEnv, SimConfig
from safenav.sim.scenarios import SimScenario
from safenav.vehicle import REAR_AXLE_TO_CG_M, WHEELBASE_M, rear_axle_states

__all__ = [
    "DRIVE_WEIGHTS",
    "REAR_AXLE_TO_CG_M",
    "WHEELBASE_M",
    "SimDriveLog",
    "drive",
    "geometry_costmap",
]

# The demo drives' cost weights: the core's defaults with a 2.5x stronger path term.
# At the default 0.2 a 3 m lateral error costs 1.8 per step, less than the stable
# layer's spread (0 to 5), so the model mismatch on Q2's curves went
# uncorrected (2-4.5 m off the centreline) and whether the car passed within the 3 m
# goal radius depended on the noise stream. At 0.5 Q2 reaches the goal for controller
# seeds 0-7 and the wall course (whose path crosses a wall) still detours at speed;
# at 1.0 the wall course (seed 0) ran out of steps at 4.3 m/s behind its wall.
DRIVE_WEIGHTS = CostWeights(path=0.5)


@dataclass
class SimDriveLog:
    """A closed-loop drive: `states` `(steps + 1, 6)` (CoM, the simulator's),
    `commands` `(steps, 2)`, `imu` `(physics_steps, 10)`, `truth` `(physics_steps, 22)`,
    per-step `command_secs`, how it ended, and the ground-truth `costmap` it used."""

    scenario: SimScenario
    states: FloatArray
    commands: FloatArray
    imu: FloatArray
    truth: FloatArray
    command_secs: FloatArray
    termination: str | None
    truncated: bool
    costmap: Costmap

    @property
    def reached_goal(self) -> bool:
        return self.termination == "goal_reached"


def _box_mean(a: np.ndarray[Any, Any], k: int) -> np.ndarray[Any, Any]:
    """Mean over a (2k+1)^2 window (edges clamped) via summed-area tables."""
    p = np.pad(a, k + 1, mode="edge")
    s = p.cumsum(0).cumsum(1)
    w = 2 * k + 1
    out: np.ndarray[Any, Any] = s[w:, w:] - s[:-w, w:] - s[w:, :-w] + s[:-w, :-w]
    return out[: a.shape[0], : a.shape[1]] / (w * w)


def _dilate(a: np.ndarray[Any, Any], radius_cells: int) -> np.ndarray[Any, Any]:
    """Max over a disc of `radius_cells` (edges clamped)."""
    k = radius_cells
    out: np.ndarray[Any, Any] = a.copy()
    padded = np.pad(a, k, mode="edge")
    rows, cols = a.shape
    for dy in range(-k, k + 1):
        for dx in range(-k, k + 1):
            if dx * dx + dy * dy <= k * k:
                np.maximum(out, padded[k + dy : k + dy + rows, k + dx : k + dx + cols], out=out)
    return out


def geometry_costmap(
    terrain: _core.Terrain,
    *,
    resolution_m: float = 0.2,
    max_slope: float = 0.8,
    max_roughness_m: float = 0.05,
    roughness_window_m: float = 1.0,
    body_overhang_m: float = 1.0,
) -> Costmap:
    """`track` and `stable` layers from the terrain's heights (module docs).

    `body_overhang_m`: how far the chassis reaches beyond the wheels the controller
    samples (the default car's front overhang: 2.3 m half length - 1.3 m CoM to front
    axle). `track` is dilated by it, so a bank the bumper would hit is already lethal
    under the wheels; without it MPPI drove the bumper into Q3's banks at the bends."""
    heights = terrain.heights_m().astype(np.float64)
    res_t = terrain.resolution_m
    stride = max(1, round(resolution_m / res_t))
    k = max(1, round(roughness_window_m / 2 / res_t))
    mean = _box_mean(heights, k)
    # Slope of the window-smoothed surface: banks keep theirs, sub-metre texture
    # (rough patches, washboard) shows up as roughness instead.
    gy, gx = np.gradient(mean, res_t)
    slope = np.hypot(gx, gy)
    rough = np.sqrt(np.maximum(_box_mean((heights - mean) ** 2, k), 0.0))
    # Coarsen by max-pooling so a thin bank or a sharp rock is not averaged away.
    ny, nx = (heights.shape[0] // stride) * stride, (heights.shape[1] // stride) * stride

    def pool(a: np.ndarray[Any, Any]) -> np.ndarray[Any, Any]:
        blocks = a[:ny, :nx].reshape(ny // stride, stride, nx // stride, stride)
        pooled: np.ndarray[Any, Any] = blocks.max(axis=(1, 3))
        return pooled

    slope_c, rough_c = pool(slope), pool(rough)
    track = _dilate(
        (slope_c > max_slope).astype(np.float32), round(body_overhang_m / (res_t * stride))
    )
    stable = np.clip(0.5 * slope_c / max_slope + 0.5 * rough_c / max_roughness_m, 0.0, 1.0)
    x0, y0 = terrain.origin_xy_m
    return Costmap(
        {"track": track, "stable": stable.astype(np.float32)},
        resolution_m=res_t * stride,
        origin_m=(x0, y0),
        outside_value=1.0,
    )


def _window(
    global_map: Costmap, layers: dict[str, FloatArray], xy: FloatArray, half_m: float
) -> Costmap:
    res = global_map.resolution_m
    x0, y0 = global_map.origin_m
    rows, cols = global_map.shape
    c0 = int(np.clip((xy[0] - half_m - x0) // res, 0, cols - 1))
    c1 = int(np.clip((xy[0] + half_m - x0) // res + 1, c0 + 1, cols))
    r0 = int(np.clip((xy[1] - half_m - y0) // res, 0, rows - 1))
    r1 = int(np.clip((xy[1] + half_m - y0) // res + 1, r0 + 1, rows))
    return Costmap(
        {name: np.ascontiguousarray(a[r0:r1, c0:c1]) for name, a in layers.items()},
        resolution_m=res,
        origin_m=(x0 + c0 * res, y0 + r0 * res),
        outside_value=1.0,
    )


def drive(
    scenario: str | SimScenario = "q2",
    controller: Controller | None = None,
    *,
    seed: int = 0,
    max_steps: int | None = None,
    config: SimConfig | None = None,
    window_m: float = 40.0,
    path_ahead_m: float = 60.0,
) -> SimDriveLog:
    """Drives `scenario` closed loop with `controller` (default: MPPI on the kinematic
    bicycle, 1024 samples x 40 steps, wheel footprint, `DRIVE_WEIGHTS`) from its start
    until the episode ends (goal, rollover, off course, stuck, time limit) or
    `max_steps`."""
    if max_steps is not None and max_steps < 1:
        # Zero steps would log no command, and every summary of the drive would fail.
        raise ConfigError(f"max_steps: must be >= 1 or None, got {max_steps}")
    env = OffroadEnv(scenario, config=config or SimConfig(lidar_columns=None))
    if controller is None:
        controller = Controller(
            KinematicBicycle(wheelbase_m=WHEELBASE_M),
            config=ControllerConfig(
                num_samples=1024,
                horizon_steps=40,
                dt_secs=env.dt_secs,
                seed=seed,
                smoothing=True,
                footprint_m=WHEEL_FOOTPRINT_M,
                weights=DRIVE_WEIGHTS,
            ),
        )
    global_map = geometry_costmap(env.terrain)
    layers = {name: global_map.layer(name) for name in global_map.layer_names}
    controller.reset()
    path = env.reference_path
    arc = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(path, axis=0).T))])
    obs, info = env.reset(seed=seed)
    states, commands, imu, truth, secs = [obs["state"]], [], [], [], []
    termination, truncated = None, False
    limit = max_steps if max_steps is not None else 10**9
    for _ in range(limit):
        controller.set_costmap(_window(global_map, layers, obs["state"][:2], window_m / 2))
        # The path ahead only: on a loop driven over laps the whole (repeated) path
        # would let the controller's nearest-point projection jump to a later lap.
        here = info["arc_length_m"]
        first = max(0, int(np.searchsorted(arc, here - 5.0, side="right")) - 1)
        last = int(np.searchsorted(arc, here + path_ahead_m, side="left")) + 1
        controller.set_reference_path(path[first : max(last, first + 2)])
        begin = time.perf_counter()
        command = controller.command(rear_axle_states(obs["state"])[0])
        secs.append(time.perf_counter() - begin)
        obs, _, terminated, truncated, info = env.step(command)
        states.append(obs["state"])
        commands.append(info["applied_action"])
        imu.append(obs["imu"][: obs["imu_count"]])
        truth.append(info["ground_truth"])
        if terminated or truncated:
            termination = info["termination"]
            break
    return SimDriveLog(
        scenario=env.scenario,
        states=np.asarray(states, np.float32),
        commands=np.asarray(commands, np.float32).reshape(-1, 2),
        imu=np.concatenate(imu) if imu else np.zeros((0, 10), np.float32),
        truth=np.concatenate(truth) if truth else np.zeros((0, 22), np.float32),
        command_secs=np.asarray(secs),
        termination=termination,
        truncated=bool(truncated),
        costmap=global_map,
    )
