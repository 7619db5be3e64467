"""Table II: navigation on Q2 with each method's costmaps, the same controller and
dynamics for all (only the costmap source differs), paired seeds.

Per method: the success rate (goal reached), and the mean and max over every physics
step of every run of |vertical velocity|, |vertical acceleration|, |roll
acceleration| and |pitch acceleration| (the paper's "average and maximum motions of
the vehicle across all trials"), with the failure reasons, the mean speed and the
navigator's cycle time. Seeds: run `i` of every method uses seed `seed + i` for the
env and the controller's noise.

Resumable: with `runs_dir`, each finished run is saved there (`<method>-<seed>.npz`,
written atomically) under a key of everything that decides it (scenario, LiDAR
columns, step cap, method, seed, the navigator's settings, the SHA-256 of the weights
the method loads, the package version; code changes within a version are not seen).
A rerun loads the runs whose key matches and drives only the rest, so an interrupted
table resumes and a method added later costs only its own runs.
"""

from __future__ import annotations

import csv
import hashlib
import json
import math
import os
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from safenav.errors import ConfigError
from safenav.io import atomic_write, atomic_write_text
from safenav.navigation.episode import MOTION_COLUMNS, NavigationLog, motion_summary, run_episode
from safenav.navigation.navigator import METHODS, Navigator, NavigatorConfig

__all__ = [
    "PAPER_TABLE2",
    "Table2Row",
    "plot_table2",
    "run_table2",
    "summarise",
    "write_table2",
]

PAPER_TABLE2: dict[str, dict[str, Any]] = {
    "elevation": {
        "label": "Elevation Based",
        "success": (7, 15),
        "motion": ((0.152, 2.766), (1.254, 40.108), (1.287, 54.783), (1.177, 34.029)),
    },
    "slope": {
        "label": "Slope Based",
        "success": (6, 15),
        "motion": ((0.128, 1.846), (0.999, 30.481), (1.018, 38.910), (0.953, 26.822)),
    },
    "ours": {
        "label": "Ours (w.o. Adaptation)",
        "success": (14, 15),
        "motion": ((0.109, 1.690), (0.868, 27.948), (0.899, 36.022), (0.878, 27.046)),
    },
    "ours_adapt": {
        "label": "Ours (w. Adaptation)",
        "success": (15, 15),
        "motion": ((0.106, 1.591), (0.854, 25.686), (0.892, 32.217), (0.849, 22.079)),
    },
}
"""The paper's Table II: success, then (mean, max) of each of `MOTION_COLUMNS`."""

FAILURE_OUTCOMES = ("rollover", "off_course", "stuck", "time_limit", "max_steps", "error")


@dataclass(frozen=True)
class Table2Row:
    """One method's row (module docs)."""

    method: str
    runs: int
    successes: int
    motion: dict[str, tuple[float, float]]
    failures: dict[str, int]
    mean_speed_mps: float
    cycle_p50_ms: float
    cycle_p95_ms: float


def summarise(method: str, logs: Sequence[NavigationLog]) -> Table2Row:
    """The row of `method` from its runs."""
    if not logs:
        raise ConfigError(f"logs: no run of {method!r}")
    truth = np.concatenate([log.truth for log in logs])
    speeds = np.concatenate([np.hypot(log.states[1:, 3], log.states[1:, 4]) for log in logs])
    cycles = np.concatenate([log.timings_ms["total"] for log in logs])
    failures = Counter(log.outcome for log in logs if not log.reached_goal)
    return Table2Row(
        method=method,
        runs=len(logs),
        successes=sum(log.reached_goal for log in logs),
        motion=motion_summary(truth),
        failures=dict(sorted(failures.items())),
        mean_speed_mps=float(speeds.mean()) if len(speeds) else 0.0,
        cycle_p50_ms=float(np.percentile(cycles, 50)) if len(cycles) else math.nan,
        cycle_p95_ms=float(np.percentile(cycles, 95)) if len(cycles) else math.nan,
    )


def run_table2(
    *,
    methods: Sequence[str] = ("elevation", "slope", "ours"),
    runs: int = 15,
    seed: int = 0,
    scenario: str = "q2",
    lidar_columns: int = 1024,
    num_threads: int | None = None,
    max_steps: int | None = None,
    workers: int = 1,
    runs_dir: str | os.PathLike[str] | None = None,
    make_navigator: Callable[[str], Navigator] | None = None,
    on_run: Callable[[NavigationLog], None] | None = None,
) -> tuple[list[Table2Row], list[NavigationLog]]:
    """Drives `runs` paired seeds per method; returns the rows and every run's log.
    `make_navigator(method)` defaults to `Navigator.pretrained(method)`; `max_steps`
    cuts every run short (tests; a cut run counts as a failure, `max_steps`);
    `workers` > 1 drives runs in that many processes (same results); `runs_dir` keeps
    finished runs and reuses them (module docs; ignored with `make_navigator`, whose
    navigators the key cannot describe)."""

    unknown = [m for m in methods if m not in METHODS]
    if make_navigator is None and unknown:
        raise ConfigError(f"methods: unknown {unknown}; expected some of {METHODS}")
    if not methods:
        raise ConfigError("methods: expected at least one method")
    if runs < 1:
        raise ConfigError(f"runs: must be >= 1, got {runs}")
    if workers < 1:
        raise ConfigError(f"workers: must be >= 1, got {workers}")
    tasks = [(method, seed + run) for method in methods for run in range(runs)]
    settings = _RunSettings(scenario, lidar_columns, num_threads, max_steps)
    store = None if runs_dir is None or make_navigator is not None else _RunStore(runs_dir)
    done: dict[tuple[str, int], NavigationLog] = {}
    if store is not None:
        for method, run_seed in tasks:
            kept = store.load(settings, method, run_seed)
            if kept is not None:
                done[method, run_seed] = kept
                if on_run is not None:
                    on_run(kept)
    todo = [task for task in tasks if task not in done]

    def finished(log: NavigationLog) -> None:
        done[log.method, log.seed] = log
        if store is not None:
            store.save(settings, log)
        if on_run is not None:
            on_run(log)

    if workers <= 1 or make_navigator is not None or len(todo) <= 1:
        for method, run_seed in todo:
            finished(_run_one(settings, method, run_seed, make_navigator))
    else:
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor

        # Runs are independent and seeded: the same logs whichever worker drives them.
        # spawn, not fork: a forked child would inherit torch's and rayon's threads.
        context = multiprocessing.get_context("spawn")
        with ProcessPoolExecutor(workers, mp_context=context) as pool:
            futures = [pool.submit(_run_one, settings, m, s, None) for m, s in todo]
            for future in futures:
                finished(future.result())
    logs = [done[task] for task in tasks]
    rows = [summarise(m, [log for log in logs if log.method == m]) for m in methods]
    return rows, logs


@dataclass(frozen=True)
class _RunSettings:
    scenario: str
    lidar_columns: int
    num_threads: int | None
    max_steps: int | None


_NAVIGATORS: dict[str, Navigator] = {}
"""A worker's navigators, one per method, kept across its runs (weights load once)."""


def _run_one(
    settings: _RunSettings,
    method: str,
    run_seed: int,
    make_navigator: Callable[[str], Navigator] | None,
) -> NavigationLog:
    from safenav.sim.env import OffroadEnv, SimConfig

    if make_navigator is not None:
        navigator = make_navigator(method)
    else:
        if method not in _NAVIGATORS:
            _NAVIGATORS[method] = Navigator.pretrained(
                method,  # type: ignore[arg-type]
                num_threads=settings.num_threads,
            )
        navigator = _NAVIGATORS[method]
    _reseed(navigator, run_seed)
    env = OffroadEnv(settings.scenario, config=SimConfig(lidar_columns=settings.lidar_columns))
    try:
        log = run_episode(env, navigator, seed=run_seed, max_steps=settings.max_steps)
    finally:
        env.close()
    log.method = method
    return log


class _RunStore:
    """Finished runs on disk, one `.npz` per (method, seed), each with the key of the
    settings and weights that made it."""

    def __init__(self, folder: str | os.PathLike[str]) -> None:
        self.folder = Path(folder)

    def _file(self, method: str, seed: int) -> Path:
        return self.folder / f"{method}-{seed}.npz"

    @staticmethod
    def key(settings: _RunSettings, method: str, seed: int) -> str:
        import safenav
        from safenav import pretrained

        weights = {"ours": ("costmodel", "penn"), "ours_adapt": ("costmodel_meta", "penn")}.get(
            method, ("penn",)
        )
        digests = {}
        for name in weights:
            with open(pretrained.path(name), "rb") as handle:
                digests[name] = hashlib.sha256(handle.read()).hexdigest()
        scenario = settings.scenario
        if os.path.isfile(scenario):  # a TOML course: its content, not its path
            with open(scenario, "rb") as handle:
                scenario = hashlib.sha256(handle.read()).hexdigest()
        described = {
            # The navigator every run of a method gets (`_run_one`): the default
            # settings (weights, map, controller), threads aside (bit-identical).
            "navigator": repr(NavigatorConfig().controller.replace(num_threads=1))
            + repr(NavigatorConfig().local_map),
            "scenario": scenario,
            "lidar_columns": settings.lidar_columns,
            "max_steps": settings.max_steps,
            "method": method,
            "seed": seed,
            "weights": digests,
            "version": safenav.__version__,
        }
        return hashlib.sha256(json.dumps(described, sort_keys=True).encode()).hexdigest()

    def load(self, settings: _RunSettings, method: str, seed: int) -> NavigationLog | None:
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
                )
        except (OSError, ValueError, KeyError) as error:  # a damaged file: drive again
            print(f"safenav: ignoring {file} ({error})")
            return None

    def save(self, settings: _RunSettings, log: NavigationLog) -> None:
        meta = {
            "key": self.key(settings, log.method, log.seed),
            "method": log.method,
            "scenario": log.scenario,
            "seed": log.seed,
            "faults": log.faults,
            "termination": log.termination,
            "truncated": log.truncated,
            "wall_secs": log.wall_secs,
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


def _reseed(navigator: Navigator, seed: int) -> None:
    """The controller's noise seed for a run (a new controller, same settings)."""
    from safenav.control import Controller

    config = navigator.controller.config.replace(seed=seed)
    navigator.controller = Controller(navigator.controller.dynamics, config=config)


# Output ---------------------------------------------------------------------------------

_MOTION_LABELS = {
    "vertical_velocity_mps": "Vertical vel. [m/s]",
    "vertical_accel_mps2": "Vertical acc. [m/s^2]",
    "roll_accel_radps2": "Roll acc. [rad/s^2]",
    "pitch_accel_radps2": "Pitch acc. [rad/s^2]",
}


def write_table2(
    rows: Sequence[Table2Row],
    logs: Sequence[NavigationLog],
    out_dir: str | os.PathLike[str],
    *,
    command: str = "",
) -> list[Path]:
    """Writes `table2.csv` (one row per method), `table2_runs.csv` (one per run) and
    `table2.md` (ours beside the paper's) into `out_dir`; returns the paths."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    header = ["method", "runs", "successes", "success_rate"]
    for name in MOTION_COLUMNS:
        header += [f"{name}_mean", f"{name}_max"]
    header += ["mean_speed_mps", "cycle_p50_ms", "cycle_p95_ms", "failures"]
    lines = [header]
    for row in rows:
        values: list[Any] = [row.method, row.runs, row.successes, row.successes / row.runs]
        for name in MOTION_COLUMNS:
            values += list(row.motion[name])
        failures = ";".join(f"{k}={v}" for k, v in row.failures.items())
        values += [row.mean_speed_mps, row.cycle_p50_ms, row.cycle_p95_ms, failures]
        lines.append([_cell(v) for v in values])
    paths = [out / "table2.csv", out / "table2_runs.csv", out / "table2.md"]
    atomic_write_text(paths[0], _csv(lines))
    run_lines = [["method", "seed", "outcome", "steps", "duration_secs", "wall_secs", "p95_ms"]]
    for log in logs:
        p95 = float(np.percentile(log.timings_ms["total"], 95)) if len(log.commands) else math.nan
        run_lines.append(
            [
                log.method,
                str(log.seed),
                log.outcome,
                str(len(log.commands)),
                _cell(log.duration_secs),
                _cell(log.wall_secs),
                _cell(p95),
            ]
        )
    atomic_write_text(paths[1], _csv(run_lines))
    atomic_write_text(paths[2], markdown_table2(rows, command=command))
    return paths


def markdown_table2(rows: Sequence[Table2Row], *, command: str = "") -> str:
    """Ours and the paper's Table II as one markdown table (mean / max per column)."""
    head = "| method | success | " + " | ".join(_MOTION_LABELS[n] for n in MOTION_COLUMNS)
    head += " | failures | mean speed [m/s] | cycle p95 [ms] |\n"
    head += "|---" * (3 + len(MOTION_COLUMNS) + 2) + "|\n"
    body = ""
    for row in rows:
        motion = " | ".join(
            f"{m:.3f} / {x:.2f}" for m, x in (row.motion[n] for n in MOTION_COLUMNS)
        )
        failures = ", ".join(f"{k} {v}" for k, v in row.failures.items()) or "none"
        body += (
            f"| safenav: {row.method} | {row.successes}/{row.runs} | {motion} | {failures} | "
            f"{row.mean_speed_mps:.2f} | {row.cycle_p95_ms:.0f} |\n"
        )
    for row in rows:
        paper = PAPER_TABLE2.get(row.method)
        if paper is None:
            continue
        motion = " | ".join(f"{m:.3f} / {x:.2f}" for m, x in paper["motion"])
        s, n = paper["success"]
        body += f"| paper: {paper['label']} | {s}/{n} | {motion} | | | |\n"
    note = f"\n`{command}`\n" if command else ""
    return (
        "Table II on Q2 (mean / max over every physics step of every run; the paper's "
        "rows are IPG CarMaker, ours the safenav simulator).\n\n" + head + body + note
    )


def plot_table2(logs: Sequence[NavigationLog], path: str | os.PathLike[str]) -> Path:
    """The runs' trajectories, one panel per method, coloured by |vertical accel|."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from safenav.io import save_figure
    from safenav.sim.env import TRUTH_COLUMNS

    methods = list(dict.fromkeys(log.method for log in logs))
    fig, axes = plt.subplots(
        len(methods), 1, figsize=(10, 2.6 * len(methods)), squeeze=False, sharex=True
    )
    x_col, y_col = TRUTH_COLUMNS.index("x_m"), TRUTH_COLUMNS.index("y_m")
    a_col = TRUTH_COLUMNS.index("vertical_accel_mps2")
    scatter = None
    for ax, method in zip(axes[:, 0], methods, strict=True):
        for log in (log for log in logs if log.method == method):
            t = log.truth[::4]
            scatter = ax.scatter(
                t[:, x_col],
                t[:, y_col],
                c=np.abs(t[:, a_col]),
                s=1.0,
                cmap="inferno",
                vmin=0.0,
                vmax=10.0,
            )
        done = sum(log.reached_goal for log in logs if log.method == method)
        total = sum(1 for log in logs if log.method == method)
        ax.set_title(f"{method}: {done}/{total} reached the goal", fontsize=9)
        ax.set_ylabel("y [m]")
        ax.set_aspect("equal", adjustable="datalim")
    axes[-1, 0].set_xlabel("x [m]")
    if scatter is not None:
        fig.colorbar(scatter, ax=axes[:, 0], label="|vertical acc.| [m/s^2]", shrink=0.8)
    return save_figure(fig, path)


def _cell(value: Any) -> str:
    if isinstance(value, float):
        return repr(value)
    return str(value)


def _csv(lines: Sequence[Sequence[str]]) -> str:
    import io

    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerows(lines)
    return buffer.getvalue()
