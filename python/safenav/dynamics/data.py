"""Driving logs as episodes, and the (history -> next velocities) samples PENN trains on.

numpy only: building and checking data needs no torch.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from numbers import Integral, Real
from typing import Any

import numpy as np
import numpy.typing as npt

from safenav.errors import ConfigError, InvalidValueError, ShapeError

__all__ = [
    "ACTION_COLUMNS",
    "STATE_COLUMNS",
    "Episode",
    "TransitionDataset",
    "build_transitions",
    "split_episodes",
]

STATE_COLUMNS = ("x_m", "y_m", "yaw_rad", "vx_mps", "vy_mps", "yaw_rate_radps")
ACTION_COLUMNS = ("steer_rad", "speed_cmd_mps")
_VELOCITIES = slice(3, 6)


def _finite_rows(array: npt.NDArray[np.float64], *, what: str, columns: Sequence[str]) -> None:
    bad = ~np.isfinite(array)
    if bad.any():
        row, column = (int(index[0]) for index in np.nonzero(bad))
        raise InvalidValueError(
            f"{what} row {row}: {columns[column]} is {array[row, column]} (must be finite)"
        )


@dataclass(frozen=True, eq=False)
class Episode:
    """One driving log at a fixed step.

    Args:
        states: ``(num_steps + 1, 6)``, ``[x_m, y_m, yaw_rad, vx_mps, vy_mps,
            yaw_rate_radps]`` (velocities in the body frame); ``states[t + 1]`` follows
            ``actions[t]``.
        actions: ``(num_steps, 2)``, ``[steer_rad, speed_cmd_mps]``.
        dt_secs: the step, > 0.
        name: names the episode in error messages and reports.

    The arrays are stored as read-only float64 copies; equality is identity.
    """

    states: npt.NDArray[np.float64]
    actions: npt.NDArray[np.float64]
    dt_secs: float
    name: str = field(default="episode")

    def __post_init__(self) -> None:
        label = f"episode {self.name!r}"
        states = _as_matrix(self.states, what=f"{label}: states", columns=len(STATE_COLUMNS))
        actions = _as_matrix(self.actions, what=f"{label}: actions", columns=len(ACTION_COLUMNS))
        if actions.shape[0] < 1 or states.shape[0] != actions.shape[0] + 1:
            raise ShapeError(
                f"{label}: expected states (num_steps + 1, 6) for actions (num_steps, 2) "
                f"with num_steps >= 1, got states {states.shape} and actions {actions.shape}"
            )
        _finite_rows(states, what=f"{label}: states", columns=STATE_COLUMNS)
        _finite_rows(actions, what=f"{label}: actions", columns=ACTION_COLUMNS)
        if isinstance(self.dt_secs, bool) or not isinstance(self.dt_secs, Real):
            raise ConfigError(f"{label}: dt_secs: expected a number, got {self.dt_secs!r}")
        if not (math.isfinite(self.dt_secs) and self.dt_secs > 0):
            raise InvalidValueError(f"{label}: dt_secs must be finite and > 0, got {self.dt_secs}")
        states.flags.writeable = False
        actions.flags.writeable = False
        object.__setattr__(self, "states", states)
        object.__setattr__(self, "actions", actions)
        object.__setattr__(self, "dt_secs", float(self.dt_secs))
        object.__setattr__(self, "name", str(self.name))

    @property
    def num_steps(self) -> int:
        """Number of actions (transitions) in the log."""
        return int(self.actions.shape[0])

    @classmethod
    def from_recording(cls, recording: Any) -> Episode:
        """A simulator recording (`safenav.sim.RecordedEpisode`: its `states`, applied
        `actions`, `dt_secs`, `scenario_name` and `seed`) as an episode, its states as
        recorded (the centre of mass; `safenav.vehicle.rear_axle_states` gives the
        controller's rear-axle frame, which the PENN's data collection uses)."""
        return cls(
            states=recording.states.astype(np.float64),
            actions=recording.actions.astype(np.float64),
            dt_secs=recording.dt_secs,
            name=f"{recording.scenario_name}-seed{recording.seed}",
        )


def _as_matrix(value: Any, *, what: str, columns: int) -> npt.NDArray[np.float64]:
    try:
        array = np.array(value, dtype=np.float64, copy=True)
    except (TypeError, ValueError) as error:
        raise ShapeError(f"{what}: expected a float array ({error})") from None
    if array.ndim != 2 or array.shape[1] != columns:
        raise ShapeError(f"{what}: expected shape (N, {columns}), got {array.shape}")
    return array


@dataclass(frozen=True, eq=False)
class TransitionDataset:
    """Samples in PENN's raw input layout.

    Attributes:
        inputs: ``(num_samples, history_steps * 5)`` float32, ``history_steps`` steps of
            ``[vx_mps, vy_mps, yaw_rate_radps, steer_rad, speed_cmd_mps]`` oldest first;
            the newest step is the state at ``t`` with the action taken at ``t``.
        targets: ``(num_samples, 3)`` float32, the velocities at ``t + 1``.
        episode_index: ``(num_samples,)`` int64, index into ``episode_names``.
        step_index: ``(num_samples,)`` int64, ``t`` within the episode.
        history_steps: steps of history per sample.
        dt_secs: the common step of every episode.
        episode_names: the source episodes, in order.
    """

    inputs: npt.NDArray[np.float32]
    targets: npt.NDArray[np.float32]
    episode_index: npt.NDArray[np.int64]
    step_index: npt.NDArray[np.int64]
    history_steps: int
    dt_secs: float
    episode_names: tuple[str, ...]

    def __len__(self) -> int:
        return int(self.inputs.shape[0])

    def subset(self, mask: npt.NDArray[Any]) -> TransitionDataset:
        """The samples `mask` selects (a `(num_samples,)` bool mask or an index array),
        with their episode and step indices."""
        return replace(
            self,
            inputs=np.ascontiguousarray(self.inputs[mask]),
            targets=np.ascontiguousarray(self.targets[mask]),
            episode_index=self.episode_index[mask],
            step_index=self.step_index[mask],
        )


def _history_windows(episode: Episode, history_steps: int) -> npt.NDArray[np.float64]:
    """``(num_steps - history_steps + 1, history_steps * 5)``; empty when too short."""
    features = np.concatenate([episode.states[:-1, _VELOCITIES], episode.actions], axis=1)
    if episode.num_steps < history_steps:
        return np.zeros((0, history_steps * features.shape[1]))
    windows = np.lib.stride_tricks.sliding_window_view(features, history_steps, axis=0)
    # (N, 5, H) -> (N, H, 5): oldest step first, features within a step.
    return windows.transpose(0, 2, 1).reshape(windows.shape[0], -1)


def build_transitions(episodes: Sequence[Episode], *, history_steps: int = 4) -> TransitionDataset:
    """Every full-history sample of every episode, in episode then time order.

    An episode of ``num_steps`` actions gives ``num_steps - history_steps + 1`` samples
    (none when it is shorter than the history; no padding is invented). All episodes
    must share one ``dt_secs``: the model learns a fixed-step map.

    Raises:
        ConfigError: no episodes, a non-``Episode`` entry, a bad ``history_steps``,
            different steps, or no sample at all.
    """
    if isinstance(history_steps, bool) or not isinstance(history_steps, Integral):
        raise ConfigError(f"history_steps: expected an integer, got {history_steps!r}")
    if history_steps < 1:
        raise ConfigError(f"history_steps: must be >= 1, got {history_steps}")
    history_steps = int(history_steps)
    episodes = list(episodes)
    if not episodes:
        raise ConfigError("episodes: expected at least one episode")
    for index, episode in enumerate(episodes):
        if not isinstance(episode, Episode):
            raise ConfigError(f"episodes[{index}]: expected an Episode, got {type(episode)}")
    dt_secs = episodes[0].dt_secs
    for episode in episodes[1:]:
        if not math.isclose(episode.dt_secs, dt_secs, rel_tol=1e-9, abs_tol=0.0):
            raise ConfigError(
                f"episode {episode.name!r}: dt_secs {episode.dt_secs} differs from "
                f"{dt_secs} of episode {episodes[0].name!r}; one dataset has one step"
            )
    inputs, targets, episode_index, step_index = [], [], [], []
    for index, episode in enumerate(episodes):
        windows = _history_windows(episode, history_steps)
        count = windows.shape[0]
        inputs.append(windows)
        targets.append(episode.states[history_steps : history_steps + count, _VELOCITIES])
        episode_index.append(np.full(count, index, dtype=np.int64))
        step_index.append(np.arange(history_steps - 1, history_steps - 1 + count, dtype=np.int64))
    dataset = TransitionDataset(
        inputs=np.ascontiguousarray(np.concatenate(inputs), dtype=np.float32),
        targets=np.ascontiguousarray(np.concatenate(targets), dtype=np.float32),
        episode_index=np.concatenate(episode_index),
        step_index=np.concatenate(step_index),
        history_steps=history_steps,
        dt_secs=dt_secs,
        episode_names=tuple(episode.name for episode in episodes),
    )
    if len(dataset) == 0:
        raise ConfigError(f"episodes: no episode has the {history_steps} steps one sample needs")
    return dataset


def split_episodes(
    episodes: Sequence[Episode], *, held_out_fraction: float = 0.2, seed: int = 0
) -> tuple[list[Episode], list[Episode]]:
    """Splits whole episodes (never samples of one episode) into (train, held_out).

    ``round(held_out_fraction * len(episodes))`` episodes, at least one when the
    fraction is > 0, are drawn without replacement with ``seed``; both parts keep the
    original order. At least one episode stays in the training part.
    """
    episodes = list(episodes)
    if isinstance(held_out_fraction, bool) or not isinstance(held_out_fraction, Real):
        raise ConfigError(f"held_out_fraction: expected a number, got {held_out_fraction!r}")
    if not 0.0 <= float(held_out_fraction) < 1.0:
        raise ConfigError(f"held_out_fraction: must be in [0, 1), got {held_out_fraction}")
    count = round(float(held_out_fraction) * len(episodes))
    if held_out_fraction > 0:
        count = max(count, 1)
    if count >= len(episodes):
        raise ConfigError(
            f"episodes: {len(episodes)} episode(s) cannot give {count} held-out episode(s) "
            "and keep one for training"
        )
    chosen = set(np.random.default_rng(seed).choice(len(episodes), size=count, replace=False))
    train = [episode for index, episode in enumerate(episodes) if index not in chosen]
    held_out = [episode for index, episode in enumerate(episodes) if index in chosen]
    return train, held_out
