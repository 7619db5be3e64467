"""`OffroadEnv`: the simulator as a `gymnasium.Env`. One `step` is one control period
(0.1 s by default), simulated in Rust in a single call with the GIL released.

Action: `Box([-max_steer_rad, -max_reverse_speed_mps], [max_steer_rad,
max_forward_speed_mps])` (defaults `[-0.6, -5] .. [0.6, 25]`), `[steer_rad,
speed_cmd_mps]`. Out-of-range actions are *clamped* to the box (`info["action_clamped"]`
says so, `info["applied_action"]` is what the car got); NaN / inf actions raise
`InvalidValueError`; a wrong shape raises `ShapeError`.

Observation (`Dict`, fixed shapes as Gymnasium needs):

- `state` `(6,)` float32: `[x_m, y_m, yaw_rad, vx_mps, vy_mps, yaw_rate_radps]`, body
  velocities.
- `imu` `(samples_per_step, 10)` float32: the IMU samples of this step (at
  `SimConfig.imu_rate_hz`, by default the physics rate: 200 Hz, 20 per 0.1 s; at a
  lower rate each sample is the mean over its physics steps), columns `IMU_COLUMNS`
  (`time_secs`, body-frame specific force xyz incl. gravity (+9.81 on z at rest),
  angular velocity xyz, angular acceleration xyz). Rows past `imu_count` are zero (an
  episode that ended inside the step; all zero after `reset`).
- `imu_count` (Discrete): valid rows of `imu`.
- with a LiDAR: `lidar_points` `(channels * columns, 4)` float32 `[x, y, z,
  intensity]` in the sensor frame, the latest sweep padded with zeros (read-only: the
  same array until the next sweep, copy it to modify it); `lidar_count`
  (Discrete) its valid rows; `lidar_new` (Discrete(2)) 1 when a sweep completed during
  this step (always after `reset`); `lidar_pose` `(7,)` float32 world_from_sensor `[x,
  y, z, qx, qy, qz, qw]` of that sweep.

Reward (for RL users; MPPI ignores it): `progress_m - vertical_accel_weight *
mean((f_z - 9.81)^2)` over the step's IMU samples, where `progress_m` is the arc length
gained along the reference path; `-rollover_penalty` on rollover, `+goal_bonus` at the
goal.

Episode end: `terminated` on rollover, leaving the course (or the map), getting stuck,
reaching the goal, or a physics blow-up (`info["error"]` set; the next `step` raises
`SimulationError`, `reset` recovers); `truncated` at `max_episode_secs`.
`info["termination"]` names the event.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from safenav import _core
from safenav._conv import FloatArray, as_f32
from safenav.errors import ConfigError, InvalidValueError
from safenav.sim.render import TopDownRenderer
from safenav.sim.scenarios import SimScenario, StartPose, get_scenario, load_scenario

__all__ = [
    "IMU_COLUMNS",
    "TRUTH_COLUMNS",
    "OffroadEnv",
    "PathProgress",
    "RewardConfig",
    "SimConfig",
]

IMU_COLUMNS: tuple[str, ...] = tuple(_core.IMU_COLUMNS)
"""Columns of the IMU arrays."""
TRUTH_COLUMNS: tuple[str, ...] = tuple(_core.TRUTH_COLUMNS)
"""Columns of the ground-truth arrays (`info["ground_truth"]`): pose (position,
quaternion xyzw, roll/pitch/yaw), body velocities, body angular rates, and Table II's
vertical velocity / acceleration and roll / pitch angular acceleration."""

GRAVITY_MPS2 = 9.81
BOUND = 1.0e6
"""Finite bound of the observation boxes (Gymnasium warns on infinite ones)."""

# The defaults live in the Rust core (`SimulatorConfig::default()`); read them once.
_DEFAULTS = _core.default_sim_config()
_DEFAULT_LIDAR: Mapping[str, Any] = _DEFAULTS["lidar"] or {}  # never None there


@dataclass(frozen=True)
class SimConfig:
    """Rates and sensors. `lidar_columns=None` turns the LiDAR off; `imu_rate_hz=None`
    runs the IMU at the physics rate, otherwise it must be >= 100 Hz and divide the
    physics rate a whole number of times (each sample is then the mean over its physics
    steps; `InvalidValueError` / `ConfigError` naming `imu_rate_hz` otherwise); `imu`,
    `lidar`, `limits` are overrides of the Rust configs' fields by name (e.g. `imu={
    "accel_noise_std_mps2": 0.0}`, `lidar={"dropout_probability": 0.0}`). The defaults
    are the Rust core's (`_core.default_sim_config()`)."""

    physics_rate_hz: float = _DEFAULTS["world"]["physics_rate_hz"]
    imu_rate_hz: float | None = None
    control_period_secs: float = _DEFAULTS["control_period_secs"]
    lidar_columns: int | None = _DEFAULT_LIDAR["columns"]
    lidar_rate_hz: float = _DEFAULT_LIDAR["rate_hz"]
    imu: Mapping[str, Any] = field(default_factory=dict)
    lidar: Mapping[str, Any] = field(default_factory=dict)
    limits: Mapping[str, Any] = field(default_factory=dict)

    def to_dict(self, vehicle: Mapping[str, Any]) -> dict[str, Any]:
        """The form `_core.Simulator` takes (the Rust `SimulatorConfig`'s serde form)."""
        lidar = (
            None
            if self.lidar_columns is None
            else {"columns": self.lidar_columns, "rate_hz": self.lidar_rate_hz, **self.lidar}
        )
        imu_rate_hz = self.physics_rate_hz if self.imu_rate_hz is None else self.imu_rate_hz
        return {
            "control_period_secs": self.control_period_secs,
            "lidar": lidar,
            "world": {
                "physics_rate_hz": self.physics_rate_hz,
                "imu_rate_hz": imu_rate_hz,
                "vehicle": dict(vehicle),
                "imu": dict(self.imu),
                "limits": dict(self.limits),
            },
        }


@dataclass(frozen=True)
class RewardConfig:
    vertical_accel_weight: float = 0.02
    rollover_penalty: float = 50.0
    goal_bonus: float = 50.0


class PathProgress:
    """Arc length along a polyline, tracked monotonically so a loop driven over laps
    (the path repeated) is not confused between laps: each query searches only a
    window of segments around the last match."""

    def __init__(self, path: FloatArray, *, window: int = 40) -> None:
        self.path = np.asarray(path, np.float64)
        d = np.diff(self.path, axis=0)
        self._d = d
        self._len2 = np.maximum(np.einsum("ij,ij->i", d, d), 1e-12)
        self._cum = np.concatenate([[0.0], np.cumsum(np.sqrt(self._len2))])
        self.total_m = float(self._cum[-1])
        self._window = window
        self._index = 0

    def reset(self, xy: FloatArray) -> float:
        self._index = 0
        return self.update(xy)

    def update(self, xy: FloatArray) -> float:
        """Arc length of the projection of `xy`; returns it."""
        lo = max(0, self._index - 5)
        hi = min(len(self._d), self._index + self._window)
        a = self.path[lo:hi]
        d = self._d[lo:hi]
        s = np.clip(np.einsum("ij,ij->i", xy - a, d) / self._len2[lo:hi], 0.0, 1.0)
        near = a + s[:, None] * d
        k = int(np.argmin(np.einsum("ij,ij->i", near - xy, near - xy)))
        self._index = lo + k
        self.distance_m = float(np.hypot(*(near[k] - xy)))
        return float(self._cum[lo + k] + s[k] * math.sqrt(self._len2[lo + k]))


class OffroadEnv(gym.Env[dict[str, Any], FloatArray]):
    """The off-road simulator as a Gymnasium environment (spec in the module docs).

    Args:
        scenario: a built-in name (`SCENARIO_NAMES`), a `SimScenario`, or a path to a
            scenario TOML file.
        config: rates and sensors.
        reward: reward weights.
        render_mode: None or "rgb_array" (a top view: hillshaded terrain, course,
            goal, the car and its recent trajectory).
        max_episode_secs: overrides the scenario's time limit.

    `reset(seed=..., options=...)` options: `start` (a dict of `xy_m`, `yaw_rad`,
    `speed_mps`) overrides the start pose; `terrain_seed` picks the terrain of a
    scenario whose `terrain_seed` is None.
    """

    # gymnasium.Env declares `metadata` as a plain attribute, so no ClassVar here.
    metadata: dict[str, Any] = {"render_modes": ["rgb_array"], "render_fps": 10}  # noqa: RUF012

    def __init__(
        self,
        scenario: str | SimScenario = "flat",
        *,
        config: SimConfig | None = None,
        reward: RewardConfig | None = None,
        render_mode: str | None = None,
        max_episode_secs: float | None = None,
    ) -> None:
        if isinstance(scenario, SimScenario):
            self.scenario = scenario
        elif isinstance(scenario, str) and scenario.endswith(".toml"):
            self.scenario = load_scenario(scenario)
        elif isinstance(scenario, str):
            self.scenario = get_scenario(scenario)
        else:
            raise ConfigError(
                f"scenario: expected a name, a SimScenario or a .toml path, got {scenario!r}"
            )
        if render_mode not in (None, "rgb_array"):
            raise ConfigError(f"render_mode: expected None or 'rgb_array', got {render_mode!r}")
        self.render_mode = render_mode
        self.config = config or SimConfig()
        self.reward_config = reward or RewardConfig()
        # `or` would turn an explicit 0 into the scenario's limit, and NaN compares
        # false with every time (never truncating): each is refused by name instead.
        limit = self.scenario.max_episode_secs if max_episode_secs is None else max_episode_secs
        name = "max_episode_secs" if max_episode_secs is not None else "scenario.max_episode_secs"
        try:
            limit = float(limit)
        except (TypeError, ValueError):
            raise InvalidValueError(f"{name}: expected a number, got {limit!r}") from None
        if not (math.isfinite(limit) and limit > 0):
            raise InvalidValueError(f"{name}: must be finite and > 0, got {limit}")
        self.max_episode_secs = limit
        self._config_dict = self.config.to_dict(self.scenario.vehicle)
        self._terrains: dict[int, _core.Terrain] = {}
        self._terrain_seed = self._pick_terrain_seed(None)
        self.terrain = self._terrain(self._terrain_seed)
        self._start = self.scenario.start
        self.sim = self._new_sim(0)
        self.samples_per_step = int(self.sim.imu_samples_per_control)
        self.dt_secs = float(self.sim.control_period_secs)
        low, high = self.sim.action_bounds
        self.action_space = spaces.Box(
            np.asarray(low, np.float32), np.asarray(high, np.float32), dtype=np.float32
        )
        obs: dict[str, spaces.Space[Any]] = {
            "state": spaces.Box(-BOUND, BOUND, (6,), np.float32),
            "imu": spaces.Box(-BOUND, BOUND, (self.samples_per_step, len(IMU_COLUMNS)), np.float32),
            "imu_count": spaces.Discrete(self.samples_per_step + 1),
        }
        shape = self.sim.lidar_shape
        self.max_points = 0 if shape is None else shape[0] * shape[1]
        if shape is not None:
            obs["lidar_points"] = spaces.Box(-BOUND, BOUND, (self.max_points, 4), np.float32)
            obs["lidar_count"] = spaces.Discrete(self.max_points + 1)
            obs["lidar_new"] = spaces.Discrete(2)
            obs["lidar_pose"] = spaces.Box(-BOUND, BOUND, (7,), np.float32)
        self.observation_space = spaces.Dict(obs)
        self.reference_path = self.scenario.reference_path
        self._progress = PathProgress(self.reference_path)
        self._lidar_points = np.zeros((self.max_points, 4), np.float32)
        self._lidar_count = 0
        self._lidar_pose = np.zeros(7, np.float32)
        self._lidar_pose[6] = 1.0
        self._trajectory: list[FloatArray] = []
        self._arc_m = 0.0
        self._renderer: Any = None
        self.last_sweeps: list[tuple[FloatArray, FloatArray, int]] = []
        """Every sweep of the last step (or reset), unpadded: `(points, pose, index)`."""
        self.last_truth: FloatArray = np.zeros((0, len(TRUTH_COLUMNS)), np.float32)

    # ---- construction helpers ----

    def _pick_terrain_seed(self, requested: Any) -> int:
        if self.scenario.terrain_seed is not None:
            return int(self.scenario.terrain_seed)
        if requested is not None:
            if isinstance(requested, bool) or not isinstance(requested, int | np.integer):
                raise InvalidValueError(
                    f"options['terrain_seed']: expected an integer, got {requested!r}"
                )
            if not 0 <= requested < 2**64:
                raise InvalidValueError(
                    f"options['terrain_seed']: must be in [0, 2**64), got {requested}"
                )
            return int(requested)
        return 0

    def _terrain(self, seed: int) -> _core.Terrain:
        if seed not in self._terrains:
            if len(self._terrains) >= 4:
                self._terrains.pop(next(iter(self._terrains)))
            self._terrains[seed] = _core.Terrain(self.scenario.terrain_dict(), seed=seed)
        return self._terrains[seed]

    def _new_sim(self, seed: int) -> _core.Simulator:
        return _core.Simulator(
            self.terrain,
            course=self.scenario.course.rust_dict(),
            start=self._start.to_dict(),
            config=self._config_dict,
            seed=seed,
        )

    # ---- gymnasium API ----

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, Any], dict[str, Any]]:
        # Checked here so a bad seed or options gives a SafenavError naming it, not
        # gymnasium's or dict()'s own TypeError.
        if seed is not None and (
            isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0
        ):
            raise InvalidValueError(f"seed: expected None or an integer >= 0, got {seed!r}")
        if options is not None and not isinstance(options, Mapping):
            raise ConfigError(f"options: expected a dict or None, got {type(options).__name__}")
        super().reset(seed=None if seed is None else int(seed))
        options = dict(options or {})
        if "start" in options and not isinstance(options["start"], Mapping):
            raise ConfigError(f"options['start']: expected a dict, got {options['start']!r}")
        unknown = sorted(set(options) - {"start", "terrain_seed"})
        if unknown:
            raise ConfigError(
                f"options: unknown key(s) {unknown}; expected 'start', 'terrain_seed'"
            )
        noise_seed = int(self.np_random.integers(0, 2**63 - 1))
        requested = options.get("terrain_seed")
        if requested is None and self.scenario.terrain_seed is None:
            requested = int(self.np_random.integers(0, 2**31 - 1))
        terrain_seed = self._pick_terrain_seed(requested)
        start = self.scenario.start
        if "start" in options:
            start = StartPose.from_dict({**self.scenario.start.to_dict(), **options["start"]})
        if terrain_seed != self._terrain_seed or start != self._start:
            self._terrain_seed = terrain_seed
            self.terrain = self._terrain(terrain_seed)
            self._start = start
            self.sim = self._new_sim(noise_seed)
        else:
            self.sim.reset(noise_seed)
        self.seed_used = noise_seed
        self.terrain_seed_used = terrain_seed
        state = self.sim.state()
        self._arc_m = self._progress.reset(state[:2].astype(np.float64))
        self._trajectory = [state[:2].copy()]
        self.last_truth = self.sim.truth()[None, :]
        sweep = self.sim.sweep_now()
        self._take_sweeps([] if sweep is None else [sweep])
        obs = self._observation(
            state, np.zeros((0, len(IMU_COLUMNS)), np.float32), sweep is not None
        )
        info = {
            "time_secs": 0.0,
            "termination": None,
            "progress_m": 0.0,
            "arc_length_m": self._arc_m,
            "noise_seed": noise_seed,
            "terrain_seed": terrain_seed,
            "ground_truth": self.last_truth,
        }
        return obs, info

    def step(self, action: Any) -> tuple[dict[str, Any], float, bool, bool, dict[str, Any]]:
        a = as_f32("action", action, (2,), finite=True, describe="(2,) [steer_rad, speed_cmd_mps]")
        out = self.sim.step(a)
        state: FloatArray = out["state"]
        imu: FloatArray = out["imu"]
        self.last_truth = out["truth"]
        self._take_sweeps(out["sweeps"])
        termination: str | None = out["termination"]
        arc = self._progress.update(state[:2].astype(np.float64))
        progress = arc - self._arc_m
        self._arc_m = arc
        self._trajectory.append(state[:2].copy())
        if len(self._trajectory) > 600:
            del self._trajectory[:100]

        rc = self.reward_config
        reward = progress
        if len(imu):
            fz = imu[:, 3].astype(np.float64)
            reward -= rc.vertical_accel_weight * float(np.mean((fz - GRAVITY_MPS2) ** 2))
        if termination == "rollover":
            reward -= rc.rollover_penalty
        elif termination == "goal_reached":
            reward += rc.goal_bonus
        terminated = termination is not None
        time_secs = float(out["time_secs"])
        truncated = (not terminated) and time_secs >= self.max_episode_secs - 1e-6
        info: dict[str, Any] = {
            "time_secs": time_secs,
            "termination": termination,
            "applied_action": out["applied_action"],
            "action_clamped": bool(out["clamped"]),
            "progress_m": progress,
            "arc_length_m": arc,
            "distance_to_path_m": self._progress.distance_m,
            "travel_m": float(out["travel_m"]),
            "ground_truth": self.last_truth,
            "sweeps_completed": len(self.last_sweeps),
        }
        if termination == "physics_blow_up":
            info["error"] = "physics blow-up: the simulation produced a non-finite state"
            reward = 0.0
        obs = self._observation(state, imu, bool(self.last_sweeps))
        return obs, float(reward), terminated, truncated, info

    def render(self) -> np.ndarray[Any, np.dtype[np.uint8]] | None:
        if self.render_mode != "rgb_array":
            return None
        if self._renderer is None:
            self._renderer = TopDownRenderer(self.terrain, self.scenario)
        elif self._renderer.terrain is not self.terrain:
            self._renderer.set_terrain(self.terrain)
        frame: np.ndarray[Any, np.dtype[np.uint8]] = self._renderer.draw(
            self.sim.state(), np.asarray(self._trajectory, np.float32)
        )
        return frame

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    # ---- observation ----

    def _take_sweeps(self, sweeps: list[tuple[FloatArray, FloatArray, int, int]]) -> None:
        """Keeps the step's sweeps. Rust pads each to the observation's fixed
        `(max_points, 4)` with the GIL released, so the observation is that array itself
        (read-only, shared by the observations until the next sweep) and `last_sweeps`
        holds views of it: no copy of the ~2 MB sweep per step in Python."""
        self.last_sweeps = []
        for padded, pose, index, count in sweeps:
            padded.flags.writeable = False
            pose.flags.writeable = False
            self.last_sweeps.append((padded[:count], pose, int(index)))
            self._lidar_points, self._lidar_count, self._lidar_pose = padded, count, pose

    def _observation(self, state: FloatArray, imu: FloatArray, new_sweep: bool) -> dict[str, Any]:
        if len(imu) == self.samples_per_step:
            padded = imu  # a fresh array from Rust: no padding, no copy
        else:
            padded = np.zeros((self.samples_per_step, len(IMU_COLUMNS)), np.float32)
            padded[: len(imu)] = imu
        obs: dict[str, Any] = {
            "state": state,
            "imu": padded,
            "imu_count": np.int64(len(imu)),
        }
        if self.max_points:
            obs["lidar_points"] = self._lidar_points
            obs["lidar_count"] = np.int64(self._lidar_count)
            obs["lidar_new"] = np.int64(new_sweep)
            obs["lidar_pose"] = self._lidar_pose
        return obs
