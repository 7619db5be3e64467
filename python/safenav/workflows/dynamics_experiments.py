"""The paper's data-collection loop as an experiment: learning curves of a PENN trained on
data from active exploration vs random vs sinusoidal commands at equal data, and the
closed-loop deployment comparison with and without the disagreement penalty.

"Aggressive" (where the model matters most) is, per sample, ``vx >= 8 m/s`` or
``|vx * yaw_rate| >= 3 m/s^2`` (lateral acceleration of a sharp turn); for the
multi-step error, the windows that start in such a state.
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

from safenav.control import WHEEL_FOOTPRINT_M, ControllerConfig
from safenav.control.config import CostWeights
from safenav.dynamics.checkpoint import load_checkpoint, save_checkpoint
from safenav.dynamics.data import Episode, TransitionDataset, build_transitions, split_episodes
from safenav.dynamics.ensemble import EnsembleDynamics
from safenav.dynamics.jrd import jensen_renyi_divergence
from safenav.dynamics.kinematic import KinematicBicycle
from safenav.errors import ConfigError
from safenav.io import atomic_write, save_figure
from safenav.navigation.ground_truth import drive_on_ground_truth
from safenav.vehicle import WHEELBASE_M, rear_axle_states
from safenav.workflows.dynamics_collection import (
    ActiveExplorationPolicy,
    CollectionPolicy,
    RandomPolicy,
    SinusoidalPolicy,
    collect_steps,
)

# The PENN and its training (torch) are imported by the functions that train.

__all__ = [
    "CLAIM_METRICS",
    "DEFAULT_STRATEGIES",
    "STRATEGIES",
    "CurvePoint",
    "DeploymentResult",
    "LearningCurves",
    "PairedFailureTest",
    "aggressive_mask",
    "aggressive_states",
    "evaluate_model",
    "held_out_episodes",
    "jrd_by_speed",
    "paired_failure_test",
    "per_sample_jrd",
    "plot_learning_curves",
    "read_learning_curves",
    "run_deployment_comparison",
    "run_learning_curves",
    "write_deployment_csv",
    "write_jrd_by_speed_csv",
]

STRATEGIES = ("active", "random", "sinusoidal", "task_only")
#: What ``run_learning_curves`` compares unless told otherwise: the issue's three.
DEFAULT_STRATEGIES = ("active", "random", "sinusoidal")
AGGRESSIVE_SPEED_MPS = 8.0
AGGRESSIVE_LATERAL_ACCEL_MPS2 = 3.0
FAILURES = ("rollover", "off_course", "stuck", "physics_blow_up", "off_map")
_COMPONENTS = ("vx", "vy", "yaw_rate")
#: The metrics the issue's claim is about (where it matters: fast and turning hard),
#: then the overall ones.
CLAIM_METRICS = (
    "aggr_rmse30_vx",
    "aggr_rmse30_vy",
    "aggr_rmse30_yaw_rate",
    "aggr_jrd",
)
OTHER_METRICS = (
    "rmse30_vx",
    "rmse30_vy",
    "rmse30_yaw_rate",
    "rmse1_vx",
    "rmse1_vy",
    "rmse1_yaw_rate",
    "jrd",
    "nll",
    "aggr_nll",
)
# Collection seeds are seed * 100 + strategy * 10 + round; held-out seeds are >= 10_000
# (collect_steps spreads both by the same factor), so seeds below this never meet them.
_MAX_SEED = 100


def _aggressive(velocities: np.ndarray[Any, Any]) -> np.ndarray[Any, np.dtype[np.bool_]]:
    vx, yaw_rate = velocities[:, 0], velocities[:, 2]
    mask: np.ndarray[Any, np.dtype[np.bool_]] = (vx >= AGGRESSIVE_SPEED_MPS) | (
        np.abs(vx * yaw_rate) >= AGGRESSIVE_LATERAL_ACCEL_MPS2
    )
    return mask


def aggressive_mask(dataset: TransitionDataset) -> np.ndarray[Any, np.dtype[np.bool_]]:
    """Samples whose newest state is fast or turning hard (module docs), ``(N,)``."""
    return _aggressive(dataset.inputs[:, -5:-2])


def aggressive_states(episode: Episode) -> np.ndarray[Any, np.dtype[np.bool_]]:
    """States of ``episode`` that are fast or turning hard, ``(num_steps + 1,)``."""
    return _aggressive(episode.states[:, 3:6])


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
    one-step RMSE per component, NLL and mean JRD, overall and on aggressive samples
    (``aggr_``, :func:`aggressive_mask`); ``horizon_steps`` open-loop RMSE over every
    episode (windows every 10 steps) and over the windows that start in an aggressive
    state (:func:`aggressive_states`)."""
    from safenav.dynamics.training import evaluate_multi_step, evaluate_one_step

    everything = [episode for kind in held_out.values() for episode in kind]
    dataset = build_transitions(everything, history_steps=model.history_steps)
    metrics: dict[str, float] = {}
    for label, data in (("", dataset), ("aggr_", dataset.subset(aggressive_mask(dataset)))):
        if len(data) == 0:
            continue
        one = evaluate_one_step(model, data)
        for name, value in zip(_COMPONENTS, one.rmse, strict=True):
            metrics[f"{label}rmse1_{name}"] = float(value)
        metrics[f"{label}nll"] = float(one.nll)
        metrics[f"{label}jrd"] = float(one.mean_jrd)
        metrics[f"{label}held_out_samples"] = float(one.num_samples)
    for label, where in (("", None), ("aggr_", aggressive_states)):
        try:
            multi = evaluate_multi_step(
                model, everything, horizon_steps=horizon_steps, stride_steps=10, start_where=where
            )
        except ConfigError:
            continue  # no window (of this kind): the metric is absent, not invented
        for name, value in zip(_COMPONENTS, multi.rmse, strict=True):
            metrics[f"{label}rmse{horizon_steps}_{name}"] = float(value)
        metrics[f"{label}held_out_windows"] = float(multi.num_windows)
    return metrics


@dataclass(frozen=True, kw_only=True)
class CurvePoint:
    """One model of the learning curves: ``strategy`` and ``seed`` after ``round``,
    trained on ``steps_collected`` transitions (``num_samples`` samples, of which the
    early-stopping split took its share) for ``epochs_trained`` epochs."""

    strategy: str
    seed: int
    round: int
    steps_collected: int
    num_samples: int
    epochs_trained: int
    metrics: dict[str, float]


@dataclass(frozen=True, kw_only=True)
class LearningCurves:
    """What :func:`run_learning_curves` measured and wrote."""

    points: tuple[CurvePoint, ...]
    csv_path: Path
    summary_csv_path: Path
    png_path: Path
    summary_path: Path
    checkpoints: dict[tuple[str, int], Path]
    verdict: str


def _training_config(*, epochs: int, patience: int | None, seed: int) -> Any:
    from safenav.dynamics.training import TrainingConfig

    return TrainingConfig(
        epochs=epochs, patience=patience, seed=seed, progress=False, device="cpu", batch_size=256
    )


def _train(
    episodes: Sequence[Episode], *, epochs: int, seed: int, patience: int | None = 10
) -> tuple[Any, Any, int]:
    """A fresh default PENN on ``episodes``: ``(model, config, epochs trained)``. The same
    for every strategy: only the data differs."""
    from safenav.dynamics.penn import PENN
    from safenav.dynamics.training import train_penn

    # Early stopping on whole episodes of the strategy's own data (never the evaluation
    # set); a single episode trains every epoch.
    if len(episodes) >= 2:
        train_part, stop_part = split_episodes(episodes, held_out_fraction=0.15, seed=seed)
    else:
        train_part, stop_part = list(episodes), []
    config = _training_config(epochs=epochs, patience=patience if stop_part else None, seed=seed)
    result = train_penn(
        PENN(),
        build_transitions(train_part),
        held_out=build_transitions(stop_part) if stop_part else None,
        config=config,
    )
    return result.model, config, len(result.train_loss)


def _collect_round(
    strategy: str,
    *,
    model: Any,
    steps: int,
    steps_per_episode: int,
    seed: int,
    disagreement_weight: float,
    scenario: str,
    num_threads: int | None,
) -> list[Episode]:
    policy: CollectionPolicy
    if strategy == "sinusoidal":
        policy = SinusoidalPolicy()
    elif strategy == "random" or model is None:
        policy = RandomPolicy()
    else:
        # task_only: the same MPPI waypoint task on the same model, without the
        # exploration reward (the ablation that isolates -w_D * D).
        weight = disagreement_weight if strategy == "active" else 0.0
        policy = ActiveExplorationPolicy(
            EnsembleDynamics.from_module(model),
            disagreement_weight=weight,
            num_threads=num_threads,
        )
    return collect_steps(
        policy,
        budget_steps=steps,
        steps_per_episode=steps_per_episode,
        seed=seed,
        scenario=scenario,
        name_prefix=f"{strategy}-r",
    )


@dataclass(frozen=True, kw_only=True)
class _SeedJob:
    seed: int
    strategies: tuple[str, ...]
    rounds: int
    per_round: int
    steps_per_episode: int
    epochs: int
    patience: int | None
    disagreement_weight: float
    scenario: str
    num_threads: int | None
    torch_threads: int
    out: Path


def _progress_line(point: CurvePoint) -> str:
    m = point.metrics
    return (
        f"seed {point.seed} {point.strategy:10s} round {point.round}: "
        f"{point.steps_collected} steps, {point.epochs_trained} epochs, "
        f"aggr_rmse30 vx {m.get('aggr_rmse30_vx', math.nan):.3f} "
        f"yaw {m.get('aggr_rmse30_yaw_rate', math.nan):.3f}, "
        f"aggr_jrd {m.get('aggr_jrd', math.nan):.3f}, nll {m.get('nll', math.nan):.3f}"
    )


def _run_seed(
    job: _SeedJob, held_out: dict[str, list[Episode]], log: Any
) -> tuple[list[CurvePoint], dict[tuple[str, int], Path]]:
    """Every strategy's rounds for one seed (a process-pool task)."""
    import torch

    # A spawned worker starts with torch's default thread count, not the caller's.
    torch.set_num_threads(job.torch_threads)
    points: list[CurvePoint] = []
    checkpoints: dict[tuple[str, int], Path] = {}
    seed = job.seed
    with torch.random.fork_rng(devices=[]):
        for strategy in job.strategies:
            data: list[Episode] = []
            model: Any = None
            config: Any = None
            for round_index in range(job.rounds):
                # Round 0 of the MPPI strategies is exactly random's round 0 (same
                # collection seed, same training seed): the curves part only where the
                # strategies start to differ.
                seed_index = STRATEGIES.index(strategy)
                if strategy in ("active", "task_only") and round_index == 0:
                    seed_index = STRATEGIES.index("random")
                data += _collect_round(
                    strategy,
                    model=model,
                    steps=job.per_round,
                    steps_per_episode=job.steps_per_episode,
                    seed=seed * 100 + seed_index * 10 + round_index,
                    disagreement_weight=job.disagreement_weight,
                    scenario=job.scenario,
                    num_threads=job.num_threads,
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
                model, config, epochs_trained = _train(
                    data, epochs=job.epochs, seed=seed * 100 + round_index, patience=job.patience
                )
                point = CurvePoint(
                    strategy=strategy,
                    seed=seed,
                    round=round_index,
                    steps_collected=sum(episode.num_steps for episode in data),
                    num_samples=len(build_transitions(data)),
                    epochs_trained=epochs_trained,
                    metrics=evaluate_model(model, held_out),
                )
                points.append(point)
                if log is not None:
                    log(_progress_line(point))
            checkpoints[(strategy, seed)] = save_checkpoint(
                model,
                job.out / "models" / f"{strategy}-seed{seed}.safetensors",
                training_config=config,
                extra={
                    "strategy": strategy,
                    "seed": seed,
                    "steps_collected": points[-1].steps_collected,
                },
            )
    return points, checkpoints


def run_learning_curves(
    *,
    out_dir: str | os.PathLike[str],
    budget_steps: int = 3000,
    rounds: int = 3,
    seeds: Sequence[int] = (0,),
    held_out_seed: int = 10_000,
    epochs: int = 40,
    patience: int | None = 10,
    steps_per_episode: int = 150,
    disagreement_weight: float = 5.0,
    held_out_episodes_per_kind: int = 3,
    strategies: Sequence[str] = DEFAULT_STRATEGIES,
    scenario: str = "open_ground",
    num_threads: int | None = None,
    workers: int | None = None,
    log: Any = None,
) -> LearningCurves:
    """Collects ``budget_steps`` transitions per strategy and seed in ``rounds`` equal
    rounds, retraining a fresh PENN (Kim et al.'s default, identical training config)
    on all of the strategy's data after each round, and evaluates every model on one
    fixed held-out set (:func:`held_out_episodes` with ``held_out_seed``, the same for
    every seed and strategy).

    ``active``: round 0 is random seed data (identical to ``random``'s round 0); each
    later round is MPPI exploration (``ActiveExplorationPolicy``, w_D =
    ``disagreement_weight``) with the model trained so far. ``task_only`` is the same
    with w_D = 0 (the waypoint task alone). ``random`` and ``sinusoidal`` collect with
    their policies every round. Collection seeds differ per seed, strategy and round
    (except the shared round 0); training seeds depend on seed and round only, so at
    round 0 ``active``, ``task_only`` and ``random`` are the same model.

    Writes (atomically) to ``out_dir``: ``learning_curve.csv`` (one row per strategy,
    seed and round), ``learning_curve_summary.csv`` (mean and std over seeds),
    ``learning_curve.png``, ``summary.json`` (the verdict and the final metrics) and
    ``models/<strategy>-seed<seed>.safetensors`` (each final model, written as soon as
    it is trained). ``scenario``: ``open_ground`` (the default; a fresh terrain per
    episode) or another built-in (``flat`` keeps tests fast). ``workers``: run the
    seeds in that many spawned processes (same results as one process: every seed
    draws from its own seeds). ``log``: a callable given one line per trained model
    (progress; with workers, after they finish), or None.
    """
    import torch

    for name, value in (("budget_steps", budget_steps), ("rounds", rounds), ("epochs", epochs)):
        if isinstance(value, bool) or not isinstance(value, int) or value < 1:
            raise ConfigError(f"{name}: expected an integer >= 1, got {value!r}")
    seeds = list(seeds)
    if not seeds or any(
        isinstance(s, bool) or not isinstance(s, int) or not 0 <= s < _MAX_SEED for s in seeds
    ):
        raise ConfigError(f"seeds: expected integers in [0, {_MAX_SEED}), got {seeds}")
    if len(set(seeds)) != len(seeds):
        raise ConfigError(f"seeds: expected distinct seeds, got {seeds}")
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
        seed=held_out_seed,
        episodes_per_kind=held_out_episodes_per_kind,
        steps_per_episode=steps_per_episode,
        scenario=scenario,
    )
    jobs = [
        _SeedJob(
            seed=seed,
            strategies=tuple(strategies),
            rounds=rounds,
            per_round=per_round,
            steps_per_episode=steps_per_episode,
            epochs=epochs,
            patience=patience,
            disagreement_weight=disagreement_weight,
            scenario=scenario,
            num_threads=num_threads,
            torch_threads=torch.get_num_threads(),
            out=out,
        )
        for seed in seeds
    ]
    if workers is None or workers <= 1 or len(jobs) == 1:
        finished = [_run_seed(job, held_out, log) for job in jobs]
    else:
        import multiprocessing

        # spawn: a forked child would inherit torch's and the Rust pool's threads.
        context = multiprocessing.get_context("spawn")
        with context.Pool(min(workers, len(jobs))) as pool:
            pending = [pool.apply_async(_run_seed, (job, held_out, None)) for job in jobs]
            finished = [result.get() for result in pending]
            if log is not None:
                for seed_points, _ in finished:
                    for point in seed_points:
                        log(_progress_line(point))
    points = [point for seed_points, _ in finished for point in seed_points]
    checkpoints = {key: path for _, paths in finished for key, path in paths.items()}
    summary_rows = _summarise(points)
    verdict = _verdict(points, strategies)
    csv_path = _write_csv(points, out / "learning_curve.csv")
    summary_csv_path = _write_summary_csv(summary_rows, out / "learning_curve_summary.csv")
    png_path = _plot(summary_rows, strategies, out / "learning_curve.png", verdict, len(seeds))
    last_round = rounds - 1
    summary = {
        "budget_steps": budget_steps,
        "rounds": rounds,
        "seeds": seeds,
        "held_out_seed": held_out_seed,
        "scenario": scenario,
        "epochs": epochs,
        "patience": patience,
        "steps_per_episode": steps_per_episode,
        "disagreement_weight": disagreement_weight,
        "held_out": {kind: len(episodes) for kind, episodes in held_out.items()},
        "verdict": verdict,
        "final": {row["strategy"]: row for row in summary_rows if row["round"] == last_round},
    }
    summary_path = _write_text(out / "summary.json", json.dumps(summary, indent=2))
    return LearningCurves(
        points=tuple(points),
        csv_path=csv_path,
        summary_csv_path=summary_csv_path,
        png_path=png_path,
        summary_path=summary_path,
        checkpoints=checkpoints,
        verdict=verdict,
    )


def _summarise(points: Sequence[CurvePoint]) -> list[dict[str, Any]]:
    """Per (strategy, round): mean and sample std over seeds of every metric."""
    keys = sorted({key for p in points for key in p.metrics})
    rows = []
    groups: dict[tuple[str, int], list[CurvePoint]] = {}
    for p in points:
        groups.setdefault((p.strategy, p.round), []).append(p)
    for (strategy, round_index), group in groups.items():
        row: dict[str, Any] = {
            "strategy": strategy,
            "round": round_index,
            "num_seeds": len(group),
            "steps_collected": float(np.mean([p.steps_collected for p in group])),
            "num_samples": float(np.mean([p.num_samples for p in group])),
        }
        for key in keys:
            values = np.array([p.metrics.get(key, math.nan) for p in group])
            row[f"{key}_mean"] = float(np.mean(values))
            row[f"{key}_std"] = float(np.std(values, ddof=1)) if len(values) > 1 else 0.0
        rows.append(row)
    return rows


def _verdict(points: Sequence[CurvePoint], strategies: Sequence[str]) -> str:
    """Active against each baseline at the last round: means +- std over seeds and
    paired per-seed wins (same seed = same round-0 data and training seeds)."""
    if "active" not in strategies or len(strategies) < 2:
        return "no comparison (active and at least one baseline are needed)"
    last_round = max(p.round for p in points)
    final = {(p.strategy, p.seed): p.metrics for p in points if p.round == last_round}
    seeds = sorted({seed for _, seed in final})
    baselines = [s for s in strategies if s != "active"]
    lines = [
        f"at equal data (round {last_round}, {len(seeds)} seed(s)), lower is better; "
        "mean +- std over seeds, [seeds where active is lower]:"
    ]
    claim_wins = claim_total = 0
    for key in CLAIM_METRICS + OTHER_METRICS:
        if not all(key in m for m in final.values()):
            continue
        active = np.array([final[("active", s)][key] for s in seeds])
        parts = [f"active {active.mean():.4g} +- {_std(active):.2g}"]
        beats_all = True
        for other in baselines:
            values = np.array([final[(other, s)][key] for s in seeds])
            wins = int((active < values).sum())
            parts.append(f"{other} {values.mean():.4g} +- {_std(values):.2g} [{wins}/{len(seeds)}]")
            beats_all &= bool(active.mean() < values.mean()) and wins == len(seeds)
        if key in CLAIM_METRICS:
            claim_total += 1
            claim_wins += beats_all
        lines.append(f"  {key}: " + "; ".join(parts) + (" -> active best" if beats_all else ""))
    lines.append(
        f"claim metrics (aggressive 30-step RMSE, aggressive JRD): active lower than every "
        f"baseline in every seed on {claim_wins} of {claim_total}"
    )
    return "\n".join(lines)


def _std(values: np.ndarray[Any, Any]) -> float:
    return float(np.std(values, ddof=1)) if len(values) > 1 else 0.0


def _write_csv(points: Sequence[CurvePoint], path: Path) -> Path:
    keys = sorted({key for p in points for key in p.metrics})
    buffer = io.StringIO()
    writer = csv.writer(buffer)
    header = ["strategy", "seed", "round", "steps_collected", "num_samples", "epochs_trained"]
    writer.writerow(header + keys)
    for p in points:
        row = [p.strategy, p.seed, p.round, p.steps_collected, p.num_samples, p.epochs_trained]
        # repr: the shortest text that reads back as the same float, so the verdict and
        # figure redone from the CSV are exactly the run's.
        writer.writerow(row + [repr(float(p.metrics.get(key, math.nan))) for key in keys])
    return _write_text(path, buffer.getvalue())


def _write_summary_csv(rows: Sequence[dict[str, Any]], path: Path) -> Path:
    keys = list(rows[0])
    buffer = io.StringIO()
    writer = csv.writer(buffer)
    writer.writerow(keys)
    for row in rows:
        writer.writerow([f"{row[k]:.6g}" if isinstance(row[k], float) else row[k] for k in keys])
    return _write_text(path, buffer.getvalue())


def read_learning_curves(csv_path: str | os.PathLike[str]) -> list[CurvePoint]:
    """The points of a ``learning_curve.csv`` that :func:`run_learning_curves` wrote."""
    with open(csv_path, newline="") as handle:
        rows = list(csv.DictReader(handle))
    fixed = ("strategy", "seed", "round", "steps_collected", "num_samples", "epochs_trained")
    if not rows or any(key not in rows[0] for key in fixed):
        raise ConfigError(f"{csv_path}: not a learning_curve.csv (columns {fixed} expected)")
    return [
        CurvePoint(
            strategy=row["strategy"],
            seed=int(row["seed"]),
            round=int(row["round"]),
            steps_collected=int(row["steps_collected"]),
            num_samples=int(row["num_samples"]),
            epochs_trained=int(row["epochs_trained"]),
            metrics={k: float(v) for k, v in row.items() if k not in fixed and v != "nan"},
        )
        for row in rows
    ]


def plot_learning_curves(
    csv_path: str | os.PathLike[str], png_path: str | os.PathLike[str]
) -> tuple[Path, str]:
    """Redraws the figure (and recomputes the verdict) from a ``learning_curve.csv``."""
    points = read_learning_curves(csv_path)
    strategies = list(dict.fromkeys(p.strategy for p in points))
    verdict = _verdict(points, strategies)
    seeds = {p.seed for p in points}
    return _plot(_summarise(points), strategies, Path(png_path), verdict, len(seeds)), verdict


def _write_text(path: Path, text: str) -> Path:
    def write(tmp: Path) -> None:
        tmp.write_text(text)

    return atomic_write(path, write)


def _plot(
    rows: Sequence[dict[str, Any]],
    strategies: Sequence[str],
    path: Path,
    verdict: str,
    num_seeds: int,
) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    panels = [
        [f"rmse1_{c}" for c in _COMPONENTS] + ["nll"],
        [f"rmse30_{c}" for c in _COMPONENTS] + ["jrd"],
        [f"aggr_rmse30_{c}" for c in _COMPONENTS] + ["aggr_jrd"],
    ]
    figure, axes = plt.subplots(3, 4, figsize=(16, 10), squeeze=False)
    for row_index, keys in enumerate(panels):
        for column, key in enumerate(keys):
            ax = axes[row_index][column]
            for strategy in strategies:
                series = sorted(
                    (r for r in rows if r["strategy"] == strategy and f"{key}_mean" in r),
                    key=lambda r: r["round"],
                )
                x = np.array([r["steps_collected"] for r in series])
                mean = np.array([r[f"{key}_mean"] for r in series])
                std = np.array([r[f"{key}_std"] for r in series])
                (line,) = ax.plot(x, mean, marker="o", label=strategy)
                ax.fill_between(x, mean - std, mean + std, color=line.get_color(), alpha=0.15)
            if key.endswith("nll"):
                # One under-trained model's NLL can be 1e5: keep the rest readable.
                ax.set_yscale("symlog", linthresh=10.0)
            ax.set_title(key)
            ax.set_xlabel("transitions collected")
            ax.grid(alpha=0.3)
    axes[0][0].legend()
    figure.suptitle(
        f"PENN learning curves, mean +- std over {num_seeds} seed(s); " + verdict.splitlines()[-1],
        fontsize=10,
    )
    figure.tight_layout()
    return save_figure(figure, path, dpi=60)


# --- deployment ---------------------------------------------------------------------


def per_sample_jrd(model: Any, dataset: TransitionDataset) -> np.ndarray[Any, Any]:
    """The ensemble's one-step JRD at every sample of ``dataset``, ``(N,)`` float64: the
    quantity ``evaluate_one_step`` averages into ``mean_jrd``, kept per sample."""
    import torch

    was_training = model.training
    model.eval()
    try:
        with torch.no_grad():
            mu_net, log_std_net = model(model.normalise(torch.from_numpy(dataset.inputs)))
    finally:
        model.train(was_training)
    return jensen_renyi_divergence(mu_net.numpy(), torch.exp(2.0 * log_std_net).numpy()).astype(
        np.float64
    )


#: Columns of :func:`jrd_by_speed`'s rows (and of ``evaluate --jrd-by-speed``'s CSV).
JRD_BY_SPEED_COLUMNS = (
    "vx_low_mps",
    "vx_high_mps",
    "samples",
    "mean_jrd",
    "median_jrd",
    "p90_jrd",
    "rmse1_vx",
    "rmse1_vy",
    "rmse1_yaw_rate",
)


def jrd_by_speed(
    model: Any, episodes: Sequence[Episode], *, bin_width_mps: float = 1.0
) -> list[dict[str, float]]:
    """The model's one-step JRD (mean, median, 90th percentile) and one-step RMSE on
    ``episodes``, binned by the forward speed of each sample's newest state: does the
    disagreement rise where the training data ends? One row per non-empty bin
    ``[k * bin_width_mps, (k + 1) * bin_width_mps)``, slowest first (reversing samples
    fall in the bin below 0)."""
    import torch

    if not (isinstance(bin_width_mps, float | int) and math.isfinite(bin_width_mps)):
        raise ConfigError(f"bin_width_mps: expected a number > 0, got {bin_width_mps!r}")
    if bin_width_mps <= 0:
        raise ConfigError(f"bin_width_mps: expected a number > 0, got {bin_width_mps!r}")
    dataset = build_transitions(list(episodes), history_steps=model.history_steps)
    if len(dataset) == 0:
        raise ConfigError("episodes: no sample (every episode is shorter than the history)")
    jrd = per_sample_jrd(model, dataset)
    was_training = model.training
    model.eval()
    try:
        with torch.no_grad():
            mean, _ = model.predict(torch.from_numpy(dataset.inputs))
    finally:
        model.train(was_training)
    squared = (mean.double().mean(0).numpy() - dataset.targets) ** 2
    bins = np.floor(dataset.inputs[:, -5] / bin_width_mps).astype(np.int64)
    rows = []
    for k in np.unique(bins):
        mask = bins == k
        rmse = np.sqrt(squared[mask].mean(0))
        rows.append(
            {
                "vx_low_mps": float(k * bin_width_mps),
                "vx_high_mps": float((k + 1) * bin_width_mps),
                "samples": float(mask.sum()),
                "mean_jrd": float(jrd[mask].mean()),
                "median_jrd": float(np.median(jrd[mask])),
                "p90_jrd": float(np.percentile(jrd[mask], 90)),
                "rmse1_vx": float(rmse[0]),
                "rmse1_vy": float(rmse[1]),
                "rmse1_yaw_rate": float(rmse[2]),
            }
        )
    return rows


def write_jrd_by_speed_csv(rows: Sequence[dict[str, float]], path: str | os.PathLike[str]) -> Path:
    """:func:`jrd_by_speed`'s rows as a CSV, atomically."""
    buffer = io.StringIO()
    writer = csv.writer(buffer)
    writer.writerow(JRD_BY_SPEED_COLUMNS)
    for row in rows:
        writer.writerow(
            [int(row[k]) if k == "samples" else f"{row[k]:.6g}" for k in JRD_BY_SPEED_COLUMNS]
        )
    return _write_text(Path(path), buffer.getvalue())


@dataclass(frozen=True, kw_only=True)
class DeploymentResult:
    """One controller setting driven over several seeds; per run (tuples in seed order):
    the termination, the learned model's mean and max one-step JRD on the transitions
    actually driven (its disagreement along the path), the mean and peak forward speed
    (a failed run's mean includes the time it sat stuck: the peak is the speed the
    penalty has to limit), the distance driven, and the steps. ``target_speed_mps`` and
    ``speed_weight``: the Speed cost's target and weight the controller was given (None:
    the core's defaults)."""

    label: str
    disagreement_weight: float
    disagreement_reject: float | None
    scenario: str = ""
    target_speed_mps: float | None = None
    speed_weight: float | None = None
    seeds: tuple[int, ...]
    terminations: tuple[str, ...]
    mean_jrd: tuple[float, ...]
    max_jrd: tuple[float, ...]
    mean_speed_mps: tuple[float, ...]
    distance_m: tuple[float, ...]
    steps: tuple[int, ...]
    max_speed_mps: tuple[float, ...] = ()

    @property
    def failures(self) -> int:
        """Runs that ended in one of :data:`FAILURES`."""
        return sum(t in FAILURES for t in self.terminations)

    @property
    def goals(self) -> int:
        """Runs that reached the goal."""
        return sum(t == "goal_reached" for t in self.terminations)

    def termination_counts(self) -> dict[str, int]:
        """How many runs ended each way, most frequent first (failures by kind)."""
        counts: dict[str, int] = {}
        for t in self.terminations:
            counts[t] = counts.get(t, 0) + 1
        return dict(sorted(counts.items(), key=lambda item: (-item[1], item[0])))


def run_deployment_comparison(
    checkpoint: str | os.PathLike[str],
    *,
    seed: int = 0,
    scenario: str = "q2",
    disagreement_weights: Sequence[float] = (5.0,),
    disagreement_reject: float | None = None,
    num_runs: int = 2,
    max_steps: int = 400,
    num_samples: int = 512,
    horizon_steps: int = 30,
    num_threads: int | None = None,
    target_speed_mps: float | None = None,
    speed_weight: float | None = None,
    reject_percentile: float | None = None,
    log: Any = None,
) -> list[DeploymentResult]:
    """Drives ``scenario`` closed loop (``navigation.ground_truth``: the navigator on the
    PRIVILEGED ground-truth costmap, reference path) with the checkpoint's PENN in the
    controller, in ``"deploy"`` mode: w_D = 0 against each of ``disagreement_weights``
    (and, when ``disagreement_reject`` is given, the first weight plus that reject
    threshold), over ``num_runs`` seeds from ``seed`` (the same seeds for every
    setting). ``target_speed_mps``: the Speed cost's target (None: the core's default,
    8.33 m/s); above what the training data covers it pushes the car out of the model's
    support, where the comparison is tested; ``speed_weight``: that cost's weight (None:
    the core's 1.0). ``reject_percentile``: one more setting, the first weight with a
    reject threshold at that percentile of the per-step JRD along the w_D = 0 runs'
    paths (a threshold the unpenalised car itself rarely exceeds). ``log`` gets one line
    per run."""
    weights = [float(w) for w in disagreement_weights]
    if not weights or any(not math.isfinite(w) or w <= 0 for w in weights):
        raise ConfigError(f"disagreement_weights: expected numbers > 0, got {weights}")
    # No runs would give a table of NaN means and an exit status of success.
    if num_runs < 1:
        raise ConfigError(f"num_runs: must be >= 1, got {num_runs}")
    if max_steps < 1:
        raise ConfigError(f"max_steps: must be >= 1, got {max_steps}")
    if target_speed_mps is not None and not (
        math.isfinite(target_speed_mps) and target_speed_mps > 0
    ):
        raise ConfigError(f"target_speed_mps: expected a number > 0, got {target_speed_mps}")
    if reject_percentile is not None and not 0 < reject_percentile < 100:
        raise ConfigError(
            f"reject_percentile: expected a number in (0, 100), got {reject_percentile}"
        )
    base_weights = CostWeights()
    if target_speed_mps is not None:
        base_weights = replace(base_weights, target_speed_mps=target_speed_mps)
    if speed_weight is not None:
        if not (math.isfinite(speed_weight) and speed_weight >= 0):
            raise ConfigError(f"speed_weight: expected a number >= 0, got {speed_weight}")
        base_weights = replace(base_weights, speed=speed_weight)
    model, _ = load_checkpoint(checkpoint)
    dynamics = EnsembleDynamics.from_checkpoint(checkpoint)
    settings: list[tuple[str, float, float | None]] = [("w_D=0", 0.0, None)]
    settings += [(f"+w_D={w:g}", w, None) for w in weights]
    if disagreement_reject is not None:
        label = f"+w_D={weights[0]:g} reject>{disagreement_reject:g}"
        settings.append((label, weights[0], disagreement_reject))
    if reject_percentile is not None:
        # NaN marks the threshold to take from the w_D = 0 runs (driven first).
        settings.append(("", weights[0], math.nan))
    baseline_jrd: list[np.ndarray[Any, Any]] = []
    seeds = tuple(seed + run for run in range(num_runs))
    results = []
    for label, weight, reject in settings:
        if reject is not None and math.isnan(reject) and reject_percentile is not None:
            reject = float(np.percentile(np.concatenate(baseline_jrd), reject_percentile))
            label = f"+w_D={weights[0]:g} reject>{reject:.3g} (p{reject_percentile:g})"
        terminations, jrds, max_jrds, speeds, distances, steps = [], [], [], [], [], []
        peak_speeds = []
        for run_seed in seeds:
            config = ControllerConfig(
                num_samples=num_samples,
                horizon_steps=horizon_steps,
                dt_secs=0.1,
                seed=run_seed,
                smoothing=True,
                mode="deploy",
                num_threads=num_threads,
                footprint_m=WHEEL_FOOTPRINT_M,
                weights=replace(base_weights, disagreement=weight, disagreement_reject=reject),
            )
            drive_log, _ = drive_on_ground_truth(
                scenario, dynamics, controller=config, seed=run_seed, max_steps=max_steps
            )
            termination = drive_log.outcome
            terminations.append(termination)
            states = rear_axle_states(drive_log.states)
            speeds.append(float(np.mean(states[1:, 3])) if len(states) > 1 else 0.0)
            peak_speeds.append(float(np.max(states[1:, 3])) if len(states) > 1 else 0.0)
            distances.append(float(np.hypot(*np.diff(states[:, :2], axis=0).T).sum()))
            steps.append(len(drive_log.commands))
            if len(drive_log.commands) >= model.history_steps:
                episode = Episode(
                    states=states, actions=drive_log.commands.astype(np.float64), dt_secs=0.1
                )
                data = build_transitions([episode], history_steps=model.history_steps)
                per_step = per_sample_jrd(model, data)
                if weight == 0:
                    baseline_jrd.append(per_step)
                jrds.append(float(per_step.mean()))
                max_jrds.append(float(per_step.max()))
            else:
                jrds.append(math.nan)
                max_jrds.append(math.nan)
            if log is not None:
                log(
                    f"{label:28s} seed {run_seed}: {termination:13s} {steps[-1]:4d} steps, "
                    f"{distances[-1]:6.1f} m, {speeds[-1]:5.2f} m/s, mean JRD {jrds[-1]:.4f}"
                )
        results.append(
            DeploymentResult(
                label=label,
                disagreement_weight=weight,
                disagreement_reject=reject,
                scenario=scenario,
                target_speed_mps=target_speed_mps,
                speed_weight=speed_weight,
                seeds=seeds,
                terminations=tuple(terminations),
                mean_jrd=tuple(jrds),
                max_jrd=tuple(max_jrds),
                mean_speed_mps=tuple(speeds),
                distance_m=tuple(distances),
                steps=tuple(steps),
                max_speed_mps=tuple(peak_speeds),
            )
        )
    return results


@dataclass(frozen=True, kw_only=True)
class PairedFailureTest:
    """Exact McNemar test (a two-sided sign test on the discordant pairs) of two
    settings driven on the same seeds: ``only_baseline`` seeds failed only with the
    baseline, ``only_other`` only with the other setting; ``p_value`` the probability,
    were both settings equally likely to fail, of a split at least this uneven."""

    only_baseline: int
    only_other: int
    p_value: float


def paired_failure_test(baseline: DeploymentResult, other: DeploymentResult) -> PairedFailureTest:
    """:class:`PairedFailureTest` of ``other`` against ``baseline`` over their seeds
    (which must be the same)."""
    if baseline.seeds != other.seeds:
        raise ConfigError(
            f"other: expected the baseline's seeds {baseline.seeds}, got {other.seeds}"
        )
    failed_a = [t in FAILURES for t in baseline.terminations]
    failed_b = [t in FAILURES for t in other.terminations]
    only_a = sum(a and not b for a, b in zip(failed_a, failed_b, strict=True))
    only_b = sum(b and not a for a, b in zip(failed_a, failed_b, strict=True))
    n = only_a + only_b
    # Binomial(n, 1/2) tail on the smaller count, doubled (exact; 1 when n = 0).
    tail = sum(math.comb(n, k) for k in range(min(only_a, only_b) + 1)) / 2.0**n
    return PairedFailureTest(only_baseline=only_a, only_other=only_b, p_value=min(1.0, 2 * tail))


def write_deployment_csv(results: Sequence[DeploymentResult], path: str | os.PathLike[str]) -> Path:
    """One row per setting and seed, then one ``mean`` row per setting (failures and
    goals as counts over its runs, its termination the count of each kind), atomically.
    ``scenario``, ``target_speed_mps`` and ``speed_weight`` (empty: the core's default)
    come last, so several comparisons can share one file."""
    buffer = io.StringIO()
    writer = csv.writer(buffer)
    writer.writerow(
        [
            "setting",
            "disagreement_weight",
            "disagreement_reject",
            "seed",
            "termination",
            "failure",
            "goal_reached",
            "mean_jrd",
            "max_jrd",
            "mean_speed_mps",
            "distance_m",
            "steps",
            "max_speed_mps",
            "scenario",
            "target_speed_mps",
            "speed_weight",
        ]
    )

    def speed(r: DeploymentResult) -> list[str]:
        return ["" if v is None else f"{v:g}" for v in (r.target_speed_mps, r.speed_weight)]

    for r in results:
        reject = "" if r.disagreement_reject is None else f"{r.disagreement_reject:g}"
        for index, run_seed in enumerate(r.seeds):
            termination = r.terminations[index]
            writer.writerow(
                [
                    r.label,
                    f"{r.disagreement_weight:g}",
                    reject,
                    run_seed,
                    termination,
                    int(termination in FAILURES),
                    int(termination == "goal_reached"),
                    f"{r.mean_jrd[index]:.6g}",
                    f"{r.max_jrd[index]:.6g}",
                    f"{r.mean_speed_mps[index]:.4f}",
                    f"{r.distance_m[index]:.2f}",
                    r.steps[index],
                    f"{r.max_speed_mps[index]:.4f}" if r.max_speed_mps else "",
                    r.scenario,
                    *speed(r),
                ]
            )
    for r in results:
        reject = "" if r.disagreement_reject is None else f"{r.disagreement_reject:g}"
        writer.writerow(
            [
                r.label,
                f"{r.disagreement_weight:g}",
                reject,
                "mean",
                f"{len(r.seeds)} runs: "
                + ", ".join(f"{kind} {n}" for kind, n in r.termination_counts().items()),
                r.failures,
                r.goals,
                f"{np.nanmean(r.mean_jrd):.6g}",
                f"{np.nanmean(r.max_jrd):.6g}",
                f"{np.mean(r.mean_speed_mps):.4f}",
                f"{np.mean(r.distance_m):.2f}",
                f"{np.mean(r.steps):.1f}",
                f"{np.mean(r.max_speed_mps):.4f}" if r.max_speed_mps else "",
                r.scenario,
                *speed(r),
            ]
        )
    return _write_text(Path(path), buffer.getvalue())
