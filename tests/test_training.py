"""PENN training on a toy system with known noise, the data pipeline and the metrics."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterator

import numpy as np
import pytest
import torch

from safenav.dynamics import torch_reference
from safenav.dynamics.data import Episode, TransitionDataset, build_transitions, split_episodes
from safenav.dynamics.penn import PENN
from safenav.dynamics.training import (
    TrainingConfig,
    TrainingResult,
    _network,
    _pets_loss,
    bounded_log_std,
    evaluate_multi_step,
    evaluate_one_step,
    fit_normalisation,
    train_penn,
)
from safenav.errors import ConfigError, InvalidValueError, SafenavError, ShapeError

#: Toy system, one step: v' = A v + B u + N(0, diag(SIGMA^2)), v = (vx, vy, yaw_rate).
SIGMA = np.array([0.05, 0.02, 0.03])
A = np.array([0.9, 0.8, 0.7])
DT_SECS = 0.1


@pytest.fixture(autouse=True, scope="module")
def one_torch_thread() -> Iterator[None]:
    # Tiny models are dispatch-bound; OpenMP threads spinning on a shared 2-core
    # machine made each optimiser step ~25x slower.
    previous = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(previous)


def toy_episode(
    seed: int, *, num_steps: int = 250, gain: np.ndarray = A, name: str | None = None
) -> Episode:
    rng = np.random.default_rng(seed)
    actions = np.stack(
        [rng.uniform(-0.4, 0.4, num_steps), rng.uniform(0.0, 10.0, num_steps)], axis=1
    )
    states = np.zeros((num_steps + 1, 6))
    for t in range(num_steps):
        steer, speed_cmd = actions[t]
        drive = np.array([0.1 * speed_cmd, 0.5 * steer, 1.0 * steer])
        states[t + 1, 3:] = gain * states[t, 3:] + drive + rng.normal(0.0, SIGMA)
        states[t + 1, 2] = states[t, 2] + states[t + 1, 5] * DT_SECS
        states[t + 1, 0] = states[t, 0] + states[t + 1, 3] * DT_SECS
    return Episode(states, actions, DT_SECS, name or f"toy-{seed}")


def small_model(*, history_steps: int = 1, num_members: int = 3) -> PENN:
    return PENN(num_members=num_members, hidden_sizes=(32, 32), history_steps=history_steps)


@pytest.fixture(scope="module")
def toy_split() -> tuple[list[Episode], list[Episode]]:
    return split_episodes([toy_episode(seed) for seed in range(10)], held_out_fraction=0.2)


@pytest.fixture(scope="module")
def trained(toy_split: tuple[list[Episode], list[Episode]]) -> TrainingResult:
    train, held_out = toy_split
    return train_penn(
        small_model(),
        build_transitions(train, history_steps=1),
        held_out=build_transitions(held_out, history_steps=1),
        config=TrainingConfig(epochs=25, batch_size=64, patience=None, progress=False),
    )


# --- learning the toy system ------------------------------------------------------------


def test_loss_falls_and_sigma_matches_the_true_noise(
    trained: TrainingResult, toy_split: tuple[list[Episode], list[Episode]]
) -> None:
    assert len(trained.train_loss) == len(trained.held_out_nll) == 25
    assert trained.train_loss[-1] < trained.train_loss[0] - 5.0
    assert trained.held_out_nll[-1] < trained.held_out_nll[0] - 3.0
    held_out = build_transitions(toy_split[1], history_steps=1)
    with torch.no_grad():
        _, std = trained.model.predict(torch.from_numpy(held_out.inputs))
    learned_sigma = std.mean(dim=(0, 1)).numpy()
    np.testing.assert_allclose(learned_sigma, SIGMA, rtol=0.15)
    # The NLL of a Gaussian with the true sigma is the floor the model approaches.
    true_nll = float(np.sum(np.log(SIGMA) + 0.5 * math.log(2 * math.pi) + 0.5))
    metrics = evaluate_one_step(trained.model, held_out)
    assert true_nll - 0.05 < metrics.nll < true_nll + 0.3
    assert bool(np.all(metrics.rmse / SIGMA > 0.9)) and bool(np.all(metrics.rmse / SIGMA < 1.15))
    assert metrics.num_samples == len(held_out)


def test_learned_bounds_become_the_inference_clamp(trained: TrainingResult) -> None:
    model = trained.model
    # The regulariser pulls the bounds in from the initial (-20, 1).
    assert -20.0 < model.log_std_min < model.log_std_max < 1.0
    exported = model.export()
    assert (exported["log_std_min"], exported["log_std_max"]) == (
        model.log_std_min,
        model.log_std_max,
    )
    fixed = train_penn(
        small_model(),
        build_transitions([toy_episode(0, num_steps=60)], history_steps=1),
        config=TrainingConfig(epochs=2, learn_log_std_bounds=False, progress=False),
    )
    assert (fixed.model.log_std_min, fixed.model.log_std_max) == (-20.0, 1.0)


def test_normalisation_is_fitted_to_the_training_data(
    trained: TrainingResult, toy_split: tuple[list[Episode], list[Episode]]
) -> None:
    data = build_transitions(toy_split[0], history_steps=1)
    inputs = data.inputs.astype(np.float64)
    residual = data.targets - inputs[:, :3]
    model = trained.model
    np.testing.assert_allclose(model.input_mean.numpy(), inputs.mean(0), rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(model.input_std.numpy(), inputs.std(0), rtol=1e-5)
    np.testing.assert_allclose(model.output_mean.numpy(), residual.mean(0), rtol=1e-4, atol=1e-6)
    np.testing.assert_allclose(model.output_std.numpy(), residual.std(0), rtol=1e-4)


def test_constant_features_keep_scale_one() -> None:
    episode = toy_episode(3, num_steps=40)
    states = episode.states.copy()
    states[:, 4] = 0.0  # vy never moves
    data = build_transitions([Episode(states, episode.actions, DT_SECS, "flat")], history_steps=2)
    model = small_model(history_steps=2)
    fit_normalisation(model, data)
    assert model.input_std[1] == 1.0 and model.input_std[6] == 1.0
    assert model.output_std[1] == 1.0
    assert bool(torch.isfinite(model.input_std).all())


def test_same_seed_gives_identical_weights() -> None:
    data = build_transitions([toy_episode(seed, num_steps=80) for seed in range(3)])

    def weights(seed: int, *, bootstrap: bool) -> dict[str, torch.Tensor]:
        config = TrainingConfig(
            epochs=3, batch_size=32, seed=seed, bootstrap=bootstrap, progress=False
        )
        # A different starting model: the seed alone decides the initial weights.
        torch.manual_seed(seed + 1000)
        return train_penn(PENN(hidden_sizes=(16, 16)), data, config=config).model.state_dict()

    for bootstrap in (True, False):
        first, second = weights(7, bootstrap=bootstrap), weights(7, bootstrap=bootstrap)
        assert all(torch.equal(first[key], second[key]) for key in first)
        other = weights(8, bootstrap=bootstrap)
        assert not torch.equal(first["layers.0.weight"], other["layers.0.weight"])


def test_input_model_and_rng_are_untouched_and_warm_start_continues() -> None:
    data = build_transitions([toy_episode(1, num_steps=120)], history_steps=1)
    model = small_model()
    before = {key: value.clone() for key, value in model.state_dict().items()}
    rng_state = torch.get_rng_state()
    first = train_penn(model, data, config=TrainingConfig(epochs=4, progress=False))
    assert all(torch.equal(before[key], value) for key, value in model.state_dict().items())
    assert torch.equal(torch.get_rng_state(), rng_state)  # the caller's stream is untouched
    continued = train_penn(
        first.model, data, config=TrainingConfig(epochs=1, warm_start=True, progress=False)
    )
    restarted = train_penn(first.model, data, config=TrainingConfig(epochs=1, progress=False))
    # Warm start keeps the normalisation and starts from trained weights.
    assert torch.equal(continued.model.input_std, first.model.input_std)
    assert continued.train_loss[0] < restarted.train_loss[0]


def test_early_stopping_restores_the_best_epoch(
    toy_split: tuple[list[Episode], list[Episode]],
) -> None:
    # Held-out data from other dynamics: once the model is confident on the training
    # system its held-out NLL rises, so patience runs out.
    shifted = [
        toy_episode(100 + index, num_steps=100, gain=np.array([0.5, 0.5, 0.2]))
        for index in range(2)
    ]
    held_out = build_transitions(shifted, history_steps=1)
    result = train_penn(
        PENN(num_members=2, hidden_sizes=(16,), history_steps=1),
        build_transitions(toy_split[0], history_steps=1),
        held_out=held_out,
        config=TrainingConfig(epochs=40, batch_size=128, patience=3, progress=False),
    )
    assert result.stopped_early
    nll = result.held_out_nll
    assert len(nll) == result.best_epoch + 3 + 1 < 40
    assert nll[result.best_epoch] == min(nll)
    assert len(result.held_out_loss) == len(result.train_loss) == len(nll)
    # The returned weights and clamp are those of the best epoch, exactly.
    assert evaluate_one_step(result.model, held_out).nll == pytest.approx(
        nll[result.best_epoch], rel=1e-12
    )


def test_progress_bar_runs(capsys: pytest.CaptureFixture[str]) -> None:
    data = build_transitions([toy_episode(2, num_steps=30)], history_steps=1)
    train_penn(small_model(), data, config=TrainingConfig(epochs=2, progress=True))
    assert "PENN" in capsys.readouterr().err


# --- the loss is the inference model's ----------------------------------------------------


def test_network_matches_penn_forward_before_the_clamp() -> None:
    torch.manual_seed(0)
    model = PENN(hidden_sizes=(8, 8), activation="tanh", log_std_min=-0.5, log_std_max=0.1)
    inputs = torch.randn(5, 9, 20) * 3
    mu_net, raw_log_std = _network(model, inputs)
    expected_mu, expected_log_std = model(inputs)
    torch.testing.assert_close(mu_net, expected_mu, rtol=0, atol=0)
    torch.testing.assert_close(raw_log_std.clamp(-0.5, 0.1), expected_log_std, rtol=0, atol=0)
    assert bool((raw_log_std < -0.5).any() or (raw_log_std > 0.1).any())  # the clamp is active


def test_bounded_log_std_is_the_hard_clamp_with_soft_gradients() -> None:
    raw = torch.tensor([-30.0, -3.0, 0.0, 0.5, 8.0], requires_grad=True)
    minimum = torch.tensor(-4.0, requires_grad=True)
    maximum = torch.tensor(1.0, requires_grad=True)
    value = bounded_log_std(raw, minimum=minimum, maximum=maximum)
    torch.testing.assert_close(value, raw.detach().clamp(-4.0, 1.0), rtol=0, atol=0)
    value.sum().backward()  # type: ignore[no-untyped-call]
    assert raw.grad is not None and bool((raw.grad > 0).all())  # even beyond the bounds
    # PETS's soft bounds, written out.
    leaf = raw.detach().clone().requires_grad_(True)
    soft = 1.0 - torch.nn.functional.softplus(1.0 - leaf)
    soft = -4.0 + torch.nn.functional.softplus(soft + 4.0)
    (expected,) = torch.autograd.grad(soft.sum(), leaf)
    torch.testing.assert_close(raw.grad, expected)
    assert minimum.grad is not None and maximum.grad is not None
    assert float(maximum.grad) > 0  # raw = 8 pushes the upper bound up


def test_pets_loss_value_uses_the_inference_sigma() -> None:
    torch.manual_seed(1)
    model = PENN(num_members=3, hidden_sizes=(8,), history_steps=1, log_std_min=-1.0)
    with torch.no_grad():
        model.ensemble_layers[-1].bias[:, 3:] = -5.0  # below the clamp for most inputs
    raw = torch.randn(40, 5)
    targets = torch.randn(40, 3)
    normalised = model.normalise(raw).expand(3, -1, -1)
    residual = ((targets - raw[:, :3] - model.output_mean) / model.output_std).expand(3, -1, -1)
    loss = _pets_loss(
        model,
        normalised,
        residual,
        minimum=torch.tensor(model.log_std_min),
        maximum=torch.tensor(model.log_std_max),
    )
    mu_net, log_std_net = model(normalised)
    log_variance = 2 * log_std_net
    expected = (
        ((mu_net - residual).square() * torch.exp(-log_variance) + log_variance).mean((1, 2)).sum()
    )
    torch.testing.assert_close(loss, expected)


# --- metrics ----------------------------------------------------------------------------


def test_one_step_metrics_match_independent_computations(
    trained: TrainingResult, toy_split: tuple[list[Episode], list[Episode]]
) -> None:
    data = build_transitions(toy_split[1], history_steps=1)
    model = trained.model
    metrics = evaluate_one_step(model, data)
    with torch.no_grad():
        mean, std = (value.double().numpy() for value in model.predict(torch.tensor(data.inputs)))
        mu_net, log_std_net = model(model.normalise(torch.tensor(data.inputs)))
    targets = data.targets.astype(np.float64)
    np.testing.assert_allclose(
        metrics.rmse, np.sqrt(((mean.mean(0) - targets) ** 2).mean(0)), rtol=1e-9
    )
    densities = np.prod(
        np.exp(-0.5 * ((targets - mean) / std) ** 2) / (np.sqrt(2 * np.pi) * std), axis=-1
    )
    assert metrics.nll == pytest.approx(-np.mean(np.log(densities.mean(0))), rel=1e-9)
    jrd = torch_reference.jensen_renyi_divergence(
        mu_net.double(), torch.exp(2 * log_std_net.double())
    )
    assert metrics.mean_jrd == pytest.approx(float(jrd.mean()), rel=1e-4)


def test_multi_step_rmse_uses_the_rust_rollout(
    trained: TrainingResult, toy_split: tuple[list[Episode], list[Episode]]
) -> None:
    held_out = toy_split[1]
    metrics = evaluate_multi_step(trained.model, held_out, horizon_steps=30)
    # 250-step episodes, history 1: windows start at 0, 30, ..., 210.
    assert metrics.num_windows == 8 * len(held_out)
    assert metrics.rmse_per_step.shape == (30, 3)
    # Step 1 of a rollout is the members' mean one-step prediction: recompute it.
    errors = []
    for episode in held_out:
        starts = np.arange(0, 220, 30)
        with torch.no_grad():
            inputs = np.concatenate([episode.states[starts, 3:], episode.actions[starts]], axis=1)
            mean, _ = trained.model.predict(torch.tensor(inputs, dtype=torch.float32))
        errors.append(mean.mean(0).double().numpy() - episode.states[starts + 1, 3:])
    step_one = np.sqrt((np.concatenate(errors) ** 2).mean(0))
    np.testing.assert_allclose(metrics.rmse_per_step[0], step_one, rtol=1e-4)
    # Open-loop error grows with the horizon (the toy's noise accumulates).
    assert bool(np.all(metrics.rmse_per_step[-1] > metrics.rmse_per_step[0]))
    np.testing.assert_allclose(
        metrics.rmse, np.sqrt((metrics.rmse_per_step**2).mean(0)), rtol=1e-12
    )
    with pytest.raises(ConfigError, match="window"):
        evaluate_multi_step(trained.model, [toy_episode(5, num_steps=20)], horizon_steps=30)


def test_multi_step_windows_can_be_chosen_by_their_start_state(
    trained: TrainingResult, toy_split: tuple[list[Episode], list[Episode]]
) -> None:
    held_out = toy_split[1]
    every = evaluate_multi_step(trained.model, held_out, horizon_steps=30)
    kept = evaluate_multi_step(
        trained.model,
        held_out,
        horizon_steps=30,
        start_where=lambda episode: np.ones(episode.num_steps + 1, bool),
    )
    np.testing.assert_array_equal(every.rmse_per_step, kept.rmse_per_step)
    # One window per episode, the one at t = 60: its step-1 error is recomputed here.
    only = evaluate_multi_step(
        trained.model,
        held_out,
        horizon_steps=30,
        start_where=lambda episode: np.arange(episode.num_steps + 1) == 60,
    )
    assert only.num_windows == len(held_out)
    inputs = np.stack([np.concatenate([e.states[60, 3:], e.actions[60]]) for e in held_out])
    with torch.no_grad():
        mean, _ = trained.model.predict(torch.tensor(inputs, dtype=torch.float32))
    error = mean.mean(0).double().numpy() - np.stack([e.states[61, 3:] for e in held_out])
    np.testing.assert_allclose(only.rmse_per_step[0], np.sqrt((error**2).mean(0)), rtol=1e-4)
    with pytest.raises(ConfigError, match="start_where"):
        evaluate_multi_step(
            trained.model, held_out, start_where=lambda e: np.zeros(e.num_steps + 1, bool)
        )
    with pytest.raises(ShapeError, match="start_where"):
        evaluate_multi_step(trained.model, held_out, start_where=lambda e: np.ones(3, bool))


# --- data ---------------------------------------------------------------------------------


def test_samples_follow_the_penn_input_layout() -> None:
    episode = toy_episode(4, num_steps=12)
    history = 3
    data = build_transitions([episode, toy_episode(5, num_steps=2)], history_steps=history)
    assert isinstance(data, TransitionDataset)
    assert len(data) == 12 - history + 1  # the 2-step episode is shorter than the history
    assert data.inputs.shape == (10, 15) and data.inputs.dtype == np.float32
    for row in range(len(data)):
        t = row + history - 1
        naive = [
            value
            for step in range(t - history + 1, t + 1)
            for value in (*episode.states[step, 3:], *episode.actions[step])
        ]
        np.testing.assert_allclose(data.inputs[row], naive, rtol=1e-6)
        np.testing.assert_allclose(data.targets[row], episode.states[t + 1, 3:], rtol=1e-6)
        assert data.step_index[row] == t and data.episode_index[row] == 0
    assert data.episode_names == ("toy-4", "toy-5")
    assert data.dt_secs == DT_SECS


@pytest.mark.parametrize(("array", "column"), [("states", 4), ("actions", 1)])
@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_non_finite_data_is_rejected_naming_episode_and_row(
    array: str, column: int, bad: float
) -> None:
    episode = toy_episode(6, num_steps=20)
    arrays = {"states": episode.states.copy(), "actions": episode.actions.copy()}
    arrays[array][13, column] = bad
    with pytest.raises(InvalidValueError, match=rf"episode 'run-7': {array} row 13") as error:
        Episode(arrays["states"], arrays["actions"], DT_SECS, "run-7")
    assert ("vy_mps" if array == "states" else "speed_cmd_mps") in str(error.value)


@pytest.mark.parametrize("array", ["inputs", "targets"])
def test_non_finite_samples_are_rejected_naming_episode_and_row(array: str) -> None:
    # A dataset built by hand bypasses Episode's check: training and evaluation catch it.
    episodes = [toy_episode(1, num_steps=20), toy_episode(2, num_steps=20)]
    data = build_transitions(episodes, history_steps=1)
    values = getattr(data, array).copy()
    values[23, 1] = math.nan  # 20 samples per episode: sample 23 is 'toy-2' at t = 3
    bad = dataclasses.replace(data, **{array: values})
    message = rf"sample 23 \(episode 'toy-2', row 3\): {array}\[1\] is nan"
    with pytest.raises(InvalidValueError, match=message):
        train_penn(small_model(), bad, config=TrainingConfig(epochs=1, progress=False))
    with pytest.raises(InvalidValueError, match="held_out: sample 23"):
        train_penn(
            small_model(), data, held_out=bad, config=TrainingConfig(epochs=1, progress=False)
        )
    with pytest.raises(InvalidValueError, match="episode 'toy-2'"):
        evaluate_one_step(small_model(), bad)


@pytest.mark.parametrize(
    ("states_shape", "actions_shape"),
    [((21, 6), (21, 2)), ((21, 5), (20, 2)), ((21, 6), (20, 3)), ((1, 6), (0, 2)), ((6,), (0, 2))],
)
def test_shape_mismatch_is_a_shape_error(
    states_shape: tuple[int, ...], actions_shape: tuple[int, ...]
) -> None:
    with pytest.raises(ShapeError, match="episode 'bad'"):
        Episode(np.zeros(states_shape), np.zeros(actions_shape), DT_SECS, "bad")


def test_bad_datasets_and_configs_raise() -> None:
    one = toy_episode(7, num_steps=10)
    with pytest.raises(InvalidValueError, match="dt_secs"):
        Episode(one.states, one.actions, 0.0, "zero-dt")
    other_step = Episode(one.states, one.actions, 0.05, "fast")
    with pytest.raises(ConfigError, match="'fast'"):
        build_transitions([one, other_step])
    with pytest.raises(ConfigError, match="no episode"):
        build_transitions([one], history_steps=11)
    with pytest.raises(ConfigError):
        build_transitions([])
    with pytest.raises(ShapeError, match="history_steps"):
        train_penn(PENN(history_steps=4), build_transitions([one], history_steps=2))
    for bad in (
        {"epochs": 0},
        {"batch_size": 2.5},
        {"learning_rate": -1.0},
        {"learning_rate": math.nan},
        {"patience": 0},
        {"bootstrap": 1},
        {"device": "no-such-device"},
    ):
        with pytest.raises(ConfigError):
            TrainingConfig(**bad)
    assert issubclass(InvalidValueError, SafenavError) and issubclass(ConfigError, ValueError)


def test_split_is_by_whole_episode() -> None:
    episodes = [toy_episode(seed, num_steps=8) for seed in range(10)]
    train, held_out = split_episodes(episodes, held_out_fraction=0.3, seed=4)
    assert len(held_out) == 3 and len(train) == 7
    assert {e.name for e in train}.isdisjoint({e.name for e in held_out})
    assert split_episodes(episodes, held_out_fraction=0.3, seed=4)[1] == held_out
    with pytest.raises(ConfigError):
        split_episodes(episodes[:1], held_out_fraction=0.5)
