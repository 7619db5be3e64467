# Hand-written stubs of the Rust extension (checked by mypy.stubtest in CI).
from typing import Any, Self, TypedDict, final

import numpy as np
import numpy.typing as npt

_F32 = npt.NDArray[np.float32]

__all__ = [
    "BUMP_SHAPES",
    "CHUNK_SAMPLES",
    "IMU_COLUMNS",
    "LAYER_NAMES",
    "PILLAR_FEATURE_NAMES",
    "SCENARIO_NAMES",
    "TERM_NAMES",
    "TRUTH_COLUMNS",
    "Controller",
    "Costmap",
    "EnsembleDynamics",
    "KinematicBicycle",
    "Lidar",
    "Simulator",
    "Terrain",
    "__version__",
    "builtin_scenario",
    "bump_half_extents_m",
    "default_config",
    "default_sim_config",
    "ideal_class",
    "jensen_renyi_divergence",
    "pillarize",
    "simd_path",
    "validate_sim_spec",
]

__version__: str
TERM_NAMES: list[str]
LAYER_NAMES: list[str]
CHUNK_SAMPLES: int
IMU_COLUMNS: list[str]
TRUTH_COLUMNS: list[str]
BUMP_SHAPES: list[str]
SCENARIO_NAMES: list[str]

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
    @property
    def costmap_age_secs(self) -> float: ...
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
def simd_path() -> str: ...

_Sweep = tuple[_F32, _F32, int, int]  # (padded points, pose, index, count)
_Vec3 = list[float]  # 3 numbers

# The simulator's configs in their serde form (the Rust structs of the same names).
# Inputs may leave keys out (they keep the defaults); outputs carry every key.
class _VehicleParams(TypedDict):
    mass_kg: float
    inertia_kgm2: _Vec3
    wheelbase_m: float
    track_m: float
    cg_to_front_axle_m: float
    wheel_radius_m: float
    suspension_rest_length_m: float
    suspension_travel_m: float
    suspension_frequency_hz: float
    suspension_damping_ratio_compression: float
    suspension_damping_ratio_rebound: float
    max_suspension_force_n: float
    rest_cg_height_m: float
    chassis_half_extents_m: _Vec3
    chassis_center_in_body_m: _Vec3
    max_steer_rad: float
    steer_rate_radps: float
    max_forward_speed_mps: float
    max_reverse_speed_mps: float
    max_drive_accel_mps2: float
    max_brake_accel_mps2: float
    speed_kp_per_s: float
    speed_ki_per_s2: float
    roll_influence: float

class _ImuConfig(TypedDict):
    accel_noise_std_mps2: float
    gyro_noise_std_radps: float
    accel_bias_std_mps2: float
    gyro_bias_std_radps: float
    position_in_body_m: _Vec3

class _EpisodeLimits(TypedDict):
    max_tilt_rad: float
    stuck_speed_mps: float
    stuck_time_secs: float

class _SimConfig(TypedDict):
    physics_rate_hz: float
    imu_rate_hz: float
    vehicle: _VehicleParams
    imu: _ImuConfig
    limits: _EpisodeLimits
    solver_iterations: int

class _LidarConfig(TypedDict):
    channels: int
    columns: int
    vertical_fov_rad: float
    min_range_m: float
    max_range_m: float
    range_noise_std_m: float
    dropout_probability: float
    rate_hz: float
    position_in_body_m: _Vec3

class _SimulatorConfig(TypedDict):
    world: _SimConfig
    lidar: _LidarConfig | None
    control_period_secs: float

def default_sim_config() -> _SimulatorConfig: ...

# `ClassProperties` (all floats, so a plain dict type fits it exactly).
def ideal_class() -> dict[str, float]: ...

@final
class Terrain:
    def __new__(cls, spec: dict[str, Any], *, seed: int) -> Self: ...
    @property
    def grid_shape_xy(self) -> tuple[int, int]: ...
    @property
    def resolution_m(self) -> float: ...
    @property
    def origin_xy_m(self) -> tuple[float, float]: ...
    @property
    def seed(self) -> int: ...
    def heights_m(self) -> _F32: ...
    def class_ids(self) -> npt.NDArray[np.uint8]: ...
    def classes(self) -> list[dict[str, float]]: ...
    def height_at(self, points_xy: _F32) -> _F32: ...

@final
class Simulator:
    def __new__(
        cls,
        terrain: Terrain,
        *,
        course: dict[str, Any] | None,
        start: dict[str, Any],
        config: dict[str, Any],
        seed: int,
    ) -> Self: ...
    def reset(self, seed: int) -> None: ...
    def step(self, action: _F32) -> dict[str, Any]: ...
    def sweep_now(self) -> _Sweep | None: ...
    def state(self) -> _F32: ...
    def truth(self) -> _F32: ...
    @property
    def time_secs(self) -> float: ...
    @property
    def travel_m(self) -> float: ...
    @property
    def termination(self) -> str | None: ...
    @property
    def physics_steps_per_control(self) -> int: ...
    @property
    def physics_dt_secs(self) -> float: ...
    @property
    def imu_samples_per_control(self) -> int: ...
    @property
    def imu_dt_secs(self) -> float: ...
    @property
    def control_period_secs(self) -> float: ...
    @property
    def lidar_shape(self) -> tuple[int, int] | None: ...
    @property
    def action_bounds(self) -> tuple[list[float], list[float]]: ...
    def _inject_blow_up_for_tests(self) -> None: ...

@final
class Lidar:
    def __new__(cls, config: dict[str, Any], *, seed: int) -> Self: ...
    @property
    def shape(self) -> tuple[int, int]: ...
    @property
    def max_range_m(self) -> float: ...
    @property
    def min_range_m(self) -> float: ...
    def elevations_rad(self) -> _F32: ...
    def azimuths_rad(self) -> _F32: ...
    def sweep(
        self, terrain: Terrain, world_from_sensor: _F32, *, sweep_index: int = 0
    ) -> tuple[_F32, _F32]: ...

def validate_sim_spec(
    terrain: dict[str, Any], *, vehicle: dict[str, Any], course: dict[str, Any] | None
) -> None: ...
def builtin_scenario(name: str) -> dict[str, Any]: ...
def bump_half_extents_m(bump: dict[str, Any]) -> tuple[float, float]: ...

# Perception (safenav.perception.pillars wraps these).
PILLAR_FEATURE_NAMES: list[str]

def pillarize(
    points: _F32,
    *,
    x_range_m: tuple[float, float],
    y_range_m: tuple[float, float],
    z_range_m: tuple[float, float],
    resolution_m: float,
    max_points_per_pillar: int | None = None,
) -> dict[str, Any]: ...
