"""The paper's Table I: validation MSE of the globally trained Baseline, the
meta-trained network without adaptation and with it, per terrain family, on held-out
drives (courses from `HELD_OUT_SEEDS`, never in any training data), over training seeds.

Per training seed, on one training dataset (`costmap build-dataset`): the Baseline is
`train_cost_model` (what `costmap train` makes), the meta model `meta_train_cost_model`,
both with the same network settings, time-block validation split, epochs and seed.
Evaluation on every held-out sweep `q` that has a support set (the last M sweeps of its
drive whose labels are complete by `q`'s time, `meta.build_tasks` with K = 1): the
squared error of `mu` on `q`'s labelled cells, pooled per family (a mean over cells).
"w. Adaptation" adapts the meta-parameters on that support set (N_A first-order steps
at alpha, from the meta-parameters each time) before predicting `q`;
"Baseline + adaptation" (not in the paper) adapts the Baseline the same way, to tell
meta-learning from fine-tuning. The paper's "Simulation" column is the `synthetic`
family. `mu` is not clipped (the predictor clips `stable` to [0, 1]).

`run_table1` is the whole experiment (what `safenav experiment table1` and the
`table1` stage of `safenav reproduce` run): it trains, evaluates, resumes and writes
the table; the functions before it are its parts.
"""

from __future__ import annotations

import csv
import dataclasses
import functools
import io
import json
import math
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm.auto import tqdm

from safenav.errors import InvalidValueError
from safenav.io import atomic_write_text
from safenav.perception.anomaly import AnomalyConfig
from safenav.perception.dataset import CostDatasetSample, load_cost_dataset, save_cost_dataset
from safenav.perception.meta import (
    CellHead,
    InnerLoopConfig,
    SupportSet,
    adapt,
    build_tasks,
    head_parameters,
    meta_train_cost_model,
)
from safenav.perception.network import CostNetwork, collate_pillars
from safenav.perception.pillars import PillarConfig, pillarize
from safenav.perception.predictor import CostmapPredictor
from safenav.perception.training import CostTrainingConfig, train_cost_model
from safenav.sim.courses import FAMILIES, HELD_OUT_SEEDS, held_out_courses
from safenav.workflows.costmap_collection import DriveJob, run_drive_jobs
from safenav.workflows.meta_training import (
    MetaTrainingSettings,
    checkpoint_extra,
    dataset_horizon_secs,
    split_for_training,
)

__all__ = [
    "PAPER_TABLE1",
    "ROWS",
    "FamilyErrors",
    "Table1RunSettings",
    "adaptation_sweep",
    "check_split",
    "evaluate_adaptation",
    "held_out_drive_jobs",
    "run_table1",
    "summarise_sweep",
    "summarise_table1",
    "write_sweep",
    "write_table1",
]

ROWS: tuple[str, ...] = ("baseline", "without_adaptation", "with_adaptation", "baseline_adapted")
ROW_LABELS = {
    "baseline": "Baseline",
    "without_adaptation": "w.o. Adaptation",
    "with_adaptation": "w. Adaptation",
    "baseline_adapted": "Baseline + adaptation (not in the paper)",
}
PAPER_TABLE1: dict[str, dict[str, float]] = {
    "baseline": {
        "unpaved": 0.1222,
        "rough": 0.0196,
        "grassland": 0.2460,
        "profiled_road": 0.2039,
        "synthetic": 0.7263,
    },
    "without_adaptation": {
        "unpaved": 0.0713,
        "rough": 0.0171,
        "grassland": 0.1961,
        "profiled_road": 0.1907,
        "synthetic": 0.6668,
    },
    "with_adaptation": {
        "unpaved": 0.0114,
        "rough": 0.0015,
        "grassland": 0.1767,
        "profiled_road": 0.1523,
        "synthetic": 0.5725,
    },
}
"""The paper's Table I (its "Simulation" column under `synthetic`)."""


def held_out_drive_jobs(
    courses_per_family: int,
    *,
    families: Sequence[str] = FAMILIES,
    speed_range_mps: tuple[float, float] = (2.0, 10.0),
    max_steps: int = 900,
    seed: int = 0,
    lidar_columns: int = 1024,
) -> list[DriveJob]:
    """One job per held-out course, driven as `training_drive_jobs` drives training
    courses (speed, swing, weave), deterministic in the arguments."""
    low, high = speed_range_mps
    rng = np.random.default_rng([seed, 99])
    jobs = []
    for index, scenario in enumerate(held_out_courses(courses_per_family, families=families)):
        speed = float(rng.uniform(low, high))
        jobs.append(
            DriveJob(
                scenario=scenario,
                seed=HELD_OUT_SEEDS.start + index,
                num_steps=max_steps,
                target_speed_mps=round(speed, 3),
                speed_swing_mps=round(float(rng.uniform(0.0, speed / 3.0)), 3),
                lateral_amplitude_m=min(6.0, scenario.course.half_width_m / 3.0),
                lidar_columns=lidar_columns,
            )
        )
    return jobs


def _course_seed(scenario: str) -> int | None:
    """The course seed of a generated course's name (`family-0001234`), else None."""
    family, _, digits = scenario.rpartition("-")
    return int(digits) if family in FAMILIES and digits.isdigit() else None


def check_split(train: Sequence[CostDatasetSample], held_out: Sequence[CostDatasetSample]) -> None:
    """Raises `InvalidValueError` unless every held-out sweep comes from a generated
    course with a seed in `HELD_OUT_SEEDS`, no training sweep does, and the two share
    no drive (Q2 and Q3, evaluation courses, are in neither)."""
    for sample in held_out:
        seed = _course_seed(sample.scenario)
        if seed is None or seed not in HELD_OUT_SEEDS:
            raise InvalidValueError(
                f"--held-out-data: {sample.scenario!r} is not a held-out course "
                f"(HELD_OUT_SEEDS {HELD_OUT_SEEDS.start}..{HELD_OUT_SEEDS.stop - 1})"
            )
    for sample in train:
        seed = _course_seed(sample.scenario)
        if seed in HELD_OUT_SEEDS or sample.scenario in ("q2", "q3"):
            raise InvalidValueError(
                f"--data: {sample.scenario!r} is a held-out or evaluation course"
            )
    shared = {s.episode for s in held_out} & {s.episode for s in train}
    if shared:
        raise InvalidValueError(f"--held-out-data: drives {sorted(shared)[:4]} are in --data too")


@dataclass
class FamilyErrors:
    """Summed squared error and labelled-cell count per (row, family), and sweeps."""

    sse: dict[str, dict[str, float]] = dataclasses.field(default_factory=dict)
    cells: dict[str, int] = dataclasses.field(default_factory=dict)
    sweeps: dict[str, int] = dataclasses.field(default_factory=dict)

    def add(self, row: str, family: str, sse: float) -> None:
        self.sse.setdefault(row, {}).setdefault(family, 0.0)
        self.sse[row][family] += sse

    def mse(self) -> dict[str, dict[str, float]]:
        return {
            row: {f: v / self.cells[f] for f, v in per.items() if self.cells.get(f)}
            for row, per in self.sse.items()
        }


def _features(
    network: CostNetwork, samples: Sequence[CostDatasetSample], config: PillarConfig
) -> list[torch.Tensor]:
    """U-Net features `(C, rows, cols)` per sample (evaluation mode)."""
    network.eval()
    out: list[torch.Tensor] = []
    with torch.no_grad():
        for begin in range(0, len(samples), 4):
            chunk = samples[begin : begin + 4]
            batch = collate_pillars([pillarize(s.points, **config.as_kwargs()) for s in chunk])
            out.extend(network.unet(network.bev(batch)))
    return out


def _cells(features: torch.Tensor, sample: CostDatasetSample) -> SupportSet:
    label = torch.from_numpy(sample.label_cost)
    labelled = torch.isfinite(label)
    return SupportSet(
        features.permute(1, 2, 0)[labelled].contiguous(),
        torch.full((int(labelled.sum()),), float(sample.speed_mps)),
        label[labelled],
    )


def evaluate_adaptation(
    baseline: CostNetwork,
    meta: CostNetwork,
    samples: Sequence[CostDatasetSample],
    *,
    pillar_config: PillarConfig,
    horizon_secs: float,
    inner: InnerLoopConfig,
    progress: Callable[[Iterable[Any]], Iterable[Any]] | None = None,
) -> FamilyErrors:
    """The module's evaluation of both networks on held-out `samples`."""
    tasks = build_tasks(
        samples,
        horizon_secs=horizon_secs,
        support_sweeps=inner.support_sweeps,
        query_sweeps=1,
    )
    needed = sorted({i for t in tasks for i in (*t.support, *t.query)})
    errors = FamilyErrors()
    cells: dict[str, dict[int, SupportSet]] = {}
    for name, network in (("baseline", baseline), ("meta", meta)):
        chosen = [samples[i] for i in needed]
        features = _features(network, chosen, pillar_config)
        cells[name] = {i: _cells(f, samples[i]) for i, f in zip(needed, features, strict=True)}
    heads = {"baseline": CellHead(baseline), "meta": CellHead(meta)}
    starts = {"baseline": head_parameters(baseline), "meta": head_parameters(meta)}
    plan = (
        ("baseline", "baseline", False),
        ("without_adaptation", "meta", False),
        ("with_adaptation", "meta", True),
        ("baseline_adapted", "baseline", True),
    )
    iterator: Iterable[Any] = tasks if progress is None else progress(tasks)
    for task in iterator:
        (q,) = task.query
        family = samples[q].env_family
        n = samples[q].num_labelled
        errors.cells[family] = errors.cells.get(family, 0) + n
        errors.sweeps[family] = errors.sweeps.get(family, 0) + 1
        for row, name, adapted in plan:
            query = cells[name][q]
            params = starts[name]
            if adapted:
                support = SupportSet.concat([cells[name][i] for i in task.support])
                params = adapt(
                    meta if name == "meta" else baseline,
                    support,
                    steps=inner.steps,
                    learning_rate=inner.learning_rate,
                    params=params,
                )
            with torch.no_grad():
                mu, _ = torch.func.functional_call(
                    heads[name], params, (query.features, query.speed_mps)
                )
            errors.add(row, family, float(((mu - query.cost) ** 2).sum()))
    return errors


def adaptation_sweep(
    networks: Mapping[str, CostNetwork],
    samples: Sequence[CostDatasetSample],
    *,
    pillar_config: PillarConfig,
    horizon_secs: float,
    learning_rate: float,
    steps: Sequence[int],
    support_sweeps: Sequence[int],
) -> list[dict[str, Any]]:
    """Diagnostics of "w. Adaptation": the held-out MSE per family after each of
    `steps` inner steps (first order, rate `learning_rate`) on the last M labelled
    sweeps for each M in `support_sweeps`, for each network of `networks` (e.g. the
    meta model and the Baseline). Every M scores the same query sweeps (those with at
    least one complete support sweep). Rows: `network`, `support_sweeps`, `steps`,
    `family`, `sse`, `cells`."""
    order = sorted(set(int(n) for n in steps))
    if not order or order[0] < 0:
        raise InvalidValueError(f"steps: expected counts >= 0, got {list(steps)}")
    out: list[dict[str, Any]] = []
    for name, network in networks.items():
        features = _features(network, samples, pillar_config)
        cells = [_cells(f, s) for f, s in zip(features, samples, strict=True)]
        head, start = CellHead(network), head_parameters(network)
        for m in support_sweeps:
            tasks = build_tasks(
                samples, horizon_secs=horizon_secs, support_sweeps=int(m), query_sweeps=1
            )
            sse: dict[tuple[int, str], float] = {}
            count: dict[str, int] = {}
            for task in tasks:
                (q,) = task.query
                family = samples[q].env_family
                count[family] = count.get(family, 0) + cells[q].num_cells
                support = SupportSet.concat([cells[i] for i in task.support])
                params, done = start, 0
                for n in order:
                    # First-order steps continue from where the last count stopped.
                    params = adapt(
                        network, support, steps=n - done, learning_rate=learning_rate, params=params
                    )
                    done = n
                    with torch.no_grad():
                        mu, _ = torch.func.functional_call(
                            head, params, (cells[q].features, cells[q].speed_mps)
                        )
                    key = (n, family)
                    sse[key] = sse.get(key, 0.0) + float(((mu - cells[q].cost) ** 2).sum())
            for (n, family), value in sorted(sse.items()):
                out.append(
                    {
                        "network": name,
                        "support_sweeps": int(m),
                        "steps": n,
                        "family": family,
                        "sse": value,
                        "cells": count[family],
                    }
                )
    return out


def summarise_sweep(per_seed: Sequence[Sequence[Mapping[str, Any]]]) -> list[dict[str, Any]]:
    """Mean and sample std over seeds of each `adaptation_sweep` row's MSE."""
    values: dict[tuple[str, int, int, str], list[float]] = {}
    for rows in per_seed:
        for r in rows:
            key = (r["network"], r["support_sweeps"], r["steps"], r["family"])
            values.setdefault(key, []).append(r["sse"] / max(r["cells"], 1))
    rank = {f: k for k, f in enumerate(FAMILIES)}
    out = []
    for (network, m, n, family), v in sorted(
        values.items(), key=lambda kv: (kv[0][0], kv[0][1], kv[0][2], rank.get(kv[0][3], 99))
    ):
        array = np.asarray(v)
        out.append(
            {
                "network": network,
                "support_sweeps": m,
                "steps": n,
                "family": family,
                "mse_mean": float(array.mean()),
                "mse_std": float(array.std(ddof=1)) if array.size > 1 else math.nan,
                "seeds": int(array.size),
            }
        )
    return out


def write_sweep(rows: Sequence[Mapping[str, Any]], out: Path, *, command: str) -> None:
    """`adaptation_sweep.csv` and `.md` (one table per network: rows (M, N_A),
    columns families) under `out`."""
    handle = io.StringIO(newline="")
    writer = csv.writer(handle, lineterminator="\n")
    fields = ["network", "support_sweeps", "steps", "family", "mse_mean", "mse_std", "seeds"]
    writer.writerow(fields)
    for r in rows:
        writer.writerow([f"{r[k]:.5f}" if isinstance(r[k], float) else r[k] for k in fields])
    atomic_write_text(out / "adaptation_sweep.csv", handle.getvalue())
    families = [f for f in FAMILIES if any(r["family"] == f for r in rows)]
    lines = [
        "# Table I diagnostics: held-out MSE after N_A inner steps on the last M sweeps",
        "",
        f"Command: `{command}`",
        "",
        "Mean ± std over seeds; N_A = 0 is the network without adaptation.",
    ]
    for network in sorted({r["network"] for r in rows}):
        lines += [
            "",
            f"## {network}",
            "",
            "| M | N_A | " + " | ".join(families) + " |",
            "|---|---|" + "---|" * len(families),
        ]
        keys = sorted({(r["support_sweeps"], r["steps"]) for r in rows if r["network"] == network})
        for m, n in keys:
            cells = []
            for family in families:
                match = [
                    r
                    for r in rows
                    if (r["network"], r["support_sweeps"], r["steps"], r["family"])
                    == (network, m, n, family)
                ]
                cells.append(
                    f"{match[0]['mse_mean']:.4f} ± {match[0]['mse_std']:.4f}" if match else ""
                )
            lines.append(f"| {m} | {n} | " + " | ".join(cells) + " |")
    atomic_write_text(out / "adaptation_sweep.md", "\n".join(lines) + "\n")


def summarise_table1(per_seed: Sequence[FamilyErrors]) -> dict[str, Any]:
    """Mean and sample std over seeds of each (row, family) MSE, and the ordering
    check w. < w.o. < Baseline with each gap larger than both rows' seed std."""
    mses = [e.mse() for e in per_seed]
    families = [f for f in FAMILIES if any(f in m.get("baseline", {}) for m in mses)]
    table: dict[str, dict[str, dict[str, float]]] = {}
    for row in ROWS:
        table[row] = {}
        for family in families:
            values = np.asarray([m[row][family] for m in mses if family in m.get(row, {})])
            std = float(values.std(ddof=1)) if values.size > 1 else math.nan
            table[row][family] = {"mean": float(values.mean()), "std": std, "n": int(values.size)}
    ordering: dict[str, dict[str, bool]] = {}
    for family in families:
        b, wo, w = (table[r][family] for r in ("baseline", "without_adaptation", "with_adaptation"))

        def clear(low: dict[str, float], high: dict[str, float]) -> bool:
            spread = max(np.nan_to_num(low["std"]), np.nan_to_num(high["std"]))
            return bool(high["mean"] - low["mean"] > spread)

        ordering[family] = {
            "with_below_without": clear(w, wo),
            "without_below_baseline": clear(wo, b),
        }
        ordering[family]["paper_order"] = all(ordering[family].values())
    cells = per_seed[0].cells if per_seed else {}
    sweeps = per_seed[0].sweeps if per_seed else {}
    return {
        "families": families,
        "table": table,
        "ordering": ordering,
        "families_in_paper_order": sum(o["paper_order"] for o in ordering.values()),
        "cells": cells,
        "sweeps": sweeps,
        "num_seeds": len(per_seed),
    }


def write_table1(summary: dict[str, Any], out: Path, *, command: str, info: dict[str, Any]) -> None:
    """`table1.csv` (row, family, mean, std, seeds, paper), `table1.md` and
    `table1.json` under `out`."""
    out.mkdir(parents=True, exist_ok=True)
    families = summary["families"]
    handle = io.StringIO(newline="")
    writer = csv.writer(handle, lineterminator="\n")
    writer.writerow(["row", "family", "mse_mean", "mse_std", "seeds", "paper_mse"])
    for row in ROWS:
        for family in families:
            cell = summary["table"][row][family]
            paper = PAPER_TABLE1.get(row, {}).get(family)
            writer.writerow(
                [
                    row,
                    family,
                    f"{cell['mean']:.5f}",
                    f"{cell['std']:.5f}",
                    cell["n"],
                    "" if paper is None else paper,
                ]
            )
    atomic_write_text(out / "table1.csv", handle.getvalue())
    names = {f: ("synthetic (paper: Simulation)" if f == "synthetic" else f) for f in families}
    lines = [
        "# Table I: validation MSE on held-out drives",
        "",
        f"Command: `{command}`",
        "",
        f"Mean ± std over {summary['num_seeds']} training seeds; paper's value in brackets.",
        "",
        "| | " + " | ".join(names[f] for f in families) + " |",
        "|---|" + "---|" * len(families),
    ]
    for row in ROWS:
        cells = []
        for family in families:
            c = summary["table"][row][family]
            paper = PAPER_TABLE1.get(row, {}).get(family)
            text = f"{c['mean']:.4f} ± {c['std']:.4f}"
            cells.append(text + (f" ({paper})" if paper is not None else ""))
        lines.append(f"| {ROW_LABELS[row]} | " + " | ".join(cells) + " |")
    lines += [
        "",
        "Held-out sweeps (labelled cells) per family: "
        + ", ".join(f"{f} {summary['sweeps'][f]} ({summary['cells'][f]})" for f in families),
        "",
        "Paper ordering (w. < w.o. < Baseline, each gap > the larger seed std): "
        + ", ".join(
            f"{f} {'yes' if summary['ordering'][f]['paper_order'] else 'no'}" for f in families
        )
        + f" -> {summary['families_in_paper_order']} of {len(families)}",
        "",
    ]
    for key, value in info.items():
        lines.append(f"- {key}: {value}")
    atomic_write_text(out / "table1.md", "\n".join(lines) + "\n")
    atomic_write_text(
        out / "table1.json",
        json.dumps({"summary": summary, "command": command, **info}, indent=2) + "\n",
    )


@dataclass(frozen=True, kw_only=True)
class Table1RunSettings(MetaTrainingSettings):
    """What decides a seed's models and evaluation besides the data, for `run_table1`:
    the meta-training settings (`MetaTrainingSettings`, also the Baseline's epochs,
    patience, rate, network and anomaly model) and these. The field names are
    `safenav experiment table1`'s flags; the defaults are its.

    Attributes:
        batch_size: the Baseline's sweeps per step.
        held_out_courses_per_family, steps, sweep_stride, lidar_columns: the held-out
            drives `run_table1` makes when it is given none (courses per family, most
            control steps per drive, control steps per recorded sweep, LiDAR columns).
        sweep_steps: also write `adaptation_sweep.csv/md`, the MSE after each of these
            N_A (none: no sweep).
        sweep_support: and these M (none: `support_sweeps`).
    """

    batch_size: int = 4
    held_out_courses_per_family: int = 2
    steps: int = 900
    sweep_stride: int = 10
    lidar_columns: int = 1024
    sweep_steps: tuple[int, ...] = ()
    sweep_support: tuple[int, ...] = ()


def _recorded_settings(
    settings: Table1RunSettings, *, data: str | Path, held_out_data: str | Path | None
) -> dict[str, Any]:
    """The settings a seed's models and evaluation are recorded with: one is reused only
    when its record holds the same. The keys are those the command's parsed arguments
    gave before this function (`experiment` is the subcommand's name among them), so
    earlier results still match. The adaptation sweep's options are recorded empty:
    they decide only the sweep (`_sweep_settings`), not the models or their
    evaluation."""
    record = {
        **dataclasses.asdict(settings),
        "sweep_steps": (),
        "sweep_support": (),
        "data": str(data),
        "held_out_data": None if held_out_data is None else str(held_out_data),
        "experiment": "table1",
    }
    return dict(sorted(record.items()))


def _sweep_settings(settings: Table1RunSettings, recorded: dict[str, Any]) -> dict[str, Any]:
    """The settings a seed's adaptation sweep is recorded with: its models' and the
    sweep's own."""
    sweep = {"sweep_steps": settings.sweep_steps, "sweep_support": settings.sweep_support}
    return {**recorded, **sweep}


def _same_settings(record: Mapping[str, Any], settings: dict[str, Any]) -> bool:
    """Whether a stored record was made with `settings` (compared as JSON reads them)."""
    return bool(record.get("settings") == json.loads(json.dumps(settings, default=str)))


def _evaluated(path: Path, settings: dict[str, Any]) -> bool:
    """Whether `path` holds a seed's evaluation made with `settings`."""
    try:
        record = json.loads(path.read_text())
    except (OSError, ValueError):
        return False
    return _same_settings(record, settings)


def _keep_model(
    out: Path, name: str, seed: int, settings: dict[str, Any], best_epoch: int, secs: float
) -> None:
    """The record beside a trained model, written after it: an interrupted Table I
    resumes from the models it finished (the seed's JSON comes only after evaluation)."""
    record = {"settings": settings, "best_epoch": best_epoch, "secs": secs}
    text = json.dumps(record, indent=1, sort_keys=True, default=str) + "\n"
    atomic_write_text(out / "models" / f"{name}-seed{seed}.json", text)


def _kept_model(
    out: Path, name: str, seed: int, settings: dict[str, Any]
) -> tuple[CostmapPredictor, int, float] | None:
    """`(predictor, best_epoch, secs)` of a model a previous run trained with the same
    settings, or None."""
    model = out / "models" / f"{name}-seed{seed}.safetensors"
    try:
        record = json.loads((out / "models" / f"{name}-seed{seed}.json").read_text())
    except (OSError, ValueError):
        return None
    if not model.is_file() or not _same_settings(record, settings):
        return None
    print(f"seed {seed}: {name} model kept from {model}")
    return CostmapPredictor.from_checkpoint(model), int(record["best_epoch"]), float(record["secs"])


def _held_out_samples(
    path: Path,
    settings: Table1RunSettings,
    *,
    pillar_config: PillarConfig,
    horizon_secs: float,
    workers: int,
    quiet: bool,
) -> list[CostDatasetSample]:
    """The held-out drives at `path`, driven first (`held_out_drive_jobs`) when absent;
    refused unless on the training data's grid and label horizon."""
    if not path.exists():
        jobs = held_out_drive_jobs(
            settings.held_out_courses_per_family,
            max_steps=settings.steps,
            lidar_columns=settings.lidar_columns,
        )
        results = run_drive_jobs(
            jobs,
            pillar_config=pillar_config,
            horizon_secs=horizon_secs,
            sweep_stride=settings.sweep_stride,
            workers=workers,
            progress=lambda r, n: tqdm(r, total=n, desc="held-out drives", disable=quiet),
        )
        save_cost_dataset(
            [s for r in results for s in r.samples],
            path,
            pillar_config=pillar_config,
            horizon_secs=horizon_secs,
        )
    held, held_config = load_cost_dataset(path)
    if held_config != pillar_config or abs(dataset_horizon_secs(path) - horizon_secs) > 1e-9:
        raise InvalidValueError("--held-out-data: its grid or label horizon is not --data's")
    return list(held)


def run_table1(
    data: str | Path,
    *,
    out: str | Path,
    seeds: Sequence[int],
    command: str,
    settings: Table1RunSettings | None = None,
    held_out_data: str | Path | None = None,
    workers: int = 1,
    torch_threads: int | None = None,
    quiet: bool = False,
) -> Path | None:
    """Table I (module docs) on the cost dataset at `data` into `out`, what
    `safenav experiment table1` runs; returns the path of `table1.md`, or None while no
    seed is evaluated.

    Per seed of `seeds`: the Baseline and the meta model (`models/<name>-seed<N>
    .safetensors`, each with a `.json` record of its settings) and their evaluation
    (`seeds/seed<N>.json`); a model or an evaluation a previous run made with the same
    settings and data is kept. Then `table1.csv/md/json` over every evaluated seed in
    `out`, and with `settings.sweep_steps` the adaptation sweep. `held_out_data`: the
    held-out drives (None: `out/held_out_dataset.npz`, driven here with `workers`
    processes when absent). `command` is recorded in the results; `torch_threads`
    (None: torch's own) and `quiet` (no progress bars) change how fast, not what.
    """
    settings = Table1RunSettings() if settings is None else settings
    if torch_threads is not None:
        torch.set_num_threads(max(1, int(torch_threads)))
    out = Path(out)
    (out / "models").mkdir(parents=True, exist_ok=True)
    samples, pillar_config = load_cost_dataset(data)
    horizon = dataset_horizon_secs(data)
    held_path = Path(held_out_data) if held_out_data else out / "held_out_dataset.npz"
    held = _held_out_samples(
        held_path,
        settings,
        pillar_config=pillar_config,
        horizon_secs=horizon,
        workers=workers,
        quiet=quiet,
    )
    check_split(samples, held)
    train, validation = split_for_training(
        samples, validation_fraction=settings.validation_fraction, horizon_secs=horizon
    )
    recorded = _recorded_settings(settings, data=data, held_out_data=held_out_data)
    seeds_dir = out / "seeds"
    seeds_dir.mkdir(exist_ok=True)
    for seed in seeds:
        if _evaluated(seeds_dir / f"seed{seed}.json", recorded):
            print(f"seed {seed}: already evaluated in {seeds_dir}, skipped")
            continue
        t0 = time.perf_counter()
        kept = _kept_model(out, "baseline", seed, recorded)
        if kept is None:
            baseline = train_cost_model(
                train,
                validation=validation,
                pillar_config=pillar_config,
                config=CostTrainingConfig(
                    epochs=settings.epochs,
                    batch_size=settings.batch_size,
                    learning_rate=settings.learning_rate,
                    patience=settings.patience,
                    seed=seed,
                    network=settings.network_config(),
                    anomaly=AnomalyConfig(num_steps=settings.anomaly_steps),
                    progress=not quiet,
                ),
            )
            baseline_model, baseline_epoch = baseline.predictor, baseline.best_epoch
            baseline_model.save(out / "models" / f"baseline-seed{seed}.safetensors")
            baseline_secs = time.perf_counter() - t0
            _keep_model(out, "baseline", seed, recorded, baseline_epoch, baseline_secs)
        else:
            baseline_model, baseline_epoch, baseline_secs = kept
        t1 = time.perf_counter()
        config = settings.training_config(seed=seed, progress=not quiet)
        kept = _kept_model(out, "meta", seed, recorded)
        if kept is None:
            result = meta_train_cost_model(
                train,
                validation=validation,
                pillar_config=pillar_config,
                horizon_secs=horizon,
                config=config,
            )
            # Same data, seed and settings as the Baseline's anomaly model: reuse it.
            meta = CostmapPredictor(
                result.network, pillar_config=pillar_config, anomaly=baseline_model.anomaly
            )
            meta.save(
                out / "models" / f"meta-seed{seed}.safetensors",
                extra=checkpoint_extra(settings, config, result, horizon_secs=horizon, data=data),
            )
            meta_network, meta_epoch = result.network, result.best_epoch
            meta_secs = time.perf_counter() - t1
            _keep_model(out, "meta", seed, recorded, meta_epoch, meta_secs)
        else:
            meta_model, meta_epoch, meta_secs = kept
            meta_network = meta_model.network
        t2 = time.perf_counter()
        errors = evaluate_adaptation(
            baseline_model.network,
            meta_network,
            held,
            pillar_config=pillar_config,
            horizon_secs=horizon,
            inner=config.inner,
            progress=functools.partial(tqdm, desc=f"evaluate seed {seed}", disable=quiet),
        )
        t3 = time.perf_counter()
        print(
            f"seed {seed}: baseline {baseline_secs:.0f} s (best epoch {baseline_epoch}), "
            f"meta {meta_secs:.0f} s (best epoch {meta_epoch}), evaluate {t3 - t2:.0f} s"
        )
        record = {
            "seed": seed,
            "errors": dataclasses.asdict(errors),
            "secs": {"baseline": baseline_secs, "meta": meta_secs, "evaluate": t3 - t2},
            "best_epoch": {"baseline": baseline_epoch, "meta": meta_epoch},
            "command": command,
            "settings": recorded,
        }
        text = json.dumps(record, indent=2, default=str) + "\n"
        atomic_write_text(seeds_dir / f"seed{seed}.json", text)
    records = [json.loads(p.read_text()) for p in sorted(seeds_dir.glob("seed*.json"))]
    if not records:
        print(f"no seed evaluated yet in {seeds_dir}")
        return None
    per_seed = [FamilyErrors(**r["errors"]) for r in records]
    info = {
        "seeds": [r["seed"] for r in records],
        "per-seed commands": sorted({r["command"] for r in records}),
        "training sweeps": f"{len(train)} train, {len(validation)} validation",
        "held-out sweeps": len(held),
        "inner loop": dataclasses.asdict(settings.inner_loop()),
        "first order in meta-training": settings.first_order,
        "epochs": settings.epochs,
        "seconds per seed (baseline, meta, evaluate)": {
            r["seed"]: {k: round(v) for k, v in r["secs"].items()} for r in records
        },
        "best epochs": {r["seed"]: r["best_epoch"] for r in records},
        "torch threads": torch_threads,
    }
    write_table1(summarise_table1(per_seed), out, command=command, info=info)
    print((out / "table1.md").read_text())
    if settings.sweep_steps:
        _write_adaptation_sweep(
            settings,
            seeds,
            out,
            held,
            pillar_config=pillar_config,
            horizon_secs=horizon,
            command=command,
            recorded=recorded,
        )
    return out / "table1.md"


def _write_adaptation_sweep(
    settings: Table1RunSettings,
    seeds: Sequence[int],
    out: Path,
    held: Sequence[CostDatasetSample],
    *,
    pillar_config: PillarConfig,
    horizon_secs: float,
    command: str,
    recorded: dict[str, Any],
) -> None:
    """`adaptation_sweep.csv/md` over `seeds`, each seed's rows kept in
    `seeds/sweep<N>.json` with the settings they were computed with (the models'
    `recorded` ones and the sweep's): reused only when those match."""
    recorded = _sweep_settings(settings, recorded)
    per_seed = []
    for seed in seeds:
        path = out / "seeds" / f"sweep{seed}.json"
        if _evaluated(path, recorded):
            per_seed.append(json.loads(path.read_text())["rows"])
        else:
            networks = {
                name: CostmapPredictor.from_checkpoint(
                    out / "models" / f"{name}-seed{seed}.safetensors"
                ).network
                for name in ("meta", "baseline")
            }
            rows = adaptation_sweep(
                networks,
                held,
                pillar_config=pillar_config,
                horizon_secs=horizon_secs,
                learning_rate=settings.inner_learning_rate,
                steps=settings.sweep_steps,
                support_sweeps=settings.sweep_support or [settings.support_sweeps],
            )
            record = {"settings": recorded, "rows": rows}
            atomic_write_text(path, json.dumps(record, indent=1, default=str) + "\n")
            print(f"seed {seed}: adaptation sweep written to {path}")
            per_seed.append(rows)
    write_sweep(summarise_sweep(per_seed), out, command=command)
    print((out / "adaptation_sweep.md").read_text())
