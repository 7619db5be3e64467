"""The `safenav` command line."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

import numpy as np

import safenav
from safenav.errors import SafenavError


def _demo(args: argparse.Namespace) -> int:
    if args.scenario != "wall_course":
        return _sim_demo(args)
    from safenav.control.closed_loop import run_closed_loop
    from safenav.scenarios import SCENARIOS
    from safenav.viz import plot_drive

    scenario = SCENARIOS[args.scenario](seed=args.seed)
    config = safenav.ControllerConfig(
        num_samples=args.num_samples,
        horizon_steps=args.horizon_steps,
        dt_secs=0.1,
        seed=args.seed,
        num_threads=args.num_threads,
        smoothing=True,
        footprint_m=safenav.WHEEL_FOOTPRINT_M,
    )
    controller = safenav.Controller(safenav.KinematicBicycle(wheelbase_m=2.7), config=config)
    log = run_closed_loop(
        controller,
        scenario,
        max_steps=args.max_steps,
        seed=args.seed,
        snapshot_every=args.snapshot_every,
    )
    out = plot_drive(scenario, log, args.out)
    states = log.states
    distance = float(np.sum(np.hypot(*np.diff(states[:, :2], axis=0).T)))
    ms = log.command_secs * 1e3
    print(f"scenario        {scenario.name} (seed {args.seed})")
    print(
        f"controller      MPPI, kinematic bicycle, {config.num_samples} samples x "
        f"{config.horizon_steps} steps, {controller.num_threads} threads"
    )
    print(
        f"reached goal    {'yes' if log.reached_goal else 'no'} after {len(log.commands)} steps "
        f"({len(log.commands) * config.dt_secs:.1f} s)"
    )
    print(
        f"distance        {distance:.1f} m, mean speed {states[1:, 3].mean():.2f} m/s "
        f"(target {config.weights.target_speed_mps} m/s)"
    )
    print(
        f"track contact   max {log.track.max():.2f} (1 = wall / bank), "
        f"mean stable cost {log.stable.mean():.3f}"
    )
    print(f"infeasible      {log.infeasible_steps} steps")
    print(f"command time    median {np.median(ms):.2f} ms, p95 {np.percentile(ms, 95):.2f} ms")
    print(f"figure          {out}")
    return 0 if log.reached_goal and log.track.max() < 0.5 else 1


def _motion_summary(truth: np.ndarray) -> dict[str, tuple[float, float]]:
    """Table II's quantities: mean and max of |vertical velocity|, |vertical
    acceleration|, |roll acceleration|, |pitch acceleration|."""
    from safenav.sim.env import TRUTH_COLUMNS

    column = {name: i for i, name in enumerate(TRUTH_COLUMNS)}
    out = {}
    for name in (
        "vertical_velocity_mps",
        "vertical_accel_mps2",
        "roll_accel_radps2",
        "pitch_accel_radps2",
    ):
        values = np.abs(truth[:, column[name]]) if len(truth) else np.zeros(1)
        out[name] = (float(values.mean()), float(values.max()))
    return out


def _sim_demo(args: argparse.Namespace) -> int:
    from safenav.sim import drive
    from safenav.viz import plot_sim_drive

    config = safenav.ControllerConfig(
        num_samples=args.num_samples,
        horizon_steps=args.horizon_steps,
        dt_secs=0.1,
        seed=args.seed,
        num_threads=args.num_threads,
        smoothing=True,
        footprint_m=safenav.WHEEL_FOOTPRINT_M,
    )
    controller = safenav.Controller(safenav.KinematicBicycle(wheelbase_m=2.7), config=config)
    log = drive(args.scenario, controller, seed=args.seed, max_steps=args.max_steps)
    out = plot_sim_drive(log, args.out)
    states = log.states
    ms = log.command_secs * 1e3
    steps = len(log.commands)
    print(f"scenario        {args.scenario} in the rapier3d simulator (seed {args.seed})")
    print(
        f"controller      MPPI, kinematic bicycle, {config.num_samples} samples x "
        f"{config.horizon_steps} steps, {controller.num_threads} threads; ground-truth costmap"
    )
    print(
        f"outcome         {log.termination or 'time limit'} after {steps} steps "
        f"({steps * config.dt_secs:.1f} s)"
    )
    print(
        f"mean speed      {states[1:, 3].mean():.2f} m/s "
        f"(target {config.weights.target_speed_mps} m/s)"
    )
    for name, (mean, peak) in _motion_summary(log.truth).items():
        print(f"{name:22s} mean {mean:7.3f}  max {peak:8.3f}")
    print(f"command time    median {np.median(ms):.2f} ms, p95 {np.percentile(ms, 95):.2f} ms")
    print(f"figure          {out}")
    return 0 if log.reached_goal else 1


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="safenav", description=safenav.__doc__)
    parser.add_argument("--version", action="version", version=f"safenav {safenav.__version__}")
    commands = parser.add_subparsers(dest="command", required=True)
    demo = commands.add_parser(
        "demo", help="drive a built-in scenario with MPPI (simulator or costmap-only) and plot it"
    )
    demo.add_argument(
        "--scenario",
        default="q2",
        choices=["q2", "q3", "open_ground", "flat", "wall_course"],
        help="a simulator scenario, or wall_course: a costmap-only course (default: %(default)s)",
    )
    demo.add_argument(
        "--out", default="safenav_demo.png", help="PNG to write (default: %(default)s)"
    )
    demo.add_argument("--seed", type=int, default=0)
    demo.add_argument("--num-samples", type=int, default=1024)
    demo.add_argument("--horizon-steps", type=int, default=40)
    demo.add_argument("--max-steps", type=int, default=600)
    demo.add_argument("--num-threads", type=int, default=None)
    demo.add_argument(
        "--snapshot-every",
        type=int,
        default=25,
        help="draw sampled rollouts every N steps (default: %(default)s)",
    )
    demo.set_defaults(run=_demo)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.run(args))
    except SafenavError as error:
        print(f"safenav: error: {error}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
