"""MPPI over a PENN: the disagreement term's sign follows the mode, the reject
threshold gives the fallback, and deployment steers towards what the model knows."""

from __future__ import annotations

import numpy as np
import pytest

import safenav

torch = pytest.importorskip("torch")
from safenav.dynamics.penn import PENN  # noqa: E402

STATE = np.array([0.0, 0.0, 0.0, 4.0, 0.0, 0.0], np.float32)


@pytest.fixture(scope="module")
def dynamics() -> safenav.EnsembleDynamics:
    torch.manual_seed(0)
    return safenav.EnsembleDynamics.from_module(
        PENN(num_members=5, hidden_sizes=(32, 32), history_steps=2)
    )


def run(dynamics, mode: str, weight: float, *, reject: float | None = None, steps: int = 6):
    weights = safenav.CostWeights(disagreement=weight, disagreement_reject=reject, speed=0.1)
    config = safenav.ControllerConfig(
        num_samples=512, horizon_steps=15, seed=0, mode=mode, weights=weights
    )
    ctrl = safenav.Controller(dynamics, config=config)
    for _ in range(steps):
        ctrl.command(STATE)
    info = ctrl.last_info
    assert info is not None
    return info


def test_the_disagreement_term_rewards_in_explore_and_penalises_in_deploy(dynamics) -> None:
    explore = run(dynamics, "explore", 10.0)
    deploy = run(dynamics, "deploy", 10.0)
    assert explore.term_costs["disagreement"] < 0 < deploy.term_costs["disagreement"]
    neutral = run(dynamics, "deploy", 0.0)
    assert neutral.term_costs["disagreement"] == 0.0
    # The optimiser follows the objective: deployment finds a sequence the ensemble
    # agrees on more than exploration does.
    assert deploy.optimal_disagreement.mean() < neutral.optimal_disagreement.mean()
    assert neutral.optimal_disagreement.mean() < explore.optimal_disagreement.mean()
    assert np.all(explore.optimal_disagreement >= 0)


def test_a_reject_threshold_below_every_rollout_gives_the_fallback(dynamics) -> None:
    info = run(dynamics, "deploy", 1.0, reject=1e-9, steps=1)
    assert not info.feasible
    assert info.command[1] == 0.0


def test_propagation_modes_all_drive(dynamics) -> None:
    torch.manual_seed(1)
    module = PENN(num_members=3, hidden_sizes=(16,), history_steps=1)
    for propagation in safenav.dynamics.PROPAGATIONS:
        model = safenav.EnsembleDynamics.from_module(module, propagation=propagation)
        ctrl = safenav.Controller(
            model, config=safenav.ControllerConfig(num_samples=128, horizon_steps=10)
        )
        u = ctrl.command(STATE)
        assert np.all(np.isfinite(u))
        info = ctrl.last_info
        assert info is not None and info.feasible
        assert np.all(np.isfinite(info.optimal_trajectory))
