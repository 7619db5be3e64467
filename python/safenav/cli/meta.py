"""`safenav costmap meta-train` and `safenav experiment table1`: Algorithm 1 on a cost
dataset (`workflows.meta_training.meta_train`), and the paper's Table I (Baseline, w.o.
and w. adaptation per family on held-out drives, over seeds; `workflows.table1.run_table1`).

`meta-train` writes a `CostmapPredictor` checkpoint (the `costmap train` format)
holding the meta-parameters and its inner loop in `extra["meta"]`
(`workflows.meta_training` describes it).
"""

from __future__ import annotations

import argparse
import dataclasses
from typing import TYPE_CHECKING, Any, TypeVar

from safenav.cli.common import set_torch_threads, typed_command

if TYPE_CHECKING:
    from safenav.workflows.meta_training import MetaTrainingSettings

__all__ = ["add_meta_commands", "add_table1_command"]

_Settings = TypeVar("_Settings", bound="MetaTrainingSettings")


def _settings(args: argparse.Namespace, cls: type[_Settings]) -> _Settings:
    """The settings dataclass from the flags given; the rest keep its defaults (the
    settings' flags default to `argparse.SUPPRESS`, so the defaults live only there)."""
    given: dict[str, Any] = {}
    for field in dataclasses.fields(cls):
        if hasattr(args, field.name):
            value = getattr(args, field.name)
            given[field.name] = tuple(value) if isinstance(value, list) else value
    return cls(**given)


def _meta_train(args: argparse.Namespace) -> int:
    from safenav.workflows.meta_training import MetaTrainingSettings, meta_train

    set_torch_threads(args.torch_threads)
    meta_train(
        args.data,
        out=args.out,
        seed=args.seed,
        settings=_settings(args, MetaTrainingSettings),
        init=args.init or None,
        quiet=args.quiet,
    )
    return 0


def _table1(args: argparse.Namespace) -> int:
    from safenav.workflows.table1 import Table1RunSettings, run_table1

    run_table1(
        args.data,
        out=args.out,
        seeds=args.seeds,
        command=typed_command(args),
        settings=_settings(args, Table1RunSettings),
        held_out_data=args.held_out_data,
        workers=args.workers,
        torch_threads=args.torch_threads,
        quiet=args.quiet,
    )
    return 0


# The settings' flags default to SUPPRESS: left out, they keep the settings dataclass's
# defaults (`_settings`), and parsing imports no workflow (nor torch).
_KEEP = argparse.SUPPRESS


def _inner_options(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--inner-steps", type=int, default=_KEEP, help="N_A")
    parser.add_argument("--inner-learning-rate", type=float, default=_KEEP, help="alpha")
    parser.add_argument("--support-sweeps", type=int, default=_KEEP, help="M")
    parser.add_argument("--query-sweeps", type=int, default=_KEEP, help="K")
    parser.add_argument("--tasks-per-batch", type=int, default=_KEEP, help="N")
    parser.add_argument("--learning-rate", type=float, default=_KEEP, help="beta (and Baseline's)")
    parser.add_argument("--first-order", action="store_true", default=_KEEP, help="FOMAML")
    parser.add_argument("--epochs", type=int, default=_KEEP)
    parser.add_argument("--patience", type=int, default=_KEEP)
    parser.add_argument("--pillar-channels", type=int, default=_KEEP)
    parser.add_argument("--head-channels", type=int, default=_KEEP)
    parser.add_argument("--unet-depth", type=int, default=_KEEP)
    parser.add_argument("--validation-fraction", type=float, default=_KEEP)
    parser.add_argument("--anomaly-steps", type=int, default=_KEEP)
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
    table.add_argument("--held-out-courses-per-family", type=int, default=_KEEP)
    table.add_argument("--steps", type=int, default=_KEEP, help="most control steps per drive")
    table.add_argument("--sweep-stride", type=int, default=_KEEP)
    table.add_argument("--lidar-columns", type=int, default=_KEEP)
    table.add_argument("--workers", type=int, default=1)
    table.add_argument("--seeds", type=int, nargs="*", default=[0, 1, 2])
    table.add_argument("--batch-size", type=int, default=_KEEP, help="the Baseline's")
    table.add_argument(
        "--sweep-steps",
        type=int,
        nargs="*",
        default=_KEEP,
        help="also write adaptation_sweep.csv/md: MSE after each of these N_A (e.g. 0 1 2 5 10)",
    )
    table.add_argument(
        "--sweep-support", type=int, nargs="*", default=_KEEP, help="and these M (default: M)"
    )
    _inner_options(table)
    table.set_defaults(run=_table1)
