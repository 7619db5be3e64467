"""Forked processes keep working: every parallel section of the core (the controller,
pillarisation, the simulator's terrain and LiDAR) runs on a pool that a forked child
rebuilds (`safenav_core::pool`). Linux's default start method is `fork`: gymnasium's
`AsyncVectorEnv`, torch's DataLoader and `multiprocessing` all fork by default.

A regression hangs the child; every wait here has a timeout and kills what is left,
so the test fails instead of hanging the suite."""

from __future__ import annotations

import multiprocessing
import os
from collections.abc import Callable
from typing import Any

import numpy as np
import pytest

import safenav
from safenav.perception import pillarize
from safenav.sim import OffroadEnv, SimConfig

pytestmark = [
    pytest.mark.skipif(not hasattr(os, "fork"), reason="needs fork"),
    # Python >= 3.12 warns on fork from a process with threads (the pools'): that
    # is the case under test.
    pytest.mark.filterwarnings("ignore:.*fork.*:DeprecationWarning"),
]

TIMEOUT_SECS = 60.0
STATE = np.array([0.0, 0.0, 0.0, 5.0, 0.0, 0.0], np.float32)


def _sweep(num_points: int = 600_000) -> np.ndarray:
    # Large enough that pillarisation splits it over the pool's threads.
    rng = np.random.default_rng(0)
    points = rng.uniform(-10.0, 10.0, size=(num_points, 4)).astype(np.float32)
    points[:, 2] *= 0.1
    return points


def _controller() -> safenav.Controller:
    config = safenav.ControllerConfig(num_samples=512, horizon_steps=20, num_threads=2, seed=1)
    return safenav.Controller(safenav.KinematicBicycle(wheelbase_m=2.7), config=config)


def _env() -> OffroadEnv:
    return OffroadEnv("flat", config=SimConfig(lidar_columns=512))


def _run_in_child(work: Callable[[], Any]) -> Any:
    """`work()` in a forked child; its result, or a failure if it hung or crashed."""
    ctx = multiprocessing.get_context("fork")
    queue = ctx.Queue()

    def child() -> None:
        queue.put(work())

    process = ctx.Process(target=child)
    process.start()
    process.join(timeout=TIMEOUT_SECS)
    if process.is_alive():
        process.kill()
        process.join()
        pytest.fail(f"the forked child hung (killed after {TIMEOUT_SECS} s)")
    assert process.exitcode == 0, f"the forked child failed with exit code {process.exitcode}"
    return queue.get(timeout=5)


def test_a_child_forked_after_the_controller_ran_commands() -> None:
    ctrl = _controller()
    ctrl.command(STATE)  # the controller's pool has threads before the fork
    expected = _controller().command(STATE).tolist()
    # Both the inherited controller and a new one work, and agree with the parent.
    got = _run_in_child(
        lambda: (ctrl.command(STATE).tolist(), _controller().command(STATE).tolist())
    )
    assert got[1] == expected
    assert len(got[0]) == 2 and np.all(np.isfinite(got[0]))


def test_a_child_forked_after_pillarisation_pillarises() -> None:
    points = _sweep()
    before = pillarize(points)
    got = _run_in_child(lambda: pillarize(points).num_pillars)
    assert got == before.num_pillars > 0


def test_a_child_forked_after_the_simulator_ran_steps_and_sweeps() -> None:
    env = _env()
    obs, _ = env.reset(seed=0)
    env.step([0.0, 3.0])
    assert obs["lidar_count"] > 0  # terrain built and a sweep cast in the parent

    def work() -> tuple[int, int]:
        # A fresh terrain (seed 5 is not cached) and sweeps, both on the pool.
        child_env = _env()
        child_obs, _ = child_env.reset(seed=5)
        child_obs, *_ = child_env.step([0.0, 3.0])
        inherited, _ = env.reset(seed=1)
        return int(child_obs["lidar_count"]), int(inherited["lidar_count"])

    fresh, inherited = _run_in_child(work)
    assert fresh > 0 and inherited > 0


def test_async_vector_env_with_fork_steps() -> None:
    gymnasium = pytest.importorskip("gymnasium")

    def make() -> OffroadEnv:
        return _env()

    # The parent builds one env to read the spaces: its terrain used the pool, and
    # rayon's global pool made the workers hang on reset before the fix.
    envs = gymnasium.vector.AsyncVectorEnv([make, make], context="fork")
    try:
        envs.reset_async(seed=0)
        obs, _ = envs.reset_wait(timeout=TIMEOUT_SECS)
        assert obs["state"].shape == (2, 6)
        for _ in range(3):
            envs.step_async(np.array([[0.0, 3.0], [0.1, 3.0]], np.float32))
            obs, reward, _, _, _ = envs.step_wait(timeout=TIMEOUT_SECS)
        assert np.all(np.isfinite(obs["state"])) and np.all(np.isfinite(reward))
        assert np.all(obs["lidar_count"] > 0)
        assert not np.allclose(obs["state"][0], obs["state"][1])  # two envs, two actions
    finally:
        envs.close(terminate=True)
