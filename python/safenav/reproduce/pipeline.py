"""`safenav reproduce`: the paper from one command.

Stages, in order, each a folder of `stages.StageStore` keyed by its settings and its
inputs' keys:

1. `dynamics`: PENN data by active exploration on training courses, the PENN
   (`safenav pretrain` stage `dynamics`).
2. `costmodel`: the costmap dataset on training courses, the cost network and the
   anomaly model, their held-out evaluation against the baselines (`pretrain`
   stages `cost`, `evaluate`; the held-out drives are reused by Table I).
3. `table1`: meta-training and Table I (`workflows.table1.run_table1`, what
   `safenav experiment table1` runs) on the dataset and the held-out drives: per seed
   of `[table1]`, the Baseline (the globally trained network) and the meta model
   (MAML, Algorithm 1), both from scratch on the same data, evaluated without and
   with adaptation; with `workers` > 1 the seeds train side by side in local processes.
4. `weights`: the PENN, the cost model and Table I's meta model of the pipeline's
   seed (for "ours_adapt") together, laid out like `safenav.pretrained`.
5. `table2`: every method on Q2 through the navigator, paired seeds.
6. `q3`: "ours" and "ours_adapt" on Q3 (three laps), impacts at each obstacle per
   lap.

Then `report.write_report` puts `report.md`, `table1.csv`, `table2.csv`, `q3.csv`,
the figures and `config.toml` into the output folder. The runs of stages 5 and 6 go
to the configured executor (local processes or Ray); training runs here. No stage
reads Q2 or Q3 for training: the training courses are generated from
`TRAINING_SEEDS`, the evaluation drives from `HELD_OUT_SEEDS`.
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from safenav import pretrained
from safenav.executor import LocalExecutor, make_executor
from safenav.io import atomic_copy
from safenav.reproduce.config import ReproduceConfig
from safenav.reproduce.report import write_report
from safenav.reproduce.stages import Stage, StageStore
from safenav.workflows.navigation_runs import RunSettings, RunStore, drive_runs, run_progress
from safenav.workflows.pretrain import pretrain
from safenav.workflows.q3 import plot_q3, write_q3
from safenav.workflows.table1 import Table1RunSettings, run_table1
from safenav.workflows.table2 import plot_table2, summarise, write_table2

__all__ = ["STAGES", "reproduce"]

STAGES: tuple[str, ...] = ("dynamics", "costmodel", "table1", "weights", "table2", "q3")

# Fields of `PretrainProfile` that decide the PENN (the rest decide the cost model).
_DYNAMICS_FIELDS = frozenset(
    {"families", "disagreement_weight"}
    | {
        f.name
        for f in dataclasses.fields(ReproduceConfig().pretrain)
        if f.name.startswith(("dynamics_", "penn_"))
    }
)
# Settings that change how fast, not what: never in a key.
_SPEED_ONLY = frozenset({"workers"})


def _pretrain_settings(config: ReproduceConfig, *, dynamics: bool) -> dict[str, Any]:
    settings = dataclasses.asdict(config.pretrain)
    return {
        k: v
        for k, v in settings.items()
        if k not in _SPEED_ONLY and ((k in _DYNAMICS_FIELDS) == dynamics)
    }


def _table1_seed(table1: Callable[..., Any], seed: int) -> None:
    """Seed `seed` of `table1` (a `run_table1` partial), quietly, in a worker process
    (module level: the executor pickles it)."""
    table1(seeds=[seed], quiet=True)


def reproduce(
    config: ReproduceConfig,
    out_dir: str | Path,
    *,
    executor: Any = None,
    quiet: bool = False,
    command: str = "safenav reproduce",
    log: Callable[[str], None] = print,
) -> Path:
    """Runs (or resumes) every stage into `out_dir` and writes the report; returns the
    path of `report.md`. `executor` (a `safenav.executor`) overrides the config's."""
    import torch

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    p = config.pipeline
    torch.set_num_threads(p.train_torch_threads)
    if executor is None:
        executor = make_executor(p.executor, workers=p.workers, address=p.address or None)
    store = StageStore(out)
    profile = dataclasses.replace(config.pretrain, workers=p.workers)
    stages: dict[str, Stage] = {}

    def pretrain_work(names: tuple[str, ...]) -> Callable[[Path], dict[str, Any]]:
        def work(folder: Path) -> dict[str, Any]:
            manifest = pretrain(
                folder,
                profile=profile,
                seed=p.seed,
                reuse=True,
                stages=names,
                command=command,
                profile_name="reproduce",
                quiet=quiet,
                log=log,
            )
            return {
                k: manifest[k]
                for k in ("costmodel", "costmodel_evaluation", "penn")
                if k in manifest
            }

        return work

    # The two `safenav pretrain` stages, each keyed by the profile fields it reads.
    for name, dynamics, pretrain_stages in (
        ("dynamics", True, ("dynamics",)),
        ("costmodel", False, ("cost", "evaluate")),
    ):
        stages[name] = store.run(
            name,
            settings={
                "pretrain": _pretrain_settings(config, dynamics=dynamics),
                "seed": p.seed,
                "threads": p.train_torch_threads,
            },
            inputs={},
            work=pretrain_work(pretrain_stages),
            log=log,
        )
    cost = stages["costmodel"].folder
    meta = config.meta

    net = config.pretrain
    # The held-out drives come from the cost model's stage: the settings that would
    # drive them keep `safenav experiment table1`'s defaults.
    table1_settings = Table1RunSettings(
        inner_steps=meta.inner_steps,
        inner_learning_rate=meta.inner_learning_rate,
        support_sweeps=meta.support_sweeps,
        query_sweeps=meta.query_sweeps,
        tasks_per_batch=meta.tasks_per_batch,
        learning_rate=meta.outer_learning_rate,
        first_order=meta.first_order,
        epochs=meta.epochs,
        patience=meta.patience,
        pillar_channels=net.pillar_channels,
        head_channels=net.head_channels,
        unet_depth=net.unet_depth,
        validation_fraction=net.validation_fraction,
        anomaly_steps=net.anomaly_steps,
        batch_size=net.batch_size,
    )

    def table1_work(folder: Path) -> dict[str, Any]:
        table1 = functools.partial(
            run_table1,
            cost / "cost_dataset.npz",
            held_out_data=cost / "held_out_dataset.npz",
            out=folder,
            command=command,
            settings=table1_settings,
            torch_threads=p.train_torch_threads,
        )
        seeds = list(config.table1.seeds)
        if p.workers > 1 and len(seeds) > 1:
            # Seeds train independently and one training keeps about one core busy:
            # each seed in its own local process (same torch threads, so the same
            # models as in sequence); the pass below reuses their models and records.
            log(f"[table1] training seeds {', '.join(map(str, seeds))} in {p.workers} processes")
            one_seed = functools.partial(_table1_seed, table1)
            for _ in LocalExecutor(p.workers).map(one_seed, seeds):
                pass
        table1(seeds=seeds, quiet=quiet)
        return {}

    stages["table1"] = store.run(
        "table1",
        settings={
            "table1": dataclasses.asdict(config.table1),
            "meta": dataclasses.asdict(meta),
            "threads": p.train_torch_threads,
        },
        inputs={"costmodel": stages["costmodel"]},
        work=table1_work,
        log=log,
    )

    def weights_work(folder: Path) -> dict[str, Any]:
        sources = {
            "costmodel": cost,
            "penn": stages["dynamics"].folder,
        }
        for name, source in sources.items():
            file = pretrained.NAMES[name]
            atomic_copy(source / file, folder / file)
        # "ours_adapt" drives on Table I's meta model of the pipeline's seed.
        meta_model = stages["table1"].folder / "models" / f"meta-seed{p.seed}.safetensors"
        atomic_copy(meta_model, folder / pretrained.NAMES["costmodel_meta"])
        return {"files": sorted(pretrained.NAMES.values())}

    stages["weights"] = store.run(
        "weights",
        settings={},
        inputs={k: stages[k] for k in ("costmodel", "dynamics", "table1")},
        work=weights_work,
        log=log,
    )

    def runs_work(section: str, scenario: str) -> Callable[[Path], dict[str, Any]]:
        runs = getattr(config, section)
        settings = RunSettings(
            scenario=scenario,
            lidar_columns=config.pretrain.lidar_columns,
            max_steps=runs.max_steps or None,
            torch_threads=p.torch_threads,
            weights_dir=str(stages["weights"].folder.resolve()),
            controller=config.navigation.overrides(),
            adaptation=(
                (("start_after_impacts", config.q3.adapt_after_impacts),) if section == "q3" else ()
            ),
        )

        def work(folder: Path) -> dict[str, Any]:
            total = runs.runs * len(runs.methods)
            with run_progress(total, desc=section, quiet=quiet) as on_run:
                logs = drive_runs(
                    settings,
                    methods=runs.methods,
                    runs=runs.runs,
                    seed=p.seed,
                    executor=executor,
                    store=RunStore(folder / "runs"),
                    on_run=on_run,
                )
            _experiment_outputs(section, logs, folder, command=command)
            return {"runs": len(logs), "executor": executor.describe()}

        return work

    run_settings = {"navigation": dataclasses.asdict(config.navigation), "seed": p.seed}
    run_settings["threads"] = p.torch_threads
    run_settings["lidar_columns"] = config.pretrain.lidar_columns
    for section, scenario in (("table2", "q2"), ("q3", "q3")):
        stages[section] = store.run(
            section,
            settings={**run_settings, section: dataclasses.asdict(getattr(config, section))},
            inputs={"weights": stages["weights"]},
            work=runs_work(section, scenario),
            log=log,
        )
    close = getattr(executor, "close", None)
    if close is not None:
        close()
    return write_report(config, out, stages, command=command)


def _experiment_outputs(section: str, logs: Sequence[Any], folder: Path, *, command: str) -> None:
    """The experiment's tables and figures from its runs, into its stage folder."""
    if section == "table2":
        methods = list(dict.fromkeys(log.method for log in logs))
        rows = [summarise(m, [log for log in logs if log.method == m]) for m in methods]
        write_table2(rows, logs, folder, command=command, timings=False)
        plot_table2(logs, folder / "table2_trajectories.png")
    else:
        write_q3(logs, folder, command=command)
        plot_q3(logs, folder)
