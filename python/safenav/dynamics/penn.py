"""PENN: a probabilistic ensemble of Gaussian MLPs predicting next body velocities.

The torch model that is trained in Python and exported (float32 numpy) to the Rust
core, which must reproduce :meth:`PENN.predict` exactly (Chua et al. 2018; Kim et al.
2023).
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable, Sequence
from numbers import Integral, Real
from typing import Any, cast

import numpy as np
import torch
from torch import nn
from torch.nn import functional

from safenav.errors import ConfigError, ShapeError

__all__ = [
    "ACTIVATIONS",
    "DEFAULT_INPUT_STD_PER_STEP",
    "DEFAULT_OUTPUT_STD",
    "PENN",
    "PREDICTED_DIM",
    "STEP_FEATURES",
    "EnsembleLinear",
]

#: Features of one history step: ``[vx_mps, vy_mps, yaw_rate_radps, steer_rad,
#: speed_cmd_mps]``.
STEP_FEATURES = 5
#: Predicted quantities: the next body velocities ``[vx_mps, vy_mps, yaw_rate_radps]``.
PREDICTED_DIM = 3

#: Kim et al.'s fixed input scaling (their code divides the state by (10, 5, 1)); the
#: action is scaled alike: steering in radians by 1, the speed command like vx by 10.
#: The mean is 0 for every feature.
DEFAULT_INPUT_STD_PER_STEP = (10.0, 5.0, 1.0, 1.0, 10.0)
#: The network's mu is a residual in the same scaled units as the input velocities
#: (Kim et al. add mu to the scaled newest state, then unscale), so the output scale
#: equals the velocity part of the input scale and the output mean is 0.
DEFAULT_OUTPUT_STD = (10.0, 5.0, 1.0)

ACTIVATIONS: dict[str, Callable[[torch.Tensor], torch.Tensor]] = {
    "relu": torch.relu,
    "silu": functional.silu,
    "tanh": torch.tanh,
}

_EXPORT_KEYS = (
    "weights",
    "biases",
    "activation",
    "history_steps",
    "input_mean",
    "input_std",
    "output_mean",
    "output_std",
    "log_std_min",
    "log_std_max",
)


class EnsembleLinear(nn.Module):
    """``num_members`` independent linear layers evaluated in one batched matmul.

    ``weight`` is ``(num_members, in_features, out_features)`` and ``bias`` is
    ``(num_members, out_features)``, so ``y_e = x_e @ W_e + b_e`` (the transpose of
    ``nn.Linear``'s storage, which is the layout the Rust core reads).
    """

    def __init__(self, in_features: int, *, out_features: int, num_members: int) -> None:
        super().__init__()
        self.in_features = in_features
        self.out_features = out_features
        self.num_members = num_members
        self.weight = nn.Parameter(torch.empty(num_members, in_features, out_features))
        self.bias = nn.Parameter(torch.empty(num_members, out_features))
        self.reset_parameters()

    def reset_parameters(self) -> None:
        """Per-member ``nn.Linear`` default init.

        ``nn.Linear`` uses kaiming-uniform with ``a = sqrt(5)`` for the weight and the
        same bound for the bias: both reduce to ``U(-1/sqrt(in), 1/sqrt(in))``. Every
        member draws its own values.
        """
        bound = 1.0 / math.sqrt(self.in_features) if self.in_features > 0 else 0.0
        with torch.no_grad():
            self.weight.uniform_(-bound, bound)
            self.bias.uniform_(-bound, bound)

    def forward(self, inputs: torch.Tensor) -> torch.Tensor:
        """``(num_members, batch, in_features) -> (num_members, batch, out_features)``."""
        return torch.baddbmm(self.bias.unsqueeze(1), inputs, self.weight)

    def extra_repr(self) -> str:
        return (
            f"num_members={self.num_members}, in_features={self.in_features}, "
            f"out_features={self.out_features}"
        )


def _positive_int(value: Any, *, name: str, allow_zero: bool = False) -> int:
    if isinstance(value, bool) or not isinstance(value, Integral):
        raise ConfigError(f"{name}: expected an integer, got {value!r}")
    minimum = 0 if allow_zero else 1
    if int(value) < minimum:
        raise ConfigError(f"{name}: must be >= {minimum}, got {value}")
    return int(value)


def _finite_float(value: Any, *, name: str) -> float:
    if isinstance(value, bool) or not isinstance(value, Real):
        raise ConfigError(f"{name}: expected a real number, got {value!r}")
    result = float(value)
    if not math.isfinite(result):
        raise ConfigError(f"{name}: must be finite, got {result}")
    return result


def _vector(
    value: Any, *, name: str, length: int, default: Sequence[float], positive: bool
) -> torch.Tensor:
    """A float32 1-D tensor of ``length`` from ``value`` (sequence, array, tensor)."""
    if value is None:
        vector = torch.tensor(default, dtype=torch.float32)
    else:
        if isinstance(value, torch.Tensor):
            array = value.detach().cpu().numpy()
        else:
            try:
                array = np.asarray(value, dtype=np.float64)
            except (TypeError, ValueError) as error:
                raise ConfigError(f"{name}: expected a vector of numbers ({error})") from None
        if array.shape != (length,):
            raise ShapeError(f"{name}: expected shape ({length},), got {tuple(array.shape)}")
        vector = torch.tensor(array, dtype=torch.float32)
    if not bool(torch.isfinite(vector).all()):
        raise ConfigError(f"{name}: must be finite")
    if positive and not bool((vector > 0).all()):
        raise ConfigError(f"{name}: every entry must be > 0")
    return vector


class PENN(nn.Module):
    """A probabilistic ensemble of Gaussian MLPs over a history of (velocities, action).

    Input (raw) per history step: ``[vx_mps, vy_mps, yaw_rate_radps, steer_rad,
    speed_cmd_mps]``; ``history_steps`` steps oldest first, flattened to
    ``(batch, history_steps * 5)``. The network sees ``(raw - input_mean) / input_std``
    and each member outputs ``[mu_net (3), log_std_net (3)]`` (linear output layer).

    Raw prediction (:meth:`predict`): next velocities = newest velocities of the input
    (raw features 0..3 of the last history step) ``+ mu_net * output_std +
    output_mean``; std ``= exp(log_std_net) * output_std``, with ``log_std_net``
    hard-clamped to ``[log_std_min, log_std_max]``.

    Defaults follow Kim et al. 2023: 5 members, ``20-40-80-120-40-6`` ReLU, history 4,
    fixed scaling (see :data:`DEFAULT_INPUT_STD_PER_STEP`, :data:`DEFAULT_OUTPUT_STD`),
    clamp ``[-20, 1]``. The normalisation vectors are buffers, saved with the model.
    """

    input_mean: torch.Tensor
    input_std: torch.Tensor
    output_mean: torch.Tensor
    output_std: torch.Tensor

    def __init__(
        self,
        *,
        num_members: int = 5,
        hidden_sizes: Sequence[int] = (40, 80, 120, 40),
        history_steps: int = 4,
        activation: str = "relu",
        log_std_min: float = -20.0,
        log_std_max: float = 1.0,
        input_mean: Sequence[float] | np.ndarray | torch.Tensor | None = None,
        input_std: Sequence[float] | np.ndarray | torch.Tensor | None = None,
        output_mean: Sequence[float] | np.ndarray | torch.Tensor | None = None,
        output_std: Sequence[float] | np.ndarray | torch.Tensor | None = None,
    ) -> None:
        super().__init__()
        self._num_members = _positive_int(num_members, name="num_members")
        self._history_steps = _positive_int(history_steps, name="history_steps")
        if isinstance(hidden_sizes, (str, bytes)) or not isinstance(hidden_sizes, Sequence):
            raise ConfigError(
                f"hidden_sizes: expected a sequence of positive integers, got {hidden_sizes!r}"
            )
        self.hidden_sizes = tuple(
            _positive_int(size, name=f"hidden_sizes[{index}]")
            for index, size in enumerate(hidden_sizes)
        )
        if activation not in ACTIVATIONS:
            raise ConfigError(
                f"activation: expected one of {sorted(ACTIVATIONS)}, got {activation!r}"
            )
        self.activation = activation
        self._activation_fn = ACTIVATIONS[activation]
        self.log_std_min = _finite_float(log_std_min, name="log_std_min")
        self.log_std_max = _finite_float(log_std_max, name="log_std_max")
        if not self.log_std_min < self.log_std_max:
            raise ConfigError(
                f"log_std_min: must be < log_std_max, got {self.log_std_min} >= {self.log_std_max}"
            )

        input_dim = self.input_dim
        self.register_buffer(
            "input_mean",
            _vector(
                input_mean,
                name="input_mean",
                length=input_dim,
                default=(0.0,) * input_dim,
                positive=False,
            ),
        )
        self.register_buffer(
            "input_std",
            _vector(
                input_std,
                name="input_std",
                length=input_dim,
                default=DEFAULT_INPUT_STD_PER_STEP * self._history_steps,
                positive=True,
            ),
        )
        self.register_buffer(
            "output_mean",
            _vector(
                output_mean,
                name="output_mean",
                length=PREDICTED_DIM,
                default=(0.0,) * PREDICTED_DIM,
                positive=False,
            ),
        )
        self.register_buffer(
            "output_std",
            _vector(
                output_std,
                name="output_std",
                length=PREDICTED_DIM,
                default=DEFAULT_OUTPUT_STD,
                positive=True,
            ),
        )

        sizes = (input_dim, *self.hidden_sizes, 2 * PREDICTED_DIM)
        self.layers = nn.ModuleList(
            EnsembleLinear(in_size, out_features=out_size, num_members=self._num_members)
            for in_size, out_size in itertools.pairwise(sizes)
        )

    @property
    def ensemble_layers(self) -> tuple[EnsembleLinear, ...]:
        """The layers, input first (``self.layers`` typed for static checkers)."""
        return tuple(cast(EnsembleLinear, layer) for layer in self.layers)

    @property
    def num_members(self) -> int:
        """Number of ensemble members ``E``."""
        return self._num_members

    @property
    def history_steps(self) -> int:
        """Number of (velocities, action) steps in one input ``H``."""
        return self._history_steps

    @property
    def input_dim(self) -> int:
        """Width of one flattened input: ``history_steps * 5``."""
        return self._history_steps * STEP_FEATURES

    def _as_input(self, inputs: torch.Tensor | np.ndarray, *, name: str) -> torch.Tensor:
        """Checks ``(batch, input_dim)`` or ``(num_members, batch, input_dim)``."""
        reference = self.input_std
        tensor = torch.as_tensor(inputs, dtype=reference.dtype, device=reference.device)
        if tensor.ndim not in (2, 3) or tensor.shape[-1] != self.input_dim:
            raise ShapeError(
                f"{name}: expected (batch, {self.input_dim}) or "
                f"({self._num_members}, batch, {self.input_dim}), got {tuple(tensor.shape)}"
            )
        if tensor.ndim == 3 and tensor.shape[0] != self._num_members:
            raise ShapeError(
                f"{name}: expected ({self._num_members}, batch, {self.input_dim}), "
                f"got {tuple(tensor.shape)}"
            )
        return tensor

    def forward(self, inputs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Network outputs in normalised units.

        Args:
            inputs: normalised inputs ``(batch, input_dim)`` (the same for every member)
                or ``(num_members, batch, input_dim)`` (one batch per member).

        Returns:
            ``(mu_net, log_std_net)``, each ``(num_members, batch, 3)``; ``log_std_net``
            is clamped to ``[log_std_min, log_std_max]``.
        """
        hidden = self._as_input(inputs, name="inputs")
        if hidden.ndim == 2:
            hidden = hidden.unsqueeze(0).expand(self._num_members, -1, -1)
        last = len(self.layers) - 1
        for index, layer in enumerate(self.layers):
            hidden = layer(hidden)
            if index < last:
                hidden = self._activation_fn(hidden)
        mu_net = hidden[..., :PREDICTED_DIM]
        log_std_net = torch.clamp(
            hidden[..., PREDICTED_DIM:], min=self.log_std_min, max=self.log_std_max
        )
        return mu_net, log_std_net

    def normalise(self, raw_inputs: torch.Tensor) -> torch.Tensor:
        """``(raw - input_mean) / input_std``, any shape ending in ``input_dim``."""
        return (raw_inputs - self.input_mean) / self.input_std

    def predict(self, raw_inputs: torch.Tensor | np.ndarray) -> tuple[torch.Tensor, torch.Tensor]:
        """Next body velocities in raw units.

        Args:
            raw_inputs: ``(batch, input_dim)`` or ``(num_members, batch, input_dim)``,
                ``history_steps`` steps of ``[vx_mps, vy_mps, yaw_rate_radps,
                steer_rad, speed_cmd_mps]``, oldest first.

        Returns:
            ``(next_velocity_mean, next_velocity_std)``, each ``(num_members, batch, 3)``
            in ``[mps, mps, radps]``.
        """
        raw = self._as_input(raw_inputs, name="raw_inputs")
        mu_net, log_std_net = self(self.normalise(raw))
        newest_velocity = raw[..., -STEP_FEATURES : -STEP_FEATURES + PREDICTED_DIM]
        next_velocity_mean = newest_velocity + mu_net * self.output_std + self.output_mean
        next_velocity_std = torch.exp(log_std_net) * self.output_std
        return next_velocity_mean, next_velocity_std

    def export(self) -> dict[str, Any]:
        """Everything the Rust core needs, as float32 C-contiguous numpy arrays.

        Returns:
            ``{"weights": [(num_members, in, out), ...], "biases": [(num_members, out),
            ...], "activation", "history_steps", "input_mean" (input_dim,), "input_std"
            (input_dim,), "output_mean" (3,), "output_std" (3,), "log_std_min",
            "log_std_max"}``; the keys are the keywords of ``safenav._core.
            EnsembleDynamics`` (weights and biases positional).
        """

        def to_numpy(tensor: torch.Tensor) -> np.ndarray:
            return np.ascontiguousarray(tensor.detach().cpu().numpy(), dtype=np.float32)

        return {
            "weights": [to_numpy(layer.weight) for layer in self.ensemble_layers],
            "biases": [to_numpy(layer.bias) for layer in self.ensemble_layers],
            "activation": self.activation,
            "history_steps": self._history_steps,
            "input_mean": to_numpy(self.input_mean),
            "input_std": to_numpy(self.input_std),
            "output_mean": to_numpy(self.output_mean),
            "output_std": to_numpy(self.output_std),
            "log_std_min": float(self.log_std_min),
            "log_std_max": float(self.log_std_max),
        }

    @classmethod
    def from_export(cls, exported: dict[str, Any]) -> PENN:
        """Rebuilds a model from :meth:`export`'s dict (shapes are checked)."""
        missing = [key for key in _EXPORT_KEYS if key not in exported]
        if missing:
            raise ConfigError(f"exported: missing keys {missing}")
        weights = [np.asarray(weight, dtype=np.float32) for weight in exported["weights"]]
        biases = [np.asarray(bias, dtype=np.float32) for bias in exported["biases"]]
        if not weights or len(weights) != len(biases):
            raise ShapeError(
                f"weights/biases: expected the same non-zero number of layers, got "
                f"{len(weights)} and {len(biases)}"
            )
        for index, weight in enumerate(weights):
            if weight.ndim != 3:
                raise ShapeError(
                    f"weights[{index}]: expected (num_members, in, out), got {weight.shape}"
                )
        model = cls(
            num_members=int(weights[0].shape[0]),
            hidden_sizes=tuple(int(weight.shape[2]) for weight in weights[:-1]),
            history_steps=exported["history_steps"],
            activation=exported["activation"],
            log_std_min=exported["log_std_min"],
            log_std_max=exported["log_std_max"],
            input_mean=exported["input_mean"],
            input_std=exported["input_std"],
            output_mean=exported["output_mean"],
            output_std=exported["output_std"],
        )
        with torch.no_grad():
            for index, (layer, weight, bias) in enumerate(
                zip(model.ensemble_layers, weights, biases, strict=True)
            ):
                if weight.shape != tuple(layer.weight.shape):
                    raise ShapeError(
                        f"weights[{index}]: expected {tuple(layer.weight.shape)}, "
                        f"got {weight.shape}"
                    )
                if bias.shape != tuple(layer.bias.shape):
                    raise ShapeError(
                        f"biases[{index}]: expected {tuple(layer.bias.shape)}, got {bias.shape}"
                    )
                layer.weight.copy_(torch.from_numpy(weight))
                layer.bias.copy_(torch.from_numpy(bias))
        return model
