"""Data collection policies and simulator episodes for PENN training."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from safenav.dynamics.collect import (
    STEER_LIMIT_RAD,
    ActiveExplorationPolicy,
    RandomPolicy,
    SinusoidalPolicy,
    collect_episodes,
    collect_steps,
    rear_axle_states,
)
from safenav.dynamics.data import Episode
from safenav.dynamics.ensemble import EnsembleDynamics
from safenav.dynamics.penn import PENN
from safenav.errors import ConfigError
from safenav.sim.drive import REAR_AXLE_TO_CG_M, _rear_axle_state
from safenav.sim.env import OffroadEnv, SimConfig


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


def test_rear_axle_conversion_matches_the_controllers() -> None:
    state = np.array([1.0, 2.0, 0.7, 6.0, 0.3, 0.4])
    ours = rear_axle_states(state)[0]
    np.testing.assert_allclose(ours, _rear_axle_state(state.astype(np.float32)), atol=1e-5)
    # vx is the same anywhere on the body; vy picks up -L * yaw_rate.
    assert ours[3] == state[3]
    assert ours[4] == pytest.approx(0.3 - REAR_AXLE_TO_CG_M * 0.4)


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
