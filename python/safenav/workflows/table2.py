"""Table II: navigation on Q2 with each method's costmaps, the same controller and
dynamics for all (only the costmap source differs), paired seeds.

Per method: the success rate (goal reached), and the mean and max over every physics
step of every run of |vertical velocity|, |vertical acceleration|, |roll
acceleration| and |pitch acceleration| (the paper's "average and maximum motions of
the vehicle across all trials"), with the failure reasons, the mean speed and the
navigator's cycle time. The runs, their seeds and their resumable store are
`safenav.workflows.navigation_runs`: an interrupted table resumes, and a method added later
costs only its own runs.
"""

from __future__ import annotations

import csv
import math
import os
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from safenav.errors import ConfigError
from safenav.executor import LocalExecutor
from safenav.io import atomic_write_text, save_figure
from safenav.navigation.episode import MOTION_COLUMNS, NavigationLog, motion_summary
from safenav.sim.env import TRUTH_COLUMNS
from safenav.workflows.navigation_runs import RunSettings, RunStore, drive_runs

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
    executor: Any = None,
    runs_dir: str | os.PathLike[str] | None = None,
    weights_dir: str | os.PathLike[str] | None = None,
    controller: Sequence[tuple[str, Any]] = (),
    on_run: Callable[[NavigationLog], None] | None = None,
) -> tuple[list[Table2Row], list[NavigationLog]]:
    """Drives `runs` paired seeds per method (`workflows.navigation_runs`); returns the
    rows and every run's log. `max_steps` cuts every run short (tests; a cut run
    counts as a failure, `max_steps`); `executor` (a `safenav.executor`) drives the
    runs, default `workers` local processes (same results); `runs_dir` keeps finished
    runs and reuses them; `weights_dir` and `controller` as in `RunSettings`."""
    if workers < 1:
        raise ConfigError(f"workers: must be >= 1, got {workers}")
    settings = RunSettings(
        scenario=scenario,
        lidar_columns=lidar_columns,
        num_threads=num_threads,
        max_steps=max_steps,
        weights_dir=None if weights_dir is None else str(weights_dir),
        controller=tuple(controller),
    )
    logs = drive_runs(
        settings,
        methods=methods,
        runs=runs,
        seed=seed,
        executor=LocalExecutor(workers) if executor is None else executor,
        store=None if runs_dir is None else RunStore(runs_dir),
        on_run=on_run,
    )
    rows = [summarise(m, [log for log in logs if log.method == m]) for m in methods]
    return rows, logs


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
    timings: bool = True,
) -> list[Path]:
    """Writes `table2.csv` (one row per method), `table2_runs.csv` (one per run) and
    `table2.md` (ours beside the paper's) into `out_dir`; returns the paths. Without
    `timings` the CSVs hold no wall-clock figure (cycle times, run wall time): the
    same seeds give the same bytes on any machine or executor."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    header = ["method", "runs", "successes", "success_rate"]
    for name in MOTION_COLUMNS:
        header += [f"{name}_mean", f"{name}_max"]
    header += ["mean_speed_mps"] + (["cycle_p50_ms", "cycle_p95_ms"] if timings else [])
    header += ["failures"]
    lines = [header]
    for row in rows:
        values: list[Any] = [row.method, row.runs, row.successes, row.successes / row.runs]
        for name in MOTION_COLUMNS:
            values += list(row.motion[name])
        failures = ";".join(f"{k}={v}" for k, v in row.failures.items())
        values += [row.mean_speed_mps]
        values += [row.cycle_p50_ms, row.cycle_p95_ms] if timings else []
        values += [failures]
        lines.append([_cell(v) for v in values])
    paths = [out / "table2.csv", out / "table2_runs.csv", out / "table2.md"]
    atomic_write_text(paths[0], _csv(lines))
    run_lines = [["method", "seed", "outcome", "steps", "duration_secs"]]
    run_lines[0] += ["wall_secs", "p95_ms"] if timings else []
    for log in logs:
        line = [log.method, str(log.seed), log.outcome, str(len(log.commands))]
        line.append(_cell(log.duration_secs))
        if timings:
            total = log.timings_ms["total"]
            p95 = float(np.percentile(total, 95)) if len(total) else math.nan
            line += [_cell(log.wall_secs), _cell(p95)]
        run_lines.append(line)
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
