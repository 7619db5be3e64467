"""The controller as users drive it: results, determinism, closed loop, fallbacks."""

from __future__ import annotations

import os
import sys
import threading
import time

import numpy as np
import pytest

import safenav

STATE = np.array([0.0, 0.0, 0.0, 5.0, 0.0, 0.0], np.float32)


def make(**config: object) -> safenav.Controller:
    cfg = safenav.ControllerConfig(**{"num_samples": 256, "horizon_steps": 20, **config})  # type: ignore[arg-type]
    return safenav.Controller(safenav.KinematicBicycle(wheelbase_m=2.7), config=cfg)


def test_command_returns_a_bounded_action_and_info(flat_costmap, straight_path) -> None:
    ctrl = make(seed=1)
    ctrl.set_costmap(flat_costmap)
    ctrl.set_reference_path(straight_path)
    u = ctrl.command(STATE)
    assert u.shape == (2,) and u.dtype == np.float32
    cfg = ctrl.config
    assert cfg.action_min[0] <= u[0] <= cfg.action_max[0]
    assert cfg.action_min[1] <= u[1] <= cfg.action_max[1]
    info = ctrl.last_info
    assert info is not None and info.feasible and info.iteration == 0
    np.testing.assert_array_equal(info.command, u)
    assert info.optimal_controls.shape == (20, 2)
    assert info.optimal_trajectory.shape == (21, 6)
    np.testing.assert_array_equal(info.optimal_trajectory[0][[0, 1, 2, 3]], STATE[[0, 1, 2, 3]])
    np.testing.assert_array_equal(info.optimal_controls[0], u)
    assert 1.0 <= info.effective_sample_size <= 256.0
    assert info.min_cost <= info.mean_cost
    assert set(info.term_costs) == set(safenav.TERM_NAMES)
    assert info.timings.total_secs > 0


def test_weights_sum_to_one_and_follow_the_softmin(flat_costmap, straight_path) -> None:
    ctrl = make(seed=2, temperature=0.7)
    ctrl.set_costmap(flat_costmap)
    ctrl.set_reference_path(straight_path)
    ctrl.command(STATE)
    weights, costs = ctrl.weights_and_costs()
    assert weights.shape == costs.shape == (256,)
    assert weights.sum() == pytest.approx(1.0, abs=1e-5)
    expected = np.exp(-(costs.astype(np.float64) - costs.min()) / 0.7)
    np.testing.assert_allclose(weights, expected / expected.sum(), rtol=1e-4, atol=1e-7)
    info = ctrl.last_info
    assert info is not None
    assert info.effective_sample_size == pytest.approx(
        1.0 / np.sum(weights.astype(np.float64) ** 2), rel=1e-4
    )
    assert info.min_cost == pytest.approx(costs.min())
    # The per-term breakdown is the weighted mean of each term; together they make the
    # weighted mean total cost.
    assert sum(info.term_costs.values()) == pytest.approx(
        float(weights @ costs), rel=1e-3, abs=1e-3
    )


def test_updated_sequence_is_the_weighted_mean_of_the_samples(flat_costmap) -> None:
    ctrl = make(seed=3)
    ctrl.set_costmap(flat_costmap)
    ctrl.command(STATE)
    weights, _ = ctrl.weights_and_costs()
    _, controls = ctrl.sampled_rollouts(256)
    info = ctrl.last_info
    assert info is not None
    expected = np.einsum("k,ktc->tc", weights.astype(np.float64), controls.astype(np.float64))
    np.testing.assert_allclose(info.optimal_controls, expected, atol=2e-5)


def test_sample_zero_is_the_noise_free_nominal() -> None:
    ctrl = make(seed=4)
    ctrl.command(STATE)
    first = ctrl.last_info
    ctrl.command(STATE)
    _, controls = ctrl.sampled_rollouts(1)
    assert first is not None
    # Warm start: the nominal of call 2 is call 1's optimum shifted left.
    expected = np.concatenate([first.optimal_controls[1:], first.optimal_controls[-1:]])
    np.testing.assert_allclose(controls[0], expected, atol=1e-6)


def commands(
    num_threads: int, seed: int, flat_costmap, straight_path, steps: int = 5
) -> np.ndarray:
    ctrl = make(seed=seed, num_threads=num_threads, pure_noise_fraction=0.1, smoothing=True)
    ctrl.set_costmap(flat_costmap)
    ctrl.set_reference_path(straight_path)
    state = STATE.copy()
    out = []
    for _ in range(steps):
        u = ctrl.command(state)
        out.append(u)
        state = state + np.array([0.5, 0.0, 0.01, 0.0, 0.0, 0.0], np.float32)
    return np.asarray(out)


def test_same_seed_is_bit_identical_for_one_and_two_threads(flat_costmap, straight_path) -> None:
    one = commands(1, 7, flat_costmap, straight_path)
    two = commands(2, 7, flat_costmap, straight_path)
    assert one.tobytes() == two.tobytes()
    other_seed = commands(2, 8, flat_costmap, straight_path)
    assert not np.array_equal(one, other_seed)


def test_thread_count_from_environment(monkeypatch) -> None:
    monkeypatch.setenv("SAFENAV_NUM_THREADS", "1")
    assert make().num_threads == 1
    assert make(num_threads=2).num_threads == 2
    monkeypatch.setenv("SAFENAV_NUM_THREADS", "many")
    with pytest.raises(safenav.ConfigError, match="SAFENAV_NUM_THREADS"):
        make()


def wall_course() -> tuple[safenav.Costmap, np.ndarray]:
    """A 100 m gently curving course, 30 m wide, with a 12 m wall of `track` across
    the centreline at x = 45 m (a gap on either side), banks of `track` beyond
    |y| > 15 m and 40 random rough patches (Gaussian mounds of `stable`, 0..1), at
    0.2 m. Returns the costmap and the reference path `(201, 2)`."""
    rng = np.random.default_rng(0)
    res, x0, y0 = 0.2, -10.0, -20.0
    xs = x0 + (np.arange(600) + 0.5) * res
    ys = y0 + (np.arange(200) + 0.5) * res
    grid_x, grid_y = np.meshgrid(xs, ys)

    def centreline(x: np.ndarray) -> np.ndarray:
        return 3.0 * np.sin(2.0 * np.pi * x / 100.0)

    offset = grid_y - centreline(grid_x)
    track = (np.abs(offset) > 15.0) | ((np.abs(grid_x - 45.0) < 1.0) & (np.abs(offset) < 6.0))
    stable = np.zeros(grid_x.shape)
    for _ in range(40):
        cx, cy = rng.uniform(5.0, 100.0), rng.uniform(-12.0, 12.0)
        radius, height = rng.uniform(1.5, 4.0), rng.uniform(0.3, 1.0)
        stable += height * np.exp(
            -((grid_x - cx) ** 2 + (grid_y - centreline(cx) - cy) ** 2) / (2 * radius**2)
        )
    layers = {"stable": np.clip(stable, 0.0, 1.0), "track": track}
    costmap = safenav.Costmap(
        {name: a.astype(np.float32) for name, a in layers.items()},
        resolution_m=res,
        origin_m=(x0, y0),
        outside_value=1.0,
    )
    path_x = np.linspace(0.0, 100.0, 201)
    return costmap, np.stack([path_x, centreline(path_x)], axis=1).astype(np.float32)


def drive_against_a_plant(
    ctrl: safenav.Controller, costmap: safenav.Costmap, path: np.ndarray, *, max_steps: int
) -> tuple[np.ndarray, int]:
    """Closed loop against a plant that is not the controller's model (another bicycle:
    steer limit 0.55 rad, speed lag 0.7 s) with process noise on yaw and speed, from
    the path's start at rest until within 3 m of its end. Returns the states
    `(steps + 1, 6)` and the steps no rollout was feasible."""
    plant = safenav.KinematicBicycle(
        wheelbase_m=2.7, max_steer_rad=0.55, speed_time_constant_secs=0.7
    )
    rng = np.random.default_rng(0)
    ctrl.set_costmap(costmap)
    ctrl.set_reference_path(path)
    heading = float(np.arctan2(path[1, 1] - path[0, 1], path[1, 0] - path[0, 0]))
    state = np.array([0.0, 0.0, heading, 0.0, 0.0, 0.0], np.float32)
    states, infeasible = [state], 0
    for _ in range(max_steps):
        command = ctrl.command(state)
        assert ctrl.last_info is not None
        infeasible += not ctrl.last_info.feasible
        next_states, _ = plant.rollout(state, command[None, None, :], dt_secs=ctrl.config.dt_secs)
        state = next_states[0, 1].copy()
        state[2] += rng.normal(0.0, 0.02)
        state[3] = max(0.0, state[3] + rng.normal(0.0, 0.05))
        states.append(state)
        if np.hypot(*(state[:2] - path[-1])) < 3.0 or state[0] > path[-1, 0] - 3.0:
            break
    return np.asarray(states), infeasible


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_drives_around_a_wall_and_holds_the_target_speed(seed: int) -> None:
    costmap, path = wall_course()
    config = safenav.ControllerConfig(
        num_samples=1024,
        horizon_steps=40,
        seed=seed,
        smoothing=True,
        footprint_m=safenav.WHEEL_FOOTPRINT_M,
    )
    ctrl = safenav.Controller(safenav.KinematicBicycle(wheelbase_m=2.7), config=config)
    states, infeasible = drive_against_a_plant(ctrl, costmap, path, max_steps=300)
    assert states[-1, 0] > path[-1, 0] - 3.0  # reached the end of the course
    # The wall of track cost lies across the reference path: no wheel ever enters it
    # (0.5 is the bilinear value on the wall's boundary). With the default weights
    # the detour hugs the wall: the quadratic path term (0.2 d^2, ~10 per step at
    # the 7 m needed) balances the track term of a wheel on the wall's one-cell
    # blurred edge, and the plant is not the model, so a wheel may graze that edge
    # (up to ~0.08 over seeds 0-7) depending on the noise stream.
    cos, sin = np.cos(states[:, 2]), np.sin(states[:, 2])
    for px, py in safenav.WHEEL_FOOTPRINT_M:
        wheels = np.stack(
            [states[:, 0] + cos * px - sin * py, states[:, 1] + sin * px + cos * py], 1
        )
        track = costmap.sample(wheels)[:, costmap.layer_names.index("track")]
        assert track.max() < 0.5
    path_y_at_wall = 3.0 * np.sin(2 * np.pi * 45.0 / 100.0)
    near_wall = np.abs(states[:, 0] - 45.0) < 1.0
    assert near_wall.any()
    assert np.all(np.abs(states[near_wall, 1] - path_y_at_wall) > 6.0)
    cruise = states[30:, 3]  # after 3 s of acceleration
    assert abs(float(cruise.mean()) - 8.33) < 0.15 * 8.33
    assert infeasible == 0


def test_no_feasible_rollout_gives_the_safe_fallback() -> None:
    track = np.ones((50, 50), np.float32)
    blocked = safenav.Costmap({"track": track}, resolution_m=1.0, origin_m=(-25.0, -25.0))
    weights = safenav.CostWeights(track_lethal=0.5)
    ctrl = make(seed=0, weights=weights)
    ctrl.set_costmap(blocked)
    u = ctrl.command(np.array([0, 0, 0, 6.0, 0, 0], np.float32))
    info = ctrl.last_info
    assert info is not None
    assert not info.feasible and info.num_feasible == 0
    assert u[1] == 0.0  # brake to standstill
    assert u[0] == 0.0  # the steering held (the first command had none)
    weights_now, costs = ctrl.weights_and_costs()
    assert np.all(weights_now == 0) and np.all(np.isinf(costs))
    # Once the map is clear the controller recovers.
    ctrl.set_costmap(None)
    ctrl.command(np.array([0, 0, 0, 6.0, 0, 0], np.float32))
    assert ctrl.last_info is not None and ctrl.last_info.feasible


def test_costmap_is_replaceable_every_cycle(straight_path) -> None:
    """Each command reads the map set just before it: on a uniform map of value v
    (large enough that no rollout leaves it) the weighted `stable` term is exactly
    `w_stable * v` per step, whatever the weights, so it changes with every map."""
    ctrl = make(seed=5)
    ctrl.set_reference_path(straight_path)
    w_stable, horizon = ctrl.config.weights.stable, ctrl.config.horizon_steps
    for value in (0.1, 0.7, 0.0, 0.4, 0.9):
        layer = np.full((400, 600), value, np.float32)
        ctrl.set_costmap(
            safenav.Costmap({"stable": layer}, resolution_m=0.2, origin_m=(-40.0, -40.0))
        )
        ctrl.command(STATE)
        info = ctrl.last_info
        assert info is not None
        expected = w_stable * np.float32(value) * horizon
        assert info.term_costs["stable"] == pytest.approx(expected, rel=1e-5, abs=1e-6), value
    assert ctrl.iteration == 5


def test_rate_limits_hold_over_the_sequence() -> None:
    ctrl = make(seed=6, action_rate_max=(0.5, 2.0), dt_secs=0.1)
    u0 = ctrl.command(STATE)
    info = ctrl.last_info
    assert info is not None
    seq = np.concatenate([u0[None], info.optimal_controls])
    assert np.all(np.abs(np.diff(seq[:, 0])) <= 0.05 + 1e-6)
    assert np.all(np.abs(np.diff(seq[:, 1])) <= 0.2 + 1e-6)
    _, controls = ctrl.sampled_rollouts(256)
    assert np.all(np.abs(np.diff(controls[:, :, 0], axis=1)) <= 0.05 + 1e-6)


def test_reset_forgets_the_warm_start() -> None:
    a, b = make(seed=9), make(seed=9)
    a.command(STATE)
    a.command(STATE)
    a.reset()
    np.testing.assert_array_equal(a.command(STATE), b.command(STATE))


def test_command_releases_the_gil() -> None:
    """A spinning Python thread runs while one long command is inside Rust. Only its
    ticks in the middle of the command count: between calls, and in the first GIL
    switch interval after the call starts, it would run even if Rust held the GIL."""
    switch = sys.getswitchinterval()

    def controller(samples: int) -> tuple[safenav.Controller, float]:
        cfg = safenav.ControllerConfig(num_samples=samples, horizon_steps=150, num_threads=1)
        ctrl = safenav.Controller(safenav.KinematicBicycle(), config=cfg)
        ctrl.command(STATE)  # the first call also allocates: time a warm one
        start = time.perf_counter()
        ctrl.command(STATE)
        return ctrl, time.perf_counter() - start

    # Long enough on any CPU (22 ms for 16384 samples on an AVX-512 EPYC): grown until a
    # warm command takes about 20 switch intervals.
    samples = 16384
    ctrl, secs = controller(samples)
    while secs < 20 * switch and samples < 2**18:
        samples = min(2**18, max(2 * samples, int(samples * 20 * switch / secs) + 1))
        ctrl, secs = controller(samples)
    ticks: list[float] = []
    stop = threading.Event()

    def spin() -> None:
        while not stop.is_set():
            ticks.append(time.perf_counter())

    thread = threading.Thread(target=spin)
    thread.start()
    try:
        time.sleep(0.01)
        begin = time.perf_counter()
        ctrl.command(STATE)
        end = time.perf_counter()
    finally:
        stop.set()
        thread.join()
    duration = end - begin
    assert duration > 6 * switch, "the command is too short to tell"
    middle = [t for t in ticks if begin + 2 * switch < t < end - 2 * switch]
    # Held, the GIL would allow no tick there at all; a few suffice (on a loaded host
    # the spinner may get little of a core).
    assert len(middle) > 10, (len(middle), duration)  # the thread ran while Rust worked


@pytest.mark.skipif(not hasattr(os, "fork"), reason="needs fork")
def test_a_forked_child_can_still_command() -> None:
    import multiprocessing

    ctrl = make(seed=1)
    ctrl.command(STATE)  # the worker pool exists before the fork
    ctx = multiprocessing.get_context("fork")
    queue = ctx.Queue()

    def child() -> None:
        queue.put(ctrl.command(STATE).tolist())

    process = ctx.Process(target=child)
    process.start()
    process.join(timeout=60)
    assert process.exitcode == 0, "the forked child hung or crashed"
    assert len(queue.get(timeout=5)) == 2
