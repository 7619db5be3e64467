"""Collecting PENN training data in the simulator: command policies (random, sinusoidal,
and MPPI active exploration on the ensemble's disagreement) and episode collection.

State convention: every ``Episode`` this module returns holds the state of the **rear
axle**, the controller's reference (``safenav.vehicle``): ``x_m, y_m`` of the rear
axle, ``vx_mps`` (the same at every point of the rigid body), ``vy_mps`` of the rear
axle (``vy_cg - REAR_AXLE_TO_CG_M * yaw_rate``) and ``yaw_rate_radps``. A PENN trained
on these episodes therefore predicts exactly what ``Controller`` feeds it.
"""

from __future__ import annotations

import math
import os
from abc import ABC, abstractmethod
from dataclasses import dataclass
from numbers import Integral, Real
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from safenav.control import WHEEL_FOOTPRINT_M, Controller, ControllerConfig
from safenav.control.config import CostWeights
from safenav.dynamics.data import Episode
from safenav.dynamics.ensemble import EnsembleDynamics
from safenav.dynamics.kinematic import KinematicBicycle
from safenav.errors import ConfigError, InvalidValueError
from safenav.perception.ground_truth import GroundTruthCostmap
from safenav.sim.env import OffroadEnv, SimConfig
from safenav.sim.recorder import EpisodeRecorder, read_episode
from safenav.sim.scenarios import SimScenario
from safenav.vehicle import rear_axle_states

__all__ = [
    "ActiveExplorationPolicy",
    "CollectionPolicy",
    "RandomPolicy",
    "SinusoidalPolicy",
    "collect_episodes",
    "collect_steps",
    "read_episodes",
    "rear_axle_states",
]

Array = npt.NDArray[np.float64]

#: Command box of every policy here, the controller's default box (``ControllerConfig``):
#: data outside what the controller can ever command would be wasted budget.
STEER_LIMIT_RAD = 0.5
SPEED_RANGE_MPS = (0.0, 12.0)


def _number(value: Any, *, name: str) -> float:
    if isinstance(value, bool) or not isinstance(value, Real) or not math.isfinite(value):
        raise ConfigError(f"{name}: expected a finite number, got {value!r}")
    return float(value)


def _range(value: Any, *, name: str, low: float = -math.inf) -> tuple[float, float]:
    try:
        first, second = value
    except (TypeError, ValueError):
        raise ConfigError(f"{name}: expected a (min, max) pair, got {value!r}") from None
    a, b = _number(first, name=f"{name}[0]"), _number(second, name=f"{name}[1]")
    if not low <= a <= b:
        raise ConfigError(f"{name}: expected {low} <= min <= max, got {value!r}")
    return a, b


def _count(value: Any, *, name: str, minimum: int = 1) -> int:
    if isinstance(value, bool) or not isinstance(value, Integral) or value < minimum:
        raise ConfigError(f"{name}: expected an integer >= {minimum}, got {value!r}")
    return int(value)


class CollectionPolicy(ABC):
    """Chooses ``[steer_rad, speed_cmd_mps]`` every control step of an episode.

    ``reset(env, seed=...)`` starts an episode (the env is already reset; a policy may
    read its terrain); ``act(state)`` gets the rear-axle state ``(6,)`` and returns the
    command ``(2,)``. The same seed gives the same commands for the same states.
    """

    name: str = "policy"

    @abstractmethod
    def reset(self, env: OffroadEnv, *, seed: int) -> None: ...

    @abstractmethod
    def act(self, state: Array) -> Array: ...


class RandomPolicy(CollectionPolicy):
    """Uniform random commands held for random durations (Kim et al.'s random data).

    Each hold draws a target steer in ``±steer_limit_rad`` and a speed in
    ``speed_range_mps``, held for ``hold_secs`` (uniform) seconds. With
    ``smoothing_secs > 0`` the command follows the target through a first-order lag of
    that time constant (smooth manoeuvres); 0 gives step changes.
    """

    name = "random"

    def __init__(
        self,
        *,
        steer_limit_rad: float = STEER_LIMIT_RAD,
        speed_range_mps: tuple[float, float] = SPEED_RANGE_MPS,
        hold_secs: tuple[float, float] = (0.5, 3.0),
        smoothing_secs: float = 0.3,
        dt_secs: float = 0.1,
    ) -> None:
        self.steer_limit_rad = _number(steer_limit_rad, name="steer_limit_rad")
        if self.steer_limit_rad <= 0:
            raise ConfigError(f"steer_limit_rad: must be > 0, got {steer_limit_rad}")
        self.speed_range_mps = _range(speed_range_mps, name="speed_range_mps")
        self.hold_secs = _range(hold_secs, name="hold_secs", low=0.0)
        if self.hold_secs[1] <= 0:
            raise ConfigError(f"hold_secs: the maximum must be > 0, got {hold_secs!r}")
        self.smoothing_secs = _number(smoothing_secs, name="smoothing_secs")
        self.dt_secs = _number(dt_secs, name="dt_secs")
        if self.smoothing_secs < 0 or self.dt_secs <= 0:
            raise ConfigError("smoothing_secs must be >= 0 and dt_secs > 0")
        self.reset_seed(0)

    def reset_seed(self, seed: int) -> None:
        self._rng = np.random.default_rng(seed)
        self._steps_left = 0
        self._target = self._draw()
        self._command = self._target.copy()

    def reset(self, env: OffroadEnv, *, seed: int) -> None:
        self.dt_secs = float(env.dt_secs)
        self.reset_seed(seed)

    def _draw(self) -> Array:
        steer = self._rng.uniform(-self.steer_limit_rad, self.steer_limit_rad)
        return np.array([steer, self._rng.uniform(*self.speed_range_mps)])

    def act(self, state: Array) -> Array:
        if self._steps_left <= 0:
            self._target = self._draw()
            hold = self._rng.uniform(*self.hold_secs)
            self._steps_left = max(1, round(hold / self.dt_secs))
        self._steps_left -= 1
        if self.smoothing_secs > 0:
            alpha = 1.0 - math.exp(-self.dt_secs / self.smoothing_secs)
            self._command = self._command + alpha * (self._target - self._command)
        else:
            self._command = self._target.copy()
        return self._command.copy()


class SinusoidalPolicy(CollectionPolicy):
    """Steer and speed as sums of two sinusoids with random frequencies, amplitudes and
    phases, drawn per episode from the seed and clipped to the command box.

    ``steer = sum_i a_i sin(2 pi f_i t + p_i)``, ``a_i ~ U(0, steer_limit / 2)``;
    ``speed = c + sum_i b_i sin(2 pi g_i t + q_i)`` with ``c`` the middle of
    ``speed_range_mps`` and ``b_i`` up to a quarter of its width; frequencies uniform in
    ``frequency_range_hz``.
    """

    name = "sinusoidal"

    def __init__(
        self,
        *,
        steer_limit_rad: float = STEER_LIMIT_RAD,
        speed_range_mps: tuple[float, float] = SPEED_RANGE_MPS,
        frequency_range_hz: tuple[float, float] = (0.05, 0.5),
        dt_secs: float = 0.1,
    ) -> None:
        self.steer_limit_rad = _number(steer_limit_rad, name="steer_limit_rad")
        if self.steer_limit_rad <= 0:
            raise ConfigError(f"steer_limit_rad: must be > 0, got {steer_limit_rad}")
        self.speed_range_mps = _range(speed_range_mps, name="speed_range_mps")
        self.frequency_range_hz = _range(frequency_range_hz, name="frequency_range_hz", low=0.0)
        self.dt_secs = _number(dt_secs, name="dt_secs")
        if self.dt_secs <= 0:
            raise ConfigError(f"dt_secs: must be > 0, got {dt_secs}")
        self.reset_seed(0)

    def reset_seed(self, seed: int) -> None:
        rng = np.random.default_rng(seed)
        low, high = self.speed_range_mps
        self._frequencies = rng.uniform(*self.frequency_range_hz, size=(2, 2))
        self._phases = rng.uniform(0.0, 2.0 * math.pi, size=(2, 2))
        self._amplitudes = np.stack(
            [
                rng.uniform(0.0, self.steer_limit_rad / 2, size=2),
                rng.uniform(0.0, (high - low) / 4, size=2),
            ]
        )
        # A random mean speed per episode, so the episodes together span the range.
        self._centre = rng.uniform(low + (high - low) / 4, high - (high - low) / 4)
        self._step = 0

    def reset(self, env: OffroadEnv, *, seed: int) -> None:
        self.dt_secs = float(env.dt_secs)
        self.reset_seed(seed)

    def act(self, state: Array) -> Array:
        t = self._step * self.dt_secs
        self._step += 1
        waves = self._amplitudes * np.sin(2.0 * math.pi * self._frequencies * t + self._phases)
        steer = float(np.clip(waves[0].sum(), -self.steer_limit_rad, self.steer_limit_rad))
        speed = float(np.clip(self._centre + waves[1].sum(), *self.speed_range_mps))
        return np.array([steer, speed])


@dataclass(frozen=True, kw_only=True)
class _Waypoint:
    xy_m: Array
    speed_mps: float


class ActiveExplorationPolicy(CollectionPolicy):
    """MPPI on the current ensemble in ``mode="explore"`` (running cost ``- w_D * JRD``)
    plus a task: reach random waypoints, each at its own target speed.

    With ``waypoints="arena"`` (open ground) waypoints are drawn ``waypoint_distance_m``
    from the car (uniform), kept within ``arena_half_m`` of the map centre (and 10 m off
    its edges); with ``waypoints="course"`` (a course between banks or inside a
    corridor, e.g. a generated training course) they lie ``waypoint_distance_m`` further
    along the env's reference path than the car, up to 60 % of the corridor's half
    width to either side, so exploration stays on the course. A waypoint counts as reached within
    ``reach_radius_m``; a new one (and a new target speed from ``speed_range_mps``)
    follows. The costmap is PRIVILEGED, the simulator's true terrain
    (``perception.GroundTruthCostmap``'s window around the car), so the car keeps off
    the banks: fine for collecting data, never a result. A fresh controller per
    waypoint carries the new target speed (the history refills in ``history_steps``
    steps).

    Args:
        dynamics: the ensemble trained so far (``propagation="mean"`` is typical); a
            ``KinematicBicycle`` gives plain waypoint driving (no disagreement), used for
            the task-like episodes of held-out sets.
        disagreement_weight: w_D.
        num_samples, horizon_steps: MPPI's K and T (small: collection runs often).
        num_threads: MPPI threads (None: the controller's default).
    """

    name = "active"

    def __init__(
        self,
        dynamics: EnsembleDynamics | KinematicBicycle,
        *,
        disagreement_weight: float = 5.0,
        speed_range_mps: tuple[float, float] = (3.0, 12.0),
        waypoint_distance_m: tuple[float, float] = (15.0, 40.0),
        reach_radius_m: float = 3.0,
        arena_half_m: float = 70.0,
        num_samples: int = 256,
        horizon_steps: int = 20,
        use_costmap: bool = True,
        num_threads: int | None = None,
        waypoints: str = "arena",
    ) -> None:
        if not isinstance(dynamics, EnsembleDynamics | KinematicBicycle):
            raise ConfigError(
                f"dynamics: expected an EnsembleDynamics or KinematicBicycle, got {type(dynamics)}"
            )
        self.dynamics = dynamics
        self.disagreement_weight = _number(disagreement_weight, name="disagreement_weight")
        if self.disagreement_weight < 0:
            raise ConfigError(f"disagreement_weight: must be >= 0, got {disagreement_weight}")
        self.speed_range_mps = _range(speed_range_mps, name="speed_range_mps", low=0.0)
        self.waypoint_distance_m = _range(waypoint_distance_m, name="waypoint_distance_m", low=1.0)
        self.reach_radius_m = _number(reach_radius_m, name="reach_radius_m")
        self.arena_half_m = _number(arena_half_m, name="arena_half_m")
        self.num_samples = _count(num_samples, name="num_samples")
        self.horizon_steps = _count(horizon_steps, name="horizon_steps")
        if not isinstance(use_costmap, bool):
            raise ConfigError(f"use_costmap: expected a bool, got {use_costmap!r}")
        self.use_costmap = use_costmap
        if waypoints not in ("arena", "course"):
            raise ConfigError(f"waypoints: expected 'arena' or 'course', got {waypoints!r}")
        self.waypoints = waypoints
        self.num_threads = num_threads
        self._path = np.zeros((0, 2))
        self._path_arc = np.zeros(0)
        self._path_normal = np.zeros((0, 2))
        self._half_width_m = 0.0
        self._rng = np.random.default_rng(0)
        self._seed = 0
        self._dt_secs = 0.1
        self._centre = np.zeros(2)
        self._half_extent = np.full(2, self.arena_half_m)
        self._map: GroundTruthCostmap | None = None
        self._controller: Controller | None = None
        self._waypoint: _Waypoint | None = None
        self.waypoints_reached = 0

    def reset(self, env: OffroadEnv, *, seed: int) -> None:
        self._rng = np.random.default_rng(seed)
        self._seed = int(seed)
        self._dt_secs = float(env.dt_secs)
        origin = np.asarray(env.terrain.origin_xy_m, np.float64)
        size = np.asarray(env.terrain.grid_shape_xy, np.float64) * env.terrain.resolution_m
        self._centre = origin + size / 2
        # Waypoints stay clear of the map edges (banks) on narrow maps too.
        self._half_extent = np.maximum(np.minimum(self.arena_half_m, size / 2 - 10.0), 1.0)
        if self.use_costmap:
            self._map = GroundTruthCostmap(env.terrain, window_m=40.0)
        self._controller = None
        self._waypoint = None
        self._segment = 0
        if self.waypoints == "course":
            coarse = np.asarray(env.reference_path, np.float64)
            arc = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(coarse, axis=0).T))])
            fine = np.append(np.arange(0.0, arc[-1], 0.5), arc[-1])
            self._path = np.stack([np.interp(fine, arc, coarse[:, i]) for i in (0, 1)], axis=1)
            self._path_arc = fine
            tangent = np.gradient(self._path, axis=0)
            tangent /= np.maximum(np.linalg.norm(tangent, axis=1, keepdims=True), 1e-9)
            self._path_normal = np.stack([-tangent[:, 1], tangent[:, 0]], axis=1)
            self._half_width_m = float(env.scenario.course.half_width_m)

    def _new_waypoint(self, xy: Array) -> _Waypoint:
        if self.waypoints == "course":
            # Nearest path point; a loop's laps are not told apart (the goal ends it).
            nearest = int(np.argmin(np.hypot(*(self._path - xy).T)))
            ahead = self._path_arc[nearest] + self._rng.uniform(*self.waypoint_distance_m)
            k = min(int(np.searchsorted(self._path_arc, ahead)), len(self._path) - 1)
            lateral = self._rng.uniform(-0.6, 0.6) * self._half_width_m
            speed = float(self._rng.uniform(*self.speed_range_mps))
            return _Waypoint(xy_m=self._path[k] + lateral * self._path_normal[k], speed_mps=speed)
        for _ in range(100):
            distance = self._rng.uniform(*self.waypoint_distance_m)
            angle = self._rng.uniform(-math.pi, math.pi)
            candidate = xy + distance * np.array([math.cos(angle), math.sin(angle)])
            if np.all(np.abs(candidate - self._centre) <= self._half_extent):
                break
        else:
            candidate = self._centre.copy()
        return _Waypoint(xy_m=candidate, speed_mps=float(self._rng.uniform(*self.speed_range_mps)))

    def _make_controller(self, speed_mps: float) -> Controller:
        weights = CostWeights(
            disagreement=self.disagreement_weight, target_speed_mps=speed_mps, progress=0.0
        )
        config = ControllerConfig(
            num_samples=self.num_samples,
            horizon_steps=self.horizon_steps,
            dt_secs=self._dt_secs,
            seed=self._seed * 1000 + self._segment,
            smoothing=True,
            mode="explore",
            num_threads=self.num_threads,
            footprint_m=WHEEL_FOOTPRINT_M,
            weights=weights,
        )
        return Controller(self.dynamics, config=config)

    def act(self, state: Array) -> Array:
        xy = np.asarray(state[:2], np.float64)
        if self._waypoint is None or np.hypot(*(self._waypoint.xy_m - xy)) < self.reach_radius_m:
            if self._waypoint is not None:
                self.waypoints_reached += 1
            self._waypoint = self._new_waypoint(xy)
            self._segment += 1
            self._controller = self._make_controller(self._waypoint.speed_mps)
            self._controller.set_reference_path(np.stack([xy, self._waypoint.xy_m]))
        assert self._controller is not None
        if self._map is not None:
            self._controller.set_costmap(self._map.window(xy))
        command = self._controller.command(np.asarray(state, np.float32))
        return np.asarray(command, np.float64)


def _random_start(rng: np.random.Generator, *, spread_m: float) -> dict[str, Any]:
    return {
        "xy_m": [float(v) for v in rng.uniform(-spread_m, spread_m, size=2)],
        "yaw_rad": float(rng.uniform(-math.pi, math.pi)),
        "speed_mps": 0.0,
    }


def collect_episodes(
    policy: CollectionPolicy,
    *,
    scenario: str | SimScenario = "open_ground",
    num_episodes: int,
    steps_per_episode: int,
    seed: int,
    min_steps: int = 10,
    start_spread_m: float = 40.0,
    save_dir: str | os.PathLike[str] | None = None,
    name_prefix: str | None = None,
) -> list[Episode]:
    """Drives ``num_episodes`` episodes of up to ``steps_per_episode`` control steps.

    Each episode resets the env (LiDAR off) with its own seed (``seed`` and the
    episode index; a fresh terrain on ``open_ground``) and, on ``open_ground``, a
    random start pose within ``start_spread_m`` of the centre; it ends early when the
    env terminates (rollover, stuck, off course) or truncates, and the next episode
    resets. States are rear-axle states (module docs), actions the applied commands.
    Episodes shorter than ``min_steps`` and ones that ``Episode`` rejects (NaN or inf,
    e.g. a physics blow-up) are skipped, so fewer than ``num_episodes`` may come back.

    Args:
        save_dir: also writes each kept episode as ``<name>.npz`` (``EpisodeRecorder``
            format, centre-of-mass states as the simulator logs them).
    """
    if not isinstance(policy, CollectionPolicy):
        raise ConfigError(f"policy: expected a CollectionPolicy, got {type(policy)}")
    num_episodes = _count(num_episodes, name="num_episodes")
    steps_per_episode = _count(steps_per_episode, name="steps_per_episode")
    min_steps = _count(min_steps, name="min_steps")
    seed = _count(seed, name="seed", minimum=0)
    env = OffroadEnv(scenario, config=SimConfig(lidar_columns=None))
    recorder = EpisodeRecorder(env)
    prefix = name_prefix or f"{policy.name}-{env.scenario.name}-seed{seed}"
    rng = np.random.default_rng([seed, 7])
    episodes: list[Episode] = []
    for index in range(num_episodes):
        episode_seed = int(rng.integers(0, 2**31 - 1))
        options = None
        if env.scenario.name == "open_ground":
            options = {"start": _random_start(rng, spread_m=start_spread_m)}
        obs, _ = recorder.reset(seed=episode_seed, options=options)
        policy.reset(env, seed=episode_seed)
        for _ in range(steps_per_episode):
            state = rear_axle_states(obs["state"])[0]
            obs, _, terminated, truncated, _ = recorder.step(policy.act(state).astype(np.float32))
            if terminated or truncated:
                break
        recorded = recorder.episode()
        name = f"{prefix}-ep{index:03d}"
        if recorded.num_steps < min_steps:
            continue
        try:
            episode = Episode(
                states=rear_axle_states(recorded.states),
                actions=recorded.actions.astype(np.float64),
                dt_secs=recorded.dt_secs,
                name=name,
            )
        except InvalidValueError:
            continue  # a non-finite state (physics blow-up): not training data
        episodes.append(episode)
        if save_dir is not None:
            recorded.save(Path(save_dir) / f"{name}.npz")
    return episodes


def collect_steps(
    policy: CollectionPolicy,
    *,
    budget_steps: int,
    steps_per_episode: int,
    seed: int,
    scenario: str = "open_ground",
    name_prefix: str | None = None,
) -> list[Episode]:
    """Episodes (as :func:`collect_episodes`) until exactly ``budget_steps`` transitions
    are collected (the last episode cut to fit; a remainder under 10 steps is dropped,
    so up to 9 fewer): equal budgets for every strategy."""
    budget_steps = _count(budget_steps, name="budget_steps")
    episodes: list[Episode] = []
    total, batch = 0, 0
    prefix = name_prefix or f"{policy.name}-seed{seed}"
    while total < budget_steps:
        remaining = budget_steps - total
        count = max(1, math.ceil(remaining / steps_per_episode))
        new = collect_episodes(
            policy,
            scenario=scenario,
            num_episodes=count,
            steps_per_episode=steps_per_episode,
            seed=seed * 1009 + batch,
            name_prefix=f"{prefix}-b{batch}",
        )
        batch += 1
        if batch > 50 and not episodes:
            raise ConfigError("collect_steps: the policy keeps ending episodes immediately")
        for episode in new:
            remaining = budget_steps - total
            if remaining <= 0:
                break
            if episode.num_steps > remaining:
                if remaining < 10:
                    total = budget_steps  # too short to be a useful episode
                    break
                episode = Episode(
                    states=episode.states[: remaining + 1],
                    actions=episode.actions[:remaining],
                    dt_secs=episode.dt_secs,
                    name=episode.name,
                )
            episodes.append(episode)
            total += episode.num_steps
    return episodes


def read_episodes(directory: str | os.PathLike[str]) -> list[Episode]:
    """Every recording ``*.npz`` in ``directory`` (sorted by name, as
    :func:`collect_episodes` saves them) as rear-axle ``Episode``s.

    Raises:
        FileNotFoundError: ``directory`` is not a folder.
        ConfigError: it holds no recording.
        RecordingError: a file is truncated or corrupted (the message names it).
    """
    folder = Path(directory)
    if not folder.is_dir():
        raise FileNotFoundError(f"data folder not found: {folder}")
    paths = sorted(folder.glob("*.npz"))
    if not paths:
        raise ConfigError(f"{folder}: no episode recordings (*.npz) found")
    episodes = []
    for path in paths:
        recorded = read_episode(path)
        episodes.append(
            Episode(
                states=rear_axle_states(recorded.states),
                actions=recorded.actions.astype(np.float64),
                dt_secs=recorded.dt_secs,
                name=path.stem,
            )
        )
    return episodes
