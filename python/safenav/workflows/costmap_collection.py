"""Driving courses into cost-dataset samples: one `DriveJob` per episode (a scenario, a
speed profile, a lateral weave), run in this process or in a pool of spawned worker
processes, each episode turned into samples as soon as it is recorded (the full
recording, every sweep and IMU sample, is never kept: only every `sweep_stride`-th
sweep survives, while its labels use every IMU sample). The LiDAR casts only those
sweeps (`lidar_rate_hz = 10 / sweep_stride`; a sweep is instantaneous, so it is the
sweep a 10 Hz LiDAR takes at that moment): casting is most of a drive's cost.

`training_drive_jobs` draws the jobs of the shipped dataset: generated training courses
(`safenav.sim.courses`) of every family, each driven once at a speed drawn uniformly
from `speed_range_mps` (so the Fourier speed features see the range) with a swing of up
to a third of it, weaving across a third of the corridor.
"""

from __future__ import annotations

import math
import multiprocessing
import os
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from safenav.errors import ConfigError
from safenav.perception.dataset import CostDatasetSample, episode_samples, record_drive
from safenav.perception.labels import CwtCost, WelchCost
from safenav.perception.pillars import PillarConfig
from safenav.sim.courses import FAMILIES, training_courses
from safenav.sim.recorder import read_episode
from safenav.sim.scenarios import SimScenario

__all__ = [
    "LIDAR_RATE_HZ",
    "DriveJob",
    "DriveResult",
    "label_recordings",
    "run_drive_jobs",
    "scenario_drive_jobs",
    "training_drive_jobs",
]

LIDAR_RATE_HZ = 10.0
"""The sensor's sweep rate (the paper's and `SimConfig`'s); strides are counted in it."""


@dataclass(frozen=True, kw_only=True)
class DriveJob:
    """One recorded drive: `record_drive(scenario, seed=seed, ...)`."""

    scenario: SimScenario
    seed: int
    num_steps: int
    target_speed_mps: float
    speed_swing_mps: float = 0.0
    lateral_amplitude_m: float = 0.0
    lidar_columns: int = 1024


@dataclass(frozen=True, kw_only=True)
class DriveResult:
    """The samples of one job and what the drive was: `driven_secs` of simulated
    driving, `num_sweeps` sweeps a 10 Hz LiDAR took (before the stride)."""

    job_index: int
    scenario: str
    family: str
    samples: list[CostDatasetSample] = field(default_factory=list)
    driven_secs: float = 0.0
    num_sweeps: int = 0


@dataclass(frozen=True, kw_only=True)
class _Labelling:
    pillar_config: PillarConfig
    horizon_secs: float
    cost_method: CwtCost | WelchCost | None
    sweep_stride: int


def training_drive_jobs(
    courses_per_family: int,
    *,
    first_index: int = 0,
    families: Sequence[str] = FAMILIES,
    speed_range_mps: tuple[float, float] = (2.0, 10.0),
    max_steps: int = 900,
    seed: int = 0,
    lidar_columns: int = 1024,
) -> list[DriveJob]:
    """One job per generated training course (module docs), deterministic in the
    arguments."""
    low, high = speed_range_mps
    if not 0 < low <= high:
        raise ConfigError(f"speed_range_mps: need 0 < low <= high, got {low} {high}")
    if max_steps < 1:
        raise ConfigError(f"max_steps: must be >= 1, got {max_steps}")
    rng = np.random.default_rng([seed, 12])
    jobs = []
    for index, scenario in enumerate(
        training_courses(courses_per_family, first_index=first_index, families=families)
    ):
        speed = float(rng.uniform(low, high))
        swing = float(rng.uniform(0.0, speed / 3.0))
        jobs.append(
            DriveJob(
                scenario=scenario,
                seed=seed * 100_000 + first_index * len(families) + index,
                num_steps=max_steps,
                target_speed_mps=round(speed, 3),
                speed_swing_mps=round(swing, 3),
                lateral_amplitude_m=min(6.0, scenario.course.half_width_m / 3.0),
                lidar_columns=lidar_columns,
            )
        )
    return jobs


def scenario_drive_jobs(
    scenarios: Sequence[SimScenario],
    *,
    episodes_per_scenario: int = 1,
    speed_range_mps: tuple[float, float] = (2.0, 10.0),
    speed_swing_mps: float = 0.0,
    num_steps: int = 900,
    seed: int = 0,
    lidar_columns: int = 1024,
) -> list[DriveJob]:
    """`episodes_per_scenario` jobs on each of `scenarios` (named built-ins or the
    user's own), at speeds evenly spaced over `speed_range_mps`, weaving across a third
    of the corridor so the wheels cover more ground. Not for training data meant to be
    evaluated on the same courses."""
    low, high = speed_range_mps
    if not 0 < low <= high:
        raise ConfigError(f"speed_range_mps: need 0 < low <= high, got {low} {high}")
    if episodes_per_scenario < 1 or num_steps < 1:
        raise ConfigError(
            "episodes_per_scenario and num_steps: need at least one each, got "
            f"{episodes_per_scenario} and {num_steps}"
        )
    jobs = []
    for k, scenario in enumerate(scenarios):
        amplitude = min(6.0, scenario.course.half_width_m / 3.0)
        for e in range(episodes_per_scenario):
            speed = low + (high - low) * (e / max(1, episodes_per_scenario - 1))
            jobs.append(
                DriveJob(
                    scenario=scenario,
                    seed=seed + 100 * k + e,
                    num_steps=num_steps,
                    target_speed_mps=speed,
                    speed_swing_mps=min(speed_swing_mps, 0.5 * speed),
                    lateral_amplitude_m=amplitude,
                    lidar_columns=lidar_columns,
                )
            )
    return jobs


def label_recordings(
    files: Sequence[str | os.PathLike[str]],
    *,
    pillar_config: PillarConfig,
    horizon_secs: float = 2.0,
    cost_method: CwtCost | WelchCost | None = None,
    sweep_stride: int = 5,
) -> list[DriveResult]:
    """The samples of recorded episodes (`safenav.sim.recorder` files, from the
    simulator or a real vehicle), one result per file, as `run_drive_jobs` gives them."""
    results = []
    for index, file in enumerate(files):
        episode = read_episode(file)
        samples = episode_samples(
            episode,
            pillar_config=pillar_config,
            horizon_secs=horizon_secs,
            cost_method=cost_method,
            sweep_stride=sweep_stride,
            crop_to_window=True,
        )
        results.append(
            DriveResult(
                job_index=index,
                scenario=samples[0].scenario if samples else Path(file).stem,
                family=samples[0].env_family if samples else "?",
                samples=samples,
                driven_secs=float(episode.num_steps * episode.dt_secs),
                num_sweeps=int(episode.num_sweeps),
            )
        )
    return results


def _run_one(item: tuple[int, DriveJob, _Labelling]) -> DriveResult:
    index, job, labelling = item
    episode = record_drive(
        job.scenario,
        seed=job.seed,
        num_steps=job.num_steps,
        target_speed_mps=job.target_speed_mps,
        speed_swing_mps=job.speed_swing_mps,
        lateral_amplitude_m=job.lateral_amplitude_m,
        lidar_columns=job.lidar_columns,
        lidar_rate_hz=LIDAR_RATE_HZ / labelling.sweep_stride,
    )
    samples = episode_samples(
        episode,
        pillar_config=labelling.pillar_config,
        horizon_secs=labelling.horizon_secs,
        cost_method=labelling.cost_method,
        sweep_stride=1,  # the LiDAR cast only the kept sweeps
        crop_to_window=True,
    )
    return DriveResult(
        job_index=index,
        scenario=job.scenario.name,
        family=job.scenario.terrain.family,
        samples=samples,
        driven_secs=float(episode.num_steps * episode.dt_secs),
        num_sweeps=int(episode.num_sweeps) * labelling.sweep_stride,
    )


def _init_worker(threads: int) -> None:
    os.environ["SAFENAV_NUM_THREADS"] = str(threads)
    os.environ["RAYON_NUM_THREADS"] = str(threads)


def run_drive_jobs(
    jobs: Sequence[DriveJob],
    *,
    pillar_config: PillarConfig,
    horizon_secs: float = 2.0,
    cost_method: CwtCost | WelchCost | None = None,
    sweep_stride: int = 5,
    workers: int = 1,
    progress: Callable[[Iterable[DriveResult], int], Iterable[DriveResult]] | None = None,
) -> list[DriveResult]:
    """Runs every job and labels its sweeps; results in job order. `workers > 1` runs
    them in spawned processes (never forked: the simulator's thread pool may be live),
    each with one LiDAR thread. `progress(results, total)` may wrap the stream of
    finished jobs (a tqdm bar)."""
    if workers < 1:
        raise ConfigError(f"workers: must be >= 1, got {workers}")
    if sweep_stride < 1:
        raise ConfigError(f"sweep_stride: must be >= 1, got {sweep_stride}")
    labelling = _Labelling(
        pillar_config=pillar_config,
        horizon_secs=horizon_secs,
        cost_method=cost_method,
        sweep_stride=sweep_stride,
    )
    items = [(i, job, labelling) for i, job in enumerate(jobs)]
    wrap = progress if progress is not None else (lambda results, total: results)
    results: list[DriveResult] = []
    if workers == 1 or len(items) <= 1:
        results.extend(wrap(map(_run_one, items), len(items)))
    else:
        threads = max(1, (os.cpu_count() or 1) // workers)
        context = multiprocessing.get_context("spawn")
        with context.Pool(workers, initializer=_init_worker, initargs=(threads,)) as pool:
            results.extend(wrap(pool.imap_unordered(_run_one, items), len(items)))
    results.sort(key=lambda r: r.job_index)
    return results


def summarise(results: Sequence[DriveResult]) -> dict[str, dict[str, float]]:
    """Per family: episodes, driven hours, sweeps taken, samples kept, labelled cells."""
    table: dict[str, dict[str, float]] = {}
    for r in results:
        row = table.setdefault(
            r.family, {"episodes": 0, "hours": 0.0, "sweeps": 0, "samples": 0, "cells": 0}
        )
        row["episodes"] += 1
        row["hours"] += r.driven_secs / 3600.0
        row["sweeps"] += r.num_sweeps
        row["samples"] += len(r.samples)
        row["cells"] += sum(s.num_labelled for s in r.samples)
    return table


def total_hours(results: Sequence[DriveResult]) -> float:
    return math.fsum(r.driven_secs for r in results) / 3600.0
