"""The paper's data-collection loop as an experiment: learning curves of a PENN trained on
data from active exploration vs random vs sinusoidal commands at equal data, and the
closed-loop deployment comparison with and without the disagreement penalty.

"Aggressive" (where the model matters most) is, per sample, ``vx >= 8 m/s`` or
``|vx * yaw_rate| >= 3 m/s^2`` (lateral acceleration of a sharp turn); for the
multi-step error it is the held-out episodes driven aggressively (fast random steps
and fast waypoint driving).
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from safenav.dynamics.collect import (
    ActiveExplorationPolicy,
    CollectionPolicy,
    RandomPolicy,
    SinusoidalPolicy,
    collect_steps,
    rear_axle_states,
)
from safenav.dynamics.data import Episode, TransitionDataset, build_transitions, split_episodes
from safenav.errors import ConfigError
from safenav.io import atomic_write

__all__ = [
    "STRATEGIES",
    "CurvePoint",
    "DeploymentResult",
    "LearningCurves",
    "aggressive_mask",
    "evaluate_model",
    "held_out_episodes",
    "run_deployment_comparison",
    "run_learning_curves",
]

STRATEGIES = ("active", "random", "sinusoidal")
AGGRESSIVE_SPEED_MPS = 8.0
AGGRESSIVE_LATERAL_ACCEL_MPS2 = 3.0
FAILURES = ("rollover", "off_course", "stuck", "physics_blow_up", "off_map")
_COMPONENTS = ("vx", "vy", "yaw_rate")


def aggressive_mask(dataset: TransitionDataset) -> np.ndarray[Any, np.dtype[np.bool_]]:
    """Samples whose newest state is fast or turning hard (module docs), ``(N,)``."""
    newest = dataset.inputs[:, -5:]
    vx, yaw_rate = newest[:, 0], newest[:, 2]
    mask: np.ndarray[Any, np.dtype[np.bool_]] = (vx >= AGGRESSIVE_SPEED_MPS) | (
        np.abs(vx * yaw_rate) >= AGGRESSIVE_LATERAL_ACCEL_MPS2
    )
    return mask


def _subset(dataset: TransitionDataset, mask: np.ndarray[Any, Any]) -> TransitionDataset:
    return replace(
        dataset,
        inputs=np.ascontiguousarray(dataset.inputs[mask]),
        targets=np.ascontiguousarray(dataset.targets[mask]),
        episode_index=dataset.episode_index[mask],
        step_index=dataset.step_index[mask],
    )


def held_out_episodes(
    *,
    seed: int = 10_000,
    episodes_per_kind: int = 3,
    steps_per_episode: int = 200,
    scenario: str = "open_ground",
) -> dict[str, list[Episode]]:
    """The fixed evaluation set, by kind, on ``open_ground`` with seeds no training run
    uses: ``random`` and ``sinusoidal`` (as the baselines collect), ``aggressive``
    (8-12 m/s, full-lock steps held 0.3-1.5 s) and ``waypoints`` (MPPI on the kinematic
    bicycle to random waypoints at 8-12 m/s: the task-like manoeuvres)."""
    from safenav.dynamics.kinematic import KinematicBicycle
    from safenav.sim.drive import WHEELBASE_M

    policies: dict[str, CollectionPolicy] = {
        "random": RandomPolicy(),
        "sinusoidal": SinusoidalPolicy(),
        "aggressive": RandomPolicy(
            speed_range_mps=(8.0, 12.0), hold_secs=(0.3, 1.5), smoothing_secs=0.0
        ),
        "waypoints": ActiveExplorationPolicy(
            KinematicBicycle(wheelbase_m=WHEELBASE_M),
            disagreement_weight=0.0,
            speed_range_mps=(8.0, 12.0),
            num_samples=256,
            horizon_steps=20,
        ),
    }
    out = {}
    for offset, (kind, policy) in enumerate(policies.items()):
        out[kind] = collect_steps(
            policy,
            budget_steps=episodes_per_kind * steps_per_episode,
            steps_per_episode=steps_per_episode,
            seed=seed + offset,
            scenario=scenario,
            name_prefix=f"heldout-{kind}",
        )
    return out


def evaluate_model(
    model: Any, held_out: dict[str, list[Episode]], *, horizon_steps: int = 30
) -> dict[str, float]:
    """Every learning-curve metric of ``model`` (a ``PENN``) on the held-out set:
    one-step RMSE per component, NLL and mean JRD, overall and on aggressive samples;
    ``horizon_steps`` open-loop RMSE on all episodes and on the aggressive ones."""
    from safenav.dynamics.training import evaluate_multi_step, evaluate_one_step

    everything = [episode for kind in held_out.values() for episode in kind]
    aggressive = held_out.get("aggressive", []) + held_out.get("waypoints", [])
    dataset = build_transitions(everything, history_steps=model.history_steps)
    metrics: dict[str, float] = {}
    for label, data in (("", dataset), ("aggr_", _subset(dataset, aggressive_mask(dataset)))):
        if len(data) == 0:
            continue
        one = evaluate_one_step(model, data)
        for name, value in zip(_COMPONENTS, one.rmse, strict=True):
            metrics[f"{label}rmse1_{name}"] = float(value)
        metrics[f"{label}nll"] = float(one.nll)
        metrics[f"{label}jrd"] = float(one.mean_jrd)
        metrics[f"{label}num_samples"] = float(one.num_samples)
    for label, episodes in (("", everything), ("aggr_", aggressive)):
        if not episodes:
            continue
        multi = evaluate_multi_step(model, episodes, horizon_steps=horizon_steps)
        for name, value in zip(_COMPONENTS, multi.rmse, strict=True):
            metrics[f"{label}rmse{horizon_steps}_{name}"] = float(value)
    return metrics


@dataclass(frozen=True, kw_only=True)
class CurvePoint:
    strategy: str
    round: int
    steps_collected: int
    metrics: dict[str, float]


@dataclass(frozen=True, kw_only=True)
class LearningCurves:
    """What :func:`run_learning_curves` measured and wrote."""

    points: tuple[CurvePoint, ...]
    csv_path: Path
    png_path: Path
    summary_path: Path
    checkpoints: dict[str, Path]
    verdict: str


def _train(
    episodes: Sequence[Episode], *, epochs: int, seed: int, warm: Any = None
) -> tuple[Any, Any]:
    from safenav.dynamics.penn import PENN
    from safenav.dynamics.training import TrainingConfig, train_penn

    # Early stopping on whole episodes of the strategy's own data (never the evaluation
    # set); a single episode trains every epoch.
    if len(episodes) >= 2:
        train_part, stop_part = split_episodes(episodes, held_out_fraction=0.15, seed=seed)
    else:
        train_part, stop_part = list(episodes), []
    config = TrainingConfig(
        epochs=epochs,
        patience=8 if stop_part else None,
        seed=seed,
        progress=False,
        device="cpu",
        batch_size=256,
    )
    result = train_penn(
        PENN(),
        build_transitions(train_part),
        held_out=build_transitions(stop_part) if stop_part else None,
        config=config,
    )
    return result.model, config


def _collect_round(
    strategy: str,
    *,
    model: Any,
    steps: int,
    steps_per_episode: int,
    seed: int,
    disagreement_weight: float,
    scenario: str,
) -> list[Episode]:
    from safenav.dynamics.ensemble import EnsembleDynamics

    policy: CollectionPolicy
    if strategy == "sinusoidal":
        policy = SinusoidalPolicy()
    elif strategy == "random" or model is None:
        policy = RandomPolicy()
    else:
        policy = ActiveExplorationPolicy(
            EnsembleDynamics.from_module(model), disagreement_weight=disagreement_weight
        )
    return collect_steps(
        policy,
        budget_steps=steps,
        steps_per_episode=steps_per_episode,
        seed=seed,
        scenario=scenario,
        name_prefix=f"{strategy}-r",
    )


def run_learning_curves(
    *,
    budget_steps: int = 3000,
    rounds: int = 3,
    seed: int = 0,
    out_dir: str | os.PathLike[str],
    epochs: int = 40,
    steps_per_episode: int = 150,
    disagreement_weight: float = 5.0,
    held_out_episodes_per_kind: int = 3,
    strategies: Sequence[str] = STRATEGIES,
    scenario: str = "open_ground",
) -> LearningCurves:
    """Collects ``budget_steps`` transitions per strategy in ``rounds`` equal rounds,
    retraining a fresh PENN (Kim et al.'s default) on all of the strategy's data after
    each round, and evaluates it on the fixed held-out set (:func:`held_out_episodes`).

    ``active``: round 0 is random seed data (identical to ``random``'s round 0); each
    later round is MPPI exploration (``ActiveExplorationPolicy``, w_D =
    ``disagreement_weight``) with the model trained so far. ``random`` and
    ``sinusoidal`` collect with their policies every round. Every other strategy and
    round uses a distinct seed derived from ``seed``.

    Writes (atomically) to ``out_dir``: ``learning_curves.csv`` (one row per strategy
    and round), ``learning_curves.png``, ``summary.json`` (the verdict and the last
    round's metrics) and ``<strategy>.safetensors`` (the final model per strategy).
    ``scenario``: ``open_ground`` (the default; a fresh terrain per episode) or another
    built-in (``flat`` keeps tests fast).
    """
    import torch

    from safenav.dynamics.checkpoint import save_checkpoint

    for name, value in (("budget_steps", budget_steps), ("rounds", rounds), ("epochs", epochs)):
        if isinstance(value, bool) or not isinstance(value, int) or value < 1:
            raise ConfigError(f"{name}: expected an integer >= 1, got {value!r}")
    unknown = sorted(set(strategies) - set(STRATEGIES))
    if unknown or not strategies:
        raise ConfigError(f"strategies: expected some of {STRATEGIES}, got {list(strategies)}")
    per_round = budget_steps // rounds
    if per_round < 2 * steps_per_episode // 3 or per_round < 20:
        raise ConfigError(
            f"budget_steps: {budget_steps} over {rounds} rounds is {per_round} steps a round; "
            f"need at least max(20, 2/3 of steps_per_episode={steps_per_episode})"
        )
    out = Path(out_dir)
    held_out = held_out_episodes(
        seed=seed + 10_000,
        episodes_per_kind=held_out_episodes_per_kind,
        steps_per_episode=steps_per_episode,
        scenario=scenario,
    )
    points: list[CurvePoint] = []
    checkpoints: dict[str, Path] = {}
    with torch.random.fork_rng(devices=[]):
        for s_index, strategy in enumerate(strategies):
            data: list[Episode] = []
            model: Any = None
            config: Any = None
            for round_index in range(rounds):
                # Active's round-0 seed data is exactly random's round 0 (same seed, same
                # training seed): the curves part only where exploration starts.
                seed_index = s_index
                if strategy == "active" and round_index == 0:
                    seed_index = STRATEGIES.index("random")
                data += _collect_round(
                    strategy,
                    model=model,
                    steps=per_round,
                    steps_per_episode=steps_per_episode,
                    seed=seed * 100 + seed_index * 10 + round_index,
                    disagreement_weight=disagreement_weight,
                    scenario=scenario,
                )
                # Distinct names across rounds (the training split uses them).
                data = [
                    Episode(
                        states=e.states,
                        actions=e.actions,
                        dt_secs=e.dt_secs,
                        name=f"{strategy}-{i:04d}",
                    )
                    for i, e in enumerate(data)
                ]
                model, config = _train(data, epochs=epochs, seed=seed + round_index)
                steps = sum(episode.num_steps for episode in data)
                points.append(
                    CurvePoint(
                        strategy=strategy,
                        round=round_index,
                        steps_collected=steps,
                        metrics=evaluate_model(model, held_out),
                    )
                )
            checkpoints[strategy] = save_checkpoint(
                model,
                out / f"{strategy}.safetensors",
                training_config=config,
                extra={"strategy": strategy, "steps_collected": points[-1].steps_collected},
            )
    verdict = _verdict(points, strategies)
    csv_path = _write_csv(points, out / "learning_curves.csv")
    png_path = _plot(points, strategies, out / "learning_curves.png", verdict)
    last = {p.strategy: p for p in points if p.round == rounds - 1}
    summary = {
        "budget_steps": budget_steps,
        "rounds": rounds,
        "seed": seed,
        "scenario": scenario,
        "epochs": epochs,
        "disagreement_weight": disagreement_weight,
        "held_out": {kind: len(episodes) for kind, episodes in held_out.items()},
        "verdict": verdict,
        "final": {name: {"steps": p.steps_collected, **p.metrics} for name, p in last.items()},
    }
    summary_path = _write_text(out / "summary.json", json.dumps(summary, indent=2))
    return LearningCurves(
        points=tuple(points),
        csv_path=csv_path,
        png_path=png_path,
        summary_path=summary_path,
        checkpoints=checkpoints,
        verdict=verdict,
    )


def _verdict(points: Sequence[CurvePoint], strategies: Sequence[str]) -> str:
    if "active" not in strategies or len(strategies) < 2:
        return "no comparison (active and at least one baseline are needed)"
    last_round = max(p.round for p in points)
    final = {p.strategy: p.metrics for p in points if p.round == last_round}
    lines = [f"at equal data (round {last_round}), lower is better:"]
    wins = total = 0
    for key in (
        "aggr_rmse30_vx",
        "aggr_rmse30_vy",
        "aggr_rmse30_yaw_rate",
        "rmse30_vx",
        "rmse30_vy",
        "rmse30_yaw_rate",
        "aggr_jrd",
        "jrd",
        "nll",
    ):
        if not all(key in m for m in final.values()):
            continue
        best_other = min(final[s][key] for s in final if s != "active")
        won = final["active"][key] < best_other
        wins += won
        total += 1
        others = ", ".join(f"{s} {final[s][key]:.4g}" for s in final if s != "active")
        lines.append(
            f"  {key}: active {final['active'][key]:.4g} vs {others} -> "
            f"{'active better' if won else 'active NOT better'}"
        )
    lines.append(
        f"active beat every baseline on {wins} of {total} metrics (one seed: indicative only)"
    )
    return "\n".join(lines)


def _write_csv(points: Sequence[CurvePoint], path: Path) -> Path:
    keys = sorted({key for p in points for key in p.metrics})
    buffer = io.StringIO()
    writer = csv.writer(buffer)
    writer.writerow(["strategy", "round", "steps_collected", *keys])
    for p in points:
        row = [p.strategy, p.round, p.steps_collected]
        writer.writerow(row + [f"{p.metrics.get(key, math.nan):.6g}" for key in keys])
    return _write_text(path, buffer.getvalue())


def _write_text(path: Path, text: str) -> Path:
    def write(tmp: Path) -> None:
        tmp.write_text(text)

    return atomic_write(path, write)


def _plot(points: Sequence[CurvePoint], strategies: Sequence[str], path: Path, title: str) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    panels = [
        [f"rmse1_{c}" for c in _COMPONENTS] + ["nll"],
        [f"rmse30_{c}" for c in _COMPONENTS] + ["jrd"],
        [f"aggr_rmse30_{c}" for c in _COMPONENTS] + ["aggr_jrd"],
    ]
    figure, axes = plt.subplots(3, 4, figsize=(16, 10), squeeze=False)
    for row, keys in enumerate(panels):
        for column, key in enumerate(keys):
            ax = axes[row][column]
            for strategy in strategies:
                series = [p for p in points if p.strategy == strategy and key in p.metrics]
                ax.plot(
                    [p.steps_collected for p in series],
                    [p.metrics[key] for p in series],
                    marker="o",
                    label=strategy,
                )
            ax.set_title(key)
            ax.set_xlabel("transitions collected")
            ax.grid(alpha=0.3)
    axes[0][0].legend()
    figure.suptitle(title.splitlines()[-1], fontsize=10)
    figure.tight_layout()

    def write(tmp: Path) -> None:
        figure.savefig(tmp, format="png", dpi=80)

    try:
        return atomic_write(path, write)
    finally:
        plt.close(figure)


# --- deployment ---------------------------------------------------------------------


@dataclass(frozen=True, kw_only=True)
class DeploymentResult:
    """One controller setting driven over ``seeds``: per run the termination, the mean
    JRD of the learned model along the driven path (its one-step disagreement on the
    transitions actually driven), the mean speed and the steps driven."""

    label: str
    disagreement_weight: float
    disagreement_reject: float | None
    terminations: tuple[str, ...]
    mean_jrd: tuple[float, ...]
    mean_speed_mps: tuple[float, ...]
    steps: tuple[int, ...]

    @property
    def failures(self) -> int:
        return sum(t in FAILURES for t in self.terminations)


def run_deployment_comparison(
    checkpoint: str | os.PathLike[str],
    *,
    seed: int = 0,
    scenario: str = "q2",
    disagreement_weight: float = 5.0,
    disagreement_reject: float | None = None,
    num_runs: int = 2,
    max_steps: int = 400,
    num_samples: int = 512,
    horizon_steps: int = 30,
    num_threads: int | None = None,
) -> list[DeploymentResult]:
    """Drives ``scenario`` closed loop (``safenav.sim.drive``: ground-truth geometry
    costmap, reference path) with the checkpoint's PENN in the controller, w_D = 0
    against ``+disagreement_weight`` in ``"deploy"`` mode (and, when
    ``disagreement_reject`` is given, that plus the reject threshold), over
    ``num_runs`` env seeds from ``seed``."""
    from safenav.control import WHEEL_FOOTPRINT_M, Controller, ControllerConfig
    from safenav.control.config import CostWeights
    from safenav.dynamics.checkpoint import load_checkpoint
    from safenav.dynamics.ensemble import EnsembleDynamics
    from safenav.dynamics.training import evaluate_one_step
    from safenav.sim.drive import drive

    model, _ = load_checkpoint(checkpoint)
    dynamics = EnsembleDynamics.from_checkpoint(checkpoint)
    settings: list[tuple[str, float, float | None]] = [
        ("w_D=0", 0.0, None),
        (f"+w_D={disagreement_weight:g}", disagreement_weight, None),
    ]
    if disagreement_reject is not None:
        settings.append(
            (
                f"+w_D={disagreement_weight:g}, reject>{disagreement_reject:g}",
                disagreement_weight,
                disagreement_reject,
            )
        )
    results = []
    for label, weight, reject in settings:
        terminations, jrds, speeds, steps = [], [], [], []
        for run in range(num_runs):
            config = ControllerConfig(
                num_samples=num_samples,
                horizon_steps=horizon_steps,
                dt_secs=0.1,
                seed=seed + run,
                smoothing=True,
                mode="deploy",
                num_threads=num_threads,
                footprint_m=WHEEL_FOOTPRINT_M,
                weights=CostWeights(disagreement=weight, disagreement_reject=reject),
            )
            log = drive(
                scenario, Controller(dynamics, config=config), seed=seed + run, max_steps=max_steps
            )
            terminations.append(log.termination or ("time_limit" if log.truncated else "max_steps"))
            states = rear_axle_states(log.states)
            speeds.append(float(np.mean(states[1:, 3])) if len(states) > 1 else 0.0)
            steps.append(len(log.commands))
            if len(log.commands) >= model.history_steps:
                episode = Episode(
                    states=states, actions=log.commands.astype(np.float64), dt_secs=0.1
                )
                jrds.append(float(evaluate_one_step(model, build_transitions([episode])).mean_jrd))
            else:
                jrds.append(math.nan)
        results.append(
            DeploymentResult(
                label=label,
                disagreement_weight=weight,
                disagreement_reject=reject,
                terminations=tuple(terminations),
                mean_jrd=tuple(jrds),
                mean_speed_mps=tuple(speeds),
                steps=tuple(steps),
            )
        )
    return results
