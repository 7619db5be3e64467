"""End-to-end PENN rollout benchmark: safenav (Rust) against the torch-eager reference.

Measures, in one process, Kim et al.'s ensemble (5 members, 20-40-80-120-40-6 ReLU,
history 4) rolling out ``--samples`` x ``--horizon`` steps with every member and the
JRD at every step, and reports medians, the speed-up over torch eager and the MLP
GFLOP/s of each. Run: ``python benches/bench_penn.py --samples 1024 --horizon 30``.

``--checkpoint PATH`` adds the trained-weights check (the ``controller/penn_1024x30_e5``
case from Python): ``Controller.command`` with the checkpoint's ensemble against the
same architecture with random weights (and that random ensemble again, the noise
floor), timed in rotating order call by call so that load drifts hit all alike, with
the ratio trained / random (it must not exceed ~1 beyond the noise floor: the kernels
are dense, but subnormal weights or activations would slow them).
"""

from __future__ import annotations

import argparse
import os
import statistics
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import torch

import safenav
from machine import print_machine
from safenav.dynamics import torch_reference
from safenav.dynamics.penn import PENN


@dataclass(frozen=True)
class Timing:
    name: str
    median_ms: float


def median_ms(function: Callable[[], object], *, repeats: int, warmup: int) -> float:
    for _ in range(warmup):
        function()
    durations_ms = []
    for _ in range(repeats):
        start = time.perf_counter()
        function()
        durations_ms.append((time.perf_counter() - start) * 1e3)
    return statistics.median(durations_ms)


def mlp_flops(model: PENN, *, num_samples: int, horizon_steps: int) -> float:
    """``2 * sum(in * out)`` per member per sample per step (bias/activation not counted)."""
    per_member = sum(2 * layer.in_features * layer.out_features for layer in model.ensemble_layers)
    return float(per_member * model.num_members * num_samples * horizon_steps)


def sgemm_peak_gflops(threads: int, size: int = 2048) -> float:
    """The machine's float32 matmul throughput on `threads` threads (torch / its BLAS):
    the peak a kernel on as many threads is measured against."""
    previous = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        a = torch.randn(size, size)
        b = torch.randn(size, size)
        seconds = median_ms(lambda: torch.mm(a, b), repeats=10, warmup=3) / 1e3
    finally:
        torch.set_num_threads(previous)
    return 2.0 * size**3 / seconds / 1e9


def parse_arguments() -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--samples", type=int, default=1024, help="MPPI samples K")
    parser.add_argument("--horizon", type=int, default=30, help="horizon steps T")
    parser.add_argument("--repeats", type=int, default=20, help="timed repeats per case")
    parser.add_argument("--warmup", type=int, default=3, help="untimed calls per case")
    parser.add_argument("--dt-secs", type=float, default=0.1)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--checkpoint", default=None, help="a trained PENN: time it against random weights"
    )
    parser.add_argument(
        "--only-checkpoint", action="store_true", help="skip the eager and Rust-only cases"
    )
    parser.add_argument(
        "--torch-threads",
        type=int,
        default=None,
        help="torch.set_num_threads for the eager reference (default: torch's default)",
    )
    return parser.parse_args()


def main() -> None:
    print_machine()
    arguments = parse_arguments()
    num_samples, horizon_steps = arguments.samples, arguments.horizon
    if arguments.torch_threads is not None:
        torch.set_num_threads(arguments.torch_threads)
    torch.manual_seed(arguments.seed)
    model = PENN()  # Kim et al.: 5 x 20-40-80-120-40-6 relu, history 4
    model.eval()

    rng = np.random.default_rng(arguments.seed)
    start_state = np.array([0.0, 0.0, 0.0, 5.0, 0.0, 0.0], np.float32)
    past_states = np.tile(start_state, (model.history_steps - 1, 1)).astype(np.float32)
    past_actions = np.tile([0.0, 5.0], (model.history_steps - 1, 1)).astype(np.float32)
    controls = (
        rng.normal(0.0, 1.0, (num_samples, horizon_steps, 2)) * [0.3, 2.0] + [0.0, 5.0]
    ).astype(np.float32)
    controls_tensor = torch.from_numpy(controls)
    if arguments.checkpoint is not None and arguments.only_checkpoint:
        compare_trained(arguments, model, start_state)
        return

    def torch_eager() -> object:
        with torch.inference_mode():
            return torch_reference.rollout(
                model,
                start_state=start_state,
                past_states=past_states,
                past_actions=past_actions,
                controls=controls_tensor,
                dt_secs=arguments.dt_secs,
            )

    print(
        f"torch {torch.__version__}, {torch.get_num_threads()} threads, "
        f"{os.cpu_count()} CPUs; K={num_samples} T={horizon_steps} E={model.num_members}, "
        f"median of {arguments.repeats} after {arguments.warmup} warm-up"
    )
    load_average = os.getloadavg()[0]
    if load_average > 0.5:
        # Other processes on the cores stall torch's OpenMP barriers far more than they
        # slow a single thread: eager timings taken under load are inflated.
        print(f"warning: 1-minute load average {load_average:.2f} before start")
    timings = [
        Timing(
            "torch eager reference rollout",
            median_ms(torch_eager, repeats=arguments.repeats, warmup=arguments.warmup),
        )
    ]

    dynamics = safenav.EnsembleDynamics.from_module(model)
    for threads in (1, None):
        config = safenav.ControllerConfig(
            num_samples=num_samples,
            horizon_steps=horizon_steps,
            dt_secs=arguments.dt_secs,
            seed=arguments.seed,
            num_threads=threads,
        )
        controller = safenav.Controller(dynamics, config=config)
        timings.append(
            Timing(
                f"safenav.Controller.command, {controller.num_threads} thread(s)",
                median_ms(
                    lambda controller=controller: controller.command(start_state),
                    repeats=arguments.repeats,
                    warmup=arguments.warmup,
                ),
            )
        )
    timings.append(
        Timing(
            "safenav EnsembleDynamics.rollout (one thread, no MPPI)",
            median_ms(
                lambda: dynamics.rollout(
                    start_state,
                    controls,
                    dt_secs=arguments.dt_secs,
                    past_states=past_states,
                    past_actions=past_actions,
                ),
                repeats=arguments.repeats,
                warmup=arguments.warmup,
            ),
        )
    )

    flops = mlp_flops(model, num_samples=num_samples, horizon_steps=horizon_steps)
    baseline_ms = timings[0].median_ms
    peak_one = sgemm_peak_gflops(1)
    peak_all = sgemm_peak_gflops(os.cpu_count() or 1)
    print(
        f"MLP work per rollout: {flops / 1e9:.3f} GFLOP; torch SGEMM peak here "
        f"{peak_one:.0f} GFLOP/s on 1 thread, {peak_all:.0f} on {os.cpu_count()}"
    )
    print(f"{'case':<56} {'median ms':>10} {'speed-up':>9} {'GFLOP/s':>8}")
    for timing in timings:
        print(
            f"{timing.name:<56} {timing.median_ms:>10.2f} "
            f"{baseline_ms / timing.median_ms:>8.2f}x {flops / timing.median_ms / 1e6:>8.1f}"
        )
    one_thread, all_threads = timings[1].median_ms, timings[2].median_ms
    print(
        f"Controller.command on 1 thread: {flops / one_thread / 1e6 / peak_one:.0%} of the "
        f"1-thread SGEMM peak; 1 -> {controller.num_threads} threads: "
        f"{one_thread / all_threads:.2f}x"
    )
    if arguments.checkpoint is not None:
        compare_trained(arguments, model, start_state)


def subnormal_fraction(arrays: list[np.ndarray]) -> float:
    values = np.concatenate([np.abs(a.astype(np.float32)).ravel() for a in arrays])
    tiny = np.finfo(np.float32).tiny
    return float(((values > 0) & (values < tiny)).mean())


def compare_trained(arguments: argparse.Namespace, model: PENN, start_state: np.ndarray) -> None:
    """Trained checkpoint against random weights of the same architecture, alternating."""
    from safenav.dynamics.checkpoint import read_checkpoint

    tensors, metadata = read_checkpoint(arguments.checkpoint)
    architecture = metadata.architecture
    random_model = PENN(
        num_members=architecture["num_members"],
        hidden_sizes=architecture["hidden_sizes"],
        history_steps=architecture["history_steps"],
        activation=architecture["activation"],
    )
    random_dynamics = safenav.EnsembleDynamics.from_module(random_model)
    # The same random ensemble twice: the spread between these two is the noise floor.
    variants = {
        "random weights": random_dynamics,
        "random weights again": random_dynamics,
        "trained checkpoint": safenav.EnsembleDynamics.from_checkpoint(arguments.checkpoint),
    }
    weights = [value for key, value in tensors.items() if key.startswith("layers.")]
    print(
        f"checkpoint {arguments.checkpoint}: {architecture['hidden_sizes']}, "
        f"subnormal weights {subnormal_fraction(weights):.2%}"
    )
    # A state the trained model has seen (moving at 5 m/s) for both.
    for threads in (1, None):
        controllers = {}
        for name, dynamics in variants.items():
            config = safenav.ControllerConfig(
                num_samples=arguments.samples,
                horizon_steps=arguments.horizon,
                dt_secs=arguments.dt_secs,
                seed=arguments.seed,
                num_threads=threads,
            )
            controllers[name] = safenav.Controller(dynamics, config=config)
        durations: dict[str, list[float]] = {name: [] for name in controllers}
        names = list(controllers)
        for repeat in range(arguments.warmup + arguments.repeats):
            # Rotate the order each repeat so no variant always runs first.
            shift = repeat % len(names)
            for name in names[shift:] + names[:shift]:
                controller = controllers[name]
                start = time.perf_counter()
                controller.command(start_state)
                if repeat >= arguments.warmup:
                    durations[name].append((time.perf_counter() - start) * 1e3)
        medians = {name: statistics.median(values) for name, values in durations.items()}
        threads_used = next(iter(controllers.values())).num_threads
        print(
            f"Controller.command {arguments.samples}x{arguments.horizon}, {threads_used} "
            f"thread(s): random {medians['random weights']:.2f} ms, trained "
            f"{medians['trained checkpoint']:.2f} ms, trained / random "
            f"{medians['trained checkpoint'] / medians['random weights']:.3f} (random again / "
            f"random {medians['random weights again'] / medians['random weights']:.3f})"
        )


if __name__ == "__main__":
    main()
