"""Data collection policies and simulator episodes for PENN training."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from safenav.dynamics.data import Episode
from safenav.dynamics.ensemble import EnsembleDynamics
from safenav.dynamics.penn import PENN
from safenav.errors import ConfigError
from safenav.sim.env import OffroadEnv, SimConfig
from safenav.vehicle import REAR_AXLE_TO_CG_M
from safenav.workflows.dynamics_collection import (
    STEER_LIMIT_RAD,
    ActiveExplorationPolicy,
    RandomPolicy,
    SinusoidalPolicy,
    collect_episodes,
    collect_steps,
    rear_axle_states,
)


@pytest.fixture(scope="module")
def env() -> OffroadEnv:
    environment = OffroadEnv("flat", config=SimConfig(lidar_columns=None))
    environment.reset(seed=0)
    return environment


def _untrained_ensemble() -> EnsembleDynamics:
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(0)
        return EnsembleDynamics.from_module(PENN())


def _actions(policy, env, *, seed: int, steps: int = 80) -> np.ndarray:
    policy.reset(env, seed=seed)
    state = np.array([0.0, 0.0, 0.0, 5.0, 0.0, 0.0])
    return np.array([policy.act(state) for _ in range(steps)])


@pytest.mark.parametrize("make", [RandomPolicy, SinusoidalPolicy])
def test_open_loop_policies_are_bounded_finite_and_seeded(make, env) -> None:
    policy = make()
    first = _actions(policy, env, seed=3)
    assert first.shape == (80, 2) and np.isfinite(first).all()
    assert np.abs(first[:, 0]).max() <= STEER_LIMIT_RAD + 1e-12
    assert first[:, 1].min() >= 0.0 and first[:, 1].max() <= 12.0
    np.testing.assert_array_equal(first, _actions(make(), env, seed=3))
    assert not np.array_equal(first, _actions(policy, env, seed=4))
    # They actually excite the dynamics: steering and speed both vary.
    assert first[:, 0].std() > 0.01 and first[:, 1].std() > 0.1


def test_active_policy_is_bounded_and_deterministic(env) -> None:
    dynamics = _untrained_ensemble()

    def run() -> np.ndarray:
        policy = ActiveExplorationPolicy(dynamics, num_samples=64, horizon_steps=8, num_threads=1)
        return _actions(policy, env, seed=5, steps=12)

    first = run()
    assert np.isfinite(first).all()
    assert np.abs(first[:, 0]).max() <= 0.5 + 1e-6
    assert first[:, 1].min() >= 0.0 and first[:, 1].max() <= 12.0 + 1e-6
    np.testing.assert_array_equal(first, run())


def test_rear_axle_conversion_is_the_rigid_body_motion_of_the_rear_axle() -> None:
    """Independent of the formula: move the body for a short time in the world frame
    and difference the rear axle's position, then rotate into the body frame."""
    state = np.array([1.0, 2.0, 0.7, 6.0, 0.3, 0.4])
    ours = rear_axle_states(state)[0]

    def rear_axle_xy(t: float) -> np.ndarray:
        yaw = state[2] + state[5] * t
        c, s = np.cos(state[2]), np.sin(state[2])
        com = state[:2] + t * np.array([c * state[3] - s * state[4], s * state[3] + c * state[4]])
        return com - REAR_AXLE_TO_CG_M * np.array([np.cos(yaw), np.sin(yaw)])

    h = 1e-6
    world_v = (rear_axle_xy(h) - rear_axle_xy(-h)) / (2 * h)
    c, s = np.cos(state[2]), np.sin(state[2])
    body_v = np.array([c * world_v[0] + s * world_v[1], -s * world_v[0] + c * world_v[1]])
    np.testing.assert_allclose(ours[:2], rear_axle_xy(0.0), atol=1e-12)
    np.testing.assert_allclose(ours[3:5], body_v, atol=1e-6)
    assert ours[2] == state[2] and ours[5] == state[5]


def test_collect_episodes_gives_valid_rear_axle_episodes(tmp_path) -> None:
    episodes = collect_episodes(
        RandomPolicy(), num_episodes=2, steps_per_episode=30, seed=1, save_dir=tmp_path
    )
    assert len(episodes) == 2
    for episode in episodes:
        assert isinstance(episode, Episode)
        assert episode.num_steps == 30 and episode.states.shape == (31, 6)
        assert episode.dt_secs == pytest.approx(0.1)
        assert np.abs(episode.actions[:, 0]).max() <= 0.6
    assert episodes[0].name != episodes[1].name
    assert len(list(tmp_path.glob("*.npz"))) == 2
    again = collect_episodes(RandomPolicy(), num_episodes=1, steps_per_episode=30, seed=1)
    np.testing.assert_array_equal(again[0].states, episodes[0].states)


def test_collect_steps_meets_the_budget_exactly() -> None:
    episodes = collect_steps(
        SinusoidalPolicy(), budget_steps=50, steps_per_episode=30, seed=2, scenario="flat"
    )
    assert sum(e.num_steps for e in episodes) == 50


def test_collect_rejects_bad_arguments() -> None:
    with pytest.raises(ConfigError, match="num_episodes"):
        collect_episodes(RandomPolicy(), num_episodes=0, steps_per_episode=10, seed=0)
    with pytest.raises(ConfigError, match="policy"):
        collect_episodes(object(), num_episodes=1, steps_per_episode=10, seed=0)  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match="speed_range_mps"):
        RandomPolicy(speed_range_mps=(5.0, 1.0))
    with pytest.raises(ConfigError, match="dynamics"):
        ActiveExplorationPolicy(PENN())  # type: ignore[arg-type]
