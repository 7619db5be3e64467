"""`safenav costmap meta-train` and `safenav experiment table1`: Algorithm 1 on a cost
dataset, and the paper's Table I (Baseline, w.o. and w. adaptation per family on
held-out drives, over seeds).

`meta-train` writes a `CostmapPredictor` checkpoint (the `costmap train` format)
holding the meta-parameters; its `extra["meta"]` holds the inner loop (`inner`: steps,
learning_rate, support_sweeps, query_sweeps), `adapted_parameters`, `first_order`,
the outer rate and tasks per batch, and the dataset's label horizon.
`meta.read_inner_loop_config` / `meta.CostAdapter.from_checkpoint` read it back.
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import json
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from safenav.cli.common import set_torch_threads, typed_command
from safenav.errors import InvalidValueError
from safenav.io import atomic_write_text

__all__ = ["add_meta_commands", "add_table1_command"]


def _horizon_secs(path: Path) -> float:
    with np.load(path, allow_pickle=False) as data:
        manifest = json.loads(bytes(data["manifest"]).decode("utf-8"))
    return float(manifest["horizon_secs"])


def _inner(args: argparse.Namespace) -> Any:
    from safenav.perception.meta import InnerLoopConfig

    return InnerLoopConfig(
        steps=args.inner_steps,
        learning_rate=args.inner_learning_rate,
        support_sweeps=args.support_sweeps,
        query_sweeps=args.query_sweeps,
    )


def _network_config(args: argparse.Namespace) -> Any:
    from safenav.perception.network import CostNetworkConfig

    return CostNetworkConfig(
        pillar_channels=args.pillar_channels,
        unet_depth=args.unet_depth,
        head_channels=args.head_channels,
    )


def _split(samples: Any, args: argparse.Namespace, horizon_secs: float) -> tuple[Any, Any]:
    from safenav.perception.training import split_samples

    split = split_samples(
        samples,
        validation_fraction=args.validation_fraction,
        held_out_fraction=0.0,
        gap_secs=horizon_secs,
    )
    return [samples[i] for i in split.train], [samples[i] for i in split.validation]


def _meta_config(args: argparse.Namespace, seed: int) -> Any:
    from safenav.perception.meta import MetaTrainingConfig

    init = None
    if getattr(args, "init", None):
        from safenav.perception.predictor import CostmapPredictor

        init = CostmapPredictor.from_checkpoint(args.init).network.state_dict()
    return MetaTrainingConfig(
        inner=_inner(args),
        epochs=args.epochs,
        tasks_per_batch=args.tasks_per_batch,
        learning_rate=args.learning_rate,
        first_order=args.first_order,
        patience=args.patience,
        seed=seed,
        network=_network_config(args),
        init=init,
        progress=not args.quiet,
    )


def _meta_extra(
    args: argparse.Namespace, config: Any, result: Any, horizon: float
) -> dict[str, Any]:
    from safenav.perception.meta import ADAPTED_PARAMETERS

    return {
        "split": {
            "validation_fraction": args.validation_fraction,
            "held_out_fraction": 0.0,
            "gap_secs": horizon,
        },
        "meta": {
            "inner": dataclasses.asdict(config.inner),
            "adapted_parameters": list(ADAPTED_PARAMETERS),
            "first_order": config.first_order,
            "outer_learning_rate": config.learning_rate,
            "tasks_per_batch": config.tasks_per_batch,
            "horizon_secs": horizon,
            "epochs": config.epochs,
            "best_epoch": result.best_epoch,
            "train_query_nll": result.train_nll,
            "validation_adapted_nll": result.validation_nll,
            "num_tasks": result.num_tasks,
            "seed": config.seed,
        },
        "dataset": str(Path(args.data).resolve()),
    }


def _meta_train(args: argparse.Namespace) -> int:
    from safenav.perception.anomaly import AnomalyConfig
    from safenav.perception.dataset import load_cost_dataset
    from safenav.perception.meta import meta_train_cost_model
    from safenav.perception.predictor import CostmapPredictor
    from safenav.perception.training import train_anomaly

    set_torch_threads(args.torch_threads)
    start = time.perf_counter()
    samples, pillar_config = load_cost_dataset(args.data)
    if not samples:
        raise InvalidValueError(f"--data: {args.data} holds no samples")
    horizon = _horizon_secs(Path(args.data))
    train, validation = _split(samples, args, horizon)
    config = _meta_config(args, args.seed)
    result = meta_train_cost_model(
        train,
        validation=validation,
        pillar_config=pillar_config,
        horizon_secs=horizon,
        config=config,
    )
    anomaly = train_anomaly(
        train,
        pillar_config=pillar_config,
        config=AnomalyConfig(num_steps=args.anomaly_steps, seed=args.seed),
        seed=args.seed,
        calibration=validation,
    )
    predictor = CostmapPredictor(result.network, pillar_config=pillar_config, anomaly=anomaly)
    path = predictor.save(args.out, extra=_meta_extra(args, config, result, horizon))
    print(
        f"meta-train      {len(train)} train sweeps ({result.num_tasks} tasks), "
        f"{len(validation)} validation; {len(result.train_nll)} epochs (best {result.best_epoch})"
    )
    if result.validation_nll:
        print(f"validation NLL  {result.validation_nll[result.best_epoch]:.4f} after adaptation")
    print(f"checkpoint      {path} ({time.perf_counter() - start:.1f} s)")
    return 0


# Arguments that change how fast or where, not what a seed's models are.
_NOT_SETTINGS = frozenset({"out", "quiet", "seeds", "workers", "torch_threads", "run"})


def _table1_settings(args: argparse.Namespace) -> dict[str, Any]:
    """What decides a seed's trained models: a kept model is reused only when its
    record holds the same."""
    return {
        k: v
        for k, v in sorted(vars(args).items())
        if k not in _NOT_SETTINGS and not k.startswith("command") and not callable(v)
    }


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
) -> tuple[Any, int, float] | None:
    """`(predictor, best_epoch, secs)` of a model a previous run trained with the same
    settings, or None."""
    from safenav.perception.predictor import CostmapPredictor

    model = out / "models" / f"{name}-seed{seed}.safetensors"
    try:
        record = json.loads((out / "models" / f"{name}-seed{seed}.json").read_text())
    except (OSError, ValueError):
        return None
    if not model.is_file() or not _same_settings(record, settings):
        return None
    print(f"seed {seed}: {name} model kept from {model}")
    return CostmapPredictor.from_checkpoint(model), int(record["best_epoch"]), float(record["secs"])


def _table1(args: argparse.Namespace) -> int:
    from tqdm.auto import tqdm

    from safenav.perception.anomaly import AnomalyConfig
    from safenav.perception.dataset import load_cost_dataset, save_cost_dataset
    from safenav.perception.meta import meta_train_cost_model
    from safenav.perception.predictor import CostmapPredictor
    from safenav.perception.training import CostTrainingConfig, train_cost_model
    from safenav.workflows.costmap_collection import run_drive_jobs
    from safenav.workflows.table1 import (
        FamilyErrors,
        check_split,
        evaluate_adaptation,
        held_out_drive_jobs,
        summarise_table1,
        write_table1,
    )

    set_torch_threads(args.torch_threads)
    command = typed_command(args)
    out = Path(args.out)
    (out / "models").mkdir(parents=True, exist_ok=True)
    samples, pillar_config = load_cost_dataset(args.data)
    horizon = _horizon_secs(Path(args.data))
    held_path = Path(args.held_out_data) if args.held_out_data else out / "held_out_dataset.npz"
    if not held_path.exists():
        jobs = held_out_drive_jobs(
            args.held_out_courses_per_family, max_steps=args.steps, lidar_columns=args.lidar_columns
        )
        results = run_drive_jobs(
            jobs,
            pillar_config=pillar_config,
            horizon_secs=horizon,
            sweep_stride=args.sweep_stride,
            workers=args.workers,
            progress=lambda r, n: tqdm(r, total=n, desc="held-out drives", disable=args.quiet),
        )
        save_cost_dataset(
            [s for r in results for s in r.samples],
            held_path,
            pillar_config=pillar_config,
            horizon_secs=horizon,
        )
    held, held_config = load_cost_dataset(held_path)
    if held_config != pillar_config or abs(_horizon_secs(held_path) - horizon) > 1e-9:
        raise InvalidValueError("--held-out-data: its grid or label horizon is not --data's")
    check_split(samples, held)
    train, validation = _split(samples, args, horizon)
    seeds_dir = out / "seeds"
    seeds_dir.mkdir(exist_ok=True)
    for seed in args.seeds:
        settings = _table1_settings(args)
        if _evaluated(seeds_dir / f"seed{seed}.json", settings):
            print(f"seed {seed}: already evaluated in {seeds_dir}, skipped")
            continue
        t0 = time.perf_counter()
        kept = _kept_model(out, "baseline", seed, settings)
        if kept is None:
            baseline = train_cost_model(
                train,
                validation=validation,
                pillar_config=pillar_config,
                config=CostTrainingConfig(
                    epochs=args.epochs,
                    batch_size=args.batch_size,
                    learning_rate=args.learning_rate,
                    patience=args.patience,
                    seed=seed,
                    network=_network_config(args),
                    anomaly=AnomalyConfig(num_steps=args.anomaly_steps),
                    progress=not args.quiet,
                ),
            )
            baseline_model, baseline_epoch = baseline.predictor, baseline.best_epoch
            baseline_model.save(out / "models" / f"baseline-seed{seed}.safetensors")
            baseline_secs = time.perf_counter() - t0
            _keep_model(out, "baseline", seed, settings, baseline_epoch, baseline_secs)
        else:
            baseline_model, baseline_epoch, baseline_secs = kept
        t1 = time.perf_counter()
        config = _meta_config(args, seed)
        kept = _kept_model(out, "meta", seed, settings)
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
                extra=_meta_extra(args, config, result, horizon),
            )
            meta_network, meta_epoch = result.network, result.best_epoch
            meta_secs = time.perf_counter() - t1
            _keep_model(out, "meta", seed, settings, meta_epoch, meta_secs)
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
            progress=functools.partial(tqdm, desc=f"evaluate seed {seed}", disable=args.quiet),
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
            "settings": settings,
        }
        text = json.dumps(record, indent=2, default=str) + "\n"
        atomic_write_text(seeds_dir / f"seed{seed}.json", text)
    records = [json.loads(p.read_text()) for p in sorted(seeds_dir.glob("seed*.json"))]
    if not records:
        print(f"no seed evaluated yet in {seeds_dir}")
        return 0
    per_seed = [FamilyErrors(**r["errors"]) for r in records]
    summary = summarise_table1(per_seed)
    info = {
        "seeds": [r["seed"] for r in records],
        "per-seed commands": sorted({r["command"] for r in records}),
        "training sweeps": f"{len(train)} train, {len(validation)} validation",
        "held-out sweeps": len(held),
        "inner loop": dataclasses.asdict(_inner(args)),
        "first order in meta-training": args.first_order,
        "epochs": args.epochs,
        "seconds per seed (baseline, meta, evaluate)": {
            r["seed"]: {k: round(v) for k, v in r["secs"].items()} for r in records
        },
        "best epochs": {r["seed"]: r["best_epoch"] for r in records},
        "torch threads": args.torch_threads,
    }
    write_table1(summary, out, command=command, info=info)
    print((out / "table1.md").read_text())
    if args.sweep_steps:
        _adaptation_sweep(args, out, held, pillar_config, horizon, command)
    return 0


def _adaptation_sweep(
    args: argparse.Namespace,
    out: Path,
    held: Any,
    pillar_config: Any,
    horizon: float,
    command: str,
) -> None:
    from safenav.perception.predictor import CostmapPredictor
    from safenav.workflows.table1 import adaptation_sweep, summarise_sweep, write_sweep

    per_seed = []
    for seed in args.seeds:
        path = out / "seeds" / f"sweep{seed}.json"
        if not path.exists():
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
                horizon_secs=horizon,
                learning_rate=args.inner_learning_rate,
                steps=args.sweep_steps,
                support_sweeps=args.sweep_support or [args.support_sweeps],
            )
            atomic_write_text(path, json.dumps(rows, indent=1) + "\n")
            print(f"seed {seed}: adaptation sweep written to {path}")
        per_seed.append(json.loads(path.read_text()))
    write_sweep(summarise_sweep(per_seed), out, command=command)
    print((out / "adaptation_sweep.md").read_text())


def _inner_options(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--inner-steps", type=int, default=5, help="N_A")
    parser.add_argument("--inner-learning-rate", type=float, default=0.01, help="alpha")
    parser.add_argument("--support-sweeps", type=int, default=4, help="M")
    parser.add_argument("--query-sweeps", type=int, default=4, help="K")
    parser.add_argument("--tasks-per-batch", type=int, default=2, help="N")
    parser.add_argument("--learning-rate", type=float, default=2e-3, help="beta (and Baseline's)")
    parser.add_argument("--first-order", action="store_true", help="FOMAML")
    parser.add_argument("--epochs", type=int, default=10)
    parser.add_argument("--patience", type=int, default=4)
    parser.add_argument("--pillar-channels", type=int, default=8)
    parser.add_argument("--head-channels", type=int, default=16)
    parser.add_argument("--unet-depth", type=int, default=2)
    parser.add_argument("--validation-fraction", type=float, default=0.15)
    parser.add_argument("--anomaly-steps", type=int, default=400)
    parser.add_argument("--torch-threads", type=int, default=1)
    parser.add_argument("--quiet", action="store_true", help="no progress bar")


def add_meta_commands(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Adds `meta-train` to the `costmap` subcommands."""
    meta = sub.add_parser("meta-train", help="MAML of the cost network (Algorithm 1)")
    meta.add_argument("--data", required=True, help="dataset from build-dataset")
    meta.add_argument("--out", required=True, help="checkpoint (.safetensors) to write")
    meta.add_argument("--init", default=None, help="start from this checkpoint's network")
    meta.add_argument("--seed", type=int, default=0)
    _inner_options(meta)
    meta.set_defaults(run=_meta_train)


def add_table1_command(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Adds `table1` to the `experiment` subcommands."""
    table = sub.add_parser("table1", help="Table I: Baseline / w.o. / w. adaptation per family")
    table.add_argument("--data", required=True, help="training dataset from build-dataset")
    table.add_argument(
        "--out",
        default="table1",
        help="folder for table1.csv/md/json, models/ (default: %(default)s)",
    )
    table.add_argument(
        "--held-out-data",
        default=None,
        help="held-out drives (default: drive OUT/held_out_dataset.npz)",
    )
    table.add_argument("--held-out-courses-per-family", type=int, default=2)
    table.add_argument("--steps", type=int, default=900, help="most control steps per drive")
    table.add_argument("--sweep-stride", type=int, default=10)
    table.add_argument("--lidar-columns", type=int, default=1024)
    table.add_argument("--workers", type=int, default=1)
    table.add_argument("--seeds", type=int, nargs="*", default=[0, 1, 2])
    table.add_argument("--batch-size", type=int, default=4, help="the Baseline's")
    table.add_argument(
        "--sweep-steps",
        type=int,
        nargs="*",
        default=[],
        help="also write adaptation_sweep.csv/md: MSE after each of these N_A (e.g. 0 1 2 5 10)",
    )
    table.add_argument(
        "--sweep-support", type=int, nargs="*", default=[], help="and these M (default: M)"
    )
    _inner_options(table)
    table.set_defaults(run=_table1)
