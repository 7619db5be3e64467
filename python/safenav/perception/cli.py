"""`safenav costmap build-dataset | train | evaluate | plot-drive`: the self-supervised
traversability pipeline from the command line (registered by `safenav.cli`).

Defaults fit a 2-core machine in minutes: four scenarios (four terrain families) x
two 30 s drives (around 3 and 7 m/s, swinging +-1.5 m/s), a 25.6 m x 19.2 m window
(from 6.4 m behind the sensor to 19.2 m ahead) at 0.2 m, 512-column sweeps, every 5th
sweep, labels from the next 2 s, a network narrower than `CostNetworkConfig()`'s.
`--quick` shrinks everything to seconds (tests).

Labels default to `CwtCost()` (the library's CWT recipe, every band weighted
equally; see `safenav.perception.labels`); `--frequency-exponent` / `--power-scale`
override its fields.
"""

from __future__ import annotations

import argparse
import hashlib
import math
import sys
import time
from pathlib import Path
from typing import Any

from safenav.errors import ConfigError, InvalidValueError

__all__ = ["add_costmap_commands"]

DEFAULT_SCENARIOS = ("q2", "q3", "open_ground", "flat")
DEFAULT_WINDOW_M = (-6.4, 19.2, -9.6, 9.6)


def _torch_threads(args: argparse.Namespace) -> None:
    import torch

    torch.set_num_threads(max(1, int(args.torch_threads)))


def _cost_method(args: argparse.Namespace) -> Any:
    from safenav.perception.labels import CwtCost, WelchCost

    if args.label == "welch":
        return WelchCost(power_min=args.welch_power_min, power_max=args.welch_power_max)
    overrides = {
        name: value
        for name, value in (
            ("frequency_exponent", args.frequency_exponent),
            ("power_scale", args.power_scale),
        )
        if value is not None
    }
    return CwtCost(**overrides)


def _sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        for block in iter(lambda: handle.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


# --- build-dataset --------------------------------------------------------------------


def _build_dataset(args: argparse.Namespace) -> int:
    from safenav.perception.dataset import (
        CostDatasetSample,
        episode_samples,
        record_drive,
        save_cost_dataset,
    )
    from safenav.perception.pillars import PillarConfig
    from safenav.sim.recorder import read_episode
    from safenav.sim.scenarios import get_scenario

    if args.quick:
        args.scenarios, args.episodes, args.steps = "flat,q2", 1, 100
        args.sweep_stride, args.horizon_secs, args.speed_range_mps = 2, 2.0, (6.0, 6.0)
    x0, x1, y0, y1 = args.window
    config = PillarConfig(x_range_m=(x0, x1), y_range_m=(y0, y1))
    config.grid_shape  # noqa: B018 - validates the window before any driving
    method = _cost_method(args)
    start = time.perf_counter()
    samples: list[CostDatasetSample] = []
    counts: dict[str, list[int]] = {}

    def add(episode: Any) -> None:
        found = episode_samples(
            episode,
            pillar_config=config,
            horizon_secs=args.horizon_secs,
            cost_method=method,
            sweep_stride=args.sweep_stride,
            crop_to_window=True,
        )
        samples.extend(found)
        row = counts.setdefault(episode.scenario_name, [0, 0, 0])
        row[0] += 1
        row[1] += len(found)
        row[2] += sum(s.num_labelled for s in found)

    if args.recordings is not None:
        files = sorted(Path(args.recordings).glob("*.npz"))
        if not files:
            raise FileNotFoundError(2, "no recorded episodes (*.npz) in", str(args.recordings))
        for file in files:
            add(read_episode(file))
    else:
        names = [n.strip() for n in args.scenarios.split(",") if n.strip()]
        if not names or args.episodes < 1 or args.steps < 1:
            raise ConfigError("--scenarios, --episodes and --steps: need at least one each")
        low, high = args.speed_range_mps
        if not 0 < low <= high:
            raise ConfigError(f"--speed-range-mps: need 0 < low <= high, got {low} {high}")
        for k, name in enumerate(names):
            scenario = get_scenario(name)
            # Weave across a third of the corridor so the wheels cover more ground.
            amplitude = min(6.0, scenario.course.half_width_m / 3.0)
            for e in range(args.episodes):
                speed = low + (high - low) * (e / max(1, args.episodes - 1))
                seed = args.seed + 100 * k + e
                episode = record_drive(
                    scenario,
                    seed=seed,
                    num_steps=args.steps,
                    target_speed_mps=speed,
                    speed_swing_mps=min(args.speed_swing_mps, 0.5 * speed),
                    lateral_amplitude_m=amplitude,
                    lidar_columns=args.lidar_columns,
                )
                if args.record_dir is not None:
                    episode.save(Path(args.record_dir) / f"{name}-seed{seed}.npz")
                add(episode)
    if not samples:
        raise InvalidValueError("the drives gave no labelled sweep; drive longer (--steps)")
    path = save_cost_dataset(
        samples, args.out, pillar_config=config, horizon_secs=args.horizon_secs
    )
    secs = time.perf_counter() - start
    rows, cols = config.grid_shape
    print(f"grid            {rows} x {cols} cells at {config.resolution_m} m, window {args.window}")
    for name, (episodes, count, cells) in counts.items():
        family = next((s.env_family for s in samples if s.scenario == name), "?")
        print(
            f"{name:15s} {family:14s} {episodes} episodes, {count} sweeps, {cells} labelled cells"
        )
    size_mb = path.stat().st_size / 1e6
    print(f"dataset         {path} ({len(samples)} sweeps, {size_mb:.1f} MB) in {secs:.1f} s")
    return 0


# --- train ----------------------------------------------------------------------------


def _network_config(args: argparse.Namespace) -> Any:
    from safenav.perception.network import CostNetworkConfig

    return CostNetworkConfig(
        pillar_channels=args.pillar_channels,
        unet_depth=args.unet_depth,
        head_channels=args.head_channels,
    )


def _split(samples: Any, settings: dict[str, Any]) -> Any:
    from safenav.perception.training import split_samples

    return split_samples(
        samples,
        validation_fraction=float(settings["validation_fraction"]),
        held_out_fraction=float(settings["held_out_fraction"]),
        gap_secs=float(settings["gap_secs"]),
    )


def _train(args: argparse.Namespace) -> int:
    from safenav.perception.anomaly import AnomalyConfig
    from safenav.perception.dataset import load_cost_dataset
    from safenav.perception.evaluation import nan_to_none
    from safenav.perception.training import CostTrainingConfig, describe, train_cost_model

    _torch_threads(args)
    if args.quick:
        args.epochs, args.patience, args.anomaly_steps = 2, None, 40
        args.validation_fraction, args.held_out_fraction, args.gap_secs = 0.2, 0.3, 1.0
    start = time.perf_counter()
    samples, config = load_cost_dataset(args.data)
    if not samples:
        raise InvalidValueError(f"--data: {args.data} holds no samples; nothing to train on")
    settings = {
        "validation_fraction": args.validation_fraction,
        "held_out_fraction": args.held_out_fraction,
        "gap_secs": args.gap_secs,
    }
    split = _split(samples, settings)
    train = [samples[i] for i in split.train]
    validation = [samples[i] for i in split.validation]
    training_config = CostTrainingConfig(
        epochs=args.epochs,
        batch_size=args.batch_size,
        learning_rate=args.learning_rate,
        weight_decay=args.weight_decay,
        patience=args.patience,
        seed=args.seed,
        network=_network_config(args),
        anomaly=AnomalyConfig(num_steps=args.anomaly_steps),
        progress=not args.quiet,
    )
    result = train_cost_model(
        train, validation=validation, pillar_config=config, config=training_config
    )
    data = Path(args.data).resolve()
    extra = {
        "dataset": str(data),
        "dataset_sha256": _sha256(data),
        "split": settings,
        "num_samples": {
            "train": len(split.train),
            "validation": len(split.validation),
            "held_out": len(split.held_out),
        },
        "training": describe(training_config),
        "train_nll": result.train_nll,
        "validation_nll": result.validation_nll,
        "best_epoch": result.best_epoch,
        "sigma_scale": result.sigma_scale,
        "calibrated_validation_nll": result.calibrated_validation_nll,
    }
    # NaN (an empty validation block's NLL) as None: the checkpoint's JSON is strict.
    path = result.predictor.save(args.out, extra=nan_to_none(extra))
    secs = time.perf_counter() - start
    epochs = len(result.train_nll)
    print(
        f"samples         {len(split.train)} train, {len(split.validation)} validation, "
        f"{len(split.held_out)} held out ({result.num_train_cells} labelled train cells)"
    )
    best = result.best_epoch
    early = ", stopped early" if result.stopped_early else ""
    line = f"epochs          {epochs} (best {best}{early})"
    print(f"{line}, network {result.network_secs:.1f} s, anomaly {result.anomaly_secs:.1f} s")
    print(f"train NLL       {result.train_nll[best]:.4f}")
    if result.validation_nll:
        print(f"validation NLL  {result.validation_nll[best]:.4f}")
        print(
            f"sigma scale     {result.sigma_scale:.4f} (validation NLL after it "
            f"{result.calibrated_validation_nll:.4f})"
        )
    print(f"checkpoint      {path} ({secs:.1f} s in all)")
    return 0


# --- evaluate -------------------------------------------------------------------------


def _evaluate(args: argparse.Namespace) -> int:
    import numpy as np
    from tqdm.auto import tqdm

    from safenav.io import decoded_field, load_safetensors
    from safenav.perception.dataset import load_cost_dataset
    from safenav.perception.evaluation import evaluate_predictor, plot_sample, write_report
    from safenav.perception.predictor import FORMAT_VERSION, KIND, CostmapPredictor

    _torch_threads(args)
    start = time.perf_counter()
    predictor = CostmapPredictor.from_checkpoint(args.checkpoint)
    _, metadata, where = load_safetensors(args.checkpoint, kind=KIND, format_version=FORMAT_VERSION)
    extra = decoded_field(metadata, "extra", path=where) or {}
    settings = extra.get("split")
    if not isinstance(settings, dict):
        raise ConfigError(f"--checkpoint: {where} stores no split; train it with `costmap train`")
    data = Path(args.data) if args.data is not None else Path(str(extra.get("dataset", "")))
    samples, config = load_cost_dataset(data)
    if config != predictor.pillar_config:
        raise ConfigError(
            f"--data: the dataset grid {config} is not the checkpoint's {predictor.pillar_config}"
        )
    if extra.get("dataset_sha256") not in (None, _sha256(data)):
        print(
            f"safenav: warning: {data} is not the dataset the checkpoint was trained on; "
            "its held-out block may overlap the training data",
            file=sys.stderr,
        )
    split = _split(samples, settings)
    held_out = [int(i) for i in split.held_out]
    if args.quick:
        args.max_samples, args.baseline_fit_samples = 6, 8
    if args.max_samples is not None:
        held_out = held_out[:: max(1, math.ceil(len(held_out) / args.max_samples))]
    if not held_out:
        raise InvalidValueError(f"--data: {data} has no held-out samples under the split")
    train = [samples[i] for i in split.train]

    # The figure per scenario: its held-out sweep with the most label mass (the sum of
    # the labelled costs: long drives over rough ground, not just long drives).
    def mass(i: int) -> float:
        return float(np.nansum(samples[i].label_cost))

    best: dict[str, int] = {}
    for i in held_out:
        s = samples[i]
        if s.scenario not in best or mass(i) > mass(best[s.scenario]):
            best[s.scenario] = i
    report = evaluate_predictor(
        predictor,
        samples,
        train=train,
        held_out=held_out,
        baseline_fit_samples=args.baseline_fit_samples,
        keep_predictions=list(best.values()),
        progress=lambda items: tqdm(items, desc="evaluate", unit="sweep", disable=args.quiet),
    )
    out = Path(args.out)
    csv_path, json_path = write_report(report, out)
    figures = [
        plot_sample(
            samples[i],
            report.predictions[i],
            config=config,
            path=out / "figures" / f"{scenario}.png",
        )
        for scenario, i in sorted(best.items())
    ]
    secs = time.perf_counter() - start
    print(report.table())
    maps = ", ".join(
        f"{name}: {m.intercept:.3f} + {m.slope:.3f} s (no cost: {m.no_cost:.3f})"
        for name, m in report.baseline_maps.items()
    )
    print(f"baseline maps   {maps}; constant = train mean {report.train_mean_label:.3f}")
    print(f"metrics         {csv_path}, {json_path}")
    for figure in figures:
        print(f"figure          {figure}")
    print(f"time            {secs:.1f} s for {len(held_out)} held-out sweeps")
    return 0


# --- plot-drive -----------------------------------------------------------------------


def _plot_drive(args: argparse.Namespace) -> int:
    from safenav.perception.dataset import record_drive
    from safenav.perception.evaluation import plot_labelled_drive
    from safenav.sim.recorder import read_episode
    from safenav.sim.scenarios import get_scenario

    if args.episode is not None:
        episode = read_episode(args.episode)
    else:
        scenario = get_scenario(args.scenario)
        episode = record_drive(
            scenario,
            seed=args.seed,
            num_steps=args.steps,
            target_speed_mps=args.speed_mps,
            lateral_amplitude_m=min(6.0, scenario.course.half_width_m / 3.0),
            lidar_columns=None,
        )
    path = plot_labelled_drive(episode, path=args.out, cost_method=_cost_method(args))
    print(f"figure          {path} ({path.stat().st_size / 1e3:.0f} kB)")
    return 0


# --- parser ---------------------------------------------------------------------------


def _label_options(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--label", choices=["cwt", "welch"], default="cwt")
    parser.add_argument(
        "--power-scale", type=float, default=None, help="CWT power of cost 1 (CwtCost's default)"
    )
    parser.add_argument(
        "--frequency-exponent",
        type=float,
        default=None,
        help="CWT band weight f^e (CwtCost's default)",
    )
    parser.add_argument("--welch-power-min", type=float, default=0.0)
    parser.add_argument("--welch-power-max", type=float, default=4.0)


def add_costmap_commands(commands: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Adds `costmap` and its subcommands to the `safenav` parser."""
    costmap = commands.add_parser(
        "costmap", help="build the self-supervised cost dataset, train and evaluate the costmap"
    )
    sub = costmap.add_subparsers(dest="costmap_command", required=True)

    build = sub.add_parser(
        "build-dataset", help="drive built-in scenarios (or read recordings) into a cost dataset"
    )
    build.add_argument("--out", required=True, help="dataset file (.npz) to write")
    build.add_argument("--scenarios", default=",".join(DEFAULT_SCENARIOS))
    build.add_argument("--episodes", type=int, default=2, help="episodes per scenario")
    build.add_argument("--steps", type=int, default=300, help="control steps (0.1 s) per episode")
    build.add_argument(
        "--speed-range-mps", type=float, nargs=2, default=(3.0, 7.0), metavar=("LOW", "HIGH")
    )
    build.add_argument(
        "--speed-swing-mps", type=float, default=1.5, help="sinusoidal speed swing (15 s)"
    )
    build.add_argument("--sweep-stride", type=int, default=5, help="keep every Nth sweep")
    build.add_argument("--horizon-secs", type=float, default=2.0)
    build.add_argument("--lidar-columns", type=int, default=512)
    build.add_argument(
        "--window",
        type=float,
        nargs=4,
        default=DEFAULT_WINDOW_M,
        metavar=("X_MIN", "X_MAX", "Y_MIN", "Y_MAX"),
        help="sensor-frame BEV window in metres",
    )
    build.add_argument("--recordings", default=None, help="read *.npz episodes from here instead")
    build.add_argument("--record-dir", default=None, help="also save the recorded episodes here")
    build.add_argument("--seed", type=int, default=0)
    build.add_argument("--quick", action="store_true", help="a tiny dataset in seconds (tests)")
    _label_options(build)
    build.set_defaults(run=_build_dataset)

    train = sub.add_parser("train", help="train the cost network and the anomaly model")
    train.add_argument("--data", required=True, help="dataset from build-dataset")
    train.add_argument("--out", required=True, help="checkpoint (.safetensors) to write")
    train.add_argument("--epochs", type=int, default=30)
    train.add_argument("--batch-size", type=int, default=4)
    train.add_argument("--learning-rate", type=float, default=2e-3)
    train.add_argument("--weight-decay", type=float, default=1e-5, help="Adam's weight decay")
    train.add_argument("--patience", type=int, default=6)
    train.add_argument("--pillar-channels", type=int, default=8)
    train.add_argument("--head-channels", type=int, default=16)
    train.add_argument("--unet-depth", type=int, default=2)
    train.add_argument("--anomaly-steps", type=int, default=400)
    train.add_argument("--validation-fraction", type=float, default=0.15)
    train.add_argument("--held-out-fraction", type=float, default=0.25)
    train.add_argument(
        "--gap-secs",
        type=float,
        default=2.0,
        help="dropped after each split boundary (>= the label horizon: no shared labels)",
    )
    train.add_argument("--seed", type=int, default=0)
    train.add_argument("--torch-threads", type=int, default=1)
    train.add_argument("--quiet", action="store_true", help="no progress bar")
    train.add_argument("--quick", action="store_true", help="2 epochs (tests)")
    train.set_defaults(run=_train)

    evaluate = sub.add_parser(
        "evaluate", help="held-out MSE vs baselines, sigma calibration, anomaly AUROC, figures"
    )
    evaluate.add_argument("--checkpoint", required=True)
    evaluate.add_argument("--data", default=None, help="default: the dataset it was trained on")
    evaluate.add_argument("--out", required=True, help="folder for metrics.csv/json and figures")
    evaluate.add_argument("--max-samples", type=int, default=None, help="evenly thin held-out")
    evaluate.add_argument(
        "--baseline-fit-samples", type=int, default=120, help="training sweeps for the map fit"
    )
    evaluate.add_argument("--torch-threads", type=int, default=1)
    evaluate.add_argument("--quiet", action="store_true", help="no progress bar")
    evaluate.add_argument("--quick", action="store_true", help="6 held-out sweeps (tests)")
    evaluate.set_defaults(run=_evaluate)

    plot = sub.add_parser("plot-drive", help="figure of one labelled drive")
    plot.add_argument("--out", required=True, help="PNG to write")
    plot.add_argument("--scenario", default="q2")
    plot.add_argument("--episode", default=None, help="a recorded episode instead of driving")
    plot.add_argument("--seed", type=int, default=0)
    plot.add_argument("--steps", type=int, default=300)
    plot.add_argument("--speed-mps", type=float, default=5.0)
    _label_options(plot)
    plot.set_defaults(run=_plot_drive)
