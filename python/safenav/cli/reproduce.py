"""`safenav reproduce [--quick] [--output DIR] [--config FILE] [--executor ray]`."""

from __future__ import annotations

import argparse
import time
from pathlib import Path
from typing import Any

from safenav.cli.common import typed_command

__all__ = ["add_reproduce_command"]


def _run(args: argparse.Namespace) -> int:
    import dataclasses

    from safenav.reproduce.config import load_config
    from safenav.reproduce.pipeline import reproduce

    config = load_config(args.config, quick=args.quick)
    pipeline = config.pipeline
    changes: dict[str, Any] = {}
    if args.executor is not None:
        changes["executor"] = args.executor
    if args.address is not None:
        changes["address"] = args.address
    if args.workers is not None:
        changes["workers"] = args.workers
    if changes:
        config = dataclasses.replace(config, pipeline=dataclasses.replace(pipeline, **changes))
    command = typed_command(args)
    start = time.perf_counter()
    report = reproduce(config, Path(args.output), quiet=args.quiet, command=command)
    print(f"report          {report} ({(time.perf_counter() - start) / 60:.1f} min)")
    return 0


def add_reproduce_command(commands: Any) -> None:
    """Registers `safenav reproduce` on the `safenav` parser."""
    parser = commands.add_parser(
        "reproduce",
        help="the whole paper: data, training, Table I, Table II, Q3, and a report",
        description="Runs every stage of safenav.reproduce.pipeline into --output, "
        "reusing the finished stages of an earlier run with the same settings.",
    )
    parser.add_argument(
        "--output", default="safenav_reproduce", help="folder (default: %(default)s)"
    )
    parser.add_argument(
        "--config", default=None, help="TOML file changing settings (see its config.toml)"
    )
    parser.add_argument(
        "--quick", action="store_true", help="every stage, tiny: minutes; the figures mean nothing"
    )
    parser.add_argument(
        "--executor", choices=["local", "ray"], default=None, help="where runs go (default: local)"
    )
    parser.add_argument(
        "--address", default=None, help="Ray cluster address (default: start Ray here)"
    )
    parser.add_argument("--workers", type=int, default=None, help="local processes")
    parser.add_argument("--quiet", action="store_true", help="no progress bars")
    parser.set_defaults(run=_run)
