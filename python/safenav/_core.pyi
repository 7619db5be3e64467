# Hand-written stubs of the Rust extension (checked by mypy.stubtest in CI).
from collections.abc import Mapping
from typing import Any, Literal, NotRequired, Self, TypedDict, final, overload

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
    "default_scenario",
    "default_sim_config",
    "ideal_class",
    "jensen_renyi_divergence",
    "load_scenario",
    "pillarize",
    "scenario_terrain",
    "simd_path",
    "spec_from_dict",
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

# The controller's config and its last command's report in their dict form (the Rust
# `ControllerConfig` and `CommandInfo`; `safenav.control` wraps them in dataclasses).
_Pair2 = tuple[float, float]

class _CostWeights(TypedDict):
    track: float
    track_lethal: float | None
    stable: float
    stable_std: float
    speed: float
    target_speed_mps: float
    control: _Pair2
    noise: float
    disagreement: float
    disagreement_reject: float | None
    path: float
    progress: float
    terminal: float

class _ControllerConfig(TypedDict):
    num_samples: int
    horizon_steps: int
    dt_secs: float
    seed: int
    temperature: float
    noise_std: _Pair2
    action_min: _Pair2
    action_max: _Pair2
    action_rate_max: _Pair2
    pure_noise_fraction: float
    smoothing: bool
    num_threads: int | None
    mode: Literal["deploy", "explore"]
    footprint_m: list[_Pair2]
    max_costmap_age_secs: float | None
    weights: _CostWeights

class _Timings(TypedDict):
    sampling_secs: float
    rollout_secs: float
    cost_secs: float
    update_secs: float
    total_secs: float

class _CommandInfo(TypedDict):
    iteration: int
    command: _F32
    feasible: bool
    fallback: str | None
    path_remaining_m: float | None
    num_feasible: int
    optimal_controls: _F32
    optimal_trajectory: _F32
    optimal_disagreement: _F32
    effective_sample_size: float
    min_cost: float
    mean_cost: float
    free_energy: float
    term_costs: dict[str, float]  # keyed by TERM_NAMES
    timings: _Timings

@final
class Controller:
    def __new__(
        cls, dynamics: KinematicBicycle | EnsembleDynamics, config: Mapping[str, Any]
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
    def last_info(self) -> _CommandInfo | None: ...
    def weights_and_costs(self) -> tuple[_F32, _F32]: ...
    def sampled_rollouts(self, max_samples: int) -> tuple[_F32, _F32]: ...

def jensen_renyi_divergence(means: _F32, variances: _F32) -> _F32: ...
def default_config() -> _ControllerConfig: ...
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

# The scenario file's parts in their serde form (`safenav_sim::scenario::ScenarioSpec`
# and the terrain's structs). Inputs may leave keys out (they keep the defaults) and
# are checked by the core; outputs carry every key.
_Pair = list[float]  # 2 numbers
# A bump is one flat table: `shape`, `center_xy_m`, `yaw_rad` and the shape's own
# parameters by name (which differ per shape, so no TypedDict fits it).
_Bump = dict[str, str | float | _Pair]

class _RoughPatchSpec(TypedDict):
    count: int
    amplitude_range_m: _Pair
    wavelength_range_m: _Pair
    radius_range_m: _Pair

class _BankSpec(TypedDict):
    width_m: float
    height_m: float

class _CorridorSpec(TypedDict):
    centreline_xy_m: list[_Pair]
    half_width_m: float
    bank_width_m: float
    bank_height_m: float

class _TerrainSpec(TypedDict):
    size_xy_m: _Pair
    resolution_m: float
    origin_xy_m: _Pair | None
    undulation_amplitude_m: float
    undulation_wavelength_m: float
    slope_xy: _Pair
    bumps: list[_Bump]
    rough_patches: _RoughPatchSpec | None
    bank: _BankSpec | None
    corridor: NotRequired[_CorridorSpec]  # only where set (Terrain's input)
    family: str
    num_classes: int
    classes: list[dict[str, float]] | None
    class_region_size_m: float

class _CourseSpec(TypedDict):
    centreline_xy_m: list[_Pair]
    half_width_m: float
    goal_xy_m: _Pair | None
    goal_radius_m: float
    goal_min_travel_m: float
    bank_width_m: float | None
    bank_height_m: float

class _StartPose(TypedDict):
    xy_m: _Pair
    yaw_rad: float
    speed_mps: float

class _ScenarioSpec(TypedDict):
    name: str
    description: str
    terrain_seed: int  # -1: a fresh terrain per episode seed
    max_episode_secs: float
    laps: int
    terrain: _TerrainSpec
    course: _CourseSpec
    start: _StartPose
    vehicle: dict[str, float | list[float]]  # the fields that differ from the defaults

def default_scenario() -> _ScenarioSpec: ...
def load_scenario(text: str, source_name: str) -> _ScenarioSpec: ...
@overload
def spec_from_dict(kind: Literal["scenario"], data: Mapping[str, Any]) -> _ScenarioSpec: ...
@overload
def spec_from_dict(kind: Literal["terrain"], data: Mapping[str, Any]) -> _TerrainSpec: ...
@overload
def spec_from_dict(kind: Literal["course"], data: Mapping[str, Any]) -> _CourseSpec: ...
@overload
def spec_from_dict(kind: Literal["start"], data: Mapping[str, Any]) -> _StartPose: ...
@overload
def spec_from_dict(kind: Literal["bump"], data: Mapping[str, Any]) -> _Bump: ...
def scenario_terrain(data: Mapping[str, Any]) -> _TerrainSpec: ...

@final
class Terrain:
    def __new__(cls, spec: Mapping[str, Any], *, seed: int) -> Self: ...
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

class _StepOutcome(TypedDict):
    state: _F32  # (6,) [x_m, y_m, yaw_rad, vx_mps, vy_mps, yaw_rate_radps]
    imu: _F32  # (imu samples, len(IMU_COLUMNS))
    truth: _F32  # (physics steps, len(TRUTH_COLUMNS))
    sweeps: list[_Sweep]
    termination: str | None
    applied_action: _F32
    clamped: bool
    time_secs: float
    travel_m: float

@final
class Simulator:
    def __new__(
        cls,
        terrain: Terrain,
        *,
        course: Mapping[str, Any] | None,
        start: Mapping[str, Any],
        config: Mapping[str, Any],  # `_SimulatorConfig`; keys left out keep the defaults
        seed: int,
    ) -> Self: ...
    def reset(self, seed: int) -> None: ...
    def step(self, action: _F32) -> _StepOutcome: ...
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
    # `config`: a `_LidarConfig`; keys left out keep the defaults.
    def __new__(cls, config: Mapping[str, Any], *, seed: int) -> Self: ...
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

def builtin_scenario(name: str) -> _ScenarioSpec: ...
def bump_half_extents_m(bump: Mapping[str, Any]) -> tuple[float, float]: ...

# Perception (safenav.perception.pillars wraps these).
PILLAR_FEATURE_NAMES: list[str]

class _Pillars(TypedDict):
    point_features: _F32  # (kept points, len(PILLAR_FEATURE_NAMES))
    point_pillar: npt.NDArray[np.uint32]
    point_index: npt.NDArray[np.uint32]
    pillar_coords: npt.NDArray[np.uint32]
    pillar_num_points: npt.NDArray[np.uint32]
    grid_shape: tuple[int, int]
    num_points: int
    num_non_finite: int
    num_outside: int
    num_capped: int

def pillarize(
    points: _F32,
    *,
    x_range_m: tuple[float, float],
    y_range_m: tuple[float, float],
    z_range_m: tuple[float, float],
    resolution_m: float,
    max_points_per_pillar: int | None = None,
) -> _Pillars: ...
