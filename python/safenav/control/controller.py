"""`Controller`: MPPI in Rust over a dynamics model and a costmap."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from safenav import _core
from safenav._conv import FloatArray, as_f32
from safenav.control.config import ControllerConfig
from safenav.costmap import Costmap
from safenav.dynamics.ensemble import EnsembleDynamics
from safenav.dynamics.kinematic import KinematicBicycle
from safenav.errors import ConfigError

TERM_NAMES: tuple[str, ...] = tuple(_core.TERM_NAMES)

_STATE_DOC = "(6,) [x_m, y_m, yaw_rad, vx_mps, vy_mps, yaw_rate_radps]"


@dataclass(frozen=True)
class Timings:
    """Seconds. Sampling, rollout and cost run fused per chunk in parallel, so they
    are thread-seconds summed over workers; `update_secs` and `total_secs` are wall."""

    sampling_secs: float
    rollout_secs: float
    cost_secs: float
    update_secs: float
    total_secs: float


@dataclass(frozen=True)
class CommandInfo:
    """What one `Controller.command` computed.

    - `command`: `(2,)` `[steer_rad, speed_cmd_mps]` sent.
    - `feasible`: False when no rollout was feasible; `command` is then the safe
      fallback (steering held, speed command 0).
    - `fallback`: None when `command` is the MPPI update, else why it is not:
      `"stale_costmap"` (the map is older than `max_costmap_age_secs`),
      `"no_feasible_rollout"`, `"path_end"` (the state projects onto the reference
      path's end, reached or passed beside it; a one-point path is its own end): each
      of these brakes, steering held, speed command 0; `"best_sample"`: the weighted
      mean crossed a lethal cell, so the best feasible sample's sequence is used.
    - `path_remaining_m`: arc length left along the path from the state's
      projection (None without a path).
    - `optimal_controls` `(horizon, 2)`, `optimal_trajectory` `(horizon + 1, 6)`,
      `optimal_disagreement` `(horizon,)`: the updated sequence and its prediction.
    - `effective_sample_size`: `1 / sum w^2`; `min_cost`, `mean_cost` (feasible
      samples), `free_energy`: `-lambda log(eta / K) + rho`.
    - `term_costs`: each cost term's mean under the MPPI weights.
    """

    iteration: int
    command: FloatArray
    feasible: bool
    fallback: str | None
    path_remaining_m: float | None
    num_feasible: int
    optimal_controls: FloatArray
    optimal_trajectory: FloatArray
    optimal_disagreement: FloatArray
    effective_sample_size: float
    min_cost: float
    mean_cost: float
    free_energy: float
    term_costs: dict[str, float]
    timings: Timings


Dynamics = KinematicBicycle | EnsembleDynamics


class Controller:
    """MPPI controller (Williams et al.), parallel over samples in Rust.

    >>> import safenav
    >>> ctrl = safenav.Controller(safenav.KinematicBicycle(wheelbase_m=2.7),
    ...                           config=safenav.ControllerConfig(num_samples=256, seed=0))
    >>> ctrl.command([0, 0, 0, 5, 0, 0]).shape
    (2,)

    The GIL is released while `command` runs. Calls from several threads on one
    controller serialise: a call made while another thread is inside `command`
    (a setter, `last_info`, a second `command`) waits until that command returns,
    then runs; none raises or sees a half-updated controller. A command never
    returns NaN: a non-finite state, or a yaw beyond +-1e4 rad, raises
    `InvalidValueError`.
    """

    __slots__ = ("_config", "_dynamics", "_inner")

    def __init__(self, dynamics: Dynamics, *, config: ControllerConfig | None = None) -> None:
        if not isinstance(dynamics, KinematicBicycle | EnsembleDynamics):
            raise ConfigError(
                "dynamics: expected a KinematicBicycle or EnsembleDynamics, "
                f"got {type(dynamics).__name__}"
            )
        config = ControllerConfig() if config is None else config
        if not isinstance(config, ControllerConfig):
            raise ConfigError(f"config: expected a ControllerConfig, got {type(config).__name__}")
        self._dynamics = dynamics
        self._config = config
        self._inner = _core.Controller(dynamics._inner, config.to_dict())

    @property
    def config(self) -> ControllerConfig:
        return self._config

    @property
    def dynamics(self) -> Dynamics:
        return self._dynamics

    @property
    def num_threads(self) -> int:
        return self._inner.num_threads

    @property
    def iteration(self) -> int:
        return self._inner.iteration

    @property
    def costmap_age_secs(self) -> float:
        """Controller time since the costmap was set: commands x `dt_secs`."""
        return self._inner.costmap_age_secs

    def set_costmap(self, costmap: Costmap | None) -> None:
        """Uses `costmap` from the next command on (copied into the controller's
        buffer, reused when the size allows); None removes it."""
        if costmap is None:
            self._inner.clear_costmap()
            return
        if not isinstance(costmap, Costmap):
            raise ConfigError(f"costmap: expected a safenav.Costmap, got {type(costmap).__name__}")
        self._inner.set_costmap(costmap._inner)

    def set_reference_path(self, waypoints_xy: Any) -> None:
        """Reference path `(N, 2)` world waypoints (N >= 1); None removes it."""
        if waypoints_xy is None:
            self._inner.set_reference_path(None)
            return
        self._inner.set_reference_path(
            as_f32("waypoints_xy", waypoints_xy, (None, 2), finite=True, describe="(N, 2)")
        )

    def reset(self) -> None:
        """Forgets the warm-start sequence and the state/action history."""
        self._inner.reset()

    def command(self, state: Any) -> FloatArray:
        """One MPPI iteration from `state` `(6,)`; returns `(2,)` `[steer_rad,
        speed_cmd_mps]`. Details of the call are in `last_info`."""
        return self._inner.command(as_f32("state", state, (6,), describe=_STATE_DOC))

    @property
    def last_info(self) -> CommandInfo | None:
        """The last command's `CommandInfo` (None before the first)."""
        raw = self._inner.last_info()
        if raw is None:
            return None
        return CommandInfo(
            iteration=raw["iteration"],
            command=raw["command"],
            feasible=raw["feasible"],
            fallback=raw["fallback"],
            path_remaining_m=raw["path_remaining_m"],
            num_feasible=raw["num_feasible"],
            optimal_controls=raw["optimal_controls"],
            optimal_trajectory=raw["optimal_trajectory"],
            optimal_disagreement=raw["optimal_disagreement"],
            effective_sample_size=raw["effective_sample_size"],
            min_cost=raw["min_cost"],
            mean_cost=raw["mean_cost"],
            free_energy=raw["free_energy"],
            term_costs=raw["term_costs"],
            timings=Timings(**raw["timings"]),
        )

    def weights_and_costs(self) -> tuple[FloatArray, FloatArray]:
        """MPPI weights and total costs of the last command, each `(num_samples,)`;
        infeasible samples cost +inf and weigh 0."""
        return self._inner.weights_and_costs()

    def sampled_rollouts(self, max_samples: int = 256) -> tuple[FloatArray, FloatArray]:
        """The first `max_samples` rollouts of the last command (sample 0 is the
        noise-free nominal): states `(m, horizon + 1, 6)`, controls `(m, horizon, 2)`."""
        if max_samples < 0:
            raise ConfigError(f"max_samples: must be >= 0, got {max_samples}")
        return self._inner.sampled_rollouts(int(max_samples))

    def __repr__(self) -> str:
        c = self._config
        return (
            f"Controller({self._dynamics!r}, num_samples={c.num_samples}, "
            f"horizon_steps={c.horizon_steps}, dt_secs={c.dt_secs:g}, mode={c.mode!r})"
        )


__all__ = ["TERM_NAMES", "CommandInfo", "Controller", "Timings"]
