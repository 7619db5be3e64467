"""Torch-eager reference of a full PENN MPPI rollout with per-step ensemble disagreement.

Written in plain batched torch, independently of the Rust core: it is the performance
baseline (``benches/bench_penn.py``) and the parity oracle (``tests/test_penn_parity.py``).
"""

from __future__ import annotations

import math
from numbers import Real

import numpy as np
import torch

from safenav.dynamics.penn import PENN, PREDICTED_DIM, STEP_FEATURES
from safenav.errors import ConfigError, ShapeError

__all__ = ["jensen_renyi_divergence", "rollout"]

STATE_DIM = 6
ACTION_DIM = 2
_VELOCITIES = slice(3, 6)


def jensen_renyi_divergence(means: torch.Tensor, variances: torch.Tensor) -> torch.Tensor:
    """Closed-form Jensen-Renyi divergence (quadratic Renyi entropy) of an ensemble.

    For ``E`` diagonal Gaussians ``N(mu_i, diag(var_i))`` in ``d`` dims (REFERENCE §4,
    Wang et al. 2009), with ``s_ij = var_i + var_j`` and ``delta_ij = mu_i - mu_j``::

        JRD = -log[(1/E^2) sum_ij exp(-0.5 (sum_k delta_ijk^2 / s_ijk + sum_k log s_ijk))]
              - [(1/E) sum_i 0.5 sum_k log var_ik + (d/2) log 2]

    The double sum is evaluated with log-sum-exp. The result is clamped at 0 from below:
    it is >= 0 in exact arithmetic, and rounding alone can make it slightly negative when
    the members agree.

    Args:
        means: ``(num_members, num_points, dim)``.
        variances: ``(num_members, num_points, dim)``, > 0.

    Returns:
        ``(num_points,)``.
    """
    if means.ndim != 3 or variances.shape != means.shape:
        raise ShapeError(
            "means/variances: expected two (num_members, num_points, dim) tensors of the "
            f"same shape, got {tuple(means.shape)} and {tuple(variances.shape)}"
        )
    num_members, _, dim = means.shape
    delta = means.unsqueeze(1) - means.unsqueeze(0)  # (E, E, N, d)
    pair_variance = variances.unsqueeze(1) + variances.unsqueeze(0)  # (E, E, N, d)
    log_terms = -0.5 * (delta.square() / pair_variance + torch.log(pair_variance)).sum(-1)
    mixture_entropy = -(
        torch.logsumexp(log_terms.flatten(0, 1), dim=0) - 2.0 * math.log(num_members)
    )
    member_entropy = 0.5 * torch.log(variances).sum(-1).mean(0) + 0.5 * dim * math.log(2.0)
    return torch.clamp_min(mixture_entropy - member_entropy, 0.0)


def _as_tensor(
    value: torch.Tensor | np.ndarray,
    *,
    name: str,
    shape: tuple[int | None, ...],
    like: torch.Tensor,
) -> torch.Tensor:
    tensor = torch.as_tensor(value, dtype=like.dtype, device=like.device)
    if tensor.ndim != len(shape) or any(
        expected is not None and got != expected
        for expected, got in zip(shape, tensor.shape, strict=True)
    ):
        expected_text = ", ".join("n" if size is None else str(size) for size in shape)
        raise ShapeError(f"{name}: expected ({expected_text}), got {tuple(tensor.shape)}")
    return tensor


def _initial_window(
    *,
    start_state: torch.Tensor,
    past_states: torch.Tensor,
    past_actions: torch.Tensor,
    first_controls: torch.Tensor,
    history_steps: int,
) -> torch.Tensor:
    """The history at rollout step 0, ``(num_samples, history_steps, 5)``, oldest first.

    The (velocities, action) sequence is the past ``(past_states[i, 3:6],
    past_actions[i])`` followed by ``(start_state[3:6], u_0)`` of each sample. The window
    is its last ``history_steps`` entries; missing older entries repeat the oldest entry
    of the sequence (``past[0]``, or ``(start velocities, u_0)`` when there is no past).
    """
    num_samples = first_controls.shape[0]
    past_entries = torch.cat([past_states[:, _VELOCITIES], past_actions], dim=1)  # (P, 5)
    current_entry = torch.cat(
        [start_state[_VELOCITIES].expand(num_samples, PREDICTED_DIM), first_controls],
        dim=1,
    )  # (K, 5)
    num_past = past_entries.shape[0]
    entries = []
    for slot in range(history_steps):
        index = max(num_past - history_steps + 1 + slot, 0)
        if index == num_past:
            entries.append(current_entry)
        else:
            entries.append(past_entries[index].expand(num_samples, STEP_FEATURES))
    return torch.stack(entries, dim=1)


def rollout(
    model: PENN,
    *,
    start_state: torch.Tensor | np.ndarray,
    past_states: torch.Tensor | np.ndarray,
    past_actions: torch.Tensor | np.ndarray,
    controls: torch.Tensor | np.ndarray,
    dt_secs: float,
    propagation: str = "mean",
) -> tuple[torch.Tensor, torch.Tensor]:
    """Rolls ``num_samples`` control sequences through the ensemble (all members each step).

    State ``[x_m, y_m, yaw_rad, vx_mps, vy_mps, yaw_rate_radps]`` (body velocities),
    action ``[steer_rad, speed_cmd_mps]``. At step ``t`` the network input is the
    ``history_steps`` most recent (velocities, action) entries ending with
    ``(x_t's velocities, u_t)``; before the rollout they come from ``past_states`` /
    ``past_actions`` (oldest first; ``past_states[i]`` was followed by
    ``past_actions[i]``; only their velocities are read; entries older than the window
    are ignored), padded by repeating the oldest available entry, which is ``(start
    velocities, u_0 of that sample)`` when there is no past at all.

    Propagation ``"mean"``: next velocities = mean over members of the raw predicted
    means. Pose, semi-implicit Euler: ``yaw_{t+1} = yaw_t + r_{t+1} dt``, then ``x +=
    (vx_{t+1} cos yaw_{t+1} - vy_{t+1} sin yaw_{t+1}) dt`` and ``y += (vx_{t+1} sin
    yaw_{t+1} + vy_{t+1} cos yaw_{t+1}) dt``. Yaw is accumulated without wrapping to
    ``(-pi, pi]``.

    Disagreement at step ``t``: JRD of the members' ``(mu_net, exp(2 log_std_net))`` at
    the input of step ``t``, in normalised output units (log-std clamped).

    Gradients flow unless the caller wraps the call in ``torch.inference_mode()``.

    Args:
        model: the ensemble; its dtype and device are used throughout.
        start_state: ``(6,)``, the state ``x_0``.
        past_states: ``(num_past, 6)``, oldest first; ``num_past`` may be 0.
        past_actions: ``(num_past, 2)``.
        controls: ``(num_samples, horizon_steps, 2)``, ``u_0 .. u_{T-1}``.
        dt_secs: step length, > 0.
        propagation: only ``"mean"`` (random-member schemes need the core's RNG).

    Returns:
        ``(states, disagreement)``: ``(num_samples, horizon_steps + 1, 6)`` with
        ``states[:, 0] = start_state``, and ``(num_samples, horizon_steps)``.
    """
    if propagation != "mean":
        raise ConfigError(
            f"propagation: the torch reference supports only 'mean', got {propagation!r}"
        )
    if isinstance(dt_secs, bool) or not isinstance(dt_secs, Real):
        raise ConfigError(f"dt_secs: expected a number, got {dt_secs!r}")
    if not (math.isfinite(dt_secs) and dt_secs > 0):
        raise ConfigError(f"dt_secs: must be finite and > 0, got {dt_secs}")
    dt_secs = float(dt_secs)
    like = model.input_std
    start = _as_tensor(start_state, name="start_state", shape=(STATE_DIM,), like=like)
    past_states_tensor = _as_tensor(
        past_states, name="past_states", shape=(None, STATE_DIM), like=like
    )
    past_actions_tensor = _as_tensor(
        past_actions, name="past_actions", shape=(None, ACTION_DIM), like=like
    )
    if past_states_tensor.shape[0] != past_actions_tensor.shape[0]:
        raise ShapeError(
            f"past_actions: expected ({past_states_tensor.shape[0]}, {ACTION_DIM}) to match "
            f"past_states, got {tuple(past_actions_tensor.shape)}"
        )
    controls_tensor = _as_tensor(
        controls, name="controls", shape=(None, None, ACTION_DIM), like=like
    )
    num_samples, horizon_steps, _ = controls_tensor.shape
    if num_samples == 0 or horizon_steps == 0:
        raise ShapeError(
            f"controls: expected (num_samples >= 1, horizon_steps >= 1, 2), "
            f"got {tuple(controls_tensor.shape)}"
        )

    history_steps = model.history_steps
    window = _initial_window(
        start_state=start,
        past_states=past_states_tensor,
        past_actions=past_actions_tensor,
        first_controls=controls_tensor[:, 0],
        history_steps=history_steps,
    )
    x_m = start[0].expand(num_samples)
    y_m = start[1].expand(num_samples)
    yaw_rad = start[2].expand(num_samples)
    states = [start.expand(num_samples, STATE_DIM)]
    disagreement = []
    for step in range(horizon_steps):
        if step > 0:
            newest = torch.cat([states[-1][:, _VELOCITIES], controls_tensor[:, step]], dim=1)
            window = torch.cat([window[:, 1:], newest.unsqueeze(1)], dim=1)
        raw_inputs = window.reshape(num_samples, history_steps * STEP_FEATURES)
        mu_net, log_std_net = model(model.normalise(raw_inputs))  # (E, K, 3) each
        disagreement.append(jensen_renyi_divergence(mu_net, torch.exp(2.0 * log_std_net)))
        member_velocity = (
            window[:, -1, :PREDICTED_DIM] + mu_net * model.output_std + model.output_mean
        )
        velocity = member_velocity.mean(0)  # (K, 3)
        vx_mps, vy_mps, yaw_rate_radps = velocity.unbind(1)
        yaw_rad = yaw_rad + yaw_rate_radps * dt_secs
        cos_yaw, sin_yaw = torch.cos(yaw_rad), torch.sin(yaw_rad)
        x_m = x_m + (vx_mps * cos_yaw - vy_mps * sin_yaw) * dt_secs
        y_m = y_m + (vx_mps * sin_yaw + vy_mps * cos_yaw) * dt_secs
        states.append(torch.stack([x_m, y_m, yaw_rad, vx_mps, vy_mps, yaw_rate_radps], dim=1))
    return torch.stack(states, dim=1), torch.stack(disagreement, dim=1)
