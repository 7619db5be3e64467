"""PENN (torch) and the torch-eager reference rollout: shapes, export, JRD, errors."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from safenav.dynamics import torch_reference
from safenav.dynamics.penn import PENN
from safenav.errors import ConfigError, SafenavError, ShapeError

ACTIVATION_FUNCTIONS = {
    "relu": torch.relu,
    "silu": torch.nn.functional.silu,
    "tanh": torch.tanh,
}


def make_model(seed: int = 0, **kwargs: object) -> PENN:
    torch.manual_seed(seed)
    return PENN(**kwargs)  # type: ignore[arg-type]


# --- shapes and semantics -------------------------------------------------------------


def test_default_model_is_kim_et_al() -> None:
    model = PENN()
    assert model.num_members == 5
    assert model.history_steps == 4
    assert model.input_dim == 20
    widths = [(layer.in_features, layer.out_features) for layer in model.layers]
    assert widths == [(20, 40), (40, 80), (80, 120), (120, 40), (40, 6)]
    assert model.layers[0].weight.shape == (5, 20, 40)
    assert model.layers[0].bias.shape == (5, 40)
    np.testing.assert_array_equal(model.input_mean.numpy(), np.zeros(20))
    np.testing.assert_array_equal(model.input_std.numpy(), np.tile([10, 5, 1, 1, 10], 4))
    np.testing.assert_array_equal(model.output_mean.numpy(), np.zeros(3))
    np.testing.assert_array_equal(model.output_std.numpy(), [10, 5, 1])
    assert {"input_mean", "input_std", "output_mean", "output_std"} <= set(model.state_dict())


@pytest.mark.parametrize("num_members", [1, 3])
@pytest.mark.parametrize("history_steps", [1, 4])
def test_shapes(num_members: int, history_steps: int) -> None:
    model = make_model(num_members=num_members, history_steps=history_steps, hidden_sizes=(8,))
    batch = 7
    inputs = torch.randn(batch, 5 * history_steps)
    mu_net, log_std_net = model(inputs)
    assert mu_net.shape == log_std_net.shape == (num_members, batch, 3)
    mean, std = model.predict(inputs)
    assert mean.shape == std.shape == (num_members, batch, 3)
    assert bool((std > 0).all())
    per_member = inputs.expand(num_members, batch, -1)
    mu_per_member, log_std_per_member = model(per_member)
    torch.testing.assert_close(mu_per_member, mu_net)
    torch.testing.assert_close(log_std_per_member, log_std_net)


@pytest.mark.parametrize("activation", ["relu", "silu", "tanh"])
def test_members_match_plain_mlps(activation: str) -> None:
    """Each member equals an independent nn.functional.linear MLP with its weights."""
    model = make_model(1, activation=activation, hidden_sizes=(16, 24), num_members=3)
    inputs = torch.randn(3, 11, 20)
    mu_net, log_std_net = model(inputs)
    for member in range(3):
        hidden = inputs[member]
        for index, layer in enumerate(model.layers):
            hidden = torch.nn.functional.linear(hidden, layer.weight[member].T, layer.bias[member])
            if index < len(model.layers) - 1:
                hidden = ACTIVATION_FUNCTIONS[activation](hidden)
        torch.testing.assert_close(mu_net[member], hidden[:, :3])
        torch.testing.assert_close(log_std_net[member], hidden[:, 3:].clamp(-20.0, 1.0))


def test_members_are_initialised_independently() -> None:
    model = make_model(2)
    for layer in model.layers:
        assert not torch.equal(layer.weight[0], layer.weight[1])
        bound = 1.0 / math.sqrt(layer.in_features)
        assert float(layer.weight.detach().abs().max()) <= bound
        assert float(layer.bias.detach().abs().max()) <= bound


def test_predict_is_residual_on_newest_velocities() -> None:
    input_mean = torch.randn(15)
    input_std = torch.rand(15) + 0.5
    output_mean = torch.randn(3)
    output_std = torch.rand(3) + 0.5
    model = make_model(
        3,
        history_steps=3,
        input_mean=input_mean,
        input_std=input_std,
        output_mean=output_mean,
        output_std=output_std,
    )
    raw = torch.randn(9, 15) * 3
    mean, std = model.predict(raw)
    mu_net, log_std_net = model((raw - input_mean) / input_std)
    torch.testing.assert_close(mean, raw[:, 10:13] + mu_net * output_std + output_mean)
    torch.testing.assert_close(std, torch.exp(log_std_net) * output_std)


def test_log_std_clamp_is_applied() -> None:
    model = make_model(4, log_std_min=-3.0, log_std_max=0.5)
    last = model.layers[-1]
    inputs = torch.randn(6, 20)
    with torch.no_grad():
        last.bias[:, 3:] = 1e3
    _, log_std_net = model(inputs)
    assert bool((log_std_net == 0.5).all())
    _, std = model.predict(inputs)
    torch.testing.assert_close(std, math.exp(0.5) * model.output_std.expand_as(std))
    with torch.no_grad():
        last.bias[:, 3:] = -1e3
    _, log_std_net = model(inputs)
    assert bool((log_std_net == -3.0).all())


def test_model_is_trainable() -> None:
    model = make_model(5)
    parameters = list(model.parameters())
    assert len(parameters) == 10
    assert all(parameter.requires_grad for parameter in parameters)
    mean, std = model.predict(torch.randn(4, 20))
    (mean.square().sum() + std.sum()).backward()
    assert all(parameter.grad is not None for parameter in parameters)


# --- export ---------------------------------------------------------------------------


def test_export_layout() -> None:
    model = make_model(6, hidden_sizes=(7, 9), history_steps=2, activation="tanh")
    exported = model.export()
    assert [weight.shape for weight in exported["weights"]] == [
        (5, 10, 7),
        (5, 7, 9),
        (5, 9, 6),
    ]
    assert [bias.shape for bias in exported["biases"]] == [(5, 7), (5, 9), (5, 6)]
    arrays = [*exported["weights"], *exported["biases"]] + [
        exported[key] for key in ("input_mean", "input_std", "output_mean", "output_std")
    ]
    for array in arrays:
        assert isinstance(array, np.ndarray)
        assert array.dtype == np.float32
        assert array.flags["C_CONTIGUOUS"]
    assert exported["activation"] == "tanh"
    assert exported["history_steps"] == 2
    assert isinstance(exported["log_std_min"], float)
    assert isinstance(exported["log_std_max"], float)
    np.testing.assert_array_equal(exported["weights"][1], model.layers[1].weight.detach().numpy())


@pytest.mark.parametrize("activation", ["relu", "silu", "tanh"])
def test_export_round_trip(activation: str) -> None:
    model = make_model(
        7,
        num_members=3,
        hidden_sizes=(12, 5),
        history_steps=3,
        activation=activation,
        log_std_min=-5.0,
        log_std_max=2.0,
        input_mean=np.linspace(-1, 1, 15),
        input_std=np.linspace(0.5, 2, 15),
        output_mean=[0.1, -0.2, 0.3],
        output_std=[2.0, 1.0, 0.5],
    )
    rebuilt = PENN.from_export(model.export())
    assert rebuilt.hidden_sizes == (12, 5)
    assert rebuilt.activation == activation
    assert (rebuilt.log_std_min, rebuilt.log_std_max) == (-5.0, 2.0)
    raw = torch.randn(10, 15)
    for original, copy in zip(model.predict(raw), rebuilt.predict(raw), strict=True):
        torch.testing.assert_close(copy, original, rtol=0, atol=0)


def test_from_export_rejects_bad_dicts() -> None:
    exported = make_model(8).export()
    incomplete = dict(exported)
    del incomplete["output_std"]
    with pytest.raises(ConfigError, match="output_std"):
        PENN.from_export(incomplete)
    wrong_bias = dict(exported, biases=[*exported["biases"][:-1], np.zeros((5, 7), np.float32)])
    with pytest.raises(ShapeError, match=r"biases\[4\]"):
        PENN.from_export(wrong_bias)
    wrong_input = dict(
        exported, weights=[np.zeros((5, 21, 40), np.float32), *exported["weights"][1:]]
    )
    with pytest.raises(ShapeError, match=r"weights\[0\]"):
        PENN.from_export(wrong_input)


# --- errors ---------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        ({"num_members": 0}, "num_members"),
        ({"num_members": 2.5}, "num_members"),
        ({"num_members": True}, "num_members"),
        ({"history_steps": 0}, "history_steps"),
        ({"hidden_sizes": (40, 0)}, r"hidden_sizes\[1\]"),
        ({"hidden_sizes": "40"}, "hidden_sizes"),
        ({"activation": "gelu"}, "activation"),
        ({"log_std_min": 1.0, "log_std_max": 1.0}, "log_std_min"),
        ({"log_std_max": math.nan}, "log_std_max"),
        ({"input_std": [0.0] * 20}, "input_std"),
        ({"output_std": [1.0, -1.0, 1.0]}, "output_std"),
        ({"output_mean": [math.inf, 0.0, 0.0]}, "output_mean"),
    ],
)
def test_bad_config_raises_config_error(kwargs: dict[str, object], name: str) -> None:
    with pytest.raises(ConfigError, match=name):
        PENN(**kwargs)  # type: ignore[arg-type]


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        ({"input_mean": [0.0] * 19}, "input_mean"),
        ({"input_std": np.ones((4, 5))}, "input_std"),
        ({"output_std": [1.0, 1.0]}, "output_std"),
    ],
)
def test_bad_vector_shape_raises_shape_error(kwargs: dict[str, object], name: str) -> None:
    with pytest.raises(ShapeError, match=name):
        PENN(**kwargs)  # type: ignore[arg-type]


def test_bad_inputs_raise_shape_error() -> None:
    model = make_model(9, num_members=3)
    for bad in (
        torch.zeros(4, 19),
        torch.zeros(20),
        torch.zeros(2, 4, 20),
        torch.zeros(1, 3, 4, 20),
    ):
        with pytest.raises(ShapeError, match="inputs"):
            model(bad)
        with pytest.raises(ShapeError, match="raw_inputs"):
            model.predict(bad)


def test_error_tree() -> None:
    assert issubclass(ConfigError, SafenavError) and issubclass(ConfigError, ValueError)
    assert issubclass(ShapeError, SafenavError) and issubclass(ShapeError, ValueError)


# --- Jensen-Renyi divergence -----------------------------------------------------------


def quadratic_renyi_entropy_1d(
    means: np.ndarray, stds: np.ndarray, *, weights: np.ndarray, grid: np.ndarray
) -> float:
    """``-log int p(x)^2 dx`` of a 1-D Gaussian mixture by the trapezoidal rule."""
    density = (
        weights[:, None]
        * np.exp(-0.5 * ((grid[None, :] - means[:, None]) / stds[:, None]) ** 2)
        / (np.sqrt(2 * np.pi) * stds[:, None])
    ).sum(0)
    return float(-np.log(np.trapezoid(density**2, grid)))


@pytest.mark.parametrize("seed", range(6))
def test_jrd_matches_numeric_integration_1d(seed: int) -> None:
    rng = np.random.default_rng(seed)
    num_members = int(rng.integers(2, 6))
    means = rng.normal(0.0, 1.5, num_members)
    stds = rng.uniform(0.2, 1.5, num_members)
    grid = np.linspace(means.min() - 12, means.max() + 12, 40001)
    mixture = quadratic_renyi_entropy_1d(
        means, stds, weights=np.full(num_members, 1 / num_members), grid=grid
    )
    members = np.mean(
        [
            quadratic_renyi_entropy_1d(
                means[i : i + 1], stds[i : i + 1], weights=np.ones(1), grid=grid
            )
            for i in range(num_members)
        ]
    )
    expected = mixture - members
    closed_form = torch_reference.jensen_renyi_divergence(
        torch.tensor(means).reshape(num_members, 1, 1),
        torch.tensor(stds**2).reshape(num_members, 1, 1),
    )
    assert closed_form.shape == (1,)
    assert float(closed_form[0]) == pytest.approx(expected, rel=1e-6, abs=1e-9)
    assert expected > 0


def test_jrd_matches_numeric_integration_2d() -> None:
    rng = np.random.default_rng(11)
    means = rng.normal(0.0, 1.0, (3, 2))
    stds = rng.uniform(0.3, 1.0, (3, 2))
    axis = np.linspace(-9, 9, 1201)
    grid_x, grid_y = np.meshgrid(axis, axis, indexing="ij")

    def density(member: int) -> np.ndarray:
        z_x = (grid_x - means[member, 0]) / stds[member, 0]
        z_y = (grid_y - means[member, 1]) / stds[member, 1]
        return np.exp(-0.5 * (z_x**2 + z_y**2)) / (2 * np.pi * stds[member].prod())

    def entropy(values: np.ndarray) -> float:
        return float(-np.log(np.trapezoid(np.trapezoid(values**2, axis), axis)))

    densities = [density(member) for member in range(3)]
    expected = entropy(sum(densities) / 3) - np.mean([entropy(values) for values in densities])
    closed_form = torch_reference.jensen_renyi_divergence(
        torch.tensor(means).reshape(3, 1, 2), torch.tensor(stds**2).reshape(3, 1, 2)
    )
    assert float(closed_form[0]) == pytest.approx(expected, rel=1e-5)


def test_jrd_is_zero_for_identical_members() -> None:
    means = torch.randn(1, 50, 3).expand(5, 50, 3)
    variances = torch.exp(torch.randn(1, 50, 3) * 3).expand(5, 50, 3)
    jrd = torch_reference.jensen_renyi_divergence(means, variances)
    assert jrd.shape == (50,)
    torch.testing.assert_close(jrd, torch.zeros(50), rtol=0, atol=1e-5)


def test_jrd_handles_clamped_log_std_extremes() -> None:
    """log_std = -20 (variance e^-40): finite, and at the bound log(E) for separate members.

    Separated point-like members barely overlap, so int p^2 of the mixture tends to
    (1/E) times a member's and the JRD to its supremum log(E).
    """
    means = torch.randn(5, 4, 3)
    variances = torch.full((5, 4, 3), math.exp(-40.0))
    jrd = torch_reference.jensen_renyi_divergence(means, variances)
    torch.testing.assert_close(jrd, torch.full((4,), math.log(5.0)))


@settings(max_examples=50, deadline=None)
@given(
    seed=st.integers(0, 2**31 - 1),
    num_members=st.integers(1, 6),
    dim=st.integers(1, 4),
    shift=st.floats(-100, 100),
)
def test_jrd_properties(seed: int, num_members: int, dim: int, shift: float) -> None:
    generator = torch.Generator().manual_seed(seed)
    means = torch.randn(num_members, 8, dim, generator=generator, dtype=torch.float64)
    variances = torch.exp(
        torch.randn(num_members, 8, dim, generator=generator, dtype=torch.float64)
    )
    jrd = torch_reference.jensen_renyi_divergence(means, variances)
    assert bool((jrd >= 0).all())
    assert bool((jrd <= math.log(num_members) + 1e-9).all())
    permutation = torch.randperm(num_members, generator=generator)
    torch.testing.assert_close(
        torch_reference.jensen_renyi_divergence(means[permutation], variances[permutation]),
        jrd,
    )
    torch.testing.assert_close(
        torch_reference.jensen_renyi_divergence(means + shift, variances), jrd
    )


def test_jrd_rejects_mismatched_shapes() -> None:
    with pytest.raises(ShapeError):
        torch_reference.jensen_renyi_divergence(torch.zeros(5, 3, 2), torch.ones(5, 3, 3))
    with pytest.raises(ShapeError):
        torch_reference.jensen_renyi_divergence(torch.zeros(5, 3), torch.ones(5, 3))


# --- reference rollout ------------------------------------------------------------------


def naive_rollout(
    model: PENN,
    *,
    start_state: np.ndarray,
    past_states: np.ndarray,
    past_actions: np.ndarray,
    controls: np.ndarray,
    dt_secs: float,
) -> tuple[np.ndarray, np.ndarray]:
    """One sample at a time from explicit Python lists: an independent oracle."""
    num_samples, horizon_steps, _ = controls.shape
    history_steps = model.history_steps
    all_states = np.zeros((num_samples, horizon_steps + 1, 6))
    all_disagreement = np.zeros((num_samples, horizon_steps))
    for sample in range(num_samples):
        sequence = [
            list(past_states[i, 3:]) + list(past_actions[i]) for i in range(len(past_states))
        ]
        state = list(start_state)
        all_states[sample, 0] = state
        for step in range(horizon_steps):
            sequence.append(state[3:] + list(controls[sample, step]))
            window = sequence[-history_steps:]
            window = [window[0]] * (history_steps - len(window)) + window
            raw = torch.tensor(
                [[value for entry in window for value in entry]], dtype=torch.float32
            )
            with torch.no_grad():
                mean, _ = model.predict(raw)
                mu_net, log_std_net = model(model.normalise(raw))
            variances = np.exp(2 * log_std_net[:, 0].double().numpy())
            means = mu_net[:, 0].double().numpy()
            pairs = [
                -0.5
                * (
                    np.sum((means[i] - means[j]) ** 2 / (variances[i] + variances[j]))
                    + np.sum(np.log(variances[i] + variances[j]))
                )
                for i in range(len(means))
                for j in range(len(means))
            ]
            mixture = -(np.logaddexp.reduce(pairs) - 2 * np.log(len(means)))
            member = np.mean(0.5 * np.log(variances).sum(1)) + 1.5 * np.log(2)
            all_disagreement[sample, step] = max(mixture - member, 0.0)
            vx, vy, yaw_rate = mean[:, 0].mean(0).double().numpy()
            yaw = state[2] + yaw_rate * dt_secs
            x = state[0] + (vx * np.cos(yaw) - vy * np.sin(yaw)) * dt_secs
            y = state[1] + (vx * np.sin(yaw) + vy * np.cos(yaw)) * dt_secs
            state = [x, y, yaw, vx, vy, yaw_rate]
            all_states[sample, step + 1] = state
    return all_states, all_disagreement


@pytest.mark.parametrize("num_past", [0, 1, 3, 6])
@pytest.mark.parametrize("history_steps", [1, 4])
def test_rollout_matches_naive_loop(num_past: int, history_steps: int) -> None:
    model = make_model(10, history_steps=history_steps, hidden_sizes=(16, 16), num_members=4)
    rng = np.random.default_rng(num_past)
    start_state = rng.normal(0, 1, 6).astype(np.float32)
    past_states = rng.normal(0, 1, (num_past, 6)).astype(np.float32)
    past_actions = rng.normal(0, 1, (num_past, 2)).astype(np.float32)
    controls = rng.normal(0, 1, (3, 6, 2)).astype(np.float32)
    with torch.inference_mode():
        states, disagreement = torch_reference.rollout(
            model,
            start_state=start_state,
            past_states=past_states,
            past_actions=past_actions,
            controls=torch.from_numpy(controls),
            dt_secs=0.1,
        )
    expected_states, expected_disagreement = naive_rollout(
        model,
        start_state=start_state,
        past_states=past_states,
        past_actions=past_actions,
        controls=controls,
        dt_secs=0.1,
    )
    assert states.shape == (3, 7, 6)
    assert disagreement.shape == (3, 6)
    np.testing.assert_allclose(states.numpy(), expected_states, rtol=1e-4, atol=1e-4)
    np.testing.assert_allclose(disagreement.numpy(), expected_disagreement, rtol=1e-4, atol=1e-5)


def test_rollout_with_identical_members_has_zero_disagreement() -> None:
    model = make_model(12, num_members=3)
    with torch.no_grad():
        for layer in model.layers:
            layer.weight.copy_(layer.weight[:1].expand_as(layer.weight))
            layer.bias.copy_(layer.bias[:1].expand_as(layer.bias))
    with torch.inference_mode():
        _, disagreement = torch_reference.rollout(
            model,
            start_state=torch.zeros(6),
            past_states=torch.zeros(0, 6),
            past_actions=torch.zeros(0, 2),
            controls=torch.randn(5, 4, 2),
            dt_secs=0.1,
        )
    torch.testing.assert_close(disagreement, torch.zeros(5, 4), rtol=0, atol=1e-5)


def test_rollout_rejects_bad_arguments() -> None:
    model = make_model(13)
    valid = {
        "start_state": torch.zeros(6),
        "past_states": torch.zeros(2, 6),
        "past_actions": torch.zeros(2, 2),
        "controls": torch.zeros(4, 3, 2),
        "dt_secs": 0.1,
    }
    for name, value in [
        ("start_state", torch.zeros(5)),
        ("past_states", torch.zeros(2, 5)),
        ("past_actions", torch.zeros(3, 2)),
        ("controls", torch.zeros(4, 3)),
        ("controls", torch.zeros(0, 3, 2)),
    ]:
        with pytest.raises(ShapeError, match=name):
            torch_reference.rollout(model, **{**valid, name: value})  # type: ignore[arg-type]
    for name, value in [
        ("dt_secs", 0.0),
        ("dt_secs", math.inf),
        ("propagation", "ts1"),
    ]:
        with pytest.raises(ConfigError, match=name):
            torch_reference.rollout(model, **{**valid, name: value})  # type: ignore[arg-type]
