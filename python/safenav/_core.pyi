# Hand-written stubs of the Rust extension (checked by mypy.stubtest in CI).
from typing import Any, Self, final

import numpy as np
import numpy.typing as npt

_F32 = npt.NDArray[np.float32]

__all__ = [
    "CHUNK_SAMPLES",
    "LAYER_NAMES",
    "TERM_NAMES",
    "Controller",
    "Costmap",
    "EnsembleDynamics",
    "KinematicBicycle",
    "__version__",
    "default_config",
    "jensen_renyi_divergence",
]

__version__: str
TERM_NAMES: list[str]
LAYER_NAMES: list[str]
CHUNK_SAMPLES: int

@final
class KinematicBicycle:
    def __new__(
        cls, *, wheelbase_m: float, max_steer_rad: float, speed_time_constant_secs: float
    ) -> Self: ...
    @property
    def wheelbase_m(self) -> float: ...
    @property
    def max_steer_rad(self) -> float: ...
    @property
    def speed_time_constant_secs(self) -> float: ...
    def rollout(
        self, start_state: _F32, controls: _F32, *, dt_secs: float
    ) -> tuple[_F32, _F32]: ...

@final
class EnsembleDynamics:
    def __new__(
        cls,
        weights: list[_F32],
        biases: list[_F32],
        *,
        activation: str,
        history_steps: int,
        input_mean: _F32,
        input_std: _F32,
        output_mean: _F32,
        output_std: _F32,
        log_std_min: float,
        log_std_max: float,
        propagation: str = "mean",
    ) -> Self: ...
    @property
    def num_members(self) -> int: ...
    @property
    def history_steps(self) -> int: ...
    @property
    def input_dim(self) -> int: ...
    def forward(self, inputs: _F32) -> tuple[_F32, _F32]: ...
    def rollout(
        self,
        start_state: _F32,
        past_states: _F32,
        past_actions: _F32,
        controls: _F32,
        *,
        dt_secs: float,
    ) -> tuple[_F32, _F32]: ...

@final
class Costmap:
    def __new__(
        cls,
        layers: dict[str, _F32],
        *,
        resolution_m: float,
        origin_m: tuple[float, float],
        outside_value: float,
    ) -> Self: ...
    @property
    def shape(self) -> tuple[int, int]: ...
    @property
    def resolution_m(self) -> float: ...
    @property
    def origin_m(self) -> tuple[float, float]: ...
    @property
    def outside_value(self) -> float: ...
    @property
    def layer_names(self) -> list[str]: ...
    def layer(self, name: str) -> _F32: ...
    def sample(self, points_xy: _F32) -> _F32: ...

@final
class Controller:
    def __new__(
        cls, dynamics: KinematicBicycle | EnsembleDynamics, config: dict[str, Any]
    ) -> Self: ...
    @property
    def num_threads(self) -> int: ...
    @property
    def iteration(self) -> int: ...
    def set_costmap(self, costmap: Costmap) -> None: ...
    def clear_costmap(self) -> None: ...
    def set_reference_path(self, waypoints_xy: _F32 | None) -> None: ...
    def reset(self) -> None: ...
    def command(self, state: _F32) -> _F32: ...
    def last_info(self) -> dict[str, Any] | None: ...
    def weights_and_costs(self) -> tuple[_F32, _F32]: ...
    def sampled_rollouts(self, max_samples: int) -> tuple[_F32, _F32]: ...

def jensen_renyi_divergence(means: _F32, variances: _F32) -> _F32: ...
def default_config() -> dict[str, Any]: ...
