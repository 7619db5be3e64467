"""Where independent jobs run: here, in local processes, or as Ray tasks.

Experiments are made of independent, seeded jobs (a navigation run, a training seed).
An `Executor` maps a module-level function over such jobs and yields the results in
the order of the jobs, whichever worker finished first, so what is computed from
them does not depend on the executor. Jobs must not depend on their worker's thread
count: callers fix torch's intra-op threads inside each job.

- `LocalExecutor(workers)`: in this process for `workers == 1`, else that many
  spawned processes (never forked: torch's and rayon's thread pools may be live).
- `RayExecutor(address)`: Ray tasks on an existing cluster (`address`, e.g.
  `"10.0.0.1:6379"` or `"auto"`) or, without one, on a Ray instance started here.
  Ray is the optional extra `pip install safenav[ray]`; every node needs the same
  safenav installed.
"""

from __future__ import annotations

import collections
from collections.abc import Callable, Iterator, Sequence
from typing import Any, Protocol, TypeVar

from safenav.errors import ConfigError

__all__ = ["EXECUTORS", "Executor", "LocalExecutor", "RayExecutor", "make_executor"]

T = TypeVar("T")
R = TypeVar("R")

EXECUTORS: tuple[str, ...] = ("local", "ray")


class Executor(Protocol):
    """Maps a picklable module-level function over jobs, results in job order."""

    name: str

    def map(self, fn: Callable[[T], R], jobs: Sequence[T]) -> Iterator[R]: ...

    def describe(self) -> str: ...


class LocalExecutor:
    """This machine: in process (`workers == 1`) or `workers` spawned processes."""

    name = "local"

    def __init__(self, workers: int = 1) -> None:
        if not isinstance(workers, int) or isinstance(workers, bool) or workers < 1:
            raise ConfigError(f"workers: must be an integer >= 1, got {workers!r}")
        self.workers = workers

    def map(self, fn: Callable[[T], R], jobs: Sequence[T]) -> Iterator[R]:
        if self.workers == 1 or len(jobs) <= 1:
            yield from map(fn, jobs)
            return
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor

        context = multiprocessing.get_context("spawn")
        with ProcessPoolExecutor(
            min(self.workers, len(jobs)), mp_context=context, initializer=_die_with_parent
        ) as pool:
            futures = [pool.submit(fn, job) for job in jobs]
            try:
                for future in futures:
                    yield future.result()
            finally:  # a failed or abandoned map: do not start the jobs still queued
                for future in futures:
                    future.cancel()

    def describe(self) -> str:
        return f"local, {self.workers} process{'es' if self.workers > 1 else ''}"


def _die_with_parent() -> None:
    """A worker ends when the process that spawned it does (Linux: the kernel sends it
    SIGTERM), so a killed experiment leaves no orphan finishing a long run."""
    import sys

    if sys.platform.startswith("linux"):
        import ctypes
        import signal

        try:
            libc = ctypes.CDLL(None, use_errno=True)
            libc.prctl(1, int(signal.SIGTERM))  # PR_SET_PDEATHSIG
        except (OSError, AttributeError):  # no prctl: the worker outlives a kill
            pass


class RayExecutor:
    """Ray tasks, one CPU each, on the cluster at `address` (None: a Ray instance
    started in this process, shut down by `close`)."""

    name = "ray"

    def __init__(self, address: str | None = None, *, num_cpus_per_job: float = 1.0) -> None:
        try:
            import ray
        except ImportError as error:
            raise ConfigError("executor 'ray' needs Ray: pip install 'safenav[ray]'") from error
        if not num_cpus_per_job > 0:
            raise ConfigError(f"num_cpus_per_job: must be > 0, got {num_cpus_per_job!r}")
        self._ray = ray
        self.address = address
        self.num_cpus_per_job = float(num_cpus_per_job)
        self._started_here = False

    def _connect(self) -> None:
        ray = self._ray
        if ray.is_initialized():
            return
        if self.address is None:
            ray.init(include_dashboard=False, log_to_driver=False)
            self._started_here = True
        else:
            try:
                ray.init(address=self.address, log_to_driver=False)
            except (ConnectionError, RuntimeError, ValueError) as error:
                raise ConfigError(
                    f"address: no Ray cluster at {self.address!r} ({error})"
                ) from error

    def map(self, fn: Callable[[T], R], jobs: Sequence[T]) -> Iterator[R]:
        if not jobs:
            return
        self._connect()
        ray = self._ray
        remote = ray.remote(num_cpus=self.num_cpus_per_job, max_retries=0)(fn)
        pending = collections.deque(remote.remote(job) for job in jobs)
        try:
            while pending:
                result = ray.get(pending[0])
                pending.popleft()
                yield result
        finally:
            # After an error or an early stop, cancel only the tasks still running:
            # cancelling finished ones races with their completion in Ray's core
            # worker, which can abort this process ("Check failed: it !=
            # submissible_tasks_.end()", ray-project/ray#54846).
            if pending:
                _, running = ray.wait(list(pending), num_returns=len(pending), timeout=0)
                for ref in running:
                    ray.cancel(ref)

    def close(self) -> None:
        if self._started_here and self._ray.is_initialized():
            self._ray.shutdown()
            self._started_here = False

    def describe(self) -> str:
        if self._ray.is_initialized():
            cpus = self._ray.cluster_resources().get("CPU", 0)
            return f"ray at {self.address or 'a local instance'}, {cpus:g} CPUs"
        return f"ray at {self.address or 'a local instance'}"


def make_executor(kind: str = "local", *, workers: int = 1, address: str | None = None) -> Any:
    """`"local"` (`workers` processes) or `"ray"` (`address`, None: start one here)."""
    if kind == "local":
        if address is not None:
            raise ConfigError("address: only for executor 'ray'")
        return LocalExecutor(workers)
    if kind == "ray":
        return RayExecutor(address)
    raise ConfigError(f"executor: expected one of {EXECUTORS}, got {kind!r}")
