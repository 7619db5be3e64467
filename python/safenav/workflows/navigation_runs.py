"""Paired, seeded navigation runs of several methods on one course, kept on disk and
run by any `safenav.executor` (Table II on Q2, the Q3 re-encounter experiment).

Run `i` of every method uses seed `seed + i` for the env and the controller's noise.
Each method's navigator is `Navigator.pretrained(method)` on the settings' weights
(the shipped ones, or `weights_dir`) and controller overrides, the same for every
method: only the costmap source differs. A run depends on nothing but its settings,
method and seed (the controller is bit-identical for any thread count; torch runs
on `torch_threads` intra-op threads inside the job), so any executor gives the same
logs.

Resumable: with a `RunStore`, each finished run is saved (`<method>-<seed>.npz`,
written atomically) under a key of everything that decides it (scenario, LiDAR
columns, step cap, method, seed, the navigator's settings, the SHA-256 of the weights
the method loads, the package version; code changes within a version are not seen).
A rerun loads the runs whose key matches and drives only the rest.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

import safenav
from safenav import pretrained
from safenav.control import Controller
from safenav.errors import ConfigError
from safenav.executor import LocalExecutor
from safenav.io import atomic_write
from safenav.navigation.episode import NavigationLog, run_episode
from safenav.navigation.navigator import METHODS, Navigator, NavigatorConfig
from safenav.sim.env import OffroadEnv, SimConfig

__all__ = [
    "RunSettings",
    "RunStore",
    "drive_run",
    "drive_runs",
    "navigator_config",
    "run_progress",
]

_CONTROLLER_KEYS = ("num_samples", "horizon_steps", "temperature")
_WEIGHT_KEYS = (
    "track",
    "track_lethal",
    "stable",
    "stable_std",
    "speed",
    "target_speed_mps",
    "disagreement",
)


@dataclass(frozen=True)
class RunSettings:
    """What every run of an experiment shares: the course (`scenario`, a built-in
    name or a TOML file), `lidar_columns`, `max_steps` (None: the episode's own
    limit), the controller's `num_threads` (results do not depend on it),
    `torch_threads` per run, `weights_dir` (None: the shipped weights) and
    `controller` overrides: `(name, value)` pairs of `ControllerConfig` fields
    (`num_samples` K, `horizon_steps` T, `temperature`) or of its `CostWeights`
    (`track` a1, `stable` a2, `speed` a3, `stable_std`, `target_speed_mps`,
    `disagreement` w_D); `adaptation`: `(name, value)` pairs of "ours_adapt"'s
    `OnlineAdaptationConfig` (`start_after_impacts`: Q3's vehicle adapts after
    meeting three obstacles)."""

    scenario: str = "q2"
    lidar_columns: int = 1024
    num_threads: int | None = None
    max_steps: int | None = None
    torch_threads: int = 1
    weights_dir: str | None = None
    controller: tuple[tuple[str, Any], ...] = field(default=())
    adaptation: tuple[tuple[str, Any], ...] = field(default=())

    def __post_init__(self) -> None:
        known = set(_CONTROLLER_KEYS) | set(_WEIGHT_KEYS)
        unknown = sorted(name for name, _ in self.controller if name not in known)
        if unknown:
            raise ConfigError(f"controller: unknown settings {unknown}; known: {sorted(known)}")
        if self.adaptation:
            # Deferred: the adapter's module imports torch.
            from safenav.perception.online import OnlineAdaptationConfig

            OnlineAdaptationConfig().with_overrides(dict(self.adaptation))  # names and values
        if self.max_steps is not None and self.max_steps < 1:
            raise ConfigError(f"max_steps: must be >= 1 or None, got {self.max_steps}")
        if self.torch_threads < 1:
            raise ConfigError(f"torch_threads: must be >= 1, got {self.torch_threads}")


def navigator_config(settings: RunSettings) -> NavigatorConfig:
    """The navigator settings every run of `settings` drives with."""
    base = NavigatorConfig()
    overrides = dict(settings.controller)
    weights = base.controller.weights
    weight_changes = {k: v for k, v in overrides.items() if k in _WEIGHT_KEYS}
    controller_changes = {k: v for k, v in overrides.items() if k in _CONTROLLER_KEYS}
    if weight_changes:
        controller_changes["weights"] = dataclasses.replace(weights, **weight_changes)
    controller = base.controller.replace(**controller_changes)
    if settings.num_threads is not None:
        controller = controller.replace(num_threads=settings.num_threads)
    return dataclasses.replace(base, controller=controller)


_NAVIGATORS: dict[tuple[str, RunSettings], Navigator] = {}
"""A worker's navigators, one per (method, settings), kept across its runs (weights
load once)."""


def drive_run(job: tuple[RunSettings, str, int]) -> NavigationLog:
    """One run, `(settings, method, seed)`: a job for `safenav.executor`."""
    import torch

    settings, method, seed = job
    torch.set_num_threads(settings.torch_threads)
    key = (method, settings)
    if key not in _NAVIGATORS:
        _NAVIGATORS[key] = Navigator.pretrained(
            method,  # type: ignore[arg-type]
            config=navigator_config(settings),
            weights_dir=settings.weights_dir,
            adaptation=dict(settings.adaptation) if method == "ours_adapt" else None,
        )
    navigator = _NAVIGATORS[key]
    # The controller's noise seed for this run: a new controller, same settings.
    config = navigator.controller.config.replace(seed=seed)
    navigator.controller = Controller(navigator.controller.dynamics, config=config)
    env = OffroadEnv(settings.scenario, config=SimConfig(lidar_columns=settings.lidar_columns))
    try:
        log = run_episode(env, navigator, seed=seed, max_steps=settings.max_steps)
    finally:
        env.close()
    log.method = method
    return log


def drive_runs(
    settings: RunSettings,
    *,
    methods: Sequence[str],
    runs: int,
    seed: int = 0,
    executor: Any = None,
    store: RunStore | None = None,
    on_run: Callable[[NavigationLog], None] | None = None,
) -> list[NavigationLog]:
    """Every method's `runs` paired seeds, method-major; kept runs from `store` are
    reused, the rest driven by `executor` (default: here) and saved to it."""
    unknown = [m for m in methods if m not in METHODS]
    if unknown:
        raise ConfigError(f"methods: unknown {unknown}; expected some of {METHODS}")
    if not methods:
        raise ConfigError("methods: expected at least one method")
    if runs < 1:
        raise ConfigError(f"runs: must be >= 1, got {runs}")
    executor = LocalExecutor() if executor is None else executor
    tasks = [(method, seed + run) for method in methods for run in range(runs)]
    done: dict[tuple[str, int], NavigationLog] = {}
    if store is not None:
        for method, run_seed in tasks:
            kept = store.load(settings, method, run_seed)
            if kept is not None:
                done[method, run_seed] = kept
                if on_run is not None:
                    on_run(kept)
    todo = [(settings, m, s) for m, s in tasks if (m, s) not in done]
    for log in executor.map(drive_run, todo):
        done[log.method, log.seed] = log
        if store is not None:
            store.save(settings, log)
        if on_run is not None:
            on_run(log)
    return [done[task] for task in tasks]


@contextmanager
def run_progress(
    total: int, *, desc: str | None = None, quiet: bool = False
) -> Iterator[Callable[[NavigationLog], None]]:
    """A progress bar (with ETA) over `total` runs; yields the `on_run` of
    `drive_runs` that advances it and names the last run's outcome."""
    from tqdm.auto import tqdm

    bar = tqdm(total=total, unit="run", desc=desc, disable=quiet)

    def on_run(log: NavigationLog) -> None:
        bar.set_postfix_str(f"{log.method} seed {log.seed}: {log.outcome}")
        bar.update(1)

    try:
        yield on_run
    finally:
        bar.close()


class RunStore:
    """Finished runs on disk, one `.npz` per (method, seed), each with the key of the
    settings and weights that made it (module docs)."""

    def __init__(self, folder: str | os.PathLike[str]) -> None:
        self.folder = Path(folder)

    def _file(self, method: str, seed: int) -> Path:
        return self.folder / f"{method}-{seed}.npz"

    @staticmethod
    def key(settings: RunSettings, method: str, seed: int) -> str:
        weights = {"ours": ("costmodel", "penn"), "ours_adapt": ("costmodel_meta", "penn")}.get(
            method, ("penn",)
        )
        digests = {}
        for name in weights:
            path = pretrained.path(name, weights_dir=settings.weights_dir)
            with open(path, "rb") as handle:
                digests[name] = hashlib.sha256(handle.read()).hexdigest()
        scenario = settings.scenario
        if os.path.isfile(scenario):  # a TOML course: its content, not its path
            with open(scenario, "rb") as handle:
                scenario = hashlib.sha256(handle.read()).hexdigest()
        config = navigator_config(settings)
        described = {
            # Threads aside (bit-identical), the navigator every run gets.
            "navigator": repr(config.controller.replace(num_threads=1)) + repr(config.local_map),
            "scenario": scenario,
            "lidar_columns": settings.lidar_columns,
            "max_steps": settings.max_steps,
            "torch_threads": settings.torch_threads,
            "method": method,
            "seed": seed,
            "weights": digests,
            "version": safenav.__version__,
        }
        if settings.adaptation and method == "ours_adapt":
            described["adaptation"] = sorted(settings.adaptation)
        return hashlib.sha256(json.dumps(described, sort_keys=True).encode()).hexdigest()

    def load(self, settings: RunSettings, method: str, seed: int) -> NavigationLog | None:
        file = self._file(method, seed)
        if not file.is_file():
            return None
        try:
            with np.load(file, allow_pickle=False) as data:
                meta = json.loads(str(data["meta"]))
                if meta.get("key") != self.key(settings, method, seed):
                    return None
                timings = {
                    k[len("timing_") :]: data[k] for k in data.files if k.startswith("timing_")
                }
                return NavigationLog(
                    method=meta["method"],
                    scenario=meta["scenario"],
                    seed=int(meta["seed"]),
                    states=data["states"],
                    commands=data["commands"],
                    truth=data["truth"],
                    timings_ms=timings,
                    faults=list(meta["faults"]),
                    termination=meta["termination"],
                    truncated=bool(meta["truncated"]),
                    wall_secs=float(meta["wall_secs"]),
                    adaptation=meta.get("adaptation"),
                )
        except (OSError, ValueError, KeyError) as error:  # a damaged file: drive again
            print(f"safenav: ignoring {file} ({error})")
            return None

    def save(self, settings: RunSettings, log: NavigationLog) -> None:
        meta = {
            "key": self.key(settings, log.method, log.seed),
            "method": log.method,
            "scenario": log.scenario,
            "seed": log.seed,
            "faults": log.faults,
            "termination": log.termination,
            "truncated": log.truncated,
            "wall_secs": log.wall_secs,
            "adaptation": log.adaptation,
        }
        arrays: dict[str, Any] = {
            "states": log.states,
            "commands": log.commands,
            "truth": log.truth,
            **{f"timing_{k}": np.asarray(v) for k, v in log.timings_ms.items()},
        }

        def write(tmp: Path) -> None:
            with open(tmp, "wb") as handle:
                np.savez(handle, meta=np.array(json.dumps(meta)), **arrays)

        self.folder.mkdir(parents=True, exist_ok=True)
        atomic_write(self._file(log.method, log.seed), write)
