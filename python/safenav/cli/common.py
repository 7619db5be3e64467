"""Helpers every `safenav` command shares: argument types, torch's thread count, the
command line as typed."""

from __future__ import annotations

import argparse
import shlex
import sys
from collections.abc import Callable

__all__ = ["count", "set_torch_threads", "typed_command"]


def count(minimum: int) -> Callable[[str], int]:
    """An argparse type: a whole number >= `minimum` (argparse then names the flag
    and exits 2, before any work)."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
        if value < minimum:
            raise argparse.ArgumentTypeError(f"expected a number >= {minimum}, got {value}")
        return value

    parse.__name__ = f"count>={minimum}"
    return parse


def set_torch_threads(threads: int | None) -> None:
    """`--torch-threads`: torch's CPU threads, at least one; None leaves torch's own."""
    if threads is None:
        return
    import torch  # only the commands that train or run a network load torch

    torch.set_num_threads(max(1, int(threads)))


def typed_command(args: argparse.Namespace) -> str:
    """The command as typed (`main` stores it on `args`), for the result files that
    record how they were made; `sys.argv` when the parser was called directly."""
    typed = getattr(args, "command_line", None)
    return "safenav " + shlex.join(sys.argv[1:] if typed is None else typed)
