"""Q3: does adaptation lower the impacts when an obstacle is met again?

"ours" and "ours_adapt" drive Q3's three laps on the same seeds
(`safenav.workflows.navigation_runs`). For every run, every obstacle and every lap, the peak
|vertical acceleration| and the peak rotational impact `sqrt(roll_acc^2 +
pitch_acc^2)` while the car is over it (`encounters.q3_obstacle_encounters`, from the
simulator's ground truth: evaluation only). Per method and seed, the re-encounter
change is the sum over obstacles of (peak on laps 2 and 3) - (peak on lap 1), in
percent of the lap-1 sum (over the obstacles met on lap 1 and again); a one-sided
paired sign-flip permutation test (exact for up to 16 seeds) asks whether it is below
zero, and a second one whether it is lower with adaptation than without, seed by
seed.
"""

from __future__ import annotations

import csv
import io
import itertools
import math
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from safenav.io import atomic_write_text, save_figure
from safenav.navigation.episode import NavigationLog
from safenav.sim.env import TRUTH_COLUMNS
from safenav.workflows.encounters import q3_obstacle_encounters

__all__ = [
    "GROUPS",
    "encounter_rows",
    "markdown_q3",
    "paired_sign_flip_p",
    "plot_q3",
    "summarise_q3",
    "write_q3",
]

IMPACTS = ("peak_vertical_accel_mps2", "peak_rotational_accel_radps2")


def encounter_rows(logs: Sequence[NavigationLog]) -> list[dict[str, Any]]:
    """One row per (run, obstacle, lap) the car met."""
    rows = []
    for log in logs:
        for met in q3_obstacle_encounters(log.scenario, log.truth, truth_columns=TRUTH_COLUMNS):
            if met.met:
                rows.append(
                    {
                        "method": log.method,
                        "seed": log.seed,
                        "obstacle": met.obstacle_index,
                        "shape": met.shape,
                        "unseen": met.unseen,
                        "lap": met.lap,
                        "start_secs": met.start_secs,
                        **{k: getattr(met, k) for k in IMPACTS},
                    }
                )
    return rows


def paired_sign_flip_p(differences: Sequence[float], *, seed: int = 0) -> float:
    """One-sided p-value of `mean(differences) < 0` under random signs (the paired
    permutation test): exact over all 2^n sign patterns for n <= 16, else 100,000
    seeded draws. NaN with no difference."""
    d = np.asarray([x for x in differences if math.isfinite(x)], np.float64)
    if len(d) == 0:
        return math.nan
    observed = d.mean()
    if len(d) <= 16:
        signs = np.array(list(itertools.product((1.0, -1.0), repeat=len(d))))
    else:
        signs = np.random.default_rng(seed).choice((1.0, -1.0), size=(100_000, len(d)))
    means = (signs * np.abs(d)).mean(axis=1)
    return float(np.mean(means <= observed + 1e-12))


def _per_seed_change(rows: Sequence[dict[str, Any]], method: str, impact: str) -> dict[int, float]:
    """Seed -> the change of the summed peaks, laps 2-3 (mean of the two) against lap
    1, over the obstacles met on lap 1 and again, in percent of the lap-1 sum (a
    ratio of sums: an obstacle barely felt on lap 1 cannot dominate it)."""
    by: dict[tuple[int, int], dict[int, float]] = {}
    for row in rows:
        if row["method"] == method:
            by.setdefault((row["seed"], row["obstacle"]), {})[row["lap"]] = row[impact]
    sums: dict[int, list[float]] = {}
    for (seed, _), laps in by.items():
        again = [laps[k] for k in (2, 3) if k in laps]
        if 1 in laps and again:
            first_sum, again_sum = sums.setdefault(seed, [0.0, 0.0])
            sums[seed] = [first_sum + laps[1], again_sum + float(np.mean(again))]
    return {
        seed: 100.0 * (again - first) / first
        for seed, (first, again) in sorted(sums.items())
        if first > 0
    }


GROUPS = ("all", "unseen")
"""Obstacle groups: every obstacle, and those of shapes no training course has."""


def summarise_q3(logs: Sequence[NavigationLog]) -> dict[str, Any]:
    """Per method and obstacle group: success, the mean per-lap peaks, the
    re-encounter change and its test; and the paired comparison of the methods'
    changes (module docs)."""
    every = encounter_rows(logs)
    methods = list(dict.fromkeys(log.method for log in logs))
    out: dict[str, Any] = {"methods": {}, "encounters": every, "compare": {}}
    for method in methods:
        runs = [log for log in logs if log.method == method]
        entry: dict[str, Any] = {
            "runs": len(runs),
            "successes": sum(log.reached_goal for log in runs),
            "groups": {},
        }
        adapted = [log.adaptation for log in runs if log.adaptation is not None]
        if adapted:
            starts = [a["adapting_since_secs"] for a in adapted]
            started = [t for t in starts if t is not None]
            entry["adaptation"] = {
                "start_after_impacts": adapted[0]["start_after_impacts"],
                "runs_started": len(started),
                "start_secs_median": float(np.median(started)) if started else None,
                "adaptations_mean": float(np.mean([a["adaptations"] for a in adapted])),
            }
        for group in GROUPS:
            rows = [r for r in every if group == "all" or r["unseen"]]
            part: dict[str, Any] = {"laps": {}}
            for lap in (1, 2, 3):
                met = [r for r in rows if r["method"] == method and r["lap"] == lap]
                if met:
                    part["laps"][lap] = {
                        "encounters": len(met),
                        **{k: float(np.mean([r[k] for r in met])) for k in IMPACTS},
                    }
            for impact in IMPACTS:
                change = _per_seed_change(rows, method, impact)
                part[f"{impact}_change_pct"] = change
                part[f"{impact}_p_drop"] = paired_sign_flip_p(list(change.values()))
            entry["groups"][group] = part
        out["methods"][method] = entry
    if {"ours", "ours_adapt"} <= set(methods):
        for group in GROUPS:
            for impact in IMPACTS:
                a = out["methods"]["ours_adapt"]["groups"][group][f"{impact}_change_pct"]
                b = out["methods"]["ours"]["groups"][group][f"{impact}_change_pct"]
                paired = [a[s] - b[s] for s in sorted(set(a) & set(b))]
                out["compare"][group, impact] = paired_sign_flip_p(paired)
    return out


def _cell(value: Any) -> str:
    return repr(value) if isinstance(value, float) else str(value)


def write_q3(
    logs: Sequence[NavigationLog], out_dir: str | os.PathLike[str], *, command: str = ""
) -> list[Path]:
    """`q3.csv` (per method, obstacle group and lap: encounters and mean peaks, with
    the method's success and re-encounter change and its p-value),
    `q3_encounters.csv` (every encounter) and `q3.md`. No wall-clock figure: the same
    seeds give the same bytes."""
    summary = summarise_q3(logs)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    header = ["method", "runs", "successes", "obstacles", "lap", "encounters", *IMPACTS]
    header += [f"{k}_change_pct" for k in IMPACTS] + [f"{k}_p_drop" for k in IMPACTS]
    lines = [header]
    for method, entry in summary["methods"].items():
        for group, part in entry["groups"].items():
            changes = [part[f"{k}_change_pct"] for k in IMPACTS]
            means = [float(np.mean(list(c.values()))) if c else math.nan for c in changes]
            base = [method, entry["runs"], entry["successes"], group]
            for lap, lap_entry in part["laps"].items():
                lines.append(
                    [_cell(v) for v in [*base, lap, lap_entry["encounters"]]]
                    + [_cell(lap_entry[k]) for k in IMPACTS]
                    + [_cell(m) for m in means]
                    + [_cell(part[f"{k}_p_drop"]) for k in IMPACTS]
                )
            if not part["laps"]:  # met nothing (a run cut short): the row says so
                lines.append([_cell(v) for v in [*base, "", 0]] + [""] * (len(header) - 6))
    paths = [out / "q3.csv", out / "q3_encounters.csv", out / "q3.md"]
    atomic_write_text(paths[0], _csv(lines))
    keys = ["method", "seed", "obstacle", "shape", "unseen", "lap", "start_secs", *IMPACTS]
    enc = [keys] + [[_cell(r[k]) for k in keys] for r in summary["encounters"]]
    atomic_write_text(paths[1], _csv(enc))
    atomic_write_text(paths[2], markdown_q3(summary, command=command))
    return paths


def markdown_q3(summary: dict[str, Any], *, command: str = "") -> str:
    """The summary as markdown: one table per obstacle group."""
    text = (
        "Q3, three laps: mean over obstacles and seeds of the peak |vertical acc.| "
        "[m/s^2] / rotational impact [rad/s^2] per lap; the re-encounter change is laps "
        "2-3 against lap 1 (per seed, summed over the obstacles met again; the mean "
        "over seeds), with the "
        "one-sided paired sign-flip p-value of a drop.\n"
    )
    for group in GROUPS:
        title = "every obstacle" if group == "all" else "obstacles of unseen shapes only"
        text += (
            f"\n{title}:\n\n| method | success | lap 1 | lap 2 | lap 3 | change vertical | "
            "change rotational |\n|---|---|---|---|---|---|---|\n"
        )
        for method, entry in summary["methods"].items():
            part = entry["groups"][group]
            laps = []
            for lap in (1, 2, 3):
                e = part["laps"].get(lap)
                laps.append("-" if e is None else f"{e[IMPACTS[0]]:.2f} / {e[IMPACTS[1]]:.2f}")
            change = []
            for k in IMPACTS:
                values = list(part[f"{k}_change_pct"].values())
                if values:
                    change.append(f"{np.mean(values):+.1f} % (p = {part[f'{k}_p_drop']:.3f})")
                else:
                    change.append("-")
            text += (
                f"| {method} | {entry['successes']}/{entry['runs']} | {' | '.join(laps)} | "
                f"{' | '.join(change)} |\n"
            )
        if group == GROUPS[0]:
            for method, entry in summary["methods"].items():
                a = entry.get("adaptation")
                if a is None:
                    continue
                start = a["start_secs_median"]
                when = "never" if start is None else f"from t = {start:.1f} s (median)"
                text += (
                    f"\n{method} adapts once its IMU has felt {a['start_after_impacts']} "
                    f"impacts: {when}, in {a['runs_started']}/{entry['runs']} runs; "
                    f"{a['adaptations_mean']:.1f} adaptations per run\n"
                )
        for k, label in zip(IMPACTS, ("vertical", "rotational"), strict=True):
            p = summary["compare"].get((group, k))
            if p is not None and math.isfinite(p):
                text += f"\nours_adapt's {label} change below ours', paired over seeds: p = {p:.3f}"
        text += "\n"
    return text + (f"\n`{command}`\n" if command else "")


def plot_q3(logs: Sequence[NavigationLog], out_dir: str | os.PathLike[str]) -> list[Path]:
    """The paper's Fig. 3: trajectories coloured by rotational impact, one panel per
    method (`q3_trajectories.png`), and the first seed's vertical acceleration over
    time for each method (`q3_vertical_accel.png`)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    col = {name: TRUTH_COLUMNS.index(name) for name in TRUTH_COLUMNS}
    methods = list(dict.fromkeys(log.method for log in logs))
    out = Path(out_dir)
    fig, axes = plt.subplots(1, len(methods), figsize=(6 * len(methods), 3.6), squeeze=False)
    scatter = None
    for ax, method in zip(axes[0], methods, strict=True):
        for log in (log for log in logs if log.method == method):
            t = log.truth[::4]
            impact = np.hypot(t[:, col["roll_accel_radps2"]], t[:, col["pitch_accel_radps2"]])
            scatter = ax.scatter(
                t[:, col["x_m"]], t[:, col["y_m"]], c=impact, s=1.0, cmap="inferno", vmin=0, vmax=8
            )
        ax.set_title(method, fontsize=9)
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_xlabel("x [m]")
    if scatter is not None:
        fig.colorbar(scatter, ax=axes[0], label="rotational impact [rad/s^2]", shrink=0.8)
    paths = [save_figure(fig, out / "q3_trajectories.png")]
    fig, ax = plt.subplots(figsize=(10, 3))
    for method in methods:
        first = next(log for log in logs if log.method == method)
        t = first.truth
        ax.plot(t[:, col["time_secs"]], t[:, col["vertical_accel_mps2"]], lw=0.6, label=method)
    ax.set_xlabel("time [s]")
    ax.set_ylabel("vertical acc. [m/s^2]")
    ax.legend(fontsize=8)
    fig.tight_layout()
    paths.append(save_figure(fig, out / "q3_vertical_accel.png"))
    return paths


def _csv(lines: Sequence[Sequence[str]]) -> str:
    buffer = io.StringIO()
    csv.writer(buffer, lineterminator="\n").writerows(lines)
    return buffer.getvalue()
