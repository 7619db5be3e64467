"""The navigator: LiDAR -> local map -> MPPI, in the simulator and outside it."""

from __future__ import annotations

import dataclasses
import importlib
import math
from pathlib import Path

import numpy as np
import pytest

import safenav
from safenav.errors import ConfigError, InvalidValueError, ShapeError
from safenav.navigation import Navigator, NavigatorConfig
from safenav.navigation.episode import motion_summary, run_episode
from safenav.sim.env import TRUTH_COLUMNS, OffroadEnv, SimConfig

FAST = SimConfig(lidar_columns=1024)  # the columns the shipped cost model trained on


def small(method: str = "ours", *, seed: int = 0) -> Navigator:
    base = NavigatorConfig()
    config = NavigatorConfig(
        controller=base.controller.replace(num_samples=256, seed=seed, num_threads=2),
        local_map=base.local_map,
    )
    return Navigator.pretrained(method, config=config)  # type: ignore[arg-type]


@pytest.mark.slow
def test_the_navigator_reaches_the_goal_from_its_lidar_alone(
    short_course: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The shipped weights drive a course no training data contains, and nothing in
    the loop reads the simulator's terrain: every terrain accessor raises."""
    env = OffroadEnv(str(short_course), config=FAST)
    env.reset(seed=0)

    def forbidden(*args: object, **kwargs: object) -> None:
        raise AssertionError("the navigator read the simulator's terrain")

    # The simulator keeps its terrain in Rust; every way Python reads it raises.
    ground_truth = importlib.import_module("safenav.perception.ground_truth")
    monkeypatch.setattr(ground_truth, "geometry_costmap", forbidden)
    monkeypatch.setattr(safenav.perception, "geometry_costmap", forbidden)
    for name in ("heights_m", "height_at", "class_ids", "classes"):
        monkeypatch.setattr(safenav._core.Terrain, name, property(forbidden))
    navigator = small()
    log = run_episode(env, navigator, seed=0)
    assert log.reached_goal, log.outcome
    assert all(fault is None for fault in log.faults)
    assert set(navigator.last_timings_ms) == {"perception", "map", "control", "total"}
    # The local map holds what earlier sweeps saw: the start, now behind the car and
    # outside the latest sweep's window, is known.
    assert navigator.local_map.known.sum() > 10_000
    motion = motion_summary(log.truth)
    assert all(math.isfinite(m) and math.isfinite(x) for m, x in motion.values())


def test_act_replays_recorded_observations_outside_the_simulator(short_course: Path) -> None:
    """The observation contract is all `act` needs: a log of observation dicts,
    replayed into a fresh navigator, gives the live run's commands bit for bit."""
    env = OffroadEnv(str(short_course), config=FAST)
    live = small(seed=3)
    obs, _ = env.reset(seed=3)
    live.reset(reference_path=env.reference_path)
    recorded, commands = [], []
    for _ in range(12):
        keep = {
            "state": obs["state"].copy(),
            "lidar_points": obs["lidar_points"][: obs["lidar_count"]].copy(),
            "lidar_new": int(obs["lidar_new"]),
            "lidar_pose": obs["lidar_pose"].copy(),
        }
        recorded.append(keep)
        commands.append(live.act(obs))
        obs, *_ = env.step(commands[-1])
    replay = small(seed=3)
    replay.reset(reference_path=env.reference_path)
    for keep, want in zip(recorded, commands, strict=True):
        np.testing.assert_array_equal(replay.act(keep), want)


def test_a_stale_map_stops_the_car_and_says_so(short_course: Path) -> None:
    env = OffroadEnv(str(short_course), config=FAST)
    navigator = small()
    obs, _ = env.reset(seed=0)
    navigator.reset(reference_path=env.reference_path)
    navigator.act(obs)
    assert navigator.last_info is not None and navigator.last_info.fault is None
    state_only = {"state": obs["state"]}
    for _ in range(int(navigator.config.max_map_age_secs / 0.1) + 1):
        command = navigator.act(state_only)
    assert navigator.last_info.fault == "stale_map"
    assert command[1] == 0.0
    # An empty sweep fuses nothing and does not refresh the map either.
    empty = {
        **state_only,
        "lidar_points": np.zeros((0, 4), np.float32),
        "lidar_pose": obs["lidar_pose"],
    }
    navigator.act(empty)
    assert navigator.last_info.fault == "stale_map"
    # Nor does a sweep whose every point is NaN.
    all_nan = {**empty, "lidar_points": np.full((500, 4), np.nan, np.float32)}
    command = navigator.act(all_nan)
    assert navigator.last_info.fault == "stale_map"
    assert np.isfinite(command).all() and command[1] == 0.0
    navigator.act(obs)
    assert navigator.last_info.fault is None


def test_bad_observations_raise_named_errors(short_course: Path) -> None:
    env = OffroadEnv(str(short_course), config=FAST)
    navigator = small()
    obs, _ = env.reset(seed=0)
    with pytest.raises(ConfigError, match="reset"):
        navigator.act(obs)
    navigator.reset(reference_path=env.reference_path)
    with pytest.raises(InvalidValueError, match="state"):
        navigator.act({**obs, "state": np.full(6, np.nan, np.float32)})
    with pytest.raises(ShapeError, match="state"):
        navigator.act({**obs, "state": np.zeros(5, np.float32)})
    with pytest.raises(ConfigError, match="lidar_pose"):
        navigator.act({"state": obs["state"], "lidar_points": obs["lidar_points"]})
    with pytest.raises(InvalidValueError, match="lidar_count"):
        navigator.act({**obs, "lidar_count": 10**9})
    with pytest.raises(InvalidValueError, match="reference_path"):
        navigator.reset(reference_path=[[0.0, 0.0]])
    with pytest.raises(ConfigError, match="method"):
        Navigator.pretrained("nope")  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match="perception"):
        Navigator(object(), safenav.KinematicBicycle(wheelbase_m=2.7))  # type: ignore[arg-type]


def test_every_pretrained_method_builds_with_the_same_controller() -> None:
    navigators = [Navigator.pretrained(m) for m in ("ours", "elevation", "slope")]
    configs = {repr(n.config.controller) for n in navigators}
    assert len(configs) == 1, "only the costmap source may differ between methods"
    assert [type(n.perception).__name__ for n in navigators] == [
        "CostmapPredictor",
        "ElevationCostmap",
        "SlopeCostmap",
    ]
    assert TRUTH_COLUMNS  # the episode records the ground truth for evaluation only


def test_table2_rows_pool_every_physics_step_of_every_run() -> None:
    """The row's mean / max are over all rows of all runs (not a mean of run means),
    failures are counted by outcome, and successes are goal arrivals."""
    from safenav.navigation.episode import NavigationLog
    from safenav.workflows.table2 import summarise

    col = TRUTH_COLUMNS.index("vertical_accel_mps2")

    def log(values: list[float], termination: str | None) -> NavigationLog:
        truth = np.zeros((len(values), len(TRUTH_COLUMNS)), np.float32)
        truth[:, col] = values
        return NavigationLog(
            method="m",
            scenario="s",
            seed=0,
            states=np.zeros((3, 6), np.float32),
            commands=np.zeros((2, 2), np.float32),
            truth=truth,
            timings_ms={
                k: np.array([10.0, 30.0]) for k in ("perception", "map", "control", "total")
            },
            faults=[None, None],
            termination=termination,
            truncated=termination is None,
            wall_secs=1.0,
        )

    row = summarise(
        "m", [log([1.0, -3.0], "goal_reached"), log([2.0], "rollover"), log([0.0], None)]
    )
    assert row.successes == 1 and row.runs == 3
    assert row.failures == {"rollover": 1, "time_limit": 1}
    assert row.motion["vertical_accel_mps2"] == pytest.approx(((1 + 3 + 2 + 0) / 4, 3.0))
    assert row.cycle_p50_ms == pytest.approx(20.0)


@pytest.mark.slow
def test_concurrent_perception_is_the_sequential_loop_one_sweep_late(short_course: Path) -> None:
    """With `concurrent_perception` each sweep is fused one cycle later; replaying the
    same observations into the sequential loop with every sweep (after the first)
    delayed by one cycle gives the same commands bit for bit (the slope baseline
    ignores the speed, which the two loops read a cycle apart)."""
    import dataclasses

    env = OffroadEnv(str(short_course), config=FAST)
    base = small("slope", seed=5).config
    concurrent = Navigator.pretrained(
        "slope", config=dataclasses.replace(base, concurrent_perception=True)
    )
    obs, _ = env.reset(seed=5)
    concurrent.reset(reference_path=env.reference_path)
    recorded, commands = [], []
    for _ in range(15):
        recorded.append(
            {
                "state": obs["state"].copy(),
                "lidar_points": obs["lidar_points"][: obs["lidar_count"]].copy(),
                "lidar_pose": obs["lidar_pose"].copy(),
            }
        )
        commands.append(concurrent.act(obs))
        obs, *_ = env.step(commands[-1])
    concurrent.close()
    sequential = Navigator.pretrained("slope", config=base)
    sequential.reset(reference_path=env.reference_path)
    for k, want in enumerate(commands):
        observation: dict[str, object] = {"state": recorded[k]["state"]}
        if k == 0:
            observation.update(recorded[0])
        elif k >= 2:
            observation.update(
                lidar_points=recorded[k - 1]["lidar_points"],
                lidar_pose=recorded[k - 1]["lidar_pose"],
            )
        np.testing.assert_array_equal(sequential.act(observation), want, err_msg=f"cycle {k}")


@pytest.mark.slow
def test_table2_runs_are_the_same_in_worker_processes(short_course: Path) -> None:
    """Runs are seeded and independent: two worker processes give the same drives
    (states, commands, motion) as one process, run for run."""
    from safenav.workflows.table2 import run_table2

    kwargs = {"methods": ["slope"], "runs": 2, "scenario": str(short_course), "max_steps": 12}
    rows_1, logs_1 = run_table2(**kwargs, num_threads=1)  # type: ignore[arg-type]
    rows_2, logs_2 = run_table2(**kwargs, num_threads=1, workers=2)  # type: ignore[arg-type]
    assert [(log.method, log.seed) for log in logs_1] == [(log.method, log.seed) for log in logs_2]
    for one, two in zip(logs_1, logs_2, strict=True):
        np.testing.assert_array_equal(one.states, two.states)
        np.testing.assert_array_equal(one.commands, two.commands)
    assert rows_1[0].motion == rows_2[0].motion


@pytest.mark.slow
@pytest.mark.parametrize("family", ["rough"])
def test_the_shipped_weights_drive_a_held_out_course(family: str) -> None:
    """A generated course from the held-out seeds (never in any training data), its
    goal moved to about 60 m along the centreline to keep CI short, driven with the
    shipped weights. Known failure, not hidden: the same test on "unpaved" (held-out
    seed 1000007, no banks) leaves the course at about 25 m with 256 and 512 samples:
    the soft anomaly cost steers around terrain the model has not seen, off the edge
    of a course whose width the navigator does not know."""
    import dataclasses

    from safenav.sim.courses import HELD_OUT_SEEDS, held_out_course

    scenario = held_out_course(family, seed=HELD_OUT_SEEDS[7])
    line = np.asarray(scenario.course.centreline_xy_m)
    along = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(line, axis=0).T))])
    goal = line[int(np.searchsorted(along, 60.0))]
    course = dataclasses.replace(scenario.course, goal_xy_m=(float(goal[0]), float(goal[1])))
    scenario = dataclasses.replace(scenario, course=course, max_episode_secs=40.0)
    log = run_episode(OffroadEnv(scenario, config=FAST), small(), seed=0)
    assert log.reached_goal, log.outcome


@pytest.mark.slow
def test_table2_keeps_finished_runs_and_reuses_only_matching_ones(
    short_course: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A rerun loads the saved runs (same logs, nothing driven); other settings drive
    again."""
    from safenav.workflows import navigation_runs as runs
    from safenav.workflows import table2

    kwargs = {"methods": ["slope"], "runs": 2, "scenario": str(short_course), "max_steps": 6}
    _, first = table2.run_table2(**kwargs, runs_dir=tmp_path)  # type: ignore[arg-type]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["slope-0.npz", "slope-1.npz"]

    def no_driving(*args: object) -> None:
        raise AssertionError("a saved run was driven again")

    with monkeypatch.context() as patch:
        patch.setattr(runs, "drive_run", no_driving)
        _, again = table2.run_table2(**kwargs, runs_dir=tmp_path)  # type: ignore[arg-type]
    for one, two in zip(first, again, strict=True):
        np.testing.assert_array_equal(one.states, two.states)
        np.testing.assert_array_equal(one.truth, two.truth)
        assert (one.outcome, one.faults) == (two.outcome, two.faults)
    driven = []
    monkeypatch.setattr(runs, "drive_run", lambda job: driven.append(job[2]) or first[job[2]])
    table2.run_table2(**{**kwargs, "max_steps": 7}, runs_dir=tmp_path)  # type: ignore[arg-type]
    assert driven == [0, 1]


def test_the_adaptation_settings_key_only_ours_adapts_runs_and_are_checked() -> None:
    from safenav.workflows.navigation_runs import RunSettings, RunStore

    plain = RunSettings(scenario="q3")
    waiting = RunSettings(scenario="q3", adaptation=(("start_after_impacts", 3),))
    # Runs of "ours" are the same runs either way; "ours_adapt" runs are not.
    assert RunStore.key(plain, "ours", 0) == RunStore.key(waiting, "ours", 0)
    assert RunStore.key(plain, "ours_adapt", 0) != RunStore.key(waiting, "ours_adapt", 0)
    with pytest.raises(ConfigError, match="unknown settings"):
        RunSettings(adaptation=(("start_after_bumps", 3),))
    with pytest.raises(ConfigError, match="start_after_impacts"):
        RunSettings(adaptation=(("start_after_impacts", -1),))


def test_an_ours_adapt_drive_logs_when_its_adaptation_started(short_course: Path) -> None:
    navigator = Navigator.pretrained(
        "ours_adapt",
        config=NavigatorConfig(controller=NavigatorConfig().controller.replace(num_samples=128)),
        adaptation={"start_after_impacts": 1000},
    )
    log = run_episode(OffroadEnv(str(short_course), config=FAST), navigator, seed=0, max_steps=40)
    assert log.adaptation is not None
    assert log.adaptation["start_after_impacts"] == 1000
    assert log.adaptation["adaptations"] == 0 and log.adaptation["adapting_since_secs"] is None
    ours = run_episode(OffroadEnv(str(short_course), config=FAST), small(), seed=0, max_steps=5)
    assert ours.adaptation is None


# --- the PRIVILEGED ground-truth drive ------------------------------------------------


def test_ground_truth_costmap_marks_the_banks_and_serves_windows_of_them() -> None:
    from safenav.perception import GroundTruthCostmap

    terrain = safenav._core.Terrain(safenav.sim.get_scenario("q2").terrain_dict(), seed=2)
    perception = GroundTruthCostmap(terrain)
    costmap = perception.costmap
    centreline_y = 6.0 * math.sin(2 * math.pi * 100 / 120)
    track = costmap.sample(np.float32([[100.0, centreline_y + 9.0], [100.0, centreline_y]]))
    assert track[0, costmap.layer_names.index("track")] > 0.5  # the bank (bilinear)
    assert track[1, costmap.layer_names.index("track")] == 0.0  # the centreline
    # A sweep's prediction is the 40 m square of the same map around the sensor,
    # on the map's cells (what the local map fuses cell to cell); the points unread.
    pose = np.float32([100.0, 0.0, 1.5, 0.0, 0.0, 0.0, 1.0])
    window = perception.predict(np.zeros((0, 4), np.float32), speed_mps=5.0, world_from_sensor=pose)
    x0, x1, y0, y1 = window.extent
    tol = 1e-3
    assert x0 <= 80.0 + tol and x1 >= 120.0 - tol and y0 <= -20.0 + tol and y1 >= 20.0 - tol
    assert x1 - x0 < 40.6 and y1 - y0 < 40.6
    probes = np.float32([[100.0, centreline_y + 9.0], [110.0, centreline_y - 3.0]])
    np.testing.assert_allclose(window.sample(probes), costmap.sample(probes), atol=1e-6)
    # Clipped to the map at its edges (Q2's is 50 m wide).
    _, _, low, high = perception.window((100.0, 0.0), half_m=40.0).extent
    assert (low, high) == pytest.approx(costmap.extent[2:])
    with pytest.raises(ConfigError, match="window_m"):
        GroundTruthCostmap(terrain, window_m=0.0)


def test_the_ground_truth_drive_runs_the_navigator_on_the_flat_plane() -> None:
    from safenav.navigation.ground_truth import drive_on_ground_truth
    from safenav.perception import GroundTruthCostmap

    log, navigator = drive_on_ground_truth(
        "flat", safenav.KinematicBicycle(wheelbase_m=2.7), seed=0, max_steps=40
    )
    assert isinstance(navigator.perception, GroundTruthCostmap)
    assert log.method == "ground_truth" and log.outcome == "max_steps"
    assert len(log.commands) == 40 and all(fault is None for fault in log.faults)
    # Within 3 m of the centreline: since 86d1f90's sampling the kinematic MPPI weaves
    # about +-2.5 m on the flat plane over its first 60 steps (seeds 0-2).
    assert log.states[-1, 3] > 4.0 and abs(log.states[-1, 1]) < 3.0


@pytest.mark.slow
@pytest.mark.parametrize("seed", [2, 7])
def test_the_ground_truth_drive_of_q3_passes_the_first_bend(seed: int) -> None:
    # Before the costmap's `track` covered the chassis overhang, MPPI (which samples
    # the costmap under the wheels) put the bumper into the outer bank at the first
    # bend on these seeds and the car was stuck there.
    from safenav.navigation.ground_truth import drive_on_ground_truth

    log, _ = drive_on_ground_truth(
        "q3", safenav.KinematicBicycle(wheelbase_m=2.7), seed=seed, max_steps=200
    )
    assert log.termination is None, log.termination
    x, y = log.states[:, 0], log.states[:, 1]
    assert np.any((y > 15.0) & (x < 25.0)), log.states[-1]  # out of the bend, on the top


def _bank_course() -> tuple[safenav.Costmap, np.ndarray]:
    """A road between banks, as the navigator's map showed it on Q2 (seed 3): the
    road (|y| < 3 m) flagged unfamiliar (`track` 0.95) from x = 8 m on, the left bank
    (y > 3) flagged fully, the right bank's face (-4.2 < y < -3) flagged fully and its
    flat top beyond familiar (`track` 0). Returns the map and the right face's mask."""
    res, origin = 0.2, (-10.0, -20.0)
    rows, cols = 200, 350
    xs = origin[0] + (np.arange(cols) + 0.5) * res
    ys = origin[1] + (np.arange(rows) + 0.5) * res
    grid_x, grid_y = np.meshgrid(xs, ys)
    face = (grid_y > -4.2) & (grid_y < -3.0)
    track = np.where(face | (grid_y > 3.0), 1.0, 0.0)
    track = np.where((np.abs(grid_y) < 3.0) & (grid_x > 8.0), 0.95, track).astype(np.float32)
    stable = np.full((rows, cols), 0.15, np.float32)
    layers = {"track": track, "stable": stable, "stable_std": np.full_like(stable, 0.06)}
    return safenav.Costmap(layers, resolution_m=res, origin_m=origin), face


def _face_cells_entered(config: safenav.ControllerConfig) -> tuple[int, float]:
    """Closed loop on the bank course with the kinematic bicycle as the plant (exact,
    so what is tested is the cost): how many (step, wheel) pairs lie on the face, and
    the final x."""
    costmap, face = _bank_course()
    plant = safenav.KinematicBicycle(wheelbase_m=2.7)
    ctrl = safenav.Controller(plant, config=config)
    ctrl.set_costmap(costmap)
    ctrl.set_reference_path(np.stack([np.linspace(0, 60, 121), np.zeros(121)], axis=1))
    state = np.array([0.0, 0.0, 0.0, 8.0, 0.0, 0.0], np.float32)
    wheels = np.asarray(config.footprint_m)
    entered = 0
    for _ in range(40):
        u = ctrl.command(state)
        assert np.all(np.isfinite(u))
        state = plant.rollout(state, u[None, None, :], dt_secs=config.dt_secs)[0][0, 1]
        cos, sin = math.cos(state[2]), math.sin(state[2])
        wx = state[0] + cos * wheels[:, 0] - sin * wheels[:, 1]
        wy = state[1] + sin * wheels[:, 0] + cos * wheels[:, 1]
        col = np.floor((wx + 10.0) / 0.2).astype(int)
        row = np.floor((wy + 20.0) / 0.2).astype(int)
        entered += int(face[row, col].sum())
    return entered, float(state[0])


def test_a_lethal_track_level_keeps_the_navigator_off_a_band_of_unfamiliar_terrain() -> None:
    # The soft `track` term alone (the default) costs a rollout only the few steps it
    # spends on a thin band, less than braking or driving on the flagged road: it
    # takes the bank's face to the familiar top (Q2, seed 3). A lethal level forbids it.
    soft = NavigatorConfig().controller.replace(num_samples=512, seed=0)
    assert soft.weights.track_lethal is None
    assert _face_cells_entered(soft)[0] > 0
    lethal = soft.replace(weights=dataclasses.replace(soft.weights, track_lethal=0.99))
    entered, final_x_m = _face_cells_entered(lethal)
    # It drives on along the flagged road (a cost below the level), not to a stop.
    assert entered == 0 and final_x_m > 25.0, (entered, final_x_m)


GOAL_BESIDE_THE_ROUTE = """
name = "goal_beside_the_route"
description = "A straight route that runs on past a goal 5.5 m to its side (tests only)."
terrain_seed = 3
max_episode_secs = 14.0

[terrain]
size_xy_m = [100.0, 40.0]
origin_xy_m = [-15.0, -20.0]
undulation_amplitude_m = 0.03

[course]
centreline_xy_m = [[-5.0, 0.0], [75.0, 0.0]]
half_width_m = 12.0
goal_xy_m = [40.0, 5.5]
goal_radius_m = 2.5
"""


@pytest.mark.slow
def test_the_navigator_turns_to_a_goal_beside_its_route(tmp_path: Path) -> None:
    # Told the goal, the navigator follows the route to the goal's projection and then
    # the goal; on the route alone it drives on past the goal (Q2's two misses).
    course = tmp_path / "goal_beside_the_route.toml"
    course.write_text(GOAL_BESIDE_THE_ROUTE)
    env = OffroadEnv(str(course), config=FAST)
    log = run_episode(env, small("elevation"), seed=0)
    assert log.reached_goal, log.outcome

    navigator = small("elevation")
    obs, _ = env.reset(seed=0)
    navigator.reset(reference_path=env.reference_path)  # no goal
    closest = math.inf
    for _ in range(90):  # 9 s: past x = 40 m at the route's speed
        obs, _, terminated, _, _ = env.step(navigator.act(obs))
        closest = min(closest, math.dist(obs["state"][:2], (40.0, 5.5)))
        assert not terminated
    assert closest > 2.5, closest


def test_route_to_goal_cuts_the_route_at_the_goals_last_projection() -> None:
    from safenav.navigation.navigator import route_to_goal

    line = np.array([[0.0, 0.0], [10.0, 0.0], [20.0, 0.0]])
    np.testing.assert_array_equal(
        route_to_goal(line, np.array([15.0, 0.0])), [[0, 0], [10, 0], [15, 0]]
    )
    beside = route_to_goal(line, np.array([15.0, 4.0]))
    np.testing.assert_array_equal(beside, [[0, 0], [10, 0], [15, 0], [15, 4]])
    # A loop whose goal is its start line keeps every lap.
    lap = np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 10.0], [0.0, 10.0], [0.0, 0.0]])
    laps = np.concatenate([lap, lap[1:], lap[1:]])
    np.testing.assert_array_equal(route_to_goal(laps, np.array([0.0, 0.0])), laps)
    # Beyond the route's end: the route, then the goal.
    np.testing.assert_array_equal(
        route_to_goal(line, np.array([25.0, 3.0]))[-2:], [[20, 0], [25, 3]]
    )
    with pytest.raises(ShapeError, match="goal_xy_m"):
        small("slope").reset(reference_path=line, goal_xy_m=[1.0, 2.0, 3.0])
