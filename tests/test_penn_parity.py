"""Parity of the Rust PENN (safenav._core.EnsembleDynamics) with the torch model.

The torch side is evaluated in float64 so that the comparison measures the Rust
float32 error alone.
"""

from __future__ import annotations

import copy
from typing import Any

import numpy as np
import pytest
import torch

from safenav.dynamics import torch_reference
from safenav.dynamics.penn import PENN

core = pytest.importorskip("safenav._core")

CONFIGURATIONS = [
    # (num_members, hidden_sizes, history_steps)
    (5, (40, 80, 120, 40), 4),
    (1, (8,), 1),
    (3, (64, 64), 2),
    (4, (256, 33), 6),
]


def build_core(model: PENN, **kwargs: Any) -> Any:
    exported = model.export()
    weights = exported.pop("weights")
    biases = exported.pop("biases")
    return core.EnsembleDynamics(weights, biases, **exported, **kwargs)


def random_model(
    seed: int,
    *,
    num_members: int,
    hidden_sizes: tuple[int, ...],
    history_steps: int,
    activation: str,
) -> PENN:
    """Weights and normalisation drawn wider than the default init, so that every
    activation works in its nonlinear range and the clamp is sometimes active."""
    torch.manual_seed(seed)
    input_dim = 5 * history_steps
    model = PENN(
        num_members=num_members,
        hidden_sizes=hidden_sizes,
        history_steps=history_steps,
        activation=activation,
        log_std_min=-4.0,
        log_std_max=0.5,
        input_mean=torch.randn(input_dim),
        input_std=torch.rand(input_dim) * 4 + 0.5,
        output_mean=torch.randn(3) * 0.1,
        output_std=torch.rand(3) * 2 + 0.5,
    )
    with torch.no_grad():
        for layer in model.layers:
            layer.weight.normal_(0.0, 1.5 / layer.in_features**0.5)
            layer.bias.normal_(0.0, 0.5)
    return model


def random_raw_inputs(seed: int, *, batch: int, history_steps: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    scale = np.tile([5.0, 1.0, 0.5, 0.3, 5.0], history_steps)
    offset = np.tile([4.0, 0.0, 0.0, 0.0, 5.0], history_steps)
    return (rng.normal(0.0, 1.0, (batch, 5 * history_steps)) * scale + offset).astype(np.float32)


def torch_predict(model: PENN, raw_inputs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    reference = copy.deepcopy(model).double()
    with torch.inference_mode():
        mean, std = reference.predict(torch.from_numpy(raw_inputs).double())
    return mean.numpy(), std.numpy()


def assert_close_scaled(
    actual: np.ndarray, expected: np.ndarray, *, rtol: float, name: str
) -> None:
    """``|a - e| <= rtol * |e| + rtol * max|e|`` per last-axis channel (float32-sensible)."""
    assert actual.shape == expected.shape, f"{name}: shape {actual.shape} != {expected.shape}"
    scale = np.abs(expected).reshape(-1, expected.shape[-1]).max(axis=0)
    np.testing.assert_array_less(
        np.abs(actual - expected),
        rtol * np.abs(expected) + rtol * np.maximum(scale, 1e-6) + 1e-30,
        err_msg=name,
    )


@pytest.mark.parametrize("activation", ["relu", "silu", "tanh"])
@pytest.mark.parametrize(("num_members", "hidden_sizes", "history_steps"), CONFIGURATIONS)
@pytest.mark.parametrize("batch", [1, 37, 1024])
def test_forward_matches_torch(
    activation: str,
    num_members: int,
    hidden_sizes: tuple[int, ...],
    history_steps: int,
    batch: int,
) -> None:
    model = random_model(
        batch + num_members,
        num_members=num_members,
        hidden_sizes=hidden_sizes,
        history_steps=history_steps,
        activation=activation,
    )
    raw_inputs = random_raw_inputs(batch, batch=batch, history_steps=history_steps)
    mean, std = build_core(model).forward(raw_inputs)
    expected_mean, expected_std = torch_predict(model, raw_inputs)
    assert mean.dtype == std.dtype == np.float32
    assert_close_scaled(mean, expected_mean, rtol=1e-5, name="mean")
    assert_close_scaled(std, expected_std, rtol=1e-5, name="std")


def test_forward_of_default_model_matches_torch() -> None:
    torch.manual_seed(0)
    model = PENN()
    raw_inputs = random_raw_inputs(0, batch=256, history_steps=4)
    mean, std = build_core(model).forward(raw_inputs)
    expected_mean, expected_std = torch_predict(model, raw_inputs)
    assert_close_scaled(mean, expected_mean, rtol=1e-5, name="mean")
    assert_close_scaled(std, expected_std, rtol=1e-5, name="std")


def test_forward_applies_log_std_clamp() -> None:
    model = random_model(3, num_members=2, hidden_sizes=(8,), history_steps=4, activation="relu")
    raw_inputs = random_raw_inputs(3, batch=16, history_steps=4)
    for bias, log_std in ((1e3, model.log_std_max), (-1e3, model.log_std_min)):
        with torch.no_grad():
            model.layers[-1].bias[:, 3:] = bias
        _, std = build_core(model).forward(raw_inputs)
        expected = np.exp(log_std) * model.output_std.numpy()
        np.testing.assert_allclose(std, np.broadcast_to(expected, std.shape), rtol=1e-6)


def test_forward_rejects_bad_inputs() -> None:
    """The binding checks shapes (the errors are ShapeError, a ValueError)."""
    model = random_model(4, num_members=2, hidden_sizes=(8,), history_steps=4, activation="relu")
    dynamics = build_core(model)
    with pytest.raises(ValueError):
        dynamics.forward(np.zeros((3, 19), np.float32))
    with pytest.raises(ValueError):
        dynamics.forward(np.zeros(20, np.float32))
    exported = model.export()
    with pytest.raises(ValueError):
        core.EnsembleDynamics(exported.pop("weights")[:-1], exported.pop("biases")[:-1], **exported)


def wrapper_class() -> Any:
    ensemble = pytest.importorskip("safenav.dynamics.ensemble")
    wrapper = getattr(ensemble, "EnsembleDynamics", None)
    if wrapper is None or not hasattr(wrapper, "from_module"):
        pytest.skip("safenav.EnsembleDynamics.from_module is not written yet")
    return wrapper


def test_wrapper_from_module_matches_torch() -> None:
    model = random_model(
        5, num_members=5, hidden_sizes=(40, 80, 120, 40), history_steps=4, activation="silu"
    )
    dynamics = wrapper_class().from_module(model)
    raw_inputs = random_raw_inputs(5, batch=64, history_steps=4)
    mean, std = dynamics.forward(raw_inputs)
    expected_mean, expected_std = torch_predict(model, raw_inputs)
    assert_close_scaled(np.asarray(mean), expected_mean, rtol=1e-5, name="mean")
    assert_close_scaled(np.asarray(std), expected_std, rtol=1e-5, name="std")


@pytest.mark.skipif(
    not hasattr(core, "jensen_renyi_divergence"),
    reason="safenav._core.jensen_renyi_divergence is not exposed",
)
@pytest.mark.parametrize(("num_members", "dim"), [(1, 3), (2, 1), (5, 3), (7, 4)])
def test_jensen_renyi_divergence_matches_torch(num_members: int, dim: int) -> None:
    generator = torch.Generator().manual_seed(num_members * 10 + dim)
    means = torch.randn(num_members, 300, dim, generator=generator, dtype=torch.float64)
    log_std = torch.rand(num_members, 300, dim, generator=generator, dtype=torch.float64) * 6 - 5
    variances = torch.exp(2 * log_std)
    expected = torch_reference.jensen_renyi_divergence(means, variances).numpy()
    jrd = core.jensen_renyi_divergence(
        means.numpy().astype(np.float32), variances.numpy().astype(np.float32)
    )
    assert jrd.shape == (300,)
    np.testing.assert_allclose(jrd, expected, rtol=1e-4, atol=1e-5)


# --- full rollout -----------------------------------------------------------------------

ROLLOUT_SAMPLES = 256
ROLLOUT_HORIZON = 30
DT_SECS = 0.1


def rollout_case(
    num_past: int, activation: str
) -> tuple[PENN, dict[str, np.ndarray], np.ndarray, np.ndarray]:
    """A default-size PENN, its rollout inputs, and the float64 torch reference result."""
    torch.manual_seed(num_past)
    model = PENN(activation=activation)
    rng = np.random.default_rng(num_past)
    velocity_offset = np.array([0, 0, 0, 5, 0, 0])
    inputs = {
        "start_state": np.array([1.0, -2.0, 0.3, 5.0, 0.1, 0.05], np.float32),
        "past_states": (rng.normal(0, 1, (num_past, 6)) + velocity_offset).astype(np.float32),
        "past_actions": (rng.normal(0, 1, (num_past, 2)) * [0.3, 1] + [0, 5]).astype(np.float32),
        "controls": (
            rng.normal(0, 1, (ROLLOUT_SAMPLES, ROLLOUT_HORIZON, 2)) * [0.3, 2] + [0, 5]
        ).astype(np.float32),
    }
    with torch.inference_mode():
        states, disagreement = torch_reference.rollout(
            copy.deepcopy(model).double(), **inputs, dt_secs=DT_SECS
        )
    return model, inputs, states.numpy(), disagreement.numpy()


def assert_rollout_close(
    result: tuple[np.ndarray, np.ndarray],
    *,
    start_state: np.ndarray,
    expected_states: np.ndarray,
    expected_disagreement: np.ndarray,
) -> None:
    states, disagreement = (np.asarray(array) for array in result)
    assert states.shape == (ROLLOUT_SAMPLES, ROLLOUT_HORIZON + 1, 6)
    assert disagreement.shape == (ROLLOUT_SAMPLES, ROLLOUT_HORIZON)
    np.testing.assert_array_equal(states[:, 0], np.broadcast_to(start_state, (ROLLOUT_SAMPLES, 6)))
    assert_close_scaled(states, expected_states, rtol=1e-4, name="states")
    np.testing.assert_allclose(disagreement, expected_disagreement, rtol=1e-4, atol=1e-5)


@pytest.mark.skipif(
    not hasattr(getattr(core, "EnsembleDynamics", None), "rollout"),
    reason="safenav._core.EnsembleDynamics.rollout is not exposed",
)
@pytest.mark.parametrize("num_past", [0, 2, 3, 7])
@pytest.mark.parametrize("activation", ["relu", "tanh"])
def test_rollout_matches_torch_reference(num_past: int, activation: str) -> None:
    model, inputs, expected_states, expected_disagreement = rollout_case(num_past, activation)
    result = build_core(model).rollout(
        inputs["start_state"],
        inputs["past_states"],
        inputs["past_actions"],
        inputs["controls"],
        dt_secs=DT_SECS,
    )
    assert_rollout_close(
        result,
        start_state=inputs["start_state"],
        expected_states=expected_states,
        expected_disagreement=expected_disagreement,
    )


@pytest.mark.parametrize("num_past", [0, 3])
def test_wrapper_rollout_matches_torch_reference(num_past: int) -> None:
    dynamics_class = wrapper_class()
    if not hasattr(dynamics_class, "rollout"):
        pytest.skip("the Python EnsembleDynamics wrapper has no rollout()")
    model, inputs, expected_states, expected_disagreement = rollout_case(num_past, "relu")
    result = dynamics_class.from_module(model).rollout(
        inputs["start_state"],
        inputs["controls"],
        dt_secs=DT_SECS,
        past_states=inputs["past_states"],
        past_actions=inputs["past_actions"],
    )
    assert_rollout_close(
        result,
        start_state=inputs["start_state"],
        expected_states=expected_states,
        expected_disagreement=expected_disagreement,
    )
