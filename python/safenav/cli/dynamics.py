"""`safenav dynamics collect | train | evaluate | experiment | deploy`: the PENN's data,
training, held-out metrics and the dynamics experiments."""

from __future__ import annotations

import argparse
import math
from typing import Any

import numpy as np

import safenav
from safenav.cli.common import count, set_torch_threads
from safenav.errors import ConfigError
from safenav.io import check_output_file, check_output_folder

__all__ = ["add_dynamics_commands"]


def _dynamics_collect(args: argparse.Namespace) -> int:
    from safenav.workflows.dynamics_collection import (
        ActiveExplorationPolicy,
        CollectionPolicy,
        RandomPolicy,
        SinusoidalPolicy,
        collect_episodes,
    )

    check_output_folder(args.out, option="--out")
    # The command box: a restricted one leaves part of the controller's box out of the
    # data on purpose (the deployment experiment's out-of-data model).
    box: dict[str, Any] = {}
    if args.speed_range is not None:
        low, high = args.speed_range
        if not (math.isfinite(low) and math.isfinite(high) and 0 <= low < high):
            raise ConfigError(f"--speed-range: expected 0 <= MIN < MAX, got {low:g} {high:g}")
        box["speed_range_mps"] = (low, high)
    if args.steer_limit is not None:
        if not (math.isfinite(args.steer_limit) and args.steer_limit > 0):
            raise ConfigError(f"--steer-limit: expected a number > 0, got {args.steer_limit:g}")
        if args.policy == "active":
            raise ConfigError("--steer-limit: applies to --policy random and sinusoidal only")
        box["steer_limit_rad"] = args.steer_limit
    policy: CollectionPolicy
    if args.policy == "active":
        if args.checkpoint is None:
            raise ConfigError("--policy active needs --checkpoint (the ensemble to explore with)")
        policy = ActiveExplorationPolicy(
            safenav.EnsembleDynamics.from_checkpoint(args.checkpoint),
            disagreement_weight=args.disagreement_weight,
            num_threads=args.num_threads,
            **box,
        )
    elif args.policy == "sinusoidal":
        policy = SinusoidalPolicy(**box)
    else:
        policy = RandomPolicy(**box)
    episodes = collect_episodes(
        policy,
        scenario=args.scenario,
        num_episodes=args.episodes,
        steps_per_episode=args.steps,
        seed=args.seed,
        save_dir=args.out,
    )
    steps = sum(episode.num_steps for episode in episodes)
    print(f"policy          {args.policy} on {args.scenario} (seed {args.seed})")
    print(f"episodes        {len(episodes)} kept of {args.episodes}, {steps} transitions")
    print(f"written to      {args.out}")
    return 0 if episodes else 1


def _dynamics_train(args: argparse.Namespace) -> int:
    from safenav.dynamics.checkpoint import save_checkpoint
    from safenav.dynamics.data import build_transitions, split_episodes
    from safenav.dynamics.penn import PENN
    from safenav.dynamics.training import TrainingConfig, train_penn
    from safenav.workflows.dynamics_collection import read_episodes

    check_output_file(args.out, option="--out")
    set_torch_threads(args.torch_threads)
    episodes = read_episodes(args.data)
    train, held_out = split_episodes(
        episodes, held_out_fraction=args.held_out_fraction, seed=args.seed
    )
    config = TrainingConfig(
        epochs=args.epochs,
        batch_size=args.batch_size,
        learning_rate=args.learning_rate,
        patience=args.patience,
        bounds_regulariser=args.bounds_regulariser,
        seed=args.seed,
        device=args.device,
        progress=not args.quiet,
    )
    result = train_penn(
        PENN(num_members=args.members),
        build_transitions(train),
        held_out=build_transitions(held_out) if held_out else None,
        config=config,
    )
    path = save_checkpoint(
        result.model,
        args.out,
        training_config=config,
        extra={
            "train_episodes": [e.name for e in train],
            "held_out_episodes": [e.name for e in held_out],
        },
    )
    print(f"episodes        {len(train)} train, {len(held_out)} held out")
    print(f"samples         {result.num_train_samples} train")
    print(
        f"epochs          {len(result.train_loss)} (best {result.best_epoch}), "
        f"{result.duration_secs:.1f} s"
    )
    if result.held_out_nll:
        print(f"held-out NLL    {result.held_out_nll[result.best_epoch]:.4f}")
    print(f"checkpoint      {path}")
    return 0


def _dynamics_evaluate(args: argparse.Namespace) -> int:
    from safenav.dynamics.checkpoint import load_checkpoint
    from safenav.dynamics.data import build_transitions
    from safenav.dynamics.training import evaluate_multi_step, evaluate_one_step
    from safenav.workflows.dynamics_collection import read_episodes
    from safenav.workflows.dynamics_experiments import (
        aggressive_mask,
        jrd_by_speed,
        write_jrd_by_speed_csv,
    )

    set_torch_threads(args.torch_threads)
    model, _ = load_checkpoint(args.checkpoint)
    episodes = read_episodes(args.data)
    dataset = build_transitions(episodes, history_steps=model.history_steps)
    one = evaluate_one_step(model, dataset)
    print(f"episodes        {len(episodes)}, {one.num_samples} samples")
    print("one-step RMSE   vx {:.4f} m/s, vy {:.4f} m/s, yaw_rate {:.4f} rad/s".format(*one.rmse))
    print(f"NLL             {one.nll:.4f}")
    print(f"mean JRD        {one.mean_jrd:.5f}")
    mask = aggressive_mask(dataset)
    if mask.any():
        aggressive = evaluate_one_step(model, dataset.subset(mask))
        print(
            f"aggressive      {aggressive.num_samples} samples: mean JRD "
            f"{aggressive.mean_jrd:.5f}, NLL {aggressive.nll:.4f}"
        )
    longest = max(episode.num_steps for episode in episodes)
    if longest >= model.history_steps - 1 + args.horizon_steps:
        multi = evaluate_multi_step(model, episodes, horizon_steps=args.horizon_steps)
        print(
            f"{args.horizon_steps}-step RMSE    vx {multi.rmse[0]:.4f} m/s, vy {multi.rmse[1]:.4f} "
            f"m/s, yaw_rate {multi.rmse[2]:.4f} rad/s ({multi.num_windows} windows)"
        )
    else:
        print(f"{args.horizon_steps}-step RMSE    n/a (no episode has enough steps)")
    if args.jrd_by_speed is not None:
        rows = jrd_by_speed(model, episodes, bin_width_mps=args.bin_width)
        print(f"{'vx m/s':>11s} {'samples':>8s} {'mean JRD':>9s} {'p90 JRD':>9s} {'RMSE vx':>8s}")
        for row in rows:
            print(
                f"{row['vx_low_mps']:5.1f}-{row['vx_high_mps']:<5.1f} {int(row['samples']):8d} "
                f"{row['mean_jrd']:9.4f} {row['p90_jrd']:9.4f} {row['rmse1_vx']:8.4f}"
            )
        print(f"csv             {write_jrd_by_speed_csv(rows, args.jrd_by_speed)}")
    return 0


def _dynamics_experiment(args: argparse.Namespace) -> int:
    from safenav.workflows.dynamics_experiments import run_learning_curves

    check_output_folder(args.out, option="--out")
    set_torch_threads(args.torch_threads)
    result = run_learning_curves(
        budget_steps=args.budget_steps,
        rounds=args.rounds,
        seeds=args.seeds,
        held_out_seed=args.held_out_seed,
        out_dir=args.out,
        epochs=args.epochs,
        patience=args.patience,
        steps_per_episode=args.steps_per_episode,
        disagreement_weight=args.disagreement_weight,
        held_out_episodes_per_kind=args.held_out_episodes,
        strategies=args.strategies,
        scenario=args.scenario,
        num_threads=args.num_threads,
        workers=args.workers,
        log=None if args.quiet else lambda line: print(line, flush=True),
    )
    print(result.verdict)
    print(f"csv             {result.csv_path}")
    print(f"mean +- std     {result.summary_csv_path}")
    print(f"figure          {result.png_path}")
    print(f"summary         {result.summary_path}")
    return 0


def _dynamics_deploy(args: argparse.Namespace) -> int:
    from safenav.workflows.dynamics_experiments import (
        paired_failure_test,
        run_deployment_comparison,
        write_deployment_csv,
    )

    if args.out is not None:
        check_output_file(args.out, option="--out")
    set_torch_threads(args.torch_threads)
    results = []
    # One comparison per (scenario, target speed), all in one table and one CSV.
    for scenario in args.scenario:
        for target_speed in args.target_speed or [None]:
            results += run_deployment_comparison(
                args.checkpoint,
                seed=args.seed,
                scenario=scenario,
                disagreement_weights=args.disagreement_weight,
                disagreement_reject=args.disagreement_reject,
                reject_percentile=args.reject_percentile,
                num_runs=args.runs,
                max_steps=args.max_steps,
                num_samples=args.num_samples,
                num_threads=args.num_threads,
                target_speed_mps=target_speed,
                speed_weight=args.speed_weight,
                log=None if args.quiet else lambda line: print(line, flush=True),
            )
    print(
        f"{'scenario':10s} {'v* m/s':>6s} {'setting':34s} {'mean JRD':>9s} {'failures':>8s} "
        f"{'goals':>6s} {'speed m/s':>9s} {'peak m/s':>8s}  terminations"
    )
    for r in results:
        runs = len(r.terminations)
        target = "default" if r.target_speed_mps is None else f"{r.target_speed_mps:g}"
        print(
            f"{r.scenario:10s} {target:>6s} {r.label:34s} {np.nanmean(r.mean_jrd):9.5f} "
            f"{r.failures:5d}/{runs:<2d} "
            f"{r.goals:3d}/{runs:<2d} {np.mean(r.mean_speed_mps):9.2f} "
            f"{np.mean(r.max_speed_mps):8.2f}  "
            f"{', '.join(r.terminations)}"
        )
    # Each setting against the w_D = 0 runs of its comparison (the same seeds).
    baseline = None
    for r in results:
        if r.disagreement_weight == 0:
            baseline = r
            continue
        if baseline is None or baseline.seeds != r.seeds:
            continue
        test = paired_failure_test(baseline, r)
        print(
            f"{r.scenario:10s} {r.label:34s} vs w_D=0: failed only there {test.only_baseline}, "
            f"only here {test.only_other}, exact McNemar p = {test.p_value:.3g}"
        )
    if args.out is not None:
        print(f"csv             {write_deployment_csv(results, args.out)}")
    return 0


def add_dynamics_commands(commands: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    dynamics = commands.add_parser(
        "dynamics", help="collect driving data, train and evaluate the PENN dynamics model"
    )
    sub = dynamics.add_subparsers(dest="dynamics_command", required=True)

    def common(parser: argparse.ArgumentParser) -> None:
        parser.add_argument("--seed", type=int, default=0)
        parser.add_argument(
            "--torch-threads", type=int, default=1, help="torch CPU threads (default: 1)"
        )

    collect = sub.add_parser("collect", help="drive episodes in the simulator and record them")
    collect.add_argument("--policy", choices=["random", "sinusoidal", "active"], required=True)
    collect.add_argument("--episodes", type=int, default=10)
    collect.add_argument("--steps", type=int, default=200, help="control steps per episode")
    collect.add_argument("--out", required=True, help="folder for the recordings")
    collect.add_argument("--checkpoint", default=None, help="the PENN for --policy active")
    collect.add_argument("--scenario", default="open_ground")
    collect.add_argument("--disagreement-weight", type=float, default=5.0)
    collect.add_argument("--num-threads", type=int, default=None)
    collect.add_argument(
        "--speed-range",
        type=float,
        nargs=2,
        metavar=("MIN", "MAX"),
        default=None,
        help="commanded speeds in m/s (default: the controller's box, 0 12; "
        "for --policy active the waypoints' target speeds, default 3 12)",
    )
    collect.add_argument(
        "--steer-limit",
        type=float,
        default=None,
        help="steering commands within +-this many rad (random, sinusoidal; default 0.5)",
    )
    common(collect)
    collect.set_defaults(run=_dynamics_collect)

    train = sub.add_parser("train", help="train a PENN on recorded episodes")
    train.add_argument("--data", required=True, help="folder of recordings")
    train.add_argument("--out", required=True, help="checkpoint (.safetensors) to write")
    train.add_argument("--epochs", type=int, default=100)
    train.add_argument("--batch-size", type=int, default=256)
    train.add_argument("--learning-rate", type=float, default=1e-3)
    train.add_argument("--patience", type=int, default=10)
    train.add_argument("--members", type=int, default=5)
    train.add_argument(
        "--bounds-regulariser",
        type=float,
        default=0.01,
        help="weight pulling the learned log-std bounds together (PETS: 0.01); larger keeps "
        "sigma from growing beyond what the data shows, so the JRD rises out of the data",
    )
    train.add_argument("--held-out-fraction", type=float, default=0.2)
    train.add_argument("--device", default=None)
    train.add_argument("--quiet", action="store_true", help="no progress bar")
    common(train)
    train.set_defaults(run=_dynamics_train)

    evaluate = sub.add_parser("evaluate", help="held-out metrics of a checkpoint on recordings")
    evaluate.add_argument("--checkpoint", required=True)
    evaluate.add_argument("--data", required=True)
    evaluate.add_argument("--horizon-steps", type=int, default=30)
    evaluate.add_argument(
        "--jrd-by-speed", default=None, help="also write JRD and RMSE binned by speed to this CSV"
    )
    evaluate.add_argument("--bin-width", type=float, default=1.0, help="speed bin in m/s")
    common(evaluate)
    evaluate.set_defaults(run=_dynamics_evaluate)

    experiment = sub.add_parser(
        "experiment", help="learning curves: active vs random vs sinusoidal at equal data"
    )
    experiment.add_argument("--out", required=True, help="folder for the CSV, PNG and models")
    experiment.add_argument("--budget-steps", type=int, default=1500)
    experiment.add_argument("--rounds", type=int, default=3)
    experiment.add_argument("--seeds", type=int, nargs="+", default=[0], help="in [0, 100)")
    experiment.add_argument(
        "--held-out-seed", type=int, default=10_000, help="the fixed evaluation set's seed"
    )
    experiment.add_argument("--epochs", type=int, default=30)
    experiment.add_argument("--patience", type=int, default=10)
    experiment.add_argument("--steps-per-episode", type=int, default=150)
    experiment.add_argument("--held-out-episodes", type=int, default=3, help="per kind")
    experiment.add_argument("--disagreement-weight", type=float, default=5.0)
    experiment.add_argument(
        "--strategies",
        nargs="+",
        choices=["active", "random", "sinusoidal", "task_only"],
        default=["active", "random", "sinusoidal"],
        help="task_only: the active waypoint task with w_D = 0 (ablation)",
    )
    experiment.add_argument("--scenario", default="open_ground")
    experiment.add_argument("--num-threads", type=int, default=None, help="MPPI threads")
    experiment.add_argument(
        "--workers", type=int, default=None, help="run the seeds in this many processes"
    )
    experiment.add_argument("--quiet", action="store_true", help="no line per trained model")
    experiment.add_argument(
        "--torch-threads", type=int, default=1, help="torch CPU threads (default: 1)"
    )
    experiment.set_defaults(run=_dynamics_experiment)

    deploy = sub.add_parser(
        "deploy", help="closed loop with the learned PENN: w_D = 0 vs +w_D (deployment)"
    )
    deploy.add_argument("--checkpoint", required=True)
    deploy.add_argument(
        "--scenario", nargs="+", default=["q2"], help="one or more scenarios, each compared"
    )
    deploy.add_argument(
        "--target-speed",
        type=float,
        nargs="+",
        default=None,
        help="the Speed cost's target in m/s, one or more (default: the core's 8.33)",
    )
    deploy.add_argument(
        "--speed-weight", type=float, default=None, help="the Speed cost's weight (default 1)"
    )
    deploy.add_argument(
        "--disagreement-weight", type=float, nargs="+", default=[5.0], help="one or more w_D"
    )
    deploy.add_argument("--disagreement-reject", type=float, default=None)
    deploy.add_argument(
        "--reject-percentile",
        type=float,
        default=None,
        help="also the first w_D with a reject threshold at this percentile of the "
        "per-step JRD along the w_D = 0 paths",
    )
    deploy.add_argument("--runs", type=count(1), default=2)
    deploy.add_argument("--max-steps", type=count(1), default=400)
    deploy.add_argument("--num-samples", type=count(1), default=512)
    deploy.add_argument("--num-threads", type=count(1), default=None)
    deploy.add_argument("--out", default=None, help="CSV of every run to write")
    deploy.add_argument("--quiet", action="store_true", help="no line per run")
    common(deploy)
    deploy.set_defaults(run=_dynamics_deploy)
