"""PENN training benchmark: throughput and time to train, against a plain torch baseline.

Kim et al.'s default ensemble (5 members, 20-40-80-120-40-6 ReLU, history 4), batch
256, on synthetic driving episodes (a noisy dynamic-bicycle-like toy; the numbers are
about speed, not accuracy). Reports, in one process:

- ``safenav``: :func:`safenav.dynamics.training.train_penn` (all members in one batched
  matmul, per-member bootstrap, held-out NLL each epoch);
- ``baseline``: the textbook loop, five independent ``nn.Sequential`` MLPs, each with
  its own Adam and ``nn.GaussianNLLLoss``, stepped one after the other on the same
  batch size (no evaluation);

as samples/s (training samples per second, every member seeing each once per epoch)
and the ratio. Run: ``python benches/bench_training.py --samples 100000 --epochs 5``.

``--default-data`` also times what ``safenav dynamics collect --policy random`` then
``safenav dynamics train`` do with their defaults: 10 random-command episodes of 200
steps on ``open_ground`` (seed 0), 20 % of the episodes held out, the default
``TrainingConfig`` (100 epochs at most, patience 10) on the default PENN; and, with
``--sim-steps N``, the same training on N transitions (the learning curve's budget).
"""

from __future__ import annotations

import argparse
import itertools
import time

import numpy as np
import torch
from torch import nn

from machine import print_machine
from safenav.dynamics.data import Episode, TransitionDataset, build_transitions
from safenav.dynamics.penn import PENN
from safenav.dynamics.training import TrainingConfig, evaluate_one_step, train_penn

DT_SECS = 0.1


def synthetic_episodes(*, num_episodes: int, steps_per_episode: int, seed: int) -> list[Episode]:
    """Piecewise-constant random commands through a first-order speed lag and a
    bicycle yaw rate with lag and slip, plus Gaussian noise; vectorised over episodes."""
    rng = np.random.default_rng(seed)
    shape = (num_episodes, steps_per_episode)
    hold = 10  # commands change every second
    steer = np.repeat(
        rng.uniform(-0.5, 0.5, (num_episodes, steps_per_episode // hold + 1)), hold, 1
    )
    speed = np.repeat(
        rng.uniform(0.0, 12.0, (num_episodes, steps_per_episode // hold + 1)), hold, 1
    )
    actions = np.stack([steer[:, : shape[1]], speed[:, : shape[1]]], axis=-1)
    states = np.zeros((num_episodes, steps_per_episode + 1, 6))
    wheelbase_m, speed_lag_secs, yaw_lag_secs = 2.0, 0.8, 0.3
    for t in range(steps_per_episode):
        vx, vy, yaw_rate = (states[:, t, i] for i in (3, 4, 5))
        steer_t, speed_t = actions[:, t, 0], actions[:, t, 1]
        vx_next = vx + (speed_t - vx) * DT_SECS / speed_lag_secs
        yaw_target = vx * np.tan(steer_t) / wheelbase_m
        yaw_next = yaw_rate + (yaw_target - yaw_rate) * DT_SECS / yaw_lag_secs
        vy_next = 0.9 * vy + 0.02 * vx * yaw_rate
        noise = rng.normal(0.0, [0.05, 0.02, 0.02], (num_episodes, 3))
        states[:, t + 1, 3:] = np.stack([vx_next, vy_next, yaw_next], axis=1) + noise
        yaw = states[:, t, 2] + states[:, t + 1, 5] * DT_SECS
        states[:, t + 1, 2] = yaw
        states[:, t + 1, 0] = states[:, t, 0] + states[:, t + 1, 3] * np.cos(yaw) * DT_SECS
        states[:, t + 1, 1] = states[:, t, 1] + states[:, t + 1, 3] * np.sin(yaw) * DT_SECS
    return [
        Episode(states[index], actions[index], DT_SECS, f"synthetic-{seed}-{index}")
        for index in range(num_episodes)
    ]


def baseline_seconds_per_epoch(
    data: TransitionDataset, *, epochs: int, batch_size: int, seed: int
) -> float:
    """Five plain MLPs trained one after the other (Kim et al.'s code trains members in
    a Python loop); normalisation by the same z-scores, no evaluation."""
    torch.manual_seed(seed)
    inputs = torch.from_numpy(data.inputs)
    inputs = (inputs - inputs.mean(0)) / inputs.std(0).clamp_min(1e-6)
    targets = torch.from_numpy(data.targets)
    sizes = (inputs.shape[1], 40, 80, 120, 40)
    members = []
    for _ in range(5):
        layers: list[nn.Module] = []
        for width_in, width_out in itertools.pairwise(sizes):
            layers += [nn.Linear(width_in, width_out), nn.ReLU()]
        layers.append(nn.Linear(sizes[-1], 6))
        network = nn.Sequential(*layers)
        members.append((network, torch.optim.Adam(network.parameters(), lr=1e-3)))
    loss_function = nn.GaussianNLLLoss()
    start = time.perf_counter()
    for _ in range(epochs):
        for network, optimiser in members:
            order = torch.randint(len(data), (len(data),))
            for begin in range(0, len(data), batch_size):
                batch = order[begin : begin + batch_size]
                output = network(inputs[batch])
                log_std = output[:, 3:].clamp(-20.0, 1.0)
                loss = loss_function(output[:, :3], targets[batch], torch.exp(2.0 * log_std))
                optimiser.zero_grad(set_to_none=True)
                loss.backward()
                optimiser.step()
    return (time.perf_counter() - start) / epochs


def parse_arguments() -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--samples", type=int, default=100_000, help="training samples")
    parser.add_argument("--epochs", type=int, default=5, help="epochs of the timed run")
    parser.add_argument("--batch-size", type=int, default=256)
    parser.add_argument("--baseline-epochs", type=int, default=1)
    parser.add_argument("--threads", type=int, default=None, help="torch.set_num_threads")
    parser.add_argument("--device", default="cpu", help="torch device for safenav (cpu, cuda)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--default-data", action="store_true", help="also time the CLI's default training"
    )
    parser.add_argument("--sim-steps", type=int, default=None, help="and on N transitions")
    parser.add_argument("--skip-synthetic", action="store_true", help="only the sim timings")
    return parser.parse_args()


def time_default_training(*, budget_steps: int | None, device: str) -> None:
    """``safenav dynamics train``'s defaults on simulator data (see the module docs)."""
    from safenav.dynamics.data import split_episodes
    from safenav.workflows.dynamics_collection import RandomPolicy, collect_episodes, collect_steps

    start = time.perf_counter()
    if budget_steps is None:
        episodes = collect_episodes(RandomPolicy(), num_episodes=10, steps_per_episode=200, seed=0)
        label = "default data (10 x 200 random steps)"
    else:
        episodes = collect_steps(
            RandomPolicy(), budget_steps=budget_steps, steps_per_episode=150, seed=0
        )
        label = f"{budget_steps} random transitions"
    collect_secs = time.perf_counter() - start
    train, held_out = split_episodes(episodes, held_out_fraction=0.2, seed=0)
    train_data, held_out_data = build_transitions(train), build_transitions(held_out)
    config = TrainingConfig(device=device, progress=False)
    result = train_penn(PENN(), train_data, held_out=held_out_data, config=config)
    epochs = len(result.train_loss)
    print(
        f"{label}: {len(train_data)} training samples (collected in {collect_secs:.1f} s); "
        f"default config trained {epochs} epochs (best {result.best_epoch}, "
        f"early stop {result.stopped_early}) in {result.duration_secs:.1f} s = "
        f"{len(train_data) * epochs / result.duration_secs:.0f} samples/s incl. held-out NLL; "
        f"held-out NLL {result.held_out_nll[result.best_epoch]:.3f}"
    )


def main() -> None:
    print_machine()
    arguments = parse_arguments()
    if arguments.threads is not None:
        torch.set_num_threads(arguments.threads)
    if arguments.default_data:
        time_default_training(budget_steps=None, device=arguments.device)
    if arguments.sim_steps is not None:
        time_default_training(budget_steps=arguments.sim_steps, device=arguments.device)
    if arguments.skip_synthetic:
        return
    history_steps, steps_per_episode = 4, 1000
    num_episodes = -(-arguments.samples // (steps_per_episode - history_steps + 1))
    episodes = synthetic_episodes(
        num_episodes=num_episodes + 2, steps_per_episode=steps_per_episode, seed=arguments.seed
    )
    train = build_transitions(episodes[:num_episodes], history_steps=history_steps)
    held_out = build_transitions(episodes[num_episodes:], history_steps=history_steps)
    print(
        f"data: {len(train)} training samples ({num_episodes} episodes), {len(held_out)} "
        f"held out; batch {arguments.batch_size}; torch {torch.__version__}, "
        f"{torch.get_num_threads()} threads, safenav on {arguments.device}"
    )

    config = TrainingConfig(
        epochs=arguments.epochs,
        batch_size=arguments.batch_size,
        patience=None,
        seed=arguments.seed,
        device=arguments.device,
        progress=False,
    )
    result = train_penn(PENN(), train, held_out=held_out, config=config)
    seconds_per_epoch = result.duration_secs / arguments.epochs
    baseline_per_epoch = baseline_seconds_per_epoch(
        train,
        epochs=arguments.baseline_epochs,
        batch_size=arguments.batch_size,
        seed=arguments.seed,
    )
    metrics = evaluate_one_step(result.model, held_out)
    print(
        f"safenav  train_penn: {len(train) / seconds_per_epoch:10.0f} samples/s "
        f"({seconds_per_epoch:.2f} s/epoch incl. held-out NLL; {arguments.epochs} epochs in "
        f"{result.duration_secs:.1f} s)"
    )
    print(
        f"baseline 5 x nn.Sequential loop: {len(train) / baseline_per_epoch:10.0f} samples/s "
        f"({baseline_per_epoch:.2f} s/epoch)"
    )
    print(f"speed-up over the baseline: {baseline_per_epoch / seconds_per_epoch:.2f}x")
    print(
        f"after {arguments.epochs} epochs: held-out one-step RMSE "
        f"{np.array2string(metrics.rmse, precision=4)}, NLL {metrics.nll:.3f}, "
        f"mean JRD {metrics.mean_jrd:.4f}"
    )


if __name__ == "__main__":
    main()
