"""`safenav pretrain`: the pipeline that makes the shipped weights, one command.

1. Drive generated training courses of every family (`safenav.sim.courses`, training
   seeds only) with the LiDAR and IMU on; label the cells under the wheels from the
   IMU's z-acceleration (CWT); keep every `sweep_stride`-th sweep
   (`cost_dataset.npz`).
2. Train the cost network and the nnPU anomaly model on it (`costmodel.safetensors`,
   a `CostmapPredictor` checkpoint, split and dataset recorded as `costmap train`
   does, so `safenav costmap evaluate` reads it).
3. Drive held-out-seed courses the same way (`held_out_dataset.npz`) and evaluate the
   cost model on all of them against the elevation and slope baselines (`eval/`).
4. Collect PENN data on other training courses: round 0 waypoint driving with a
   kinematic model, then rounds of MPPI active exploration on the ensemble so far
   with the Jensen-Renyi reward (`ActiveExplorationPolicy(waypoints="course")`),
   retraining after each round; the last model, trained on every round, is
   `penn.safetensors`. Its one-step and 30-step errors on held-out-course drives go
   into the manifest.
5. Write `manifest.json`: the command, profile, seeds, driving hours, sweeps, wall
   times, metrics, package version, file sizes and SHA-256.

Profiles: `full` (the shipped weights) and `quick` (seconds: tests). Feature and
label sources: the network and the anomaly model see only the LiDAR sweep (and the
speed); labels come only from the IMU. The ground-truth terrain is used only by the
data-collection drivers (a pure-pursuit follower; the MPPI explorer's geometry map)
and by the evaluation's never-driven mask.
"""

from __future__ import annotations

import dataclasses
import json
import math
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

import safenav
from safenav import __version__
from safenav.dynamics.checkpoint import save_checkpoint
from safenav.dynamics.data import Episode, build_transitions
from safenav.errors import ConfigError, InvalidValueError
from safenav.io import atomic_copy, atomic_write, file_sha256
from safenav.perception.pillars import PillarConfig
from safenav.sim.courses import (
    FAMILIES,
    HELD_OUT_SEEDS,
    TRAINING_SEEDS,
    generate_course,
    held_out_courses,
)

if TYPE_CHECKING:
    from safenav.workflows.cost_model import DatasetSplit

__all__ = ["PROFILES", "PretrainProfile", "pretrain"]

# The stages import their models when they run: `safenav --help` and the reproduce
# config load this module (for `PROFILES`) and must not load torch.

#: Dynamics courses start at this index of `TRAINING_SEEDS` (cost courses start at 0):
#: other training courses, so the two datasets do not share a drive.
DYNAMICS_FIRST_INDEX = 500_000


@dataclass(frozen=True, kw_only=True)
class PretrainProfile:
    """Sizes of every stage. Cost data: `courses_per_family` training courses of each
    family, each driven once for up to `max_steps` control steps (0.1 s) at a speed
    drawn from `speed_range_mps`; `held_out_courses_per_family` held-out courses.
    Cost network: `pillar_channels`, `unet_depth`, `head_channels`, trained for up to
    `epochs` (`patience`). PENN: `dynamics_rounds` rounds of
    `dynamics_steps_per_round` transitions on episodes of up to
    `dynamics_steps_per_episode` steps, `penn_epochs` each."""

    families: tuple[str, ...] = FAMILIES
    courses_per_family: int = 30
    held_out_courses_per_family: int = 2
    max_steps: int = 900
    speed_range_mps: tuple[float, float] = (2.0, 10.0)
    sweep_stride: int = 25
    lidar_columns: int = 1024
    horizon_secs: float = 3.0
    window_m: tuple[float, float, float, float] = (-6.4, 32.0, -16.0, 16.0)
    workers: int = 2
    pillar_channels: int = 8
    unet_depth: int = 2
    head_channels: int = 16
    epochs: int = 8
    patience: int = 2
    batch_size: int = 4
    learning_rate: float = 2e-3
    anomaly_steps: int = 400
    validation_fraction: float = 0.15
    held_out_fraction: float = 0.0
    dynamics_rounds: int = 3
    dynamics_steps_per_round: int = 6000
    dynamics_steps_per_episode: int = 400
    dynamics_speed_range_mps: tuple[float, float] = (2.0, 12.0)
    disagreement_weight: float = 5.0
    penn_epochs: int = 60
    penn_patience: int = 10
    penn_members: int = 5
    penn_hidden_sizes: tuple[int, ...] = (40, 80, 120, 40)
    dynamics_held_out_courses: int = 5


PROFILES: dict[str, PretrainProfile] = {
    "full": PretrainProfile(),
    "quick": PretrainProfile(
        families=("rough", "grassland"),
        courses_per_family=1,
        held_out_courses_per_family=1,
        max_steps=60,
        speed_range_mps=(5.0, 7.0),
        sweep_stride=3,
        lidar_columns=512,
        window_m=(-6.4, 19.2, -9.6, 9.6),
        workers=1,
        epochs=2,
        patience=2,
        anomaly_steps=30,
        validation_fraction=0.3,
        dynamics_rounds=2,
        dynamics_steps_per_round=120,
        dynamics_steps_per_episode=60,
        penn_epochs=2,
        penn_patience=2,
        penn_members=2,
        penn_hidden_sizes=(16, 16),
        dynamics_held_out_courses=1,
    ),
}


def _pillar_config(profile: PretrainProfile) -> Any:
    x0, x1, y0, y1 = profile.window_m
    return PillarConfig(x_range_m=(x0, x1), y_range_m=(y0, y1))


def _dataset_split(profile: PretrainProfile) -> DatasetSplit:
    """The time-block split of the cost data (gap: the label horizon)."""
    from safenav.workflows.cost_model import DatasetSplit

    return DatasetSplit(
        validation_fraction=profile.validation_fraction,
        held_out_fraction=profile.held_out_fraction,
        gap_secs=profile.horizon_secs,
    )


def _drive_dataset(
    jobs: Sequence[Any], path: Path, profile: PretrainProfile, *, desc: str, quiet: bool
) -> dict[str, Any]:
    from tqdm.auto import tqdm

    from safenav.perception.dataset import save_cost_dataset
    from safenav.workflows.costmap_collection import run_drive_jobs, summarise, total_hours

    config = _pillar_config(profile)
    start = time.perf_counter()

    def bar(results: Any, total: int) -> Any:
        return tqdm(results, total=total, desc=desc, unit="course", disable=quiet)

    results = run_drive_jobs(
        jobs,
        pillar_config=config,
        horizon_secs=profile.horizon_secs,
        sweep_stride=profile.sweep_stride,
        workers=profile.workers,
        progress=bar,
    )
    samples = [s for r in results for s in r.samples]
    if not samples:
        raise InvalidValueError(f"{desc}: the drives gave no labelled sweep")
    save_cost_dataset(samples, path, pillar_config=config, horizon_secs=profile.horizon_secs)
    secs = time.perf_counter() - start
    return {
        "file": path.name,
        "courses": [r.scenario for r in results],
        "driving_hours": round(total_hours(results), 4),
        "sweeps_taken": sum(r.num_sweeps for r in results),
        "labelled_sweeps": len(samples),
        "labelled_cells": sum(s.num_labelled for s in samples),
        "size_mb": round(path.stat().st_size / 1e6, 1),
        "build_secs": round(secs, 1),
        "per_family": summarise(results),
    }


def _cost_stage(
    out: Path, profile: PretrainProfile, *, seed: int, reuse: bool, quiet: bool, log: Any
) -> dict[str, Any]:
    from safenav.perception.anomaly import AnomalyConfig
    from safenav.perception.evaluation import nan_to_none
    from safenav.perception.network import CostNetworkConfig
    from safenav.perception.training import CostTrainingConfig
    from safenav.workflows.cost_model import train_checkpoint
    from safenav.workflows.costmap_collection import training_drive_jobs

    info: dict[str, Any] = {}
    data = out / "cost_dataset.npz"
    if reuse and data.exists():
        info["dataset"] = {"file": data.name, "reused": True}
        log(f"cost data       reusing {data}")
    else:
        jobs = training_drive_jobs(
            profile.courses_per_family,
            families=profile.families,
            speed_range_mps=profile.speed_range_mps,
            max_steps=profile.max_steps,
            seed=seed,
            lidar_columns=profile.lidar_columns,
        )
        info["dataset"] = _drive_dataset(jobs, data, profile, desc="cost data", quiet=quiet)
        d = info["dataset"]
        log(
            f"cost data       {d['driving_hours']:.2f} h driven, {d['labelled_sweeps']} labelled "
            f"sweeps, {d['size_mb']} MB in {d['build_secs']:.0f} s"
        )
    training = CostTrainingConfig(
        epochs=profile.epochs,
        batch_size=profile.batch_size,
        learning_rate=profile.learning_rate,
        patience=profile.patience,
        seed=seed,
        network=CostNetworkConfig(
            pillar_channels=profile.pillar_channels,
            unet_depth=profile.unet_depth,
            head_channels=profile.head_channels,
        ),
        anomaly=AnomalyConfig(num_steps=profile.anomaly_steps),
        progress=not quiet,
    )
    trained = train_checkpoint(
        data,
        out / "costmodel.safetensors",
        split=_dataset_split(profile),
        training=training,
        made_by="safenav pretrain",
    )
    result, secs = trained.result, trained.training_secs
    train, validation = trained.split.train, trained.split.validation
    info["training"] = {
        "train_sweeps": len(train),
        "validation_sweeps": len(validation),
        "epochs": len(result.train_nll),
        "best_epoch": result.best_epoch,
        "validation_nll": (
            result.validation_nll[result.best_epoch] if result.validation_nll else None
        ),
        "sigma_scale": result.sigma_scale,
        "network_secs": round(result.network_secs, 1),
        "anomaly_secs": round(result.anomaly_secs, 1),
        "wall_secs": round(secs, 1),
        "network": dataclasses.asdict(training.network),
    }
    log(
        f"cost model      {len(result.train_nll)} epochs (best {result.best_epoch}) in "
        f"{secs:.0f} s on {len(train)} sweeps"
    )
    return nan_to_none(info)  # type: ignore[no-any-return]


def _evaluate_stage(
    out: Path, profile: PretrainProfile, *, seed: int, reuse: bool, quiet: bool, log: Any
) -> dict[str, Any]:
    from tqdm.auto import tqdm

    from safenav.perception.dataset import load_cost_dataset
    from safenav.perception.evaluation import evaluate_predictor, nan_to_none, write_report
    from safenav.perception.predictor import CostmapPredictor
    from safenav.workflows.costmap_collection import DriveJob

    data = out / "held_out_dataset.npz"
    info: dict[str, Any] = {}
    if reuse and data.exists():
        info["dataset"] = {"file": data.name, "reused": True}
    else:
        rng = np.random.default_rng([seed, 99])
        jobs = []
        courses = held_out_courses(profile.held_out_courses_per_family, families=profile.families)
        for index, scenario in enumerate(courses):
            speed = float(rng.uniform(*profile.speed_range_mps))
            jobs.append(
                DriveJob(
                    scenario=scenario,
                    seed=HELD_OUT_SEEDS.start + index,
                    num_steps=profile.max_steps,
                    target_speed_mps=round(speed, 3),
                    speed_swing_mps=round(float(rng.uniform(0.0, speed / 3.0)), 3),
                    lateral_amplitude_m=min(6.0, scenario.course.half_width_m / 3.0),
                    lidar_columns=profile.lidar_columns,
                )
            )
        info["dataset"] = _drive_dataset(jobs, data, profile, desc="held-out data", quiet=quiet)
    held, _ = load_cost_dataset(data)
    train_samples, _ = load_cost_dataset(out / "cost_dataset.npz")
    predictor = CostmapPredictor.from_checkpoint(out / "costmodel.safetensors")
    split = _dataset_split(profile).apply(train_samples)
    report = evaluate_predictor(
        predictor,
        held,
        train=[train_samples[i] for i in split.train],
        held_out=list(range(len(held))),
        progress=lambda items: tqdm(items, desc="evaluate", unit="sweep", disable=quiet),
    )
    _, json_path = write_report(report, out / "eval")
    rows = json.loads(json_path.read_text())["rows"]
    info["metrics"] = {"file": f"eval/{json_path.name}", "rows": rows}
    log(report.table())
    return nan_to_none(info)  # type: ignore[no-any-return]


def _dynamics_stage(
    out: Path, profile: PretrainProfile, *, seed: int, quiet: bool, log: Any
) -> dict[str, Any]:
    from safenav.dynamics.penn import PENN
    from safenav.dynamics.training import (
        TrainingConfig,
        evaluate_multi_step,
        evaluate_one_step,
        train_penn,
    )
    from safenav.workflows.dynamics_collection import (
        ActiveExplorationPolicy,
        CollectionPolicy,
        collect_episodes,
    )

    start = time.perf_counter()
    course_index = 0
    collect_secs, train_secs = 0.0, 0.0

    def next_course() -> Any:
        nonlocal course_index
        families = profile.families
        family = families[course_index % len(families)]
        index = DYNAMICS_FIRST_INDEX + course_index // len(families)
        course_index += 1
        return generate_course(family, seed=TRAINING_SEEDS[index])

    def collect(policy: CollectionPolicy, budget: int, round_index: int) -> list[Episode]:
        got: list[Episode] = []
        total = 0
        from tqdm.auto import tqdm

        bar = tqdm(total=budget, desc=f"dynamics round {round_index}", unit="step", disable=quiet)
        attempts = 0
        while total < budget:
            attempts += 1
            if attempts > 10 * max(1, budget // 10):
                raise InvalidValueError("dynamics collection: episodes keep ending at once")
            steps = min(profile.dynamics_steps_per_episode, budget - total)
            if steps < 10:
                break
            new = collect_episodes(
                policy,
                scenario=next_course(),
                num_episodes=1,
                steps_per_episode=steps,
                seed=seed * 10_000 + course_index,
                name_prefix=f"round{round_index}-course{course_index}",
            )
            for episode in new:
                got.append(episode)
                total += episode.num_steps
                bar.update(episode.num_steps)
        bar.close()
        return got

    def kinematic_policy() -> ActiveExplorationPolicy:
        return ActiveExplorationPolicy(
            safenav.KinematicBicycle(wheelbase_m=2.7),
            disagreement_weight=0.0,
            speed_range_mps=profile.dynamics_speed_range_mps,
            waypoint_distance_m=(8.0, 20.0),
            waypoints="course",
            num_threads=1,
        )

    config = TrainingConfig(
        epochs=profile.penn_epochs,
        patience=profile.penn_patience,
        seed=seed,
        device="cpu",
        progress=not quiet,
    )
    episodes: list[Episode] = []
    rounds: list[dict[str, Any]] = []
    model: PENN | None = None
    for round_index in range(profile.dynamics_rounds):
        t0 = time.perf_counter()
        policy: ActiveExplorationPolicy
        if model is None:
            policy = kinematic_policy()
        else:
            policy = ActiveExplorationPolicy(
                safenav.EnsembleDynamics.from_module(model, propagation="mean"),
                disagreement_weight=profile.disagreement_weight,
                speed_range_mps=profile.dynamics_speed_range_mps,
                waypoint_distance_m=(8.0, 20.0),
                waypoints="course",
                num_threads=1,
            )
        new = collect(policy, profile.dynamics_steps_per_round, round_index)
        episodes.extend(new)
        collect_secs += time.perf_counter() - t0
        t0 = time.perf_counter()
        result = train_penn(
            PENN(
                num_members=profile.penn_members,
                hidden_sizes=profile.penn_hidden_sizes,
            ),
            build_transitions(episodes),
            config=config,
        )
        train_secs += time.perf_counter() - t0
        model = result.model
        rounds.append(
            {
                "policy": "kinematic waypoints" if round_index == 0 else "active (JRD reward)",
                "episodes": len(new),
                "steps": sum(e.num_steps for e in new),
                "epochs": len(result.train_loss),
                "train_secs": round(time.perf_counter() - t0, 1),
            }
        )
        log(
            f"dynamics        round {round_index}: {rounds[-1]['steps']} steps "
            f"({len(new)} episodes), PENN {len(result.train_loss)} epochs"
        )
    assert model is not None
    # Held-out drives: kinematic waypoint driving on held-out-seed courses.
    held: list[Episode] = []
    policy = kinematic_policy()
    for k, scenario in enumerate(held_out_courses(profile.dynamics_held_out_courses)):
        if k >= profile.dynamics_held_out_courses:
            break
        held += collect_episodes(
            policy,
            scenario=scenario,
            num_episodes=1,
            steps_per_episode=profile.dynamics_steps_per_episode,
            seed=HELD_OUT_SEEDS.start + k,
            name_prefix=f"held-out-{k}",
        )
    metrics: dict[str, Any] = {"held_out_episodes": len(held)}
    if held:
        one = evaluate_one_step(model, build_transitions(held, history_steps=model.history_steps))
        metrics["one_step_rmse"] = {
            "vx_mps": float(one.rmse[0]),
            "vy_mps": float(one.rmse[1]),
            "yaw_rate_radps": float(one.rmse[2]),
        }
        metrics["one_step_nll"] = float(one.nll)
        horizon = 30
        if max(e.num_steps for e in held) >= model.history_steps - 1 + horizon:
            multi = evaluate_multi_step(model, held, horizon_steps=horizon)
            metrics["rmse_30_steps"] = {
                "vx_mps": float(multi.rmse[0]),
                "vy_mps": float(multi.rmse[1]),
                "yaw_rate_radps": float(multi.rmse[2]),
                "windows": int(multi.num_windows),
            }
    save_checkpoint(
        model,
        out / "penn.safetensors",
        training_config=config,
        extra={"made_by": "safenav pretrain", "train_episodes": [e.name for e in episodes]},
    )
    hours = sum(e.num_steps * e.dt_secs for e in episodes) / 3600.0
    return {
        "driving_hours": round(hours, 4),
        "transitions": sum(e.num_steps for e in episodes),
        "episodes": len(episodes),
        "courses": course_index,
        "course_seeds": f"TRAINING_SEEDS[{DYNAMICS_FIRST_INDEX}:{DYNAMICS_FIRST_INDEX}+"
        f"{math.ceil(course_index / len(profile.families))}] x {len(profile.families)} families",
        "rounds": rounds,
        "collect_secs": round(collect_secs, 1),
        "train_secs": round(train_secs, 1),
        "wall_secs": round(time.perf_counter() - start, 1),
        "hidden_sizes": list(profile.penn_hidden_sizes),
        "members": profile.penn_members,
        "held_out": metrics,
    }


def pretrain(
    out_dir: str | Path,
    *,
    profile: PretrainProfile | str = "full",
    seed: int = 0,
    weights_dir: str | Path | None = None,
    reuse: bool = False,
    stages: Sequence[str] = ("cost", "evaluate", "dynamics"),
    command: str | None = None,
    profile_name: str | None = None,
    quiet: bool = False,
    log: Callable[[str], None] = print,
) -> dict[str, Any]:
    """Runs the pipeline of the module docs into `out_dir`; copies the two weight files
    and the manifest to `weights_dir` (e.g. `python/safenav/pretrained`) when given.
    `reuse` keeps datasets already in `out_dir`; `profile_name` names a profile
    object in the manifest; `stages` picks a subset (a stage
    whose output it needs must have run before, into the same `out_dir`). Returns the
    manifest."""
    if isinstance(profile, str):
        if profile not in PROFILES:
            raise ConfigError(f"profile: unknown {profile!r}; expected one of {sorted(PROFILES)}")
        name, settings = profile, PROFILES[profile]
    else:
        name, settings = profile_name or "custom", profile
    unknown = sorted(set(stages) - {"cost", "evaluate", "dynamics"})
    if unknown:
        raise ConfigError(f"stages: unknown {unknown}; expected cost, evaluate, dynamics")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    manifest_path = out / "manifest.json"
    start = time.perf_counter()
    updates: dict[str, Any] = {
        "format": "safenav.pretrained",
        "format_version": 1,
        "package_version": __version__,
        "profile": name,
        "settings": dataclasses.asdict(settings),
        "seed": seed,
        "seed_split": {
            "training": [TRAINING_SEEDS.start, TRAINING_SEEDS.stop - 1],
            "held_out": [HELD_OUT_SEEDS.start, HELD_OUT_SEEDS.stop - 1],
            "cost_courses": f"TRAINING_SEEDS[0:{settings.courses_per_family}] x "
            f"{len(settings.families)} families",
            "dynamics_courses": f"TRAINING_SEEDS[{DYNAMICS_FIRST_INDEX}:] x "
            f"{len(settings.families)} families",
            "evaluation_courses": f"HELD_OUT_SEEDS[0:{settings.held_out_courses_per_family}] x "
            f"{len(settings.families)} families",
            "never": ["q2", "q3", "held-out seeds"],
        },
        "python": sys.version.split()[0],
    }
    commands: dict[str, str] = {}
    this = command or f"safenav pretrain --out {out} --profile {name}"
    if "cost" in stages:
        updates["costmodel"] = _cost_stage(
            out, settings, seed=seed, reuse=reuse, quiet=quiet, log=log
        )
        commands["costmodel"] = this
    if "evaluate" in stages:
        updates["costmodel_evaluation"] = _evaluate_stage(
            out, settings, seed=seed, reuse=reuse, quiet=quiet, log=log
        )
        commands["costmodel_evaluation"] = this
    if "dynamics" in stages:
        updates["penn"] = _dynamics_stage(out, settings, seed=seed, quiet=quiet, log=log)
        commands["penn"] = this
    wall = round(time.perf_counter() - start, 1)
    # Read-modify-write at the end: stages run as separate processes into one folder
    # (e.g. the dynamics beside the cost model) each keep the other's entries.
    manifest: dict[str, Any] = {}
    if manifest_path.exists():
        manifest = json.loads(manifest_path.read_text(encoding="utf-8"))
    manifest.update(updates)
    manifest.setdefault("commands", {}).update(commands)
    manifest.setdefault("wall_secs_by_command", {})[this] = wall
    distinct = sorted(set(manifest["commands"].values()))
    manifest["command"] = " && ".join(distinct)
    files: dict[str, dict[str, Any]] = {}
    for key, file in (("costmodel", "costmodel.safetensors"), ("penn", "penn.safetensors")):
        path = out / file
        if path.exists():
            files[key] = {"file": file, "bytes": path.stat().st_size, "sha256": file_sha256(path)}
    manifest["files"] = files

    def write(tmp: Path) -> None:
        tmp.write_text(json.dumps(manifest, indent=1, sort_keys=True) + "\n", "utf-8")

    atomic_write(manifest_path, write)
    if weights_dir is not None:
        target = Path(weights_dir)
        target.mkdir(parents=True, exist_ok=True)
        for entry in files.values():
            atomic_copy(out / entry["file"], target / entry["file"])
        atomic_copy(manifest_path, target / "manifest.json")
        log(f"installed       {', '.join(e['file'] for e in files.values())} -> {target}")
    return manifest
