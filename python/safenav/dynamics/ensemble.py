"""`EnsembleDynamics`: a PENN evaluated in Rust from weights exported by the torch
`safenav.dynamics.PENN` module (or any arrays of the same layout)."""

from __future__ import annotations

import os
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

from safenav import _core
from safenav._conv import FloatArray, as_f32
from safenav.errors import ConfigError, ShapeError

if TYPE_CHECKING:
    from safenav.dynamics.penn import PENN

PROPAGATIONS = ("mean", "random_member_per_step", "fixed_member_per_sample")
"""How the rollout state is propagated: the members' mean, a member drawn per
sample per step (PETS TS1), or a member drawn per sample for the horizon (TS-inf)."""


class EnsembleDynamics:
    """A probabilistic ensemble of Gaussian MLPs for the controller.

    Inputs per history step are `[vx_mps, vy_mps, yaw_rate_radps, steer_rad,
    speed_cmd_mps]`, `history_steps` steps oldest first; the network predicts the
    residual of the newest velocities and a log-std, and the pose is integrated
    from the predicted body velocities. At every rollout step all members are
    evaluated and their closed-form Jensen-Renyi divergence is the disagreement.

    Args:
        weights: per layer `(num_members, in_dim, out_dim)`.
        biases: per layer `(num_members, out_dim)`.
        activation: `"relu"`, `"silu"` or `"tanh"` (hidden layers).
        history_steps: steps of (velocities, action) history.
        input_mean, input_std: `(history_steps * 5,)` input normalisation.
        output_mean, output_std: `(3,)` output scaling of the velocity residual.
        log_std_min, log_std_max: clamp of the network's log-std.
        propagation: one of `PROPAGATIONS`.
    """

    __slots__ = ("_inner", "propagation")

    def __init__(
        self,
        weights: Sequence[Any],
        biases: Sequence[Any],
        *,
        activation: str = "relu",
        history_steps: int = 4,
        input_mean: Any,
        input_std: Any,
        output_mean: Any,
        output_std: Any,
        log_std_min: float = -20.0,
        log_std_max: float = 1.0,
        propagation: str = "mean",
    ) -> None:
        if propagation not in PROPAGATIONS:
            raise ConfigError(f"propagation: expected one of {PROPAGATIONS}, got {propagation!r}")
        if (
            isinstance(history_steps, bool)
            or not isinstance(history_steps, int | np.integer)
            or history_steps < 1
        ):
            raise ConfigError(f"history_steps: expected a whole number >= 1, got {history_steps!r}")
        if isinstance(weights, np.ndarray) or isinstance(biases, np.ndarray):
            raise ShapeError("weights/biases: expected a list of per-layer arrays, got one array")
        self._inner = _core.EnsembleDynamics(
            [as_f32(f"weights[{i}]", w) for i, w in enumerate(weights)],
            [as_f32(f"biases[{i}]", b) for i, b in enumerate(biases)],
            activation=str(activation),
            history_steps=int(history_steps),
            input_mean=as_f32("input_mean", input_mean, (None,)),
            input_std=as_f32("input_std", input_std, (None,)),
            output_mean=as_f32("output_mean", output_mean, (None,)),
            output_std=as_f32("output_std", output_std, (None,)),
            log_std_min=float(log_std_min),
            log_std_max=float(log_std_max),
            propagation=propagation,
        )
        self.propagation = propagation

    @classmethod
    def from_module(cls, module: PENN, *, propagation: str = "mean") -> EnsembleDynamics:
        """From a torch `safenav.dynamics.PENN` (its current weights are copied)."""
        exported = module.export()
        return cls(
            exported.pop("weights"), exported.pop("biases"), propagation=propagation, **exported
        )

    @classmethod
    def from_checkpoint(
        cls, path: str | os.PathLike[str], *, propagation: str = "mean"
    ) -> EnsembleDynamics:
        """From a checkpoint of `safenav.dynamics.checkpoint.save_checkpoint`.

        Reads the file with numpy only (torch is not imported). Raises
        `FileNotFoundError`, or `CheckpointError` for a truncated, corrupted or
        incompatible file."""
        from safenav.dynamics.checkpoint import read_checkpoint

        tensors, metadata = read_checkpoint(path)
        architecture = metadata.architecture
        num_layers = len(architecture["hidden_sizes"]) + 1
        return cls(
            [tensors[f"layers.{index}.weight"] for index in range(num_layers)],
            [tensors[f"layers.{index}.bias"] for index in range(num_layers)],
            activation=architecture["activation"],
            history_steps=architecture["history_steps"],
            input_mean=tensors["input_mean"],
            input_std=tensors["input_std"],
            output_mean=tensors["output_mean"],
            output_std=tensors["output_std"],
            log_std_min=architecture["log_std_min"],
            log_std_max=architecture["log_std_max"],
            propagation=propagation,
        )

    @property
    def num_members(self) -> int:
        return self._inner.num_members

    @property
    def history_steps(self) -> int:
        return self._inner.history_steps

    @property
    def input_dim(self) -> int:
        return self._inner.input_dim

    def forward(self, inputs: Any) -> tuple[FloatArray, FloatArray]:
        """Every member on raw inputs `(batch, history_steps * 5)` -> next-velocity
        mean and std, each `(num_members, batch, 3)`."""
        x = as_f32(
            "inputs",
            inputs,
            (None, self.input_dim),
            finite=True,
            describe=f"(batch, {self.input_dim})",
        )
        return self._inner.forward(x)

    def rollout(
        self,
        start_state: Any,
        controls: Any,
        *,
        dt_secs: float,
        past_states: Any = None,
        past_actions: Any = None,
    ) -> tuple[FloatArray, FloatArray]:
        """Open-loop rollouts from `start_state` `(6,)` of `controls`
        `(num_samples, horizon, 2)`, with optional history `past_states` `(P, 6)` and
        `past_actions` `(P, 2)` (oldest first). Returns states
        `(num_samples, horizon + 1, 6)` and disagreement `(num_samples, horizon)`."""
        ps = np.zeros((0, 6), np.float32) if past_states is None else past_states
        pa = np.zeros((0, 2), np.float32) if past_actions is None else past_actions
        return self._inner.rollout(
            as_f32("start_state", start_state, (6,), finite=True),
            as_f32("past_states", ps, (None, 6), finite=True),
            as_f32("past_actions", pa, (None, 2), finite=True),
            as_f32(
                "controls",
                controls,
                (None, None, 2),
                finite=True,
                describe="(num_samples, horizon, 2)",
            ),
            dt_secs=float(dt_secs),
        )

    def __repr__(self) -> str:
        return (
            f"EnsembleDynamics(num_members={self.num_members}, history_steps={self.history_steps}, "
            f"propagation={self.propagation!r})"
        )
