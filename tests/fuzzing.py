"""The fuzz tier's budget. Every hypothesis fuzz test (`test_fuzz_*`, marked `fuzz`
by conftest, so `pytest -m fuzz` runs the tier alone) takes its settings from
`fuzz(n)`: `n` examples by default, the short profile every `.ci/run` runs, and at
least `LONG_EXAMPLES` per test with `SAFENAV_FUZZ=long` (hours, not minutes: run it
before a release or after touching a boundary)."""

from __future__ import annotations

import contextlib
import faulthandler
import os
from collections.abc import Iterator

from hypothesis import HealthCheck, settings

LONG_EXAMPLES = 10_000
CALL_TIMEOUT_SECS = 60.0
"""One fuzzed call longer than this is a hang: `watchdog` ends the run."""
PROFILES = ("short", "long")


def profile() -> str:
    name = os.environ.get("SAFENAV_FUZZ", "short")
    if name not in PROFILES:
        # A typo must not silently run the short profile in a job meant to be long.
        raise ValueError(f"SAFENAV_FUZZ: expected one of {PROFILES}, got {name!r}")
    return name


def fuzz(max_examples: int) -> settings:
    """Settings of one fuzz test: `max_examples` in the short profile."""
    examples = max(max_examples, LONG_EXAMPLES) if profile() == "long" else max_examples
    return settings(
        max_examples=examples,
        deadline=None,
        suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much],
    )


@contextlib.contextmanager
def watchdog(secs: float = CALL_TIMEOUT_SECS) -> Iterator[None]:
    """Ends the process with every thread's traceback if the block runs past `secs`:
    a hung call fails the run at once, naming where it hung, instead of stalling CI
    until its time limit (hypothesis's deadline is checked only after a call returns).
    """
    faulthandler.dump_traceback_later(secs, exit=True)
    try:
        yield
    finally:
        faulthandler.cancel_dump_traceback_later()
