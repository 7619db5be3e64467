"""Independent cross-check of safenav's PENN training: the same simulator data, the same
held-out set, three implementations.

- ``safenav``: :func:`safenav.dynamics.training.train_penn` (Kim et al.'s 40-80-120-40
  default, and a PETS-sized 4 x 200 variant);
- ``mbrl``: facebookresearch's mbrl-lib 0.2.0, ``mbrl.models.GaussianMLP`` (ensemble of
  5, 4 x 200, learned log-variance bounds) wrapped in ``OneDTransitionRewardModel``
  (input normalisation, delta targets) and trained by its ``ModelTrainer`` with a
  ``BootstrapIterator`` (its PETS recipe). mbrl-lib is not a safenav dependency: point
  ``--mbrl-path`` at a throw-away install, and a row records why when it fails. Its
  pins do not import on Python 3.11: hydra-core 1.0.3 fails at ``import hydra`` with
  "ValueError: mutable default <class 'hydra.conf.JobConf.JobConfig.OverrideDirname'>
  for field override_dirname is not allowed: use default_factory". What works (the
  models need no gym): ``pip download mbrl==0.2.0 --no-deps``, unzip the wheel into
  ``/tmp/mbrl-target2``, then ``pip install --no-deps --target /tmp/mbrl-target2
  hydra-core==1.3.2 omegaconf==2.3.0 antlr4-python3-runtime==4.9.3 PyYAML termcolor``;
- ``plain``: five ``nn.Sequential`` Gaussian MLPs written here, ``nn.GaussianNLLLoss``,
  per-member bootstrap, z-scored inputs and residual targets, best epoch by validation
  NLL.

Each model is scored by one evaluator written here for all three (no safenav evaluation
code): one-step RMSE of the members' mean, the equal-weight Gaussian-mixture NLL (raw
units, summed over vx, vy, yaw rate), the mean JRD (raw units; JRD is invariant to a
linear rescaling of the outputs), and the 30-step open-loop RMSE with the members'
mean fed back (windows every 10 steps), overall and on the aggressive part (samples /
window starts with vx >= 8 m/s or |vx * yaw_rate| >= 3 m/s^2). For safenav's model the
rollout is also run by the Rust ``evaluate_multi_step`` and the two must agree.

Run: ``nice -n 10 python benches/crosscheck_penn.py --mbrl-path /tmp/mbrl-target2
--out results/dynamics/crosscheck.csv``.
"""

from __future__ import annotations

import argparse
import csv
import io
import itertools
import math
import sys
import time
import traceback
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from safenav.dynamics.data import Episode, TransitionDataset, build_transitions, split_episodes
from safenav.dynamics.jrd import jensen_renyi_divergence
from safenav.dynamics.penn import PENN
from safenav.dynamics.training import TrainingConfig, evaluate_multi_step, train_penn
from safenav.io import atomic_write
from safenav.workflows.dynamics_collection import RandomPolicy, collect_steps
from safenav.workflows.dynamics_experiments import held_out_episodes

HISTORY = 4
HORIZON = 30
STRIDE = 10
#: (raw inputs (B, 20) float32) -> (mean, std), each (E, B, 3), raw next velocities.
Predict = Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]]


def aggressive(velocities: np.ndarray) -> np.ndarray:
    vx, yaw_rate = velocities[:, 0], velocities[:, 2]
    return (vx >= 8.0) | (np.abs(vx * yaw_rate) >= 3.0)


# --- one evaluator for every implementation --------------------------------------------


def one_step(predict: Predict, data: TransitionDataset, mask: np.ndarray) -> dict[str, float]:
    mean, std = (v.astype(np.float64) for v in predict(data.inputs[mask]))
    target = data.targets[mask].astype(np.float64)
    rmse = np.sqrt(((mean.mean(0) - target) ** 2).mean(0))
    log_density = -0.5 * (
        ((target - mean) / std) ** 2 + 2.0 * np.log(std) + math.log(2.0 * math.pi)
    ).sum(-1)
    peak = log_density.max(0)
    log_mixture = peak + np.log(np.exp(log_density - peak).mean(0))
    jrd = jensen_renyi_divergence(mean.astype(np.float32), (std**2).astype(np.float32))
    return {
        "rmse1_vx": rmse[0],
        "rmse1_vy": rmse[1],
        "rmse1_yaw_rate": rmse[2],
        "nll": float(-log_mixture.mean()),
        "jrd": float(np.asarray(jrd, np.float64).mean()),
    }


def open_loop(predict: Predict, episodes: list[Episode]) -> dict[str, np.ndarray]:
    """Squared errors ``(windows, 30, 3)`` and aggressive-start flags, all windows of
    every episode rolled out together (members' mean fed back)."""
    histories, actions, logged, flags = [], [], [], []
    for episode in episodes:
        features = np.concatenate([episode.states[:-1, 3:6], episode.actions], axis=1)
        for start in range(HISTORY - 1, episode.num_steps - HORIZON + 1, STRIDE):
            histories.append(features[start - HISTORY + 1 : start + 1].copy())
            actions.append(episode.actions[start : start + HORIZON])
            logged.append(episode.states[start + 1 : start + HORIZON + 1, 3:6])
            flags.append(aggressive(episode.states[start : start + 1, 3:6])[0])
    history = np.stack(histories)  # (W, H, 5); the newest step's action is a_start
    actions_arr, logged_arr = np.stack(actions), np.stack(logged)
    predicted = np.zeros_like(logged_arr)
    for step in range(HORIZON):
        mean, _ = predict(history.reshape(len(history), -1).astype(np.float32))
        velocity = mean.astype(np.float64).mean(0)
        predicted[:, step] = velocity
        if step + 1 < HORIZON:
            new = np.concatenate([velocity, actions_arr[:, step + 1]], axis=1)[:, None]
            history = np.concatenate([history[:, 1:], new], axis=1)
    return {"squared": (predicted - logged_arr) ** 2, "aggressive": np.array(flags)}


def score(predict: Predict, held_out: list[Episode]) -> dict[str, float]:
    data = build_transitions(held_out, history_steps=HISTORY)
    everything = np.ones(len(data), bool)
    hard = aggressive(data.inputs[:, -5:-2])
    metrics = one_step(predict, data, everything)
    metrics.update({f"aggr_{k}": v for k, v in one_step(predict, data, hard).items()})
    rollout = open_loop(predict, held_out)
    for label, select in (("", slice(None)), ("aggr_", rollout["aggressive"])):
        rmse = np.sqrt(rollout["squared"][select].mean((0, 1)))
        for name, value in zip(("vx", "vy", "yaw_rate"), rmse, strict=True):
            metrics[f"{label}rmse30_{name}"] = float(value)
    metrics["windows"] = float(len(rollout["aggressive"]))
    metrics["aggr_windows"] = float(rollout["aggressive"].sum())
    return metrics


# --- implementations --------------------------------------------------------------------


def train_safenav(
    train: list[Episode], val: list[Episode], *, hidden: tuple[int, ...], args: Any
) -> tuple[Predict, dict[str, Any], PENN]:
    config = TrainingConfig(
        epochs=args.epochs, patience=args.patience, seed=args.seed, progress=False, device="cpu"
    )
    result = train_penn(
        PENN(hidden_sizes=hidden),
        build_transitions(train),
        held_out=build_transitions(val),
        config=config,
    )
    model = result.model

    def predict(inputs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        with torch.no_grad():
            mean, std = model.predict(torch.from_numpy(inputs))
        return mean.numpy(), std.numpy()

    info = {
        "epochs_run": len(result.train_loss),
        "best_epoch": result.best_epoch,
        "train_secs": result.duration_secs,
    }
    return predict, info, model


def train_plain(
    train: list[Episode], val: list[Episode], *, args: Any
) -> tuple[Predict, dict[str, Any]]:
    """Five independent MLPs (40-80-120-40 ReLU), nn.GaussianNLLLoss on z-scored
    residuals, a bootstrap resample each, Adam; the epoch with the best validation
    mixture NLL is kept."""
    torch.manual_seed(args.seed)
    rng = np.random.default_rng(args.seed)
    tr, va = build_transitions(train), build_transitions(val)
    x, y = tr.inputs.astype(np.float64), (tr.targets - tr.inputs[:, -5:-2]).astype(np.float64)
    x_mean, x_std = x.mean(0), np.where(x.std(0) > 1e-6, x.std(0), 1.0)
    y_mean, y_std = y.mean(0), np.where(y.std(0) > 1e-6, y.std(0), 1.0)
    xs = torch.tensor((x - x_mean) / x_std, dtype=torch.float32)
    ys = torch.tensor((y - y_mean) / y_std, dtype=torch.float32)
    members = []
    for _ in range(5):
        layers: list[nn.Module] = []
        sizes = (x.shape[1], 40, 80, 120, 40)
        for a, b in itertools.pairwise(sizes):
            layers += [nn.Linear(a, b), nn.ReLU()]
        layers.append(nn.Linear(sizes[-1], 6))
        members.append(nn.Sequential(*layers))
    optimisers = [torch.optim.Adam(m.parameters(), lr=1e-3) for m in members]
    loss_fn = nn.GaussianNLLLoss()
    boot = [torch.from_numpy(rng.integers(0, len(xs), len(xs))) for _ in members]

    def predict_with(nets: list[nn.Module], inputs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        z = torch.tensor((inputs - x_mean) / x_std, dtype=torch.float32)
        with torch.no_grad():
            out = torch.stack([net(z) for net in nets]).double().numpy()
        log_std = np.clip(out[..., 3:], -10.0, 2.0)
        mean = inputs[None, :, -5:-2] + out[..., :3] * y_std + y_mean
        return mean, np.exp(log_std) * y_std

    start = time.perf_counter()
    best, best_nll, best_epoch, waited = None, math.inf, 0, 0
    epoch = 0
    for epoch in range(args.epochs):
        for net, opt, indices in zip(members, optimisers, boot, strict=True):
            order = indices[torch.randperm(len(indices))]
            for begin in range(0, len(order), 256):
                batch = order[begin : begin + 256]
                out = net(xs[batch])
                variance = torch.exp(2.0 * out[:, 3:].clamp(-10.0, 2.0))
                loss = loss_fn(out[:, :3], ys[batch], variance)
                opt.zero_grad()
                loss.backward()
                opt.step()
        prediction = predict_with(members, va.inputs.astype(np.float64))
        nll = one_step(lambda _, p=prediction: p, va, np.ones(len(va), bool))["nll"]
        if nll < best_nll:
            best_nll, best_epoch, waited = nll, epoch, 0
            best = [{k: v.clone() for k, v in m.state_dict().items()} for m in members]
        else:
            waited += 1
            if waited >= args.patience:
                break
    duration = time.perf_counter() - start
    assert best is not None
    for net, state in zip(members, best, strict=True):
        net.load_state_dict(state)

    def predict(inputs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return predict_with(members, inputs.astype(np.float64))

    return predict, {"epochs_run": epoch + 1, "best_epoch": best_epoch, "train_secs": duration}


def train_mbrl(
    train: list[Episode], val: list[Episode], *, args: Any
) -> tuple[Predict, dict[str, Any]]:
    """mbrl-lib's PETS recipe. obs = the newest velocities (3), act = the other 17 input
    features, so its delta target is exactly the velocity residual PENN learns."""
    sys.path.insert(0, args.mbrl_path)
    import mbrl.models
    import mbrl.types
    import mbrl.util.replay_buffer as replay

    torch.manual_seed(args.seed)

    def batch(episodes: list[Episode]) -> Any:
        data = build_transitions(episodes, history_steps=HISTORY)
        obs = data.inputs[:, -5:-2]
        act = np.concatenate([data.inputs[:, :-5], data.inputs[:, -2:]], axis=1)
        zeros = np.zeros(len(data), np.float32)
        done = zeros.astype(bool)
        return mbrl.types.TransitionBatch(obs, act, data.targets, zeros, done, done)

    ensemble = mbrl.models.GaussianMLP(
        in_size=HISTORY * 5,
        out_size=3,
        device="cpu",
        num_layers=4,
        ensemble_size=5,
        hid_size=200,
        learn_logvar_bounds=True,
    )
    model = mbrl.models.OneDTransitionRewardModel(
        ensemble, target_is_delta=True, normalize=True, learned_rewards=False
    )
    train_batch, val_batch = batch(train), batch(val)
    model.update_normalizer(train_batch)
    trainer = mbrl.models.ModelTrainer(model, optim_lr=1e-3, weight_decay=5e-5)
    # permute_indices=False: resampling with replacement, as PETS bootstraps.
    iterator = replay.BootstrapIterator(
        train_batch,
        batch_size=256,
        ensemble_size=5,
        shuffle_each_epoch=True,
        permute_indices=False,
        rng=np.random.default_rng(args.seed),
    )
    validation = replay.TransitionIterator(val_batch, batch_size=2048)
    start = time.perf_counter()
    train_losses, _ = trainer.train(
        iterator, validation, num_epochs=args.epochs, patience=args.patience, silent=True
    )
    duration = time.perf_counter() - start
    model.eval()

    def predict(inputs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        obs = inputs[:, -5:-2]
        act = np.concatenate([inputs[:, :-5], inputs[:, -2:]], axis=1)
        with torch.no_grad():
            model_in = model._get_model_input(obs, act)
            mean, logvar = ensemble(model_in, use_propagation=False)
        mean = mean.double().numpy() + obs[None].astype(np.float64)
        return mean, np.exp(0.5 * logvar.double().numpy())

    return predict, {"epochs_run": len(train_losses), "best_epoch": -1, "train_secs": duration}


# --- main -------------------------------------------------------------------------------


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--train-steps", type=int, default=6000)
    parser.add_argument("--held-out-episodes", type=int, default=5, help="per kind")
    parser.add_argument("--steps-per-episode", type=int, default=150)
    parser.add_argument("--epochs", type=int, default=100)
    parser.add_argument("--patience", type=int, default=10)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--mbrl-path", default="/tmp/mbrl-target2")
    parser.add_argument("--out", default="results/dynamics/crosscheck.csv")
    args = parser.parse_args()
    torch.set_num_threads(1)

    start = time.perf_counter()
    episodes = collect_steps(
        RandomPolicy(),
        budget_steps=args.train_steps,
        steps_per_episode=args.steps_per_episode,
        seed=50 + args.seed,
        name_prefix="crosscheck",
    )
    train, val = split_episodes(episodes, held_out_fraction=0.15, seed=args.seed)
    kinds = held_out_episodes(
        seed=10_000, episodes_per_kind=args.held_out_episodes, steps_per_episode=150
    )
    held_out = [episode for kind in kinds.values() for episode in kind]
    print(
        f"data: {len(train)} train / {len(val)} validation episodes, "
        f"{len(held_out)} held-out, collected in {time.perf_counter() - start:.0f} s",
        flush=True,
    )

    rows: list[dict[str, Any]] = []

    def record(name: str, architecture: str, run: Callable[[], tuple[Predict, dict]]) -> None:
        try:
            predict, info = run()
            metrics = score(predict, held_out)
            rows.append(
                {
                    "implementation": name,
                    "architecture": architecture,
                    "error": "",
                    **info,
                    **metrics,
                }
            )
            print(
                f"{name:8s} {architecture:16s} nll {metrics['nll']:.3f} "
                f"aggr_nll {metrics['aggr_nll']:.3f} rmse30 vx {metrics['rmse30_vx']:.3f} "
                f"yaw {metrics['rmse30_yaw_rate']:.3f} ({info['train_secs']:.0f} s)",
                flush=True,
            )
        except Exception as error:  # a failed implementation is a result, not a crash
            last = traceback.format_exception_only(type(error), error)[-1].strip()
            rows.append({"implementation": name, "architecture": architecture, "error": last})
            print(f"{name}: FAILED: {last}", flush=True)

    models: dict[str, PENN] = {}

    def ours(hidden: tuple[int, ...]) -> tuple[Predict, dict]:
        predict, info, model = train_safenav(train, val, hidden=hidden, args=args)
        models["-".join(map(str, hidden))] = model
        return predict, info

    record("safenav", "40-80-120-40", lambda: ours((40, 80, 120, 40)))
    record("safenav", "200-200-200-200", lambda: ours((200, 200, 200, 200)))
    record("mbrl", "200-200-200-200", lambda: train_mbrl(train, val, args=args))
    record("plain", "40-80-120-40", lambda: train_plain(train, val, args=args))

    # The evaluator here against safenav's Rust rollout on the same model.
    for row in rows:
        if row["implementation"] == "safenav" and not row["error"]:
            model = models[row["architecture"]]
            rust = evaluate_multi_step(model, held_out, horizon_steps=HORIZON, stride_steps=STRIDE)
            difference = max(
                abs(rust.rmse[i] - row[f"rmse30_{c}"]) / rust.rmse[i]
                for i, c in enumerate(("vx", "vy", "yaw_rate"))
            )
            row["rust_rollout_rel_diff"] = difference
            print(f"rust vs python 30-step RMSE ({row['architecture']}): rel diff {difference:.2e}")

    keys: list[str] = []
    for row in rows:
        keys += [k for k in row if k not in keys]
    buffer = io.StringIO()
    writer = csv.writer(buffer)
    writer.writerow(keys)
    for row in rows:
        writer.writerow(
            [f"{row[k]:.6g}" if isinstance(row.get(k), float) else row.get(k, "") for k in keys]
        )
    atomic_write(Path(args.out), lambda tmp: tmp.write_text(buffer.getvalue()))
    print(f"written {args.out}")


if __name__ == "__main__":
    main()
