"""The `safenav` command line."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

import numpy as np

import safenav
from safenav.errors import SafenavError


def _demo(args: argparse.Namespace) -> int:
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


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="safenav", description=safenav.__doc__)
    parser.add_argument("--version", action="version", version=f"safenav {safenav.__version__}")
    commands = parser.add_subparsers(dest="command", required=True)
    demo = commands.add_parser("demo", help="drive a built-in costmap course with MPPI and plot it")
    demo.add_argument("--scenario", default="wall_course", choices=["wall_course"])
    demo.add_argument(
        "--out", default="safenav_demo.png", help="PNG to write (default: %(default)s)"
    )
    demo.add_argument("--seed", type=int, default=0)
    demo.add_argument("--num-samples", type=int, default=1024)
    demo.add_argument("--horizon-steps", type=int, default=40)
    demo.add_argument("--max-steps", type=int, default=300)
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
