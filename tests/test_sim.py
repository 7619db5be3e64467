"""The simulator through Python: the Gymnasium contract, determinism, physics and
sensor checks against independent numbers, the recorder, and bad input."""

from __future__ import annotations

import dataclasses
import math
import textwrap
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import safenav
from safenav import _core
from safenav.dynamics.data import Episode
from safenav.sim import (
    ENV_ID,
    IMU_COLUMNS,
    SCENARIO_NAMES,
    TRUTH_COLUMNS,
    Bump,
    Course,
    EpisodeRecorder,
    OffroadEnv,
    RecordingError,
    SimConfig,
    SimScenario,
    StartPose,
    TerrainSpec,
    get_scenario,
    load_scenario,
    read_episode,
)
from safenav.sim.env import PathProgress
from safenav.sim.scenarios import IDEAL_CLASS

FAST = SimConfig(lidar_columns=512)
NO_LIDAR_IDEAL = SimConfig(
    lidar_columns=None,
    imu={
        "accel_noise_std_mps2": 0.0,
        "gyro_noise_std_radps": 0.0,
        "accel_bias_std_mps2": 0.0,
        "gyro_bias_std_radps": 0.0,
    },
)
FZ = IMU_COLUMNS.index("specific_force_z_mps2")


def small_flat(**terrain: object) -> SimScenario:
    return SimScenario(
        name="small_flat",
        terrain=TerrainSpec(
            size_xy_m=(60.0, 20.0),
            resolution_m=0.1,
            origin_xy_m=(-20.0, -10.0),
            classes=(IDEAL_CLASS,),
            **terrain,  # type: ignore[arg-type]
        ),
        course=Course(centreline_xy_m=((-15.0, 0.0), (38.0, 0.0)), half_width_m=9.0),
        start=StartPose(xy_m=(-5.0, 0.0)),
    )


# Gymnasium recommends [-1, 1] action boxes; safenav's action is physical
# `[steer_rad, speed_cmd_mps]` (the controller's convention), so that advice is waived.
@pytest.mark.filterwarnings("ignore:.*symmetric and normalized space")
def test_env_checker_passes_with_render() -> None:
    env = gym.make(
        ENV_ID, scenario="flat", config=FAST, render_mode="rgb_array", disable_env_checker=True
    )
    check_env(env.unwrapped)
    env.reset(seed=0)
    frame = env.render()
    assert isinstance(frame, np.ndarray) and frame.dtype == np.uint8 and frame.shape[2] == 3
    env.close()


def test_observation_layout_and_clamping_is_reported() -> None:
    env = OffroadEnv("flat", config=FAST)
    obs, info = env.reset(seed=1)
    assert obs["imu"].shape == (20, len(IMU_COLUMNS)) and obs["imu_count"] == 0
    assert obs["lidar_points"].shape == (128 * 512, 4) and obs["lidar_new"] == 1
    assert info["ground_truth"].shape == (1, len(TRUTH_COLUMNS))
    obs, _, _, _, info = env.step(np.array([0.0, 3.0], np.float32))
    assert obs["imu_count"] == 20 and info["ground_truth"].shape == (20, len(TRUTH_COLUMNS))
    assert not info["action_clamped"]
    # IMU timestamps: the 20 physics steps of this 0.1 s step.
    np.testing.assert_allclose(obs["imu"][:, 0], np.arange(1, 21) * 0.005, atol=1e-5)
    _, _, _, _, info = env.step([2.0, 99.0])
    assert info["action_clamped"]
    np.testing.assert_array_equal(info["applied_action"], np.float32([0.6, 25.0]))
    assert env.observation_space.contains(obs)


def _episode(seed: int, steps: int = 12) -> dict[str, np.ndarray]:
    env = OffroadEnv("flat", config=FAST)
    rec = EpisodeRecorder(env)
    rec.reset(seed=seed)
    for k in range(steps):
        rec.step([0.2 * math.sin(0.3 * k), 6.0])
    return rec.episode().arrays()


def test_same_seed_gives_a_bit_identical_episode() -> None:
    a, b, c = _episode(7), _episode(7), _episode(8)
    for name in a:
        assert a[name].dtype == b[name].dtype
        assert a[name].tobytes() == b[name].tobytes(), name
    assert a["imu"].tobytes() != c["imu"].tobytes()  # the noise follows the seed


def test_lidar_on_the_flat_plane_matches_the_analytic_range() -> None:
    scenario = get_scenario("flat")
    terrain = _core.Terrain(scenario.terrain_dict(), seed=0)
    lidar = _core.Lidar(
        {"columns": 512, "range_noise_std_m": 0.0, "dropout_probability": 0.0}, seed=0
    )
    height = 1.9
    yaw = 0.4
    pose = np.float32([3.0, -2.0, height, 0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2)])
    points, ranges = lidar.sweep(terrain, pose)
    elevation = lidar.elevations_rad().astype(np.float64)
    expected = np.where(elevation < 0, height / np.sin(-np.minimum(elevation, -1e-9)), np.inf)
    # Inside the map (x in [-10, 190], y in [-20, 20]) and the range limit.
    azimuth = lidar.azimuths_rad().astype(np.float64) + yaw
    horizontal = expected[:, None] * np.cos(elevation)[:, None]
    x = 3.0 + horizontal * np.cos(azimuth)[None, :]
    y = -2.0 + horizontal * np.sin(azimuth)[None, :]
    inside = (expected[:, None] < 99.9) & (np.abs(y) < 19.9) & (x > -9.9) & (x < 189.9)
    assert inside.sum() > 30 * 512
    np.testing.assert_allclose(
        ranges[inside], np.broadcast_to(expected[:, None], ranges.shape)[inside], rtol=1e-3
    )
    assert np.all(ranges[elevation >= 0] == 0.0)
    np.testing.assert_allclose(points[:, 2], -height, atol=2e-3)
    assert len(points) == np.count_nonzero(ranges)


def test_env_sweep_points_lie_on_the_ground_below_the_sensor() -> None:
    env = OffroadEnv("flat", config=SimConfig(lidar_columns=512, lidar={"range_noise_std_m": 0.0}))
    obs, _ = env.reset(seed=0)
    for _ in range(10):
        obs, *_ = env.step([0.0, 0.0])
    n = int(obs["lidar_count"])
    z_sensor = float(obs["lidar_pose"][2])
    assert 1.8 < z_sensor < 2.0  # CoM rest height 0.8 m + mount 1.1 m
    np.testing.assert_allclose(obs["lidar_points"][:n, 2], -z_sensor, atol=0.01)
    assert not obs["lidar_points"][n:].any()


def test_at_rest_the_car_settles_at_its_rest_height_and_the_imu_reads_plus_g() -> None:
    env = OffroadEnv("flat", config=NO_LIDAR_IDEAL)
    env.reset(seed=0)
    for _ in range(30):
        obs, _, _, _, info = env.step([0.0, 0.0])
    imu = obs["imu"]
    assert abs(imu[:, FZ].mean() - 9.81) < 0.02
    assert np.abs(imu[:, 1:3]).max() < 0.02
    # The CoM at the vehicle's rest height (0.8 m by default) above the flat ground,
    # level, all four wheels down.
    truth = info["ground_truth"][-1]
    column = {name: i for i, name in enumerate(TRUTH_COLUMNS)}
    assert abs(truth[column["z_m"]] - 0.8) < 0.01
    assert abs(truth[column["roll_rad"]]) < 1e-3 and abs(truth[column["pitch_rad"]]) < 1e-3
    assert truth[column["wheels_in_contact"]] == 4


def test_the_observed_state_is_the_cores_state_of_the_last_physics_step() -> None:
    """The vehicle's physics (speed tracking, the turning radius, a bump's z peak
    growing with speed, determinism) is tested in the core (`rust/sim/src/world.rs`);
    here only that the env's `state` is the core's `[x, y, yaw, vx, vy, yaw_rate]`
    (body-frame velocities) of the step's last physics step, while turning."""
    env = OffroadEnv("flat", config=NO_LIDAR_IDEAL)
    env.reset(seed=0)
    column = {name: i for i, name in enumerate(TRUTH_COLUMNS)}
    names = ("x_m", "y_m", "yaw_rad", "vx_mps", "vy_mps", "yaw_rate_radps")
    for _ in range(40):
        obs, _, terminated, _, info = env.step([0.2, 4.0])
        assert not terminated
        last = info["ground_truth"][-1]
        np.testing.assert_array_equal(obs["state"], [last[column[n]] for n in names])
    _, y, _, vx, vy, yaw_rate = obs["state"]
    assert vx > 3.0 and abs(vy) < 0.5 * vx and yaw_rate > 0.1 and y > 1.0  # a left turn


def test_a_steep_side_slope_rolls_the_car_over() -> None:
    scenario = SimScenario(
        name="side_slope",
        terrain=TerrainSpec(
            size_xy_m=(40.0, 20.0),
            resolution_m=0.2,
            slope_xy=(0.0, math.tan(math.radians(52))),
            classes=({**IDEAL_CLASS, "grip": 1.6},),
        ),
        course=Course(centreline_xy_m=((-15.0, 0.0), (15.0, 0.0)), half_width_m=9.0),
    )
    env = OffroadEnv(scenario, config=SimConfig(lidar_columns=None))
    env.reset(seed=0)
    for _ in range(50):
        _, reward, terminated, _, info = env.step([0.0, 0.0])
        if terminated:
            break
    assert info["termination"] == "rollover"
    assert reward < -10.0


def test_the_time_limit_truncates() -> None:
    env = OffroadEnv("flat", config=SimConfig(lidar_columns=None), max_episode_secs=0.5)
    env.reset(seed=0)
    flags = [env.step([0.0, 2.0])[3] for _ in range(5)]
    assert flags == [False, False, False, False, True]


def test_a_physics_blow_up_ends_the_episode_with_an_error() -> None:
    env = OffroadEnv("flat", config=SimConfig(lidar_columns=None))
    env.reset(seed=0)
    env.step([0.0, 1.0])
    env.sim._inject_blow_up_for_tests()
    obs, _, terminated, _, info = env.step([0.0, 1.0])
    assert terminated and info["termination"] == "physics_blow_up" and "error" in info
    assert np.isfinite(obs["state"]).all()
    with pytest.raises(safenav.SimulationError, match="blew up"):
        env.step([0.0, 1.0])
    env.reset(seed=0)  # recovers
    env.step([0.0, 1.0])


NEW_SHAPES = {
    "log": {"radius_m": 0.12, "length_m": 6.0},
    "kerb": {"height_m": 0.1, "plateau_length_m": 1.2, "width_m": 6.0},
    "ruts": {"depth_m": 0.08, "rut_width_m": 0.5, "spacing_m": 1.6, "length_m": 8.0},
    "ledges": {"num_steps": 3, "step_height_m": 0.05, "step_length_m": 1.0, "width_m": 6.0},
}


def test_the_evaluation_only_shapes_cross_the_boundary_with_their_errors() -> None:
    assert set(NEW_SHAPES) <= set(_core.BUMP_SHAPES)
    bumps = tuple(
        Bump(shape, (-10.0 + 10.0 * k, 0.0), 0.0, params)
        for k, (shape, params) in enumerate(NEW_SHAPES.items())
    )
    scenario = small_flat(bumps=bumps)
    terrain = _core.Terrain(scenario.terrain_dict(), seed=0)
    h = terrain.height_at(np.float32([[-10.0, 0.0], [0.0, 0.0], [10.0, 0.8], [20.0, 0.0]]))
    # Peak of each: the log's radius, the kerb's height, the ruts' depth at a rut's
    # centre line, three ledges up.
    np.testing.assert_allclose(h, [0.12, 0.1, -0.08, 0.15], atol=1e-5)
    assert _core.bump_half_extents_m(bumps[1].to_dict()) == pytest.approx((0.75, 3.3))
    for shape, key, value in [
        ("log", "radius_m", 0.0),
        ("kerb", "height_m", -0.1),
        ("ruts", "spacing_m", math.nan),
        ("ledges", "num_steps", 0),
        ("ledges", "step_length_m", 0.0),
    ]:
        params = {**NEW_SHAPES[shape], key: value}
        with pytest.raises(safenav.InvalidValueError, match=rf"bumps\[0\]: bump\.{key}"):
            small_flat(bumps=(Bump(shape, (0.0, 0.0), 0.0, params),))
    # A count that is not a whole number is the wrong type, not a value out of range.
    with pytest.raises(safenav.ConfigError, match=r"bumps\[0\]: bump\.num_steps: must be a whole"):
        small_flat(
            bumps=(Bump("ledges", (0.0, 0.0), 0.0, {**NEW_SHAPES["ledges"], "num_steps": 2.5}),)
        )
    with pytest.raises(safenav.ConfigError, match=r'ruts.*needs the parameter "rut_width_m"'):
        small_flat(bumps=(Bump("ruts", (0.0, 0.0), 0.0, {"depth_m": 0.1}),))
    with pytest.raises(safenav.InvalidValueError, match=r"bump\.width_m"):
        _core.bump_half_extents_m(
            {"shape": "kerb", "center_xy_m": [0, 0], **NEW_SHAPES["kerb"], "width_m": 0}
        )


@pytest.mark.parametrize("name", ["q2", "q3", "open_ground"])
def test_builtin_courses_are_drivable_at_the_start(name: str) -> None:
    scenario = get_scenario(name)
    env = OffroadEnv(scenario, config=SimConfig(lidar_columns=None))
    env.reset(seed=0)
    path = scenario.reference_path
    assert path.shape[1] == 2 and len(path) >= 2
    for _ in range(20):
        _, _, terminated, _, info = env.step([0.0, 5.0])
        assert not terminated, info["termination"]
    assert info["arc_length_m"] > 5.0


def test_course_banks_rise_outside_the_corridor() -> None:
    scenario = get_scenario("q2")
    terrain = _core.Terrain(scenario.terrain_dict(), seed=2)
    x, y = 100.0, 6.0 * math.sin(2 * math.pi * 100.0 / 120.0)
    h = terrain.height_at(np.float32([[x, y], [x, y + 7.0 + 2.5], [x, y - 7.0 - 2.5]]))
    assert h[1] - h[0] > 2.0 and h[2] - h[0] > 2.0


def test_loop_progress_is_monotone_over_laps() -> None:
    scenario = get_scenario("q3")
    path = scenario.reference_path
    progress = PathProgress(path)
    arcs = [progress.reset(path[0].astype(np.float64))]
    for p in path[1:]:
        arcs.append(progress.update(p.astype(np.float64) + 0.3))
    assert np.all(np.diff(arcs) > -0.5)
    assert arcs[-1] > 0.95 * progress.total_m
    assert progress.total_m > 2.9 * scenario.course.goal_min_travel_m / 3


def test_recorder_round_trip_is_exact(tmp_path: Path) -> None:
    env = OffroadEnv("flat", config=SimConfig(lidar_columns=512, lidar_rate_hz=20.0))
    rec = EpisodeRecorder(env)
    rec.reset(seed=4)
    for _ in range(5):
        rec.step([0.1, 9.0])
    episode = rec.episode()
    assert episode.num_sweeps == 1 + 2 * 5  # 20 Hz: two sweeps per 0.1 s step
    path = rec.save(tmp_path / "ep.npz")
    loaded = read_episode(path)
    for name, array in episode.arrays().items():
        assert loaded.arrays()[name].dtype == array.dtype
        np.testing.assert_array_equal(loaded.arrays()[name], array)
    assert loaded.manifest == episode.manifest
    assert loaded.manifest["safenav_version"] == safenav.__version__
    assert loaded.scenario() == env.scenario
    assert loaded.imu_of_step(2).shape == (20, len(IMU_COLUMNS))
    np.testing.assert_array_equal(loaded.sweep(3), episode.sweep(3))
    dyn = Episode.from_recording(loaded)
    assert dyn.states.shape == (6, 6) and dyn.actions.shape == (5, 2)
    assert dyn.dt_secs == pytest.approx(0.1)
    np.testing.assert_array_equal(dyn.states, loaded.states.astype(np.float64))
    with pytest.warns(DeprecationWarning, match="Episode.from_recording"):
        old = loaded.to_dynamics_episode()
    np.testing.assert_array_equal(old.states, dyn.states)
    assert not list(tmp_path.glob(".*.tmp"))


def test_corrupt_recordings_raise_naming_the_file(tmp_path: Path) -> None:
    env = OffroadEnv("flat", config=FAST)
    rec = EpisodeRecorder(env)
    rec.reset(seed=0)
    rec.step([0.0, 2.0])
    good = rec.save(tmp_path / "good.npz").read_bytes()
    truncated = tmp_path / "truncated.npz"
    truncated.write_bytes(good[: len(good) // 2])
    with pytest.raises(RecordingError, match=r"truncated\.npz"):
        read_episode(truncated)
    flipped = bytearray(good)
    flipped[len(good) // 3] ^= 0xFF  # inside the sweep points: a CRC mismatch
    (tmp_path / "flipped.npz").write_bytes(bytes(flipped))
    with pytest.raises(RecordingError, match=r"flipped\.npz"):
        read_episode(tmp_path / "flipped.npz")
    with pytest.raises(FileNotFoundError):
        read_episode(tmp_path / "missing.npz")
    assert issubclass(RecordingError, safenav.SafenavError)


def _write_toml(tmp_path: Path, body: str) -> Path:
    path = tmp_path / "scenario.toml"
    path.write_text(textwrap.dedent(body))
    return path


TOML = """
    name = "toml_course"
    terrain_seed = 5
    [terrain]
    size_xy_m = [60.0, 20.0]
    resolution_m = {resolution}
    origin_xy_m = [-20.0, -10.0]
    [[terrain.bumps]]
    shape = "rock"
    center_xy_m = [10.0, 1.0]
    height_m = 0.2
    radius_m = 0.4
    [course]
    centreline_xy_m = [[-15.0, 0.0], [38.0, 0.0]]
    half_width_m = 8.0
    [start]
    xy_m = [-5.0, 0.0]
    [vehicle]
    mass_kg = {mass}
"""


def test_toml_scenarios_load_and_bad_values_raise(tmp_path: Path) -> None:
    scenario = load_scenario(_write_toml(tmp_path, TOML.format(resolution=0.1, mass=1500.0)))
    assert scenario.name == "toml_course" and scenario.terrain_seed == 5
    assert scenario.terrain.bumps[0] == Bump(
        "rock", (10.0, 1.0), 0.0, {"height_m": 0.2, "radius_m": 0.4}
    )
    assert scenario.course.goal == (38.0, 0.0)
    assert SimScenario.from_dict(scenario.to_dict()) == scenario
    env = OffroadEnv(str(tmp_path / "scenario.toml"), config=SimConfig(lidar_columns=None))
    env.reset(seed=0)
    env.step([0.0, 1.0])
    with pytest.raises(safenav.InvalidValueError, match="mass_kg"):
        load_scenario(_write_toml(tmp_path, TOML.format(resolution=0.1, mass=-1.0)))
    with pytest.raises(safenav.InvalidValueError, match="resolution_m"):
        load_scenario(_write_toml(tmp_path, TOML.format(resolution=0.0, mass=1500.0)))
    with pytest.raises(safenav.ConfigError, match="spped"):
        load_scenario(
            _write_toml(tmp_path, TOML.format(resolution=0.1, mass=1.0e3) + "spped = 1\n")
        )
    with pytest.raises(safenav.ConfigError, match="not valid TOML"):
        load_scenario(_write_toml(tmp_path, "name = \n"))
    with pytest.raises(FileNotFoundError):
        load_scenario(tmp_path / "nope.toml")


def test_bad_inputs_raise_the_right_errors() -> None:
    with pytest.raises(safenav.ConfigError, match="q2") as caught:
        get_scenario("q9")
    assert all(name in str(caught.value) for name in SCENARIO_NAMES)
    with pytest.raises(safenav.ConfigError):
        OffroadEnv("q9")
    env = OffroadEnv("flat", config=SimConfig(lidar_columns=None))
    env.reset(seed=0)
    with pytest.raises(safenav.InvalidValueError, match="action"):
        env.step([math.nan, 1.0])
    with pytest.raises(safenav.ShapeError, match="action"):
        env.step([0.0, 1.0, 2.0])
    with pytest.raises(safenav.ShapeError, match="action"):
        env.sim.step(np.zeros(3, np.float32))
    with pytest.raises(safenav.InvalidValueError, match="action"):
        env.sim.step(np.float32([np.inf, 0.0]))
    with pytest.raises(safenav.ConfigError, match="options"):
        env.reset(options={"speed": 1.0})
    with pytest.raises(safenav.ConfigError, match="shape"):
        small_flat(bumps=(Bump("teapot", (0.0, 0.0)),))
    with pytest.raises(safenav.ConfigError, match="needs the parameter"):
        small_flat(bumps=(Bump("rock", (0.0, 0.0), 0.0, {"height_m": 0.2}),))
    with pytest.raises(safenav.InvalidValueError, match="height_m"):
        small_flat(bumps=(Bump("rock", (0.0, 0.0), 0.0, {"height_m": -0.2, "radius_m": 1.0}),))
    with pytest.raises(safenav.ConfigError, match="columns"):
        OffroadEnv("flat", config=SimConfig(lidar={"colums": 3}))
    with pytest.raises(safenav.InvalidValueError, match="columns"):
        OffroadEnv("flat", config=SimConfig(lidar_columns=1000))
    with pytest.raises(safenav.ConfigError, match="control_period_secs"):
        OffroadEnv("flat", config=SimConfig(control_period_secs=0.0123))
    with pytest.raises(safenav.InvalidValueError, match="physics_rate_hz"):
        OffroadEnv("flat", config=SimConfig(physics_rate_hz=20.0))
    with pytest.raises(safenav.InvalidValueError, match="start"):
        OffroadEnv(small_flat().with_start(StartPose(xy_m=(500.0, 0.0))))
    with pytest.raises(safenav.ConfigError, match="centreline_xy_m: needs at least 2 points"):
        SimScenario(
            name="empty", terrain=TerrainSpec(), course=Course(centreline_xy_m=((0.0, 0.0),))
        )


def test_config_dicts_name_the_key_of_an_unknown_field_or_a_wrong_type() -> None:
    # The configs cross through their serde derives: every refusal names the key's path.
    for config, key in [
        (SimConfig(imu={"accel_noise": 0.0}), r"config\.world\.imu\.accel_noise: unknown field"),
        (SimConfig(limits={"max_tilt_rad": "steep"}), r"config\.world\.limits\.max_tilt_rad"),
        (SimConfig(lidar={"position_in_body_m": [0.0, 1.0]}), r"config\.lidar\.position_in_body_m"),
        (SimConfig(lidar={"channels": "many"}), r"config\.lidar\.channels"),
    ]:
        with pytest.raises(safenav.ConfigError, match=key):
            OffroadEnv("flat", config=config)
    with pytest.raises(safenav.ConfigError, match=r"lidar\.rate_hz"):
        _core.Lidar({"rate_hz": "fast"}, seed=0)
    with pytest.raises(safenav.ConfigError, match=r"vehicle\.mass: unknown field .*mass_kg"):
        dataclasses.replace(small_flat(), vehicle={"mass": 1500.0})
    with pytest.raises(safenav.ConfigError, match=r"vehicle\.mass_kg"):
        dataclasses.replace(small_flat(), vehicle={"mass_kg": "heavy"})
    with pytest.raises(safenav.ConfigError, match=r"terrain\.rough_patches\.amplitude: unknown"):
        small_flat(rough_patches={"count": 2, "amplitude": 0.1})
    with pytest.raises(safenav.ConfigError, match=r"terrain\.bank\.width_m"):
        small_flat(bank={"width_m": "wide"})
    terrain = _core.Terrain({"size_xy_m": [20.0, 20.0]}, seed=0)
    with pytest.raises(safenav.ConfigError, match=r"start\.yaw: unknown field"):
        _core.Simulator(terrain, course=None, start={"yaw": 1.0}, config={}, seed=0)
    flat = small_flat()
    for cls, key in [({"gripp": 1.0}, "gripp"), ({"grip": [1.0]}, "grip")]:
        with pytest.raises(safenav.ConfigError, match=rf"terrain\.classes\[0\]\.{key}"):
            dataclasses.replace(flat, terrain=dataclasses.replace(flat.terrain, classes=(cls,)))


def test_the_sim_defaults_are_the_cores() -> None:
    # Read once from the Rust core; these are the values they have always had.
    assert SimConfig() == SimConfig(
        physics_rate_hz=200.0, control_period_secs=0.1, lidar_columns=1024, lidar_rate_hz=10.0
    )
    lidar = _core.default_sim_config()["lidar"]
    assert lidar is not None and lidar["channels"] == 128 and lidar["dropout_probability"] == 0.01
    assert IDEAL_CLASS == {
        "grip": 1.0,
        "side_friction_stiffness": 1.0,
        "micro_roughness_m": 0.0,
        "micro_wavelength_m": 0.5,
        "compliance": 0.0,
        "reflectivity": 0.3,
    }


def test_imu_rate_is_configurable_and_recorded(tmp_path: Path) -> None:
    config = SimConfig(lidar_columns=None, imu_rate_hz=100.0, imu=NO_LIDAR_IDEAL.imu)
    env = OffroadEnv("flat", config=config)
    full = OffroadEnv("flat", config=NO_LIDAR_IDEAL)
    assert env.observation_space["imu"].shape == (10, len(IMU_COLUMNS))
    rec = EpisodeRecorder(env)
    rec.reset(seed=0)
    full.reset(seed=0)
    for _ in range(3):
        obs, _, _, _, info = rec.step([0.1, 5.0])
        obs_full, *_ = full.step([0.1, 5.0])
        assert obs["imu_count"] == 10 and info["ground_truth"].shape[0] == 20
        np.testing.assert_allclose(np.diff(obs["imu"][:, 0]), 0.01, atol=1e-5)
        # Each 100 Hz sample is the mean of the two 200 Hz samples it spans.
        pairs = obs_full["imu"][:, 1:].reshape(10, 2, -1).mean(axis=1)
        np.testing.assert_allclose(obs["imu"][:, 1:], pairs, atol=1e-4)
    loaded = read_episode(rec.save(tmp_path / "ep.npz"))
    assert loaded.manifest["imu_dt_secs"] == pytest.approx(0.01)
    assert loaded.imu.shape == (30, len(IMU_COLUMNS)) and loaded.truth.shape[0] == 60
    assert loaded.imu_of_step(1).shape[0] == 10 and loaded.truth_of_step(1).shape[0] == 20
    with pytest.raises(safenav.InvalidValueError, match="imu_rate_hz"):
        OffroadEnv("flat", config=SimConfig(lidar_columns=None, imu_rate_hz=50.0))
    with pytest.raises(safenav.ConfigError, match="imu_rate_hz"):
        OffroadEnv("flat", config=SimConfig(lidar_columns=None, imu_rate_hz=150.0))
    with pytest.raises(safenav.InvalidValueError, match="imu_rate_hz"):
        OffroadEnv("flat", config=SimConfig(lidar_columns=None, imu_rate_hz=400.0))
