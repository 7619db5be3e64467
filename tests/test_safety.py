"""Safe defaults and the faults a vehicle meets, controller side: the body never
enters a wall with the defaults, and a bad state, a one-point path, the end of the
path, a stale costmap or a plan through a wall each give an error or a documented
safe command with `last_info.fallback` saying which; never a NaN action."""

from __future__ import annotations

import numpy as np
import pytest

import safenav

RES_M = 0.2
ORIGIN_M = (-10.0, -15.0)
WALL_X_M = (20.0, 22.0)
WALL_HALF_WIDTH_M = 3.0


def wall_map() -> tuple[safenav.Costmap, np.ndarray]:
    """The issue's course: a 2 m thick wall of `track` = 1 across a straight path
    (|y| < 3 m), on a 70 m x 30 m map at 0.2 m. Returns the map and its wall mask."""
    rows, cols = round(30.0 / RES_M), round(70.0 / RES_M)
    xs = ORIGIN_M[0] + (np.arange(cols) + 0.5) * RES_M
    ys = ORIGIN_M[1] + (np.arange(rows) + 0.5) * RES_M
    grid_x, grid_y = np.meshgrid(xs, ys)
    wall = (grid_x > WALL_X_M[0]) & (grid_x < WALL_X_M[1]) & (np.abs(grid_y) < WALL_HALF_WIDTH_M)
    track = wall.astype(np.float32)
    costmap = safenav.Costmap({"track": track}, resolution_m=RES_M, origin_m=ORIGIN_M)
    return costmap, wall


def body_points() -> np.ndarray:
    """Points every 0.05 m over the 2.7 m x 1.6 m body about the rear axle, `(P, 2)`."""
    xs, ys = np.meshgrid(np.linspace(0.0, 2.7, 55), np.linspace(-0.8, 0.8, 33))
    return np.stack([xs.ravel(), ys.ravel()], axis=1)


def cells_entered(states: np.ndarray, wall: np.ndarray) -> int:
    """How many (state, body point) pairs lie in a wall cell."""
    body = body_points()
    cos, sin = np.cos(states[:, 2:3]), np.sin(states[:, 2:3])
    wx = states[:, 0:1] + cos * body[:, 0] - sin * body[:, 1]
    wy = states[:, 1:2] + sin * body[:, 0] + cos * body[:, 1]
    col = np.floor((wx - ORIGIN_M[0]) / RES_M).astype(int)
    row = np.floor((wy - ORIGIN_M[1]) / RES_M).astype(int)
    inside = (row >= 0) & (row < wall.shape[0]) & (col >= 0) & (col < wall.shape[1])
    return int(wall[row[inside], col[inside]].sum())


def drive(config: safenav.ControllerConfig, *, steps: int = 90) -> np.ndarray:
    """Closed loop on the wall course with the kinematic bicycle as the plant (the
    model is exact, so what is tested is the cost, not the model's error)."""
    costmap, _ = wall_map()
    plant = safenav.KinematicBicycle(wheelbase_m=2.7)
    ctrl = safenav.Controller(plant, config=config)
    ctrl.set_costmap(costmap)
    ctrl.set_reference_path(np.stack([np.linspace(0, 50, 101), np.zeros(101)], axis=1))
    state = np.array([0.0, 0.0, 0.0, 5.0, 0.0, 0.0], np.float32)
    states = [state]
    for _ in range(steps):
        u = ctrl.command(state)
        assert np.all(np.isfinite(u))
        next_states, _ = plant.rollout(state, u[None, None, :], dt_secs=config.dt_secs)
        state = next_states[0, 1]
        states.append(state)
    return np.asarray(states)


def test_default_config_samples_the_whole_body_and_makes_walls_lethal() -> None:
    config = safenav.ControllerConfig()
    assert config.footprint_m == safenav.BODY_FOOTPRINT_M
    points = np.asarray(config.footprint_m)
    assert points[:, 0].min() == 0.0 and points[:, 0].max() == 2.7
    assert points[:, 1].min() == -0.8 and points[:, 1].max() == 0.8
    # Neighbours along the outline at most 0.54 m apart, in order around it.
    outline = np.concatenate([points, points[:1]])
    assert np.hypot(*np.diff(outline, axis=0).T).max() <= 0.54 + 1e-6
    assert len(points) == 16
    assert config.weights.track_lethal == 0.5


@pytest.mark.parametrize("seed", range(20))
def test_with_defaults_no_point_of_the_body_enters_the_wall(seed: int) -> None:
    _, wall = wall_map()
    states = drive(safenav.ControllerConfig(num_samples=1024, horizon_steps=30, seed=seed))
    assert cells_entered(states, wall) == 0
    # Not vacuous: the car got past the wall (a car that stopped would pass above).
    assert states[-1, 0] > WALL_X_M[1] + 5.0, states[-1]


def footprint_track(costmap: safenav.Costmap, trajectory: np.ndarray) -> np.ndarray:
    """`track` at every default footprint point of every state of `trajectory`."""
    cos, sin = np.cos(trajectory[:, 2:3]), np.sin(trajectory[:, 2:3])
    body = np.asarray(safenav.BODY_FOOTPRINT_M)
    wx = trajectory[:, 0:1] + cos * body[:, 0] - sin * body[:, 1]
    wy = trajectory[:, 1:2] + sin * body[:, 0] + cos * body[:, 1]
    return costmap.sample(np.stack([wx.ravel(), wy.ravel()], axis=1))[:, 0]


def test_the_plan_sent_is_itself_clear_of_the_wall() -> None:
    # Facing the wall's middle at speed: samples detour left and right, and their
    # weighted mean can run straight into the wall between them; then the best
    # feasible sample is sent instead (`fallback == "best_sample"`).
    costmap, _ = wall_map()
    ctrl = safenav.Controller(
        safenav.KinematicBicycle(wheelbase_m=2.7),
        config=safenav.ControllerConfig(num_samples=1024, horizon_steps=30, seed=0),
    )
    ctrl.set_costmap(costmap)
    ctrl.set_reference_path(np.stack([np.linspace(0, 50, 101), np.zeros(101)], axis=1))
    fallbacks = []
    for x in np.linspace(0.0, 14.0, 29):
        ctrl.reset()
        u = ctrl.command([x, 0.0, 0.0, 8.0, 0.0, 0.0])
        info = ctrl.last_info
        assert info is not None
        fallbacks.append(info.fallback)
        if not info.feasible:
            # Too close to turn away: brake.
            assert info.fallback == "no_feasible_rollout" and u[1] == 0.0
            continue
        assert info.fallback in (None, "best_sample")
        assert footprint_track(costmap, info.optimal_trajectory).max() < 0.5, x
    assert {None, "best_sample", "no_feasible_rollout"} <= set(fallbacks), fallbacks


def make(**config: object) -> safenav.Controller:
    cfg = safenav.ControllerConfig(**{"num_samples": 256, "horizon_steps": 20, **config})  # type: ignore[arg-type]
    return safenav.Controller(safenav.KinematicBicycle(wheelbase_m=2.7), config=cfg)


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
@pytest.mark.parametrize("index", range(6))
def test_a_non_finite_state_raises_naming_the_state(bad: float, index: int) -> None:
    ctrl = make()
    state = np.array([0.0, 0.0, 0.0, 5.0, 0.0, 0.0], np.float32)
    state[index] = bad
    with pytest.raises(safenav.InvalidValueError, match=f"state.*flat index {index}"):
        ctrl.command(state)
    # The controller is unharmed: the next good state commands normally.
    state[index] = 0.0
    assert np.all(np.isfinite(ctrl.command(state)))


@pytest.mark.parametrize("yaw", [1e12, -1e5, 3.0e4])
def test_a_yaw_beyond_any_turn_raises(yaw: float) -> None:
    with pytest.raises(safenav.InvalidValueError, match="yaw_rad"):
        make().command([0.0, 0.0, yaw, 5.0, 0.0, 0.0])


def test_a_large_but_sane_yaw_commands_like_the_wrapped_one() -> None:
    # 40 turns: still accepted, and the heading means what it says.
    a = make(seed=3).command([0.0, 0.0, 0.3 + 80 * np.pi, 5.0, 0.0, 0.0])
    b = make(seed=3).command([0.0, 0.0, 0.3, 5.0, 0.0, 0.0])
    np.testing.assert_allclose(a, b, atol=2e-3)


@pytest.mark.parametrize(
    "state",
    [
        [1e30, 0.0, 0.0, 5.0, 0.0, 0.0],
        [0.0, 0.0, 0.0, 1e30, 0.0, 0.0],
        [0.0, 0.0, 0.0, 5.0, 3e38, -3e38],
    ],
)
def test_extreme_finite_states_never_give_nan_actions(state: list[float], flat_costmap) -> None:
    ctrl = make()
    ctrl.set_costmap(flat_costmap)
    ctrl.set_reference_path([[0.0, 0.0], [30.0, 0.0]])
    u = ctrl.command(state)
    assert np.all(np.isfinite(u))
    info = ctrl.last_info
    assert info is not None
    assert info.feasible or (info.fallback == "no_feasible_rollout" and u[1] == 0.0)


def test_a_one_point_path_is_its_own_end_and_the_car_brakes() -> None:
    ctrl = make(seed=1)
    ctrl.set_reference_path([[20.0, 0.0]])
    u = ctrl.command([0.0, 0.0, 0.0, 5.0, 0.0, 0.0])
    info = ctrl.last_info
    assert info is not None
    assert info.fallback == "path_end" and info.path_remaining_m == 0.0
    assert u[1] == 0.0 and u[0] == 0.0


def test_the_end_of_the_path_passed_beside_it_stops_the_car_there() -> None:
    # The stall: a car 4 m to the side of the path, past its last point,
    # drove to the end, turned back and circled. Now it brakes and says why.
    ctrl = make(seed=2)
    ctrl.set_reference_path(np.stack([np.linspace(0, 30, 61), np.zeros(61)], axis=1))
    plant = safenav.KinematicBicycle(wheelbase_m=2.7)
    state = np.array([31.0, 4.0, 0.0, 6.0, 0.0, 0.0], np.float32)
    speeds = []
    for _ in range(40):
        u = ctrl.command(state)
        info = ctrl.last_info
        assert info is not None and info.fallback == "path_end"
        assert info.path_remaining_m == 0.0
        assert u[1] == 0.0
        states, _ = plant.rollout(state, u[None, None, :], dt_secs=0.1)
        state = states[0, 1]
        speeds.append(state[3])
    assert speeds[-1] < 0.1 and np.all(np.diff(speeds) <= 1e-6)  # slows, never turns back
    assert abs(float(state[2])) < 1e-6  # heading held: no U-turn


def test_before_the_end_of_the_path_there_is_no_fallback(straight_path) -> None:
    ctrl = make(seed=2)
    ctrl.set_reference_path(straight_path)
    ctrl.command([10.0, 0.5, 0.0, 6.0, 0.0, 0.0])
    info = ctrl.last_info
    assert info is not None and info.fallback is None
    assert info.path_remaining_m == pytest.approx(20.0, abs=1e-3)


def test_a_stale_costmap_brakes_until_a_new_one_is_set(flat_costmap, straight_path) -> None:
    ctrl = make(seed=4, max_costmap_age_secs=0.25, dt_secs=0.1)
    ctrl.set_reference_path(straight_path)
    ctrl.set_costmap(flat_costmap)
    state = np.array([0.0, 0.0, 0.0, 5.0, 0.0, 0.0], np.float32)
    fallbacks = []
    for _ in range(5):
        u = ctrl.command(state)
        info = ctrl.last_info
        assert info is not None
        fallbacks.append(info.fallback)
        if info.fallback == "stale_costmap":
            assert u[1] == 0.0
    # Age 0, 0.1 and 0.2 s are fresh; 0.3 and 0.4 s are over 0.25 s.
    assert fallbacks == [None, None, None, "stale_costmap", "stale_costmap"]
    assert ctrl.costmap_age_secs == pytest.approx(0.5)
    ctrl.set_costmap(flat_costmap)
    assert ctrl.costmap_age_secs == 0.0
    ctrl.command(state)
    info = ctrl.last_info
    assert info is not None and info.fallback is None


def test_without_an_age_limit_a_map_never_goes_stale(flat_costmap) -> None:
    ctrl = make(seed=4)
    ctrl.set_costmap(flat_costmap)
    for _ in range(30):
        ctrl.command([0.0, 0.0, 0.0, 5.0, 0.0, 0.0])
    info = ctrl.last_info
    assert info is not None and info.fallback is None


@pytest.mark.parametrize("age", [0.0, -1.0, float("nan"), float("inf")])
def test_a_bad_age_limit_is_refused(age: float) -> None:
    with pytest.raises(safenav.InvalidValueError, match="max_costmap_age_secs"):
        make(max_costmap_age_secs=age)


def test_no_feasible_rollout_is_flagged() -> None:
    blocked = safenav.Costmap(
        {"track": np.ones((50, 50), np.float32)}, resolution_m=1.0, origin_m=(-25.0, -25.0)
    )
    ctrl = make(seed=0)
    ctrl.set_costmap(blocked)
    u = ctrl.command([0.0, 0.0, 0.0, 6.0, 0.0, 0.0])
    info = ctrl.last_info
    assert info is not None and not info.feasible
    assert info.fallback == "no_feasible_rollout" and u[1] == 0.0
