"""`safenav costmap build-dataset | train | evaluate | plot-drive`: the self-supervised
traversability pipeline from the command line (registered by `safenav.cli`).

`build-dataset` drives generated training courses by default (`safenav.sim.courses`:
24 per family x five families, each once at a speed drawn from 2-10 m/s with a swing,
1024-column sweeps, every 10th sweep kept, labels from every IMU sample of the next
2 s); the evaluation courses `q2` and `q3` and the held-out seeds are never in it.
`--scenarios q2,flat` drives named built-ins instead (not for training data meant to
be evaluated on them). The window is 25.6 m x 19.2 m (6.4 m behind the sensor to
19.2 m ahead) at 0.2 m unless `--window` says otherwise; the network is narrower than
`CostNetworkConfig()`'s. `--quick` shrinks everything to seconds (tests).

Labels default to `CwtCost()` (the library's CWT recipe, every band weighted
equally; see `safenav.perception.labels`); `--frequency-exponent` / `--power-scale`
override its fields.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import Any

from safenav.cli.common import set_torch_threads
from safenav.cli.meta import add_meta_commands
from safenav.errors import ConfigError, InvalidValueError
from safenav.sim.courses import FAMILIES
from safenav.sim.recorder import read_episode
from safenav.sim.scenarios import get_scenario

__all__ = ["add_costmap_commands"]

DEFAULT_WINDOW_M = (-6.4, 19.2, -9.6, 9.6)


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


# --- build-dataset --------------------------------------------------------------------


def _build_dataset(args: argparse.Namespace) -> int:
    from tqdm.auto import tqdm

    from safenav.perception.dataset import save_cost_dataset
    from safenav.perception.pillars import PillarConfig
    from safenav.workflows.costmap_collection import (
        label_recordings,
        run_drive_jobs,
        scenario_drive_jobs,
        summarise,
        total_hours,
        training_drive_jobs,
    )

    if args.quick:
        args.scenarios, args.families, args.courses_per_family = None, "rough,grassland", 1
        args.steps, args.sweep_stride, args.horizon_secs = 100, 2, 2.0
        args.speed_range_mps, args.lidar_columns, args.workers = (6.0, 6.0), 512, 1
    x0, x1, y0, y1 = args.window
    config = PillarConfig(x_range_m=(x0, x1), y_range_m=(y0, y1))
    config.grid_shape  # noqa: B018 - validates the window before any driving
    method = _cost_method(args)
    start = time.perf_counter()
    low, high = args.speed_range_mps
    if not 0 < low <= high:
        raise ConfigError(f"--speed-range-mps: need 0 < low <= high, got {low} {high}")
    if args.recordings is not None:
        files = sorted(Path(args.recordings).glob("*.npz"))
        if not files:
            raise FileNotFoundError(2, "no recorded episodes (*.npz) in", str(args.recordings))
        results = label_recordings(
            files,
            pillar_config=config,
            horizon_secs=args.horizon_secs,
            cost_method=method,
            sweep_stride=args.sweep_stride,
        )
    else:
        if args.episodes < 1 or args.steps < 1:
            raise ConfigError("--episodes and --steps: need at least one each")
        if args.scenarios:
            # Named built-ins (q2, q3 are evaluation courses: never the default).
            names = [n.strip() for n in args.scenarios.split(",") if n.strip()]
            jobs = scenario_drive_jobs(
                [get_scenario(name) for name in names],
                episodes_per_scenario=args.episodes,
                speed_range_mps=(low, high),
                speed_swing_mps=args.speed_swing_mps,
                num_steps=args.steps,
                seed=args.seed,
                lidar_columns=args.lidar_columns,
            )
        else:
            families = [f.strip() for f in args.families.split(",") if f.strip()]
            unknown = sorted(set(families) - set(FAMILIES))
            if unknown or not families:
                raise ConfigError(f"--families: unknown {unknown}; expected some of {FAMILIES}")
            jobs = training_drive_jobs(
                args.courses_per_family,
                first_index=args.first_course,
                families=families,
                speed_range_mps=(low, high),
                max_steps=args.steps,
                seed=args.seed,
                lidar_columns=args.lidar_columns,
            )
        if not jobs:
            raise ConfigError("--courses-per-family: need at least one course")

        def bar(results: Any, total: int) -> Any:
            return tqdm(results, total=total, desc="drive", unit="course", disable=args.quiet)

        results = run_drive_jobs(
            jobs,
            pillar_config=config,
            horizon_secs=args.horizon_secs,
            cost_method=method,
            sweep_stride=args.sweep_stride,
            workers=args.workers,
            progress=bar,
        )
    samples = [s for result in results for s in result.samples]
    table, hours = summarise(results), total_hours(results)
    if not samples:
        raise InvalidValueError("the drives gave no labelled sweep; drive longer (--steps)")
    path = save_cost_dataset(
        samples, args.out, pillar_config=config, horizon_secs=args.horizon_secs
    )
    secs = time.perf_counter() - start
    rows, cols = config.grid_shape
    print(f"grid            {rows} x {cols} cells at {config.resolution_m} m, window {args.window}")
    for family, row in sorted(table.items()):
        print(
            f"{family:15s} {int(row['episodes'])} episodes, {row['hours'] * 60:.1f} min, "
            f"{int(row['sweeps'])} sweeps, {int(row['samples'])} kept, "
            f"{int(row['cells'])} labelled cells"
        )
    size_mb = path.stat().st_size / 1e6
    print(f"driving         {hours:.3f} h ({hours * 60:.1f} min) simulated")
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


def _train(args: argparse.Namespace) -> int:
    from safenav.perception.anomaly import AnomalyConfig
    from safenav.perception.training import CostTrainingConfig
    from safenav.workflows.cost_model import DatasetSplit, train_checkpoint

    set_torch_threads(args.torch_threads)
    if args.quick:
        args.epochs, args.patience, args.anomaly_steps = 2, None, 40
        args.validation_fraction, args.held_out_fraction, args.gap_secs = 0.2, 0.3, 1.0
    start = time.perf_counter()
    training = CostTrainingConfig(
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
    split = DatasetSplit(
        validation_fraction=args.validation_fraction,
        held_out_fraction=args.held_out_fraction,
        gap_secs=args.gap_secs,
    )
    trained = train_checkpoint(args.data, args.out, split=split, training=training)
    result, blocks = trained.result, trained.split
    secs = time.perf_counter() - start
    print(
        f"samples         {len(blocks.train)} train, {len(blocks.validation)} validation, "
        f"{len(blocks.held_out)} held out ({result.num_train_cells} labelled train cells)"
    )
    best = result.best_epoch
    early = ", stopped early" if result.stopped_early else ""
    line = f"epochs          {len(result.train_nll)} (best {best}{early})"
    print(f"{line}, network {result.network_secs:.1f} s, anomaly {result.anomaly_secs:.1f} s")
    print(f"train NLL       {result.train_nll[best]:.4f}")
    if result.validation_nll:
        print(f"validation NLL  {result.validation_nll[best]:.4f}")
        print(
            f"sigma scale     {result.sigma_scale:.4f} (validation NLL after it "
            f"{result.calibrated_validation_nll:.4f})"
        )
    print(f"checkpoint      {trained.path} ({secs:.1f} s in all)")
    return 0


# --- evaluate -------------------------------------------------------------------------


def _evaluate(args: argparse.Namespace) -> int:
    from tqdm.auto import tqdm

    from safenav.workflows.cost_model import evaluate_checkpoint

    set_torch_threads(args.torch_threads)
    start = time.perf_counter()
    if args.quick:
        args.max_samples, args.baseline_fit_samples = 6, 8
    evaluation = evaluate_checkpoint(
        args.checkpoint,
        args.out,
        data=args.data,
        held_out_data=args.held_out_data,
        max_samples=args.max_samples,
        baseline_fit_samples=args.baseline_fit_samples,
        progress=lambda items: tqdm(items, desc="evaluate", unit="sweep", disable=args.quiet),
    )
    if evaluation.other_dataset:
        print(
            f"safenav: warning: {evaluation.dataset} is not the dataset the checkpoint was "
            "trained on; its held-out block may overlap the training data",
            file=sys.stderr,
        )
    report = evaluation.report
    print(report.table())
    maps = ", ".join(
        f"{name}: {m.intercept:.3f} + {m.slope:.3f} s (no cost: {m.no_cost:.3f})"
        for name, m in report.baseline_maps.items()
    )
    print(f"baseline maps   {maps}; constant = train mean {report.train_mean_label:.3f}")
    print(f"metrics         {evaluation.csv_path}, {evaluation.json_path}")
    for figure in evaluation.figures:
        print(f"figure          {figure}")
    secs = time.perf_counter() - start
    print(f"time            {secs:.1f} s for {evaluation.num_held_out} held-out sweeps")
    return 0


# --- calibrate-anomaly ----------------------------------------------------------------


def _calibrate_anomaly(args: argparse.Namespace) -> int:
    from safenav.workflows.cost_model import DatasetSplit, calibrate_anomaly

    start = time.perf_counter()
    given = (args.validation_fraction, args.held_out_fraction, args.gap_secs)
    split = None
    if any(v is not None for v in given):
        if any(v is None for v in given):
            raise ConfigError(
                "--validation-fraction, --held-out-fraction, --gap-secs: give all three or none"
            )
        split = DatasetSplit(
            validation_fraction=args.validation_fraction,
            held_out_fraction=args.held_out_fraction,
            gap_secs=args.gap_secs,
        )
    calibration = calibrate_anomaly(
        args.checkpoint,
        false_alarm_rate=args.false_alarm_rate,
        out=args.out,
        data=args.data,
        split=split,
    )
    report = calibration.report
    print(
        f"calibration     {report['driven_cells']} driven cells of "
        f"{report['validation_sweeps']} validation sweeps, "
        f"false-alarm rate {args.false_alarm_rate}"
    )
    print(f"flagged         {report['flagged_driven']:.3f} of the driven cells (track > 0)")
    if report["mean_track_undriven"] is not None:
        before = report["mean_track_undriven_uncalibrated"]
        was = "" if before is None else f" (uncalibrated {before:.3f})"
        print(f"undriven cells  mean track {report['mean_track_undriven']:.3f}{was}")
    print(f"checkpoint      {calibration.path} ({time.perf_counter() - start:.1f} s)")
    return 0


# --- plot-drive -----------------------------------------------------------------------


def _plot_drive(args: argparse.Namespace) -> int:
    from safenav.perception.dataset import record_drive
    from safenav.perception.evaluation import plot_labelled_drive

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
    build.add_argument(
        "--scenarios",
        default=None,
        help="built-in scenario names instead of generated training courses (comma-separated)",
    )
    build.add_argument(
        "--families", default=",".join(FAMILIES), help="training-course families to drive"
    )
    build.add_argument("--courses-per-family", type=int, default=24)
    build.add_argument(
        "--first-course", type=int, default=0, help="index of the first training seed"
    )
    build.add_argument("--episodes", type=int, default=2, help="episodes per --scenarios name")
    build.add_argument(
        "--steps", type=int, default=900, help="most control steps (0.1 s) per episode"
    )
    build.add_argument(
        "--speed-range-mps", type=float, nargs=2, default=(2.0, 10.0), metavar=("LOW", "HIGH")
    )
    build.add_argument(
        "--speed-swing-mps", type=float, default=1.5, help="sinusoidal swing (--scenarios only)"
    )
    build.add_argument("--workers", type=int, default=1, help="driving processes")
    build.add_argument("--sweep-stride", type=int, default=10, help="keep every Nth sweep")
    build.add_argument("--horizon-secs", type=float, default=2.0)
    build.add_argument("--lidar-columns", type=int, default=1024)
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
    build.add_argument("--quiet", action="store_true", help="no progress bar")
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
    evaluate.add_argument(
        "--held-out-data",
        default=None,
        help="a dataset of held-out courses: evaluate all of it (baselines fitted on --data)",
    )
    evaluate.add_argument("--max-samples", type=int, default=None, help="evenly thin held-out")
    evaluate.add_argument(
        "--baseline-fit-samples", type=int, default=120, help="training sweeps for the map fit"
    )
    evaluate.add_argument("--torch-threads", type=int, default=1)
    evaluate.add_argument("--quiet", action="store_true", help="no progress bar")
    evaluate.add_argument("--quick", action="store_true", help="6 held-out sweeps (tests)")
    evaluate.set_defaults(run=_evaluate)

    calibrate = sub.add_parser(
        "calibrate-anomaly",
        help="calibrate a checkpoint's anomaly layer on its validation drives' driven cells",
    )
    calibrate.add_argument("--checkpoint", required=True)
    calibrate.add_argument("--data", default=None, help="default: the dataset it was trained on")
    calibrate.add_argument("--out", default=None, help="checkpoint to write (default: in place)")
    calibrate.add_argument(
        "--false-alarm-rate",
        type=float,
        default=0.05,
        help="share of driven-like terrain the track layer may flag (default: %(default)s)",
    )
    for name in ("--validation-fraction", "--held-out-fraction", "--gap-secs"):
        calibrate.add_argument(
            name, type=float, default=None, help="the training split (default: the stored one)"
        )
    calibrate.set_defaults(run=_calibrate_anomaly)

    plot = sub.add_parser("plot-drive", help="figure of one labelled drive")
    plot.add_argument("--out", required=True, help="PNG to write")
    plot.add_argument("--scenario", default="q2")
    plot.add_argument("--episode", default=None, help="a recorded episode instead of driving")
    plot.add_argument("--seed", type=int, default=0)
    plot.add_argument("--steps", type=int, default=300)
    plot.add_argument("--speed-mps", type=float, default=5.0)
    _label_options(plot)
    plot.set_defaults(run=_plot_drive)

    # MAML (`safenav.cli.meta`): registered here, defined there.
    add_meta_commands(sub)
