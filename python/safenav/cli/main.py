"""`safenav`: the parser of every command and the entry point. Each command group
lives in its own module of `safenav.cli`; `demo` is defined with the navigator's
commands (`cli.navigation`)."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

import safenav
from safenav.cli.common import count
from safenav.cli.costmap import add_costmap_commands
from safenav.cli.dynamics import add_dynamics_commands
from safenav.cli.navigation import add_demo_arguments, add_experiment_commands, navigator_demo
from safenav.cli.pretrain import add_pretrain_command
from safenav.cli.reproduce import add_reproduce_command
from safenav.errors import SafenavError
from safenav.io import check_output_file

__all__ = ["build_parser", "main"]


def _demo(args: argparse.Namespace) -> int:
    check_output_file(args.out, option="--out")
    return navigator_demo(args)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="safenav", description=safenav.__doc__)
    parser.add_argument("--version", action="version", version=f"safenav {safenav.__version__}")
    commands = parser.add_subparsers(dest="command", required=True)
    demo = commands.add_parser(
        "demo",
        help="drive a built-in scenario with the navigator (LiDAR -> costmap -> MPPI) and plot it",
    )
    demo.add_argument(
        "--scenario",
        default="q2",
        choices=["q2", "q3", "open_ground", "flat"],
        help="a simulator scenario (default: %(default)s)",
    )
    demo.add_argument(
        "--out", default="safenav_demo.png", help="PNG to write (default: %(default)s)"
    )
    demo.add_argument("--seed", type=int, default=0)
    demo.add_argument(
        "--num-samples",
        type=count(1),
        default=None,
        help="MPPI samples (default: the navigator's 512; 1024 for ground_truth)",
    )
    demo.add_argument(
        "--horizon-steps", type=count(1), default=40, help="MPPI steps, ground_truth only"
    )
    demo.add_argument(
        "--max-steps",
        type=count(1),
        default=None,
        help="control steps (default: until the episode ends)",
    )
    demo.add_argument("--num-threads", type=count(1), default=None)
    add_demo_arguments(demo)
    demo.set_defaults(run=_demo)
    add_dynamics_commands(commands)
    add_costmap_commands(commands)
    add_experiment_commands(commands)
    add_pretrain_command(commands)
    add_reproduce_command(commands)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    # The command as typed, for the result files that record how they were made.
    args.command_line = list(sys.argv[1:] if argv is None else argv)
    try:
        return int(args.run(args))
    except (SafenavError, FileNotFoundError) as error:
        print(f"safenav: error: {error}", file=sys.stderr)
        return 2
