"""`Navigator`: the paper's vehicle in one object. Each control cycle it turns the
latest LiDAR sweep into a costmap (any perception with the predictor's call shape),
fuses it into a rolling local map, and runs the MPPI controller over that map with
the chosen dynamics model. No prior map: it reads only what a real vehicle has.

The observation contract (`act`), a mapping with:

- `state` `(6,)`: the state estimate `[x_m, y_m, yaw_rad, vx_mps, vy_mps,
  yaw_rate_radps]` of the **centre of mass**, world pose and body-frame velocities
  (what `OffroadEnv` reports; the navigator converts to the rear axle itself);
- `lidar_points` `(N, 4)` `[x, y, z, intensity]` in the sensor frame, with optional
  `lidar_count` (valid leading rows, default all) and `lidar_new` (1 when this sweep
  was not given before; default 1), and `lidar_pose` `(7,)` world_from_sensor
  `[x, y, z, qx, qy, qz, qw]` of the sweep. Without `lidar_points` the cycle runs on
  the map as it stands;
- `imu` `(M, 10)` and `imu_count` (optional): the IMU samples of the cycle, columns
  `safenav.sim.IMU_COLUMNS`; kept in `recent_imu` for online adaptation.

Nothing else is read: not the simulator, its terrain or its ground truth. A recorded
log replays through the same `act`.

Faults: a non-finite or misshapen state raises `InvalidValueError` / `ShapeError`. A
sweep with no usable point fuses nothing (the map keeps what it had). When no sweep
has been fused for `max_map_age_secs`, the navigator stops trusting its map: it
commands a stop (steering held) and `last_info.fault` says `"stale_map"`; the
controller's own infeasible fallback is reported as `"no_feasible_rollout"`.
"""

from __future__ import annotations

import dataclasses
import math
import os
import time
from collections import deque
from collections.abc import Mapping
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Any, Literal, Protocol

import numpy as np
import numpy.typing as npt

from safenav import pretrained
from safenav._conv import FloatArray, as_f32
from safenav.control import WHEEL_FOOTPRINT_M, CommandInfo, Controller, ControllerConfig
from safenav.control.config import CostWeights
from safenav.costmap import Costmap
from safenav.dynamics import EnsembleDynamics, KinematicBicycle
from safenav.errors import ConfigError, InvalidValueError
from safenav.navigation.local_map import LocalMap, LocalMapConfig
from safenav.sim.env import PathProgress
from safenav.vehicle import rear_axle_states

__all__ = [
    "METHODS",
    "NAVIGATION_WEIGHTS",
    "Navigator",
    "NavigatorConfig",
    "NavigatorInfo",
    "Perception",
    "route_to_goal",
]

_Mask = npt.NDArray[np.bool_]
_Masks = tuple[_Mask | None, _Mask | None]
"""A prediction's observed cells: for its layers, and for `track` (`_predict`)."""

Method = Literal["ours", "ours_adapt", "elevation", "slope"]
METHODS: tuple[str, ...] = ("ours", "ours_adapt", "elevation", "slope")
"""Methods of `Navigator.pretrained` (every one perceives from the LiDAR alone)."""


class Perception(Protocol):
    """Anything that turns one sweep into a world-frame `Costmap`."""

    def predict(self, points: Any, *, speed_mps: float, world_from_sensor: Any) -> Costmap: ...


NAVIGATION_WEIGHTS = CostWeights(
    track=100.0,
    stable=5.0,
    stable_std=2.5,
    speed=1.0,
    target_speed_mps=8.33,
    path=0.5,
    track_lethal=None,
)
"""The paper's running cost `q = a1 Track + a2 Stable + a3 Speed` with a1 = 100
(per step and footprint point, on the `track` layer: for "ours" the anomaly model's
calibrated unfamiliar-terrain score, 0 on terrain like the driven terrain but for a
5 % false-alarm share, towards 1 on terrain less familiar than any driven cell
(`perception.anomaly`); 1 on blocked cells for the geometric baselines),
a2 = 5 on `stable + 0.5 stable_std` (the risk-aware read of the fused map: an unknown
cell, mean 0.5 and std 0.5, costs as much as a known cell of cost 0.75), a3 = 1 on
`(vx - 8.33 m/s)^2` (30 km/h), plus the path (0.5 per m^2 off the reference) and
progress terms the core uses to follow a route. The paper gives no values.

No `track_lethal` by default, a measured trade-off. The paper's anomalous regions
"are designated for avoidance", and the soft term's cost is bounded by the steps a
rollout spends on flagged cells, so a thin band of them, such as a bank's face,
costs less than braking: on Q2 (seed 3) the plan crossed a bank's face towards its
flat, familiar top and the car stuck against it. `track_lethal=0.99` (`track` >=
0.99 is less familiar than all but alpha / 100 = 0.05 % of the driven validation
cells) forbids that and took "ours" on Q2 from 12 to 14 of 15 runs
(`results/table2_lethal`), but on seed 0, the demo's, the car then brakes to a stop
facing the same bank (it cannot reverse) instead of reaching the goal. Enable it
with `--track-lethal 0.99` (`safenav experiment table2` / `q3`) or `[navigation]
track_lethal` (`safenav reproduce`).

Before the anomaly layer was calibrated, a1 = 1000 made a soft score of 0.5 on a
speed bump cost 100 times a whole stable layer's range, and the car swerved from the
bumps into a bank; at 100 it reached the goal at the baselines' speed."""


def route_to_goal(path: npt.NDArray[np.float64], goal_xy_m: npt.NDArray[np.float64]) -> Any:
    """`path` `(N, 2)` up to the goal's last projection onto it, then the goal: the
    route a controller should follow to stop at `goal_xy_m`. The last of the nearest
    projections (within 1 cm) is taken, so a loop whose goal is its start line keeps
    every lap."""
    start, end = path[:-1], path[1:]
    seg = end - start
    length_sq = np.einsum("ij,ij->i", seg, seg)
    t = np.clip(
        np.einsum("ij,ij->i", goal_xy_m - start, seg) / np.maximum(length_sq, 1e-18), 0.0, 1.0
    )
    foot = start + t[:, None] * seg
    distance = np.hypot(*(foot - goal_xy_m).T)
    k = int(np.flatnonzero(distance <= distance.min() + 0.01)[-1])
    route = [path[: k + 1]]
    if np.hypot(*(foot[k] - path[k])) > 1e-6:
        route.append(foot[k][None])
    if distance[k] > 1e-6:
        route.append(goal_xy_m[None])
    cut = np.concatenate(route)
    return cut if len(cut) >= 2 else path[:2]  # the goal is the route's first point


def _navigation_controller() -> ControllerConfig:
    return ControllerConfig(
        num_samples=512,
        horizon_steps=30,
        dt_secs=0.1,
        smoothing=True,
        footprint_m=WHEEL_FOOTPRINT_M,
        weights=NAVIGATION_WEIGHTS,
    )


@dataclass(frozen=True, kw_only=True)
class NavigatorConfig:
    """Settings of a `Navigator`.

    - `controller`: the MPPI settings (default: 512 samples x 30 steps of 0.1 s, the
      four-wheel footprint, `NAVIGATION_WEIGHTS`); `controller.dt_secs` is also the
      control period that `act` assumes between calls.
    - `local_map`: the rolling map (`LocalMapConfig`).
    - `path_behind_m`, `path_ahead_m`: the part of the reference path the controller
      sees each cycle (the path ahead only, so on a course driven over laps its
      nearest-point projection cannot jump to a later lap).
    - `max_map_age_secs`: how long the map is trusted without a new sweep.
    - `imu_history_secs`: how much IMU history `recent_imu` keeps.
    - `concurrent_perception`: predict each sweep on a worker thread while the
      controller runs on the map as it was, and fuse it at the start of the next
      cycle: the cycle takes about the longer of perception and control instead of
      their sum, and the map the controller sees is one cycle older. Results are the
      same whatever the threads' timing (each prediction is awaited before use).
    """

    controller: ControllerConfig = field(default_factory=_navigation_controller)
    local_map: LocalMapConfig = field(default_factory=LocalMapConfig)
    path_behind_m: float = 5.0
    path_ahead_m: float = 60.0
    max_map_age_secs: float = 1.0
    imu_history_secs: float = 3.0
    concurrent_perception: bool = False

    def __post_init__(self) -> None:
        if not isinstance(self.controller, ControllerConfig):
            raise ConfigError(
                f"controller: expected a ControllerConfig, got {type(self.controller).__name__}"
            )
        if not isinstance(self.local_map, LocalMapConfig):
            raise ConfigError(
                f"local_map: expected a LocalMapConfig, got {type(self.local_map).__name__}"
            )
        for name in ("path_behind_m", "path_ahead_m", "max_map_age_secs", "imu_history_secs"):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value >= 0):
                raise ConfigError(f"{name}: must be a finite number >= 0, got {value!r}")
        if self.path_ahead_m <= 0:
            raise ConfigError(f"path_ahead_m: must be > 0, got {self.path_ahead_m}")


@dataclass(frozen=True)
class NavigatorInfo:
    """One `act`: the command sent, whether a new sweep was fused (`new_sweep`,
    `fused_cells`), the map's age, the controller's `CommandInfo` (None when the
    navigator stopped without asking it) and `fault` (None, `"stale_map"` or
    `"no_feasible_rollout"`)."""

    command: FloatArray
    new_sweep: bool
    fused_cells: int
    map_age_secs: float
    control: CommandInfo | None
    fault: str | None


class Navigator:
    """Perception -> local map -> MPPI (module docs for the observation contract).

    Args:
        perception: a `CostmapPredictor`, `ElevationCostmap`, `SlopeCostmap` or
            anything with their `predict(points, *, speed_mps, world_from_sensor)`.
        dynamics: `KinematicBicycle` or `EnsembleDynamics`.
        config: `NavigatorConfig`.
        method: a label for reports (e.g. `"ours"`).
    """

    def __init__(
        self,
        perception: Perception,
        dynamics: KinematicBicycle | EnsembleDynamics,
        *,
        config: NavigatorConfig | None = None,
        method: str = "custom",
    ) -> None:
        if not callable(getattr(perception, "predict", None)):
            raise ConfigError(
                "perception: expected an object with predict(points, *, speed_mps, "
                f"world_from_sensor), got {type(perception).__name__}"
            )
        self.config = NavigatorConfig() if config is None else config
        if not isinstance(self.config, NavigatorConfig):
            raise ConfigError(f"config: expected a NavigatorConfig, got {type(config).__name__}")
        self.perception = perception
        self.method = str(method)
        self.controller = Controller(dynamics, config=self.config.controller)
        self.local_map = LocalMap(self.config.local_map)
        self.recent_imu: deque[npt.NDArray[np.float32]] = deque()
        self.last_timings_ms: dict[str, float] = {}
        self.last_info: NavigatorInfo | None = None
        self._progress: PathProgress | None = None
        self._path: npt.NDArray[np.float64] | None = None
        self._arc: npt.NDArray[np.float64] | None = None
        self._map_age_secs = math.inf
        self._cycles = 0
        self._executor: ThreadPoolExecutor | None = None
        self._pending: Future[tuple[Costmap, _Masks, float]] | None = None

    @classmethod
    def pretrained(
        cls,
        method: Method = "ours",
        *,
        config: NavigatorConfig | None = None,
        num_threads: int | None = None,
        weights_dir: str | os.PathLike[str] | None = None,
        adaptation: Mapping[str, Any] | None = None,
    ) -> Navigator:
        """A navigator on the package's shipped weights (`safenav.pretrained`): the
        PENN dynamics for every method, and for `"ours"` the cost network with its
        anomaly model; `"ours_adapt"` the meta-trained cost network (`"costmodel_meta"`)
        adapted online from the IMU (`perception.online.AdaptiveCostmapPredictor`);
        `"elevation"` (a persistent Kalman elevation map with
        Wermelinger's filters) and `"slope"` (per-sweep plane slope) are the paper's
        geometric baselines. `num_threads` overrides the controller's threads;
        `weights_dir` loads the same files from another folder (`safenav.pretrained.path`),
        e.g. weights `safenav reproduce` trained. `adaptation` sets fields of
        `"ours_adapt"`'s `OnlineAdaptationConfig` (e.g. `{"start_after_impacts": 3}`)."""
        # Each perception loads when asked for: the networks import torch, the
        # baselines PyWavelets; a navigator built from parts needs neither.
        from safenav.perception.baselines import ElevationCostmap, SlopeCostmap

        if method not in METHODS:
            raise ConfigError(f"method: expected one of {METHODS}, got {method!r}")
        if adaptation and method != "ours_adapt":
            raise ConfigError(f'adaptation: only "ours_adapt" adapts, not {method!r}')
        config = NavigatorConfig() if config is None else config
        if num_threads is not None:
            config = dataclasses.replace(
                config, controller=config.controller.replace(num_threads=num_threads)
            )
        perception: Perception
        if method == "ours":
            from safenav.perception.predictor import CostmapPredictor

            perception = CostmapPredictor.from_checkpoint(
                pretrained.path("costmodel", weights_dir=weights_dir)
            )
        elif method == "ours_adapt":
            from safenav.perception.online import AdaptiveCostmapPredictor

            perception = AdaptiveCostmapPredictor.from_checkpoint(
                pretrained.path("costmodel_meta", weights_dir=weights_dir), overrides=adaptation
            )
        elif method == "elevation":
            perception = ElevationCostmap(persistent=True)
        else:
            perception = SlopeCostmap()
        dynamics = EnsembleDynamics.from_checkpoint(
            pretrained.path("penn", weights_dir=weights_dir)
        )
        return cls(perception, dynamics, config=config, method=method)

    # The loop -----------------------------------------------------------------------

    def reset(self, *, reference_path: Any, goal_xy_m: Any = None) -> None:
        """Starts a new drive along `reference_path` `(N, 2)` world waypoints (N >= 2):
        forgets the map, the controller's warm start and history, and the IMU.

        `goal_xy_m` `(2,)`, the mission's goal where the route runs on past it (Q2's
        does, by 10 m): the controller then follows the route only to the goal's
        last projection onto it and from there to the goal itself, so a car that
        swerved round an obstacle beside the goal turns back to it instead of
        driving on to the route's end (`route_to_goal`)."""
        path = as_f32(
            "reference_path", reference_path, (None, 2), finite=True, describe="(N, 2)"
        ).astype(np.float64)
        if len(path) < 2:
            raise InvalidValueError(f"reference_path: needs >= 2 waypoints, got {len(path)}")
        if goal_xy_m is not None:
            goal = as_f32("goal_xy_m", goal_xy_m, (2,), finite=True, describe="(2,)")
            path = route_to_goal(path, goal.astype(np.float64))
        self._path = path
        self._arc = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(path, axis=0).T))])
        self._progress = None
        self._drop_pending()
        self.controller.reset()
        self.local_map.reset()
        self.recent_imu.clear()
        self.last_info = None
        self.last_timings_ms = {}
        self._map_age_secs = math.inf
        self._cycles = 0
        reset_perception = getattr(self.perception, "reset", None)
        if callable(reset_perception):
            reset_perception()

    @property
    def costmap(self) -> Costmap:
        """The fused local map the controller drives on."""
        return self.local_map.costmap()

    def act(self, observation: Mapping[str, Any]) -> FloatArray:
        """One control cycle: returns `(2,)` float32 `[steer_rad, speed_cmd_mps]`."""
        clock = time.perf_counter
        start = clock()
        if self._path is None or self._arc is None:
            raise ConfigError("act: call reset(reference_path=...) first")
        if not isinstance(observation, Mapping) or "state" not in observation:
            raise ConfigError("observation: expected a mapping with at least 'state'")
        state_com = as_f32(
            "observation['state']", observation["state"], (6,), finite=True, describe="(6,)"
        )
        state = rear_axle_states(state_com)[0].astype(np.float32)
        dt = self.config.controller.dt_secs
        imu = self._keep_imu(observation)
        observe = getattr(self.perception, "observe", None)
        if imu is not None and callable(observe):
            # Self-supervision for online adaptation (perception.online).
            observe(imu, state_com)

        # Perception and fusion.
        self.local_map.follow(state[:2])
        self.local_map.advance(dt if self._cycles else 0.0)
        self._map_age_secs += dt
        speed = float(math.hypot(float(state_com[3]), float(state_com[4])))
        sweep = self._sweep_of(observation)
        perception_ms = fuse_ms = 0.0
        fused = 0
        if self._pending is not None:
            # The previous cycle's sweep, predicted while its controller ran.
            prediction, masks, perception_ms = self._pending.result()
            self._pending = None
            fused, fuse_ms = self._fuse(prediction, masks)
        if sweep is not None:
            if self.config.concurrent_perception and self._cycles > 0:
                self._pending = self._worker().submit(self._predict, *sweep, speed)
            else:
                prediction, masks, perception_ms = self._predict(*sweep, speed)
                fused, fuse_ms = self._fuse(prediction, masks)
        map_start = clock()
        costmap = self.local_map.costmap()
        self.controller.set_costmap(costmap)
        map_ms = (clock() - map_start) * 1e3

        # Control.
        control_start = clock()
        self.controller.set_reference_path(self._path_ahead(state[:2]))
        fault: str | None = None
        info: CommandInfo | None = None
        if self._map_age_secs > self.config.max_map_age_secs:
            command = np.array([self._last_steer(), 0.0], np.float32)
            fault = "stale_map"
        else:
            command = self.controller.command(state)
            info = self.controller.last_info
            if info is not None and not info.feasible:
                fault = "no_feasible_rollout"
        end = clock()
        self._cycles += 1
        self.last_timings_ms = {
            "perception": perception_ms,
            "map": map_ms + fuse_ms,
            "control": (end - control_start) * 1e3,
            "total": (end - start) * 1e3,
        }
        self.last_info = NavigatorInfo(
            command=command,
            new_sweep=sweep is not None,
            fused_cells=fused,
            map_age_secs=self._map_age_secs,
            control=info,
            fault=fault,
        )
        return command

    # Parts of a cycle -----------------------------------------------------------------

    def _sweep_of(self, observation: Mapping[str, Any]) -> tuple[Any, Any] | None:
        """The observation's sweep `(points, world_from_sensor)` if it is new."""
        points = observation.get("lidar_points")
        if points is None:
            return None
        if not (bool(int(observation.get("lidar_new", 1))) or self._cycles == 0):
            return None
        if "lidar_pose" not in observation:
            raise ConfigError("observation: 'lidar_points' given without 'lidar_pose'")
        count = observation.get("lidar_count")
        points = np.asarray(points)
        if count is not None:
            count = int(count)
            if not 0 <= count <= len(points):
                raise InvalidValueError(
                    f"observation['lidar_count']: must be in [0, {len(points)}], got {count}"
                )
            points = points[:count]
        return points, observation["lidar_pose"]

    def _predict(
        self, points: Any, world_from_sensor: Any, speed_mps: float
    ) -> tuple[Costmap, _Masks, float]:
        """The perception's costmap of one sweep, its observed-cells masks for the
        layers and for `track` (module docs of `local_map`) and the milliseconds it
        took."""
        start = time.perf_counter()
        prediction = self.perception.predict(
            points, speed_mps=speed_mps, world_from_sensor=world_from_sensor
        )

        def mask(name: str) -> npt.NDArray[np.bool_] | None:
            value = getattr(self.perception, name, None)
            return None if value is None or np.shape(value) != prediction.shape else value

        known = mask("last_known")
        track_known = mask("last_track_known") if known is not None else None
        return prediction, (known, track_known), (time.perf_counter() - start) * 1e3

    def _fuse(self, prediction: Costmap, masks: _Masks) -> tuple[int, float]:
        start = time.perf_counter()
        fused = self.local_map.fuse(prediction, observed=masks[0], track_observed=masks[1])
        if fused > 0:
            self._map_age_secs = 0.0
        return fused, (time.perf_counter() - start) * 1e3

    def _worker(self) -> ThreadPoolExecutor:
        if self._executor is None:
            self._executor = ThreadPoolExecutor(1, thread_name_prefix="safenav-perception")
        return self._executor

    def close(self) -> None:
        """Waits for a prediction in flight and stops the perception thread."""
        self._drop_pending()
        if self._executor is not None:
            self._executor.shutdown(wait=True)
            self._executor = None

    def _drop_pending(self) -> None:
        if self._pending is not None:
            self._pending.result()
            self._pending = None

    def _keep_imu(self, observation: Mapping[str, Any]) -> npt.NDArray[np.float32] | None:
        imu = observation.get("imu")
        if imu is None:
            return None
        rows = np.asarray(imu, np.float32)
        if rows.ndim != 2 or rows.shape[1] != 10:
            raise ConfigError(f"observation['imu']: expected (M, 10), got {rows.shape}")
        count = observation.get("imu_count")
        if count is not None:
            rows = rows[: int(count)]
        if len(rows):
            self.recent_imu.append(rows.copy())
        keep = max(1, math.ceil(self.config.imu_history_secs / self.config.controller.dt_secs))
        while len(self.recent_imu) > keep:
            self.recent_imu.popleft()
        return rows if len(rows) else None

    def _path_ahead(self, xy: FloatArray) -> npt.NDArray[np.float64]:
        assert self._path is not None and self._arc is not None
        if self._progress is None:
            self._progress = PathProgress(self._path)  # type: ignore[arg-type]
            here = self._progress.reset(xy.astype(np.float64))
        else:
            here = self._progress.update(xy.astype(np.float64))
        arc = self._arc
        first = max(0, int(np.searchsorted(arc, here - self.config.path_behind_m, "right")) - 1)
        last = int(np.searchsorted(arc, here + self.config.path_ahead_m, "left")) + 1
        return self._path[first : max(last, first + 2)]

    def _last_steer(self) -> float:
        if self.last_info is None:
            return 0.0
        return float(self.last_info.command[0])

    def __repr__(self) -> str:
        c = self.config.controller
        return (
            f"Navigator(method={self.method!r}, perception={type(self.perception).__name__}, "
            f"dynamics={self.controller.dynamics!r}, num_samples={c.num_samples}, "
            f"horizon_steps={c.horizon_steps})"
        )
