"""Training a PENN on transition data (PETS loss, Chua et al. 2018) and its evaluation.

The loss and every held-out metric use exactly what :meth:`PENN.predict` (and the Rust
core) computes at inference; see :func:`bounded_log_std` for how the PETS soft
log-variance bounds are reconciled with PENN's hard clamp.
"""

from __future__ import annotations

import copy
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from numbers import Integral, Real
from typing import Any

import numpy as np
import numpy.typing as npt
import torch
from torch.nn import functional
from tqdm.auto import tqdm

from safenav.dynamics.data import Episode, TransitionDataset
from safenav.dynamics.ensemble import EnsembleDynamics
from safenav.dynamics.jrd import jensen_renyi_divergence
from safenav.dynamics.penn import ACTIVATIONS, PENN, PREDICTED_DIM, STEP_FEATURES
from safenav.errors import ConfigError, InvalidValueError, ShapeError

__all__ = [
    "MultiStepMetrics",
    "OneStepMetrics",
    "TrainingConfig",
    "TrainingResult",
    "bounded_log_std",
    "evaluate_multi_step",
    "evaluate_one_step",
    "fit_normalisation",
    "train_penn",
]

#: Normalisation scales below this are treated as a constant feature and left at 1:
#: dividing by ~0 would turn any unseen value into an enormous input.
_MIN_SCALE = 1e-6
_EVAL_BATCH = 16384


@dataclass(frozen=True, kw_only=True)
class TrainingConfig:
    """How :func:`train_penn` trains.

    Attributes:
        epochs: maximum passes over the training data.
        batch_size: samples per member per optimiser step.
        learning_rate: Adam's; Kim et al. used 1e-4, PETS 1e-3.
        weight_decay: Adam's L2 penalty (0 = none).
        bootstrap: each member trains on its own resample (with replacement) of the
            training set, as in PETS; ``False``: every member sees the same batches.
        learn_log_std_bounds: learn the log-std bounds (PETS); ``False`` keeps the
            model's ``log_std_min`` / ``log_std_max``.
        bounds_regulariser: weight of ``sum max_log_var - sum min_log_var`` (PETS: 0.01).
        patience: stop after this many epochs without a better held-out NLL and restore
            the best weights; ``None`` trains every epoch (still restoring the best when
            held-out data is given).
        warm_start: keep the model's weights, normalisation and bounds and continue
            training; ``False`` re-draws the weights from ``seed`` and fits the
            normalisation to the training data.
        seed: seeds initialisation, bootstrap and shuffling: same seed, same data, same
            machine -> identical weights.
        device: torch device; ``None`` picks CUDA when available, else CPU.
        progress: show a tqdm progress bar over epochs.
    """

    epochs: int = 100
    batch_size: int = 256
    learning_rate: float = 1e-3
    weight_decay: float = 0.0
    bootstrap: bool = True
    learn_log_std_bounds: bool = True
    bounds_regulariser: float = 0.01
    patience: int | None = 10
    warm_start: bool = False
    seed: int = 0
    device: str | None = None
    progress: bool = True

    def __post_init__(self) -> None:
        for name in ("epochs", "batch_size", "seed"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, Integral):
                raise ConfigError(f"{name}: expected an integer, got {value!r}")
        if self.epochs < 1 or self.batch_size < 1:
            raise ConfigError(
                f"epochs and batch_size: must be >= 1, got {self.epochs}, {self.batch_size}"
            )
        if self.seed < 0:
            raise ConfigError(f"seed: must be >= 0, got {self.seed}")
        if self.patience is not None and (
            isinstance(self.patience, bool)
            or not isinstance(self.patience, Integral)
            or self.patience < 1
        ):
            raise ConfigError(f"patience: expected None or an integer >= 1, got {self.patience!r}")
        for name in ("learning_rate", "weight_decay", "bounds_regulariser"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, Real) or not math.isfinite(value):
                raise ConfigError(f"{name}: expected a finite number, got {value!r}")
        if self.learning_rate <= 0:
            raise ConfigError(f"learning_rate: must be > 0, got {self.learning_rate}")
        if self.weight_decay < 0 or self.bounds_regulariser < 0:
            raise ConfigError("weight_decay and bounds_regulariser: must be >= 0")
        for name in ("bootstrap", "learn_log_std_bounds", "warm_start", "progress"):
            if not isinstance(getattr(self, name), bool):
                raise ConfigError(f"{name}: expected a bool, got {getattr(self, name)!r}")
        if self.device is not None:
            try:
                torch.device(self.device)
            except (RuntimeError, TypeError) as error:
                raise ConfigError(f"device: {error}") from None


@dataclass(frozen=True, kw_only=True)
class TrainingResult:
    """What :func:`train_penn` returns.

    Attributes:
        model: the trained model (on the CPU, evaluation mode), with the best held-out
            weights and the learned log-std bounds as its clamp.
        train_loss: per epoch, the mean PETS objective over the epoch's batches
            (normalised units, regulariser included).
        held_out_loss: per epoch, the PETS objective on the held-out set (no
            regulariser, shared data for every member); empty without held-out data.
        held_out_nll: per epoch, the ensemble's Gaussian-mixture NLL in raw units
            (:func:`evaluate_one_step`), the early-stopping criterion.
        best_epoch: index of the epoch whose weights ``model`` holds.
        stopped_early: whether patience ran out before ``config.epochs``.
        duration_secs: wall time of the training loop.
        num_train_samples: samples in the training set.
        config: the configuration used.
    """

    model: PENN
    train_loss: tuple[float, ...]
    held_out_loss: tuple[float, ...]
    held_out_nll: tuple[float, ...]
    best_epoch: int
    stopped_early: bool
    duration_secs: float
    num_train_samples: int
    config: TrainingConfig


@dataclass(frozen=True, kw_only=True)
class OneStepMetrics:
    """One-step prediction quality on a dataset.

    Attributes:
        rmse: ``(3,)`` RMSE of the members' mean prediction of ``[vx_mps, vy_mps,
            yaw_rate_radps]``.
        nll: mean over samples of ``-log p(target)`` under the equal-weight mixture of
            the members' diagonal Gaussians, raw units, summed over the 3 dimensions.
        mean_jrd: mean Jensen-Renyi divergence of the members, in the network's
            normalised output units (the controller's disagreement ``D``).
        num_samples: samples evaluated.
    """

    rmse: npt.NDArray[np.float64]
    nll: float
    mean_jrd: float
    num_samples: int


@dataclass(frozen=True, kw_only=True)
class MultiStepMetrics:
    """Open-loop rollout error of the Rust ``EnsembleDynamics`` against logged episodes.

    Attributes:
        rmse_per_step: ``(horizon_steps, 3)`` RMSE of ``[vx_mps, vy_mps,
            yaw_rate_radps]`` at each step after the window start.
        rmse: ``(3,)`` RMSE over every step of every window.
        num_windows: windows evaluated.
    """

    rmse_per_step: npt.NDArray[np.float64]
    rmse: npt.NDArray[np.float64]
    num_windows: int


# --- loss ------------------------------------------------------------------------------


def bounded_log_std(
    raw_log_std: torch.Tensor, *, minimum: torch.Tensor, maximum: torch.Tensor
) -> torch.Tensor:
    """PENN's hard clamp in value, PETS's soft bounds in gradient.

    PETS bounds the log-variance softly, ``max - softplus(max - lv)`` then ``min +
    softplus(lv - min)``, at training and inference alike. PENN (and the Rust core)
    hard-clamps at inference, and the two differ by up to ``log 2`` well inside the
    bounds, so training on the soft value would make the deployed sigma disagree with
    the trained one. Here the forward value is the hard clamp (what inference computes,
    once the learned bounds are written into the model), and the gradient is that of
    the soft bounds, so outputs beyond a bound still learn and the bounds themselves
    get PETS's gradient.
    """
    hard = torch.minimum(torch.maximum(raw_log_std, minimum), maximum)
    soft = maximum - functional.softplus(maximum - raw_log_std)
    soft = minimum + functional.softplus(soft - minimum)
    return soft + (hard - soft).detach()


def _network(model: PENN, normalised: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """``(mu_net, raw_log_std)`` before the clamp, each ``(num_members, batch, 3)``.

    ``normalised`` is ``(num_members, batch, input_dim)``. Mirrors ``PENN.forward`` up to
    its clamp (a test checks they agree).
    """
    activation = ACTIVATIONS[model.activation]
    hidden = normalised
    layers = model.ensemble_layers
    for index, layer in enumerate(layers):
        hidden = layer(hidden)
        if index < len(layers) - 1:
            hidden = activation(hidden)
    return hidden[..., :PREDICTED_DIM], hidden[..., PREDICTED_DIM:]


def _pets_loss(
    model: PENN,
    normalised: torch.Tensor,
    target: torch.Tensor,
    *,
    minimum: torch.Tensor,
    maximum: torch.Tensor,
) -> torch.Tensor:
    """``sum_members mean((mu - y)^2 exp(-lv) + lv)``, ``lv = 2 log_std`` (no regulariser).

    ``normalised`` and ``target`` (the normalised residual) are ``(num_members, batch,
    ...)``.
    """
    mu_net, raw_log_std = _network(model, normalised)
    log_variance = 2.0 * bounded_log_std(raw_log_std, minimum=minimum, maximum=maximum)
    per_member = ((mu_net - target).square() * torch.exp(-log_variance) + log_variance).mean(
        dim=(1, 2)
    )
    return per_member.sum()


# --- normalisation ----------------------------------------------------------------------


def _check_dataset(model: PENN, dataset: TransitionDataset, *, name: str) -> None:
    if not isinstance(dataset, TransitionDataset):
        raise ConfigError(f"{name}: expected a TransitionDataset, got {type(dataset)}")
    if dataset.history_steps != model.history_steps:
        raise ShapeError(
            f"{name}: samples have history_steps={dataset.history_steps}, the model "
            f"expects {model.history_steps}"
        )
    if len(dataset) == 0:
        raise ConfigError(f"{name}: no samples")
    # build_transitions only sees finite episodes, but a dataset can be built by hand;
    # one NaN would silently turn every weight into NaN.
    for what, array in (("inputs", dataset.inputs), ("targets", dataset.targets)):
        bad = ~np.isfinite(array)
        if bad.any():
            row, column = (int(index[0]) for index in np.nonzero(bad))
            episode = dataset.episode_names[int(dataset.episode_index[row])]
            raise InvalidValueError(
                f"{name}: sample {row} (episode {episode!r}, row {int(dataset.step_index[row])})"
                f": {what}[{column}] is {array[row, column]} (must be finite)"
            )


def _newest_velocity(inputs: npt.NDArray[Any]) -> npt.NDArray[Any]:
    return inputs[:, -STEP_FEATURES : -STEP_FEATURES + PREDICTED_DIM]


def _scale(values: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
    std = values.std(axis=0)
    return np.where(std > _MIN_SCALE, std, 1.0)


def fit_normalisation(model: PENN, dataset: TransitionDataset) -> None:
    """Writes z-score statistics of ``dataset`` into the model's buffers, in place.

    ``input_mean`` / ``input_std`` per input column; ``output_mean`` / ``output_std`` of
    the residual ``target - newest input velocities``, so the network's ``mu_net`` is
    ``(next - newest - output_mean) / output_std``. Constant columns get scale 1.
    """
    _check_dataset(model, dataset, name="dataset")
    inputs = dataset.inputs.astype(np.float64)
    residual = dataset.targets.astype(np.float64) - _newest_velocity(inputs)
    with torch.no_grad():
        for buffer, values in (
            (model.input_mean, inputs.mean(axis=0)),
            (model.input_std, _scale(inputs)),
            (model.output_mean, residual.mean(axis=0)),
            (model.output_std, _scale(residual)),
        ):
            buffer.copy_(torch.from_numpy(values))


def _normalised_residual(model: PENN, inputs: torch.Tensor, targets: torch.Tensor) -> torch.Tensor:
    newest = inputs[..., -STEP_FEATURES : -STEP_FEATURES + PREDICTED_DIM]
    return (targets - newest - model.output_mean) / model.output_std


# --- training ---------------------------------------------------------------------------


def _set_clamp(model: PENN, minimum: torch.Tensor, maximum: torch.Tensor) -> None:
    # PENN reads its clamp from these floats; the Rust export takes them as is.
    model.log_std_min = float(minimum)
    model.log_std_max = float(maximum)


def _pick_device(device: str | None) -> torch.device:
    if device is not None:
        return torch.device(device)
    return torch.device("cuda" if torch.cuda.is_available() else "cpu")


def train_penn(
    model: PENN,
    train: TransitionDataset,
    *,
    held_out: TransitionDataset | None = None,
    config: TrainingConfig | None = None,
) -> TrainingResult:
    """Trains a copy of ``model`` on ``train`` with the PETS objective and Adam.

    The architecture is the model's; ``model`` itself is not modified. Unless
    ``config.warm_start``, its weights are re-drawn from ``config.seed`` (the global
    torch RNG is left as it was) and its normalisation fitted to ``train``
    (:func:`fit_normalisation`).

    Objective per batch: ``sum_members mean((mu_net - y)^2 exp(-lv) + lv) +
    bounds_regulariser * 3 * (2 max_log_std - 2 min_log_std)``, where ``y`` is the
    normalised residual target and ``lv = 2 log_std`` (:func:`bounded_log_std`). The
    bounds are shared by the 3 outputs (PENN has one clamp), hence the factor 3 for
    PETS's per-dimension sum; they start at the model's clamp and are written back into
    it. Early stopping monitors the held-out NLL and restores the best epoch.

    Args:
        model: architecture and (with ``warm_start``) starting point.
        train: training samples (:func:`safenav.dynamics.data.build_transitions`).
        held_out: samples of other episodes for early stopping and the curves.
        config: a :class:`TrainingConfig`; ``None`` for the defaults.
    """
    config = TrainingConfig() if config is None else config
    if not isinstance(config, TrainingConfig):
        raise ConfigError(f"config: expected a TrainingConfig, got {type(config)}")
    if not isinstance(model, PENN):
        raise ConfigError(f"model: expected a safenav PENN, got {type(model)}")
    _check_dataset(model, train, name="train")
    if held_out is not None:
        _check_dataset(model, held_out, name="held_out")
    device = _pick_device(config.device)

    model = copy.deepcopy(model).to(device=device, dtype=torch.float32)
    if not config.warm_start:
        # reset_parameters draws from torch's global RNG: seed it without clobbering
        # the caller's stream.
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(config.seed)
            for layer in model.ensemble_layers:
                layer.reset_parameters()
        fit_normalisation(model, train)
    generator = torch.Generator().manual_seed(config.seed)

    inputs = torch.from_numpy(train.inputs).to(device)
    targets = _normalised_residual(model, inputs, torch.from_numpy(train.targets).to(device))
    normalised_inputs = model.normalise(inputs)
    num_samples, num_members = len(train), model.num_members
    # One resample per member for the whole run (PETS), reshuffled each epoch.
    member_indices = (
        torch.randint(num_samples, (num_members, num_samples), generator=generator)
        if config.bootstrap
        else None
    )

    learn = config.learn_log_std_bounds
    minimum = torch.tensor(model.log_std_min, device=device, requires_grad=learn)
    maximum = torch.tensor(model.log_std_max, device=device, requires_grad=learn)
    groups: list[dict[str, Any]] = [
        {"params": list(model.parameters()), "weight_decay": config.weight_decay}
    ]
    if learn:
        # The bounds are not weights: no decay towards 0 for them.
        groups.append({"params": [minimum, maximum], "weight_decay": 0.0})
    optimiser = torch.optim.Adam(groups, lr=config.learning_rate)

    train_loss: list[float] = []
    held_out_loss: list[float] = []
    held_out_nll: list[float] = []
    best_state: dict[str, torch.Tensor] | None = None
    best_bounds = (model.log_std_min, model.log_std_max)
    best_epoch, best_nll, epochs_without_gain = 0, math.inf, 0
    stopped_early = False
    start = time.perf_counter()
    bar = tqdm(range(config.epochs), desc="PENN", unit="epoch", disable=not config.progress)
    for epoch in bar:
        model.train()
        if member_indices is not None:
            order = torch.argsort(torch.rand(num_members, num_samples, generator=generator), dim=1)
            epoch_indices = torch.gather(member_indices, 1, order).to(device)
        else:
            permutation = torch.randperm(num_samples, generator=generator)
            epoch_indices = permutation.to(device).expand(num_members, -1)
        total, batches = torch.zeros((), device=device), 0
        for begin in range(0, num_samples, config.batch_size):
            batch = epoch_indices[:, begin : begin + config.batch_size]
            loss = _pets_loss(
                model,
                normalised_inputs[batch],
                targets[batch],
                minimum=minimum,
                maximum=maximum,
            )
            regulariser = config.bounds_regulariser * PREDICTED_DIM * 2.0 * (maximum - minimum)
            objective = loss + regulariser
            optimiser.zero_grad(set_to_none=True)
            objective.backward()  # type: ignore[no-untyped-call]
            optimiser.step()
            with torch.no_grad():
                # Keep the clamp valid for PENN (min < max); the regulariser alone pulls
                # the bounds together when the data never reaches one of them.
                minimum.copy_(torch.minimum(minimum, maximum - 1e-3))
            total += objective.detach()
            batches += 1
        train_loss.append(float(total) / batches)
        if not math.isfinite(train_loss[-1]):
            raise InvalidValueError(
                f"training diverged in epoch {epoch} (loss {train_loss[-1]}); try a lower "
                f"learning_rate than {config.learning_rate}"
            )
        _set_clamp(model, minimum.detach(), maximum.detach())

        postfix = {"train": f"{train_loss[-1]:.4f}"}
        if held_out is not None:
            model.eval()
            with torch.no_grad():
                held_out_loss.append(
                    _held_out_pets_loss(model, held_out, minimum=minimum, maximum=maximum)
                )
            held_out_nll.append(_mixture_nll(model, held_out))
            postfix["held_out_nll"] = f"{held_out_nll[-1]:.4f}"
            if held_out_nll[-1] < best_nll:
                best_nll, best_epoch, epochs_without_gain = held_out_nll[-1], epoch, 0
                best_state = {
                    key: value.detach().clone() for key, value in model.state_dict().items()
                }
                best_bounds = (model.log_std_min, model.log_std_max)
            else:
                epochs_without_gain += 1
        else:
            best_epoch = epoch
        bar.set_postfix(postfix)
        if config.patience is not None and epochs_without_gain >= config.patience:
            stopped_early = epoch + 1 < config.epochs
            break
    bar.close()
    duration_secs = time.perf_counter() - start

    if best_state is not None:
        model.load_state_dict(best_state)
        model.log_std_min, model.log_std_max = best_bounds
    model = model.cpu().eval()
    return TrainingResult(
        model=model,
        train_loss=tuple(train_loss),
        held_out_loss=tuple(held_out_loss),
        held_out_nll=tuple(held_out_nll),
        best_epoch=best_epoch,
        stopped_early=stopped_early,
        duration_secs=duration_secs,
        num_train_samples=num_samples,
        config=config,
    )


def _held_out_pets_loss(
    model: PENN, dataset: TransitionDataset, *, minimum: torch.Tensor, maximum: torch.Tensor
) -> float:
    total = 0.0
    for begin in range(0, len(dataset), _EVAL_BATCH):
        inputs, targets = _tensors(model, dataset, begin)
        normalised = model.normalise(inputs).expand(model.num_members, -1, -1)
        residual = _normalised_residual(model, inputs, targets).expand(model.num_members, -1, -1)
        loss = _pets_loss(model, normalised, residual, minimum=minimum, maximum=maximum)
        total += float(loss) * inputs.shape[0]
    return total / len(dataset)


# --- evaluation -------------------------------------------------------------------------


def _tensors(model: PENN, dataset: TransitionDataset, begin: int) -> tuple[torch.Tensor, ...]:
    reference = model.input_std
    stop = begin + _EVAL_BATCH
    return tuple(
        torch.as_tensor(array[begin:stop], dtype=reference.dtype, device=reference.device)
        for array in (dataset.inputs, dataset.targets)
    )


def _mixture_log_likelihood(
    mean: torch.Tensor, std: torch.Tensor, targets: torch.Tensor
) -> torch.Tensor:
    """``log (1/E) sum_e N(y; mean_e, diag std_e^2)`` per sample: ``(E, B, 3) -> (B,)``."""
    log_density = -0.5 * (
        ((targets - mean) / std).square() + 2.0 * torch.log(std) + math.log(2.0 * math.pi)
    ).sum(-1)
    return torch.logsumexp(log_density, dim=0) - math.log(mean.shape[0])


def _mixture_nll(model: PENN, dataset: TransitionDataset) -> float:
    total = 0.0
    with torch.no_grad():
        for begin in range(0, len(dataset), _EVAL_BATCH):
            inputs, targets = _tensors(model, dataset, begin)
            # float64 so that a tight sigma (log_std near the lower clamp) stays finite.
            mean, std = (value.double() for value in model.predict(inputs))
            total -= float(_mixture_log_likelihood(mean, std, targets.double()).sum())
    return total / len(dataset)


def evaluate_one_step(model: PENN, dataset: TransitionDataset) -> OneStepMetrics:
    """RMSE, Gaussian-mixture NLL and mean JRD of one-step predictions on ``dataset``.

    Uses :meth:`PENN.predict` (what the Rust core reproduces) in evaluation mode.
    """
    _check_dataset(model, dataset, name="dataset")
    squared_error = np.zeros(PREDICTED_DIM)
    jrd_total = 0.0
    was_training = model.training
    model.eval()
    try:
        with torch.no_grad():
            for begin in range(0, len(dataset), _EVAL_BATCH):
                inputs, targets = _tensors(model, dataset, begin)
                mean, _ = model.predict(inputs)
                error = mean.double().mean(0) - targets.double()
                squared_error += error.square().sum(0).cpu().numpy()
                mu_net, log_std_net = model(model.normalise(inputs))
                jrd = jensen_renyi_divergence(
                    mu_net.cpu().numpy(), torch.exp(2.0 * log_std_net).cpu().numpy()
                )
                jrd_total += float(jrd.astype(np.float64).sum())
        nll = _mixture_nll(model, dataset)
    finally:
        model.train(was_training)
    count = len(dataset)
    return OneStepMetrics(
        rmse=np.sqrt(squared_error / count),
        nll=nll,
        mean_jrd=jrd_total / count,
        num_samples=count,
    )


def evaluate_multi_step(
    dynamics: PENN | EnsembleDynamics,
    episodes: Sequence[Episode],
    *,
    horizon_steps: int = 30,
    stride_steps: int | None = None,
    start_where: Callable[[Episode], npt.NDArray[np.bool_]] | None = None,
) -> MultiStepMetrics:
    """Open-loop ``horizon_steps`` rollouts of the logged actions, mean propagation.

    Windows start at ``t0 = history_steps - 1, t0 + stride_steps, ...`` (default
    stride: the horizon, so windows do not overlap) while ``t0 + horizon_steps`` stays
    within the episode; the history before ``t0`` comes from the log. Rolled out by the
    Rust ``EnsembleDynamics.rollout`` (a ``PENN`` is exported first).

    ``start_where``: given an episode, ``(num_steps + 1,)`` booleans over its states;
    only windows whose start state is ``True`` count (e.g. the aggressive ones).
    """
    if isinstance(dynamics, PENN):
        dynamics = EnsembleDynamics.from_module(dynamics, propagation="mean")
    if not isinstance(dynamics, EnsembleDynamics):
        raise ConfigError(f"dynamics: expected a PENN or EnsembleDynamics, got {type(dynamics)}")
    if dynamics.propagation != "mean":
        raise ConfigError(
            f"dynamics: open-loop RMSE needs propagation='mean', got {dynamics.propagation!r}"
        )
    for name, value in (("horizon_steps", horizon_steps), ("stride_steps", stride_steps)):
        if value is None and name == "stride_steps":
            continue
        if isinstance(value, bool) or not isinstance(value, Integral) or value < 1:
            raise ConfigError(f"{name}: expected an integer >= 1, got {value!r}")
    stride = horizon_steps if stride_steps is None else int(stride_steps)
    history = dynamics.history_steps
    squared_error = np.zeros((horizon_steps, PREDICTED_DIM))
    num_windows = 0
    for episode in episodes:
        if not isinstance(episode, Episode):
            raise ConfigError(f"episodes: expected Episode entries, got {type(episode)}")
        eligible = None if start_where is None else np.asarray(start_where(episode), bool)
        if eligible is not None and eligible.shape != (episode.num_steps + 1,):
            raise ShapeError(
                f"start_where: expected ({episode.num_steps + 1},) for episode "
                f"{episode.name!r}, got {eligible.shape}"
            )
        for start in range(history - 1, episode.num_steps - horizon_steps + 1, stride):
            if eligible is not None and not eligible[start]:
                continue
            past = slice(start - history + 1, start)
            states, _ = dynamics.rollout(
                episode.states[start],
                episode.actions[start : start + horizon_steps][None],
                dt_secs=episode.dt_secs,
                past_states=episode.states[past],
                past_actions=episode.actions[past],
            )
            logged = episode.states[start + 1 : start + horizon_steps + 1, 3:6]
            squared_error += (states[0, 1:, 3:6].astype(np.float64) - logged) ** 2
            num_windows += 1
    if num_windows == 0:
        where = "" if start_where is None else " starting where start_where allows"
        raise ConfigError(f"episodes: no window of {history - 1 + horizon_steps} steps{where}")
    return MultiStepMetrics(
        rmse_per_step=np.sqrt(squared_error / num_windows),
        rmse=np.sqrt(squared_error.sum(0) / (num_windows * horizon_steps)),
        num_windows=num_windows,
    )
