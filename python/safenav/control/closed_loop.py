"""Closed-loop driving of a `Controller` against a plant model, for demos and tests
until the simulator exists: the plant is a separately parameterised kinematic
bicycle with process noise, so the controller never sees its own model."""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from safenav._conv import FloatArray
from safenav.control.controller import CommandInfo, Controller
from safenav.dynamics.kinematic import KinematicBicycle
from safenav.errors import ConfigError
from safenav.scenarios import Scenario


@dataclass
class DriveLog:
    """What a closed-loop drive produced: `states` `(steps + 1, 6)`, `commands`
    `(steps, 2)`, per-step `command_secs`, `track` and `stable` costmap values under
    the reference point, and the last `CommandInfo`."""

    states: FloatArray
    commands: FloatArray
    command_secs: FloatArray
    track: FloatArray
    stable: FloatArray
    reached_goal: bool
    infeasible_steps: int
    last_info: CommandInfo | None = None
    snapshots: list[tuple[int, FloatArray, FloatArray]] = field(default_factory=list)
    """`(step, sampled states (m, T+1, 6), optimal trajectory (T+1, 6))` at a few steps."""


def run_closed_loop(
    controller: Controller,
    scenario: Scenario,
    *,
    plant: KinematicBicycle | None = None,
    max_steps: int = 250,
    goal_tolerance_m: float = 3.0,
    process_noise_std: tuple[float, float] = (0.02, 0.05),
    seed: int = 0,
    snapshot_every: int = 0,
    snapshot_samples: int = 64,
) -> DriveLog:
    """Drives from `scenario.start_state` along its reference path for at most
    `max_steps` control cycles of the controller's `dt_secs`, stopping within
    `goal_tolerance_m` of the goal or once past its end along the path.
    `process_noise_std` perturbs the plant's `(yaw_rad, vx_mps)` each step."""
    if max_steps < 1:
        raise ConfigError(f"max_steps: must be >= 1, got {max_steps}")
    plant = plant or KinematicBicycle(
        wheelbase_m=2.7, max_steer_rad=0.55, speed_time_constant_secs=0.7
    )
    dt = controller.config.dt_secs
    rng = np.random.default_rng(seed)
    controller.set_costmap(scenario.costmap)
    controller.set_reference_path(scenario.reference_path)
    state = scenario.start_state.astype(np.float32).copy()
    states, commands, secs = [state.copy()], [], []
    infeasible = 0
    reached = False
    snapshots: list[tuple[int, FloatArray, FloatArray]] = []
    for step in range(max_steps):
        begin = time.perf_counter()
        command = controller.command(state)
        secs.append(time.perf_counter() - begin)
        info = controller.last_info
        assert info is not None
        infeasible += not info.feasible
        if snapshot_every and step % snapshot_every == 0:
            sampled, _ = controller.sampled_rollouts(snapshot_samples)
            snapshots.append((step, sampled, info.optimal_trajectory))
        next_states, _ = plant.rollout(state, command[None, None, :], dt_secs=dt)
        state = next_states[0, 1].copy()
        state[2] += rng.normal(0.0, process_noise_std[0])
        state[3] = max(0.0, state[3] + rng.normal(0.0, process_noise_std[1]))
        states.append(state.copy())
        commands.append(command)
        if _reached(scenario.reference_path, state[:2], goal_tolerance_m):
            reached = True
            break
    trajectory = np.asarray(states, np.float32)
    # Costmap values under the middle of the car (1.35 m ahead of the rear axle).
    heading = trajectory[:, 2]
    centre = trajectory[:, :2] + 1.35 * np.stack([np.cos(heading), np.sin(heading)], axis=1)
    samples = scenario.costmap.sample(centre)
    names = scenario.costmap.layer_names
    zeros = np.zeros(len(trajectory), np.float32)
    return DriveLog(
        states=trajectory,
        commands=np.asarray(commands, np.float32),
        command_secs=np.asarray(secs),
        track=samples[:, names.index("track")] if "track" in names else zeros,
        stable=samples[:, names.index("stable")] if "stable" in names else zeros,
        reached_goal=reached,
        infeasible_steps=infeasible,
        last_info=controller.last_info,
        snapshots=snapshots,
    )


def _reached(path: FloatArray, xy: FloatArray, tolerance_m: float) -> bool:
    """Within `tolerance_m` of the goal, or projected within it of the path's end
    (a car passing the goal off-centre at speed still finished the course)."""
    if np.hypot(*(xy - path[-1])) < tolerance_m:
        return True
    a, b = path[:-1], path[1:]
    d = b - a
    length = np.hypot(d[:, 0], d[:, 1])
    s = np.clip(np.einsum("ij,ij->i", xy - a, d) / np.maximum(length**2, 1e-12), 0.0, 1.0)
    nearest = a + s[:, None] * d
    i = int(np.argmin(np.hypot(*(nearest - xy).T)))
    arc = float(length[:i].sum() + s[i] * length[i])
    return arc >= float(length.sum()) - tolerance_m
