"""Controller configuration: plain frozen dataclasses, validated in Rust."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, replace
from typing import Any, Literal

from safenav import _core
from safenav.vehicle import WHEEL_FOOTPRINT_M as WHEEL_FOOTPRINT_M  # its home; kept here too

Mode = Literal["deploy", "explore"]

# The defaults live in the Rust core (`ControllerConfig::default()`); read them once.
_DEFAULTS = _core.default_config()
_WEIGHTS = _DEFAULTS["weights"]


@dataclass(frozen=True, kw_only=True)
class CostWeights:
    """Weights of the running cost (paper eq. 2 and §III-B), each term reported
    separately in `CommandInfo.term_costs`:

    - `track`: per step, the `track` layer (unknown terrain); `track_lethal`: a
      rollout touching a value >= it at any footprint point is infeasible (None:
      never). Default 0.5, the bilinear value on a wall's edge: walls (`track` = 1)
      cannot be crossed, and when no rollout is feasible the command brakes to a stop
      with the steering held (`CommandInfo.feasible` False).
    - `stable`: per step, `stable + stable_std * stable_std_layer`.
    - `speed`: per step, `(vx - target_speed_mps)^2`.
    - `control`: diagonal of R in `0.5 v^T R v`; `noise`: gamma of the MPPI noise
      term `gamma * U^T Sigma^-1 eps`.
    - `disagreement`: w_D on the ensemble's JRD: rewarded in `"explore"` mode,
      penalised in `"deploy"`, where `disagreement_reject` makes rollouts whose
      max per-step JRD exceeds it infeasible.
    - `path`: per step, squared distance to the reference path; `progress`: reward
      per metre gained along it; `terminal`: final distance to its last point.
    """

    track: float = _WEIGHTS["track"]
    track_lethal: float | None = _WEIGHTS["track_lethal"]
    stable: float = _WEIGHTS["stable"]
    stable_std: float = _WEIGHTS["stable_std"]
    speed: float = _WEIGHTS["speed"]
    target_speed_mps: float = _WEIGHTS["target_speed_mps"]
    control: tuple[float, float] = _WEIGHTS["control"]
    noise: float = _WEIGHTS["noise"]
    disagreement: float = _WEIGHTS["disagreement"]
    disagreement_reject: float | None = _WEIGHTS["disagreement_reject"]
    path: float = _WEIGHTS["path"]
    progress: float = _WEIGHTS["progress"]
    terminal: float = _WEIGHTS["terminal"]


CENTRE_FOOTPRINT_M: tuple[tuple[float, float], ...] = ((1.35, 0.0),)
"""The middle of a 2.7 m wheelbase: one costmap lookup per step, blind to the body's
width (a wall 0.8 m to the side goes unseen). The default before 0.2."""

BODY_FOOTPRINT_M: tuple[tuple[float, float], ...] = tuple(
    (x, y) for x, y in _DEFAULTS["footprint_m"]
)
"""The default: 16 points on the outline of the 2.7 m x 1.6 m body about the rear
axle (x in [0, 2.7] m, y in [-0.8, 0.8] m), its four corners (the wheels) and points
between them, at most 0.54 m apart: on the issue-13 wall course no point of the body
entered the wall over 20 seeds (at 1.35 m spacing a wall's corner poked between two
points on one). The map is sampled at these points rather than inflated: it stays as
given, and each point is exact; the price is one costmap pass per point (the README's
benchmarks). An obstacle narrower than the spacing can pass between points."""


@dataclass(frozen=True, kw_only=True)
class ControllerConfig:
    """MPPI settings (REFERENCE §2). Actions are `[steer_rad, speed_cmd_mps]`.

    - `num_samples`, `horizon_steps`, `dt_secs`: K, T and the step of the rollouts.
    - `seed`: noise is keyed by (seed, iteration, sample, step): same seed, same
      commands for any `num_threads`.
    - `temperature`: lambda of the softmin weights.
    - `noise_std`: per-action sampling std.
    - `action_min`, `action_max`: box limits; `action_rate_max`: limits per second.
    - `pure_noise_fraction`: share of samples drawn as zero-mean noise.
    - `smoothing`: Savitzky-Golay filter of the updated sequence.
    - `num_threads`: None reads `SAFENAV_NUM_THREADS`, else all cores.
    - `footprint_m`: body-frame points (from the rear axle, the state's reference)
      where the costmap is sampled: the running cost averages them, and a rollout
      whose any point reads `track >= weights.track_lethal` is infeasible. Default
      `BODY_FOOTPRINT_M` (the body's outline, 16 points); `WHEEL_FOOTPRINT_M` samples
      under the four wheels, `CENTRE_FOOTPRINT_M` at one point (cheapest, blind to the
      body's width).
    - `max_costmap_age_secs`: a costmap older than this, in controller time
      (commands x `dt_secs` since `set_costmap`), makes every command brake with
      `CommandInfo.fallback == "stale_costmap"` until a new map is set. None (the
      default): maps never age, as for a fixed global map.
    """

    num_samples: int = _DEFAULTS["num_samples"]
    horizon_steps: int = _DEFAULTS["horizon_steps"]
    dt_secs: float = _DEFAULTS["dt_secs"]
    seed: int = _DEFAULTS["seed"]
    temperature: float = _DEFAULTS["temperature"]
    noise_std: tuple[float, float] = _DEFAULTS["noise_std"]
    action_min: tuple[float, float] = _DEFAULTS["action_min"]
    action_max: tuple[float, float] = _DEFAULTS["action_max"]
    action_rate_max: tuple[float, float] = _DEFAULTS["action_rate_max"]
    pure_noise_fraction: float = _DEFAULTS["pure_noise_fraction"]
    smoothing: bool = _DEFAULTS["smoothing"]
    num_threads: int | None = _DEFAULTS["num_threads"]
    mode: Mode = _DEFAULTS["mode"]
    footprint_m: tuple[tuple[float, float], ...] = BODY_FOOTPRINT_M
    weights: CostWeights = field(default_factory=CostWeights)
    max_costmap_age_secs: float | None = _DEFAULTS["max_costmap_age_secs"]

    def replace(self, **changes: Any) -> ControllerConfig:
        """A copy with some fields changed."""
        return replace(self, **changes)

    def to_dict(self) -> dict[str, Any]:
        """Plain nested dict (the form the Rust core parses)."""
        return asdict(self)
