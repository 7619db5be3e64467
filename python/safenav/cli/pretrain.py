"""`safenav pretrain`: collect data, train the cost model and the PENN, write the
shipped weights (`safenav.workflows.pretrain`)."""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path
from typing import Any

from safenav.cli.common import set_torch_threads
from safenav.workflows.pretrain import PROFILES, pretrain

__all__ = ["add_pretrain_command"]


def _run(args: argparse.Namespace) -> int:
    set_torch_threads(args.torch_threads)
    base = "quick" if args.quick else args.profile
    profile = PROFILES[base]
    overrides = {
        key: value
        for key, value in (
            ("courses_per_family", args.courses_per_family),
            ("workers", args.workers),
            ("epochs", args.epochs),
            ("dynamics_rounds", args.dynamics_rounds),
            ("dynamics_steps_per_round", args.dynamics_steps_per_round),
        )
        if value is not None
    }
    if overrides:
        profile = dataclasses.replace(profile, **overrides)
    parts = ["safenav pretrain --out", str(args.out)]
    parts += ["--quick"] if args.quick else ["--profile", args.profile]
    if args.weights_dir is not None:
        parts += ["--weights-dir", str(args.weights_dir)]
    for key, value in overrides.items():
        parts += [f"--{key.replace('_', '-')}", str(value)]
    if args.seed:
        parts += ["--seed", str(args.seed)]
    command = " ".join(parts)
    manifest = pretrain(
        args.out,
        profile=profile,
        seed=args.seed,
        weights_dir=args.weights_dir,
        reuse=args.reuse,
        stages=args.stages,
        command=command.strip(),
        profile_name=base + (" with overrides" if overrides else ""),
        quiet=args.quiet,
    )
    for key, entry in manifest["files"].items():
        print(f"{key:15s} {args.out}/{entry['file']} ({entry['bytes'] / 1e6:.2f} MB)")
    print(f"manifest        {Path(args.out) / 'manifest.json'}")
    return 0


def add_pretrain_command(commands: Any) -> None:
    """Registers `safenav pretrain` (module docs) on the `safenav` parser."""
    parser = commands.add_parser(
        "pretrain",
        help="collect data, train the cost model and the PENN, write the shipped weights",
    )
    parser.add_argument("--out", required=True, help="folder for datasets, weights, manifest")
    parser.add_argument(
        "--weights-dir", default=None, help="also copy the weights and manifest here"
    )
    parser.add_argument("--profile", choices=sorted(PROFILES), default="full")
    parser.add_argument("--quick", action="store_true", help="the quick profile (tests)")
    parser.add_argument(
        "--stages",
        nargs="+",
        default=["cost", "evaluate", "dynamics"],
        choices=["cost", "evaluate", "dynamics"],
    )
    parser.add_argument("--reuse", action="store_true", help="keep datasets already in --out")
    parser.add_argument("--courses-per-family", type=int, default=None)
    parser.add_argument("--workers", type=int, default=None, help="driving processes")
    parser.add_argument("--epochs", type=int, default=None, help="cost-network epochs")
    parser.add_argument("--dynamics-rounds", type=int, default=None)
    parser.add_argument("--dynamics-steps-per-round", type=int, default=None)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--torch-threads", type=int, default=2)
    parser.add_argument("--quiet", action="store_true", help="no progress bars")
    parser.set_defaults(run=_run)
