"""Perception benchmark: pillarisation (Rust against the numpy reference, same run) and
CPU inference of the cost network from one 131k-point OS1-128-shaped sweep to the
(mu, sigma) maps on the default 40 m x 40 m, 0.2 m grid (200 x 200), with a breakdown
(pillarise / PointNet / scatter / U-Net / head). Run:
``python benches/bench_perception.py --threads 1``. On contended cores torch's
spinning OpenMP threads make --threads 2 several times slower than 1.
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections.abc import Callable

import torch

from safenav.perception import pillarize, pillars_numpy, synthetic_os1_sweep
from safenav.perception.network import CostNetwork, collate_pillars, scatter_to_bev


def median_ms(function: Callable[[], object], *, repeats: int, warmup: int = 3) -> float:
    for _ in range(warmup):
        function()
    durations = []
    for _ in range(repeats):
        start = time.perf_counter()
        function()
        durations.append((time.perf_counter() - start) * 1e3)
    return statistics.median(durations)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument(
        "--threads", type=int, default=1, help="torch intra-op threads (1: robust on shared cores)"
    )
    parser.add_argument("--repeats", type=int, default=30)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    points = synthetic_os1_sweep()
    p = pillarize(points)
    print(
        f"sweep: {p.num_points} points, {p.num_kept} kept, {p.num_pillars} pillars, "
        f"{p.num_non_finite} non-finite, {p.num_outside} outside; grid {p.grid_shape}"
    )
    rust_ms = median_ms(lambda: pillarize(points), repeats=args.repeats * 4)
    numpy_ms = median_ms(lambda: pillars_numpy(points), repeats=args.repeats)
    print(
        f"pillars/os1_128x1024: rust {rust_ms:.3f} ms, numpy {numpy_ms:.2f} ms, "
        f"ratio {numpy_ms / rust_ms:.1f}x"
    )

    torch.manual_seed(0)
    net = CostNetwork().eval()
    speed = torch.tensor([5.0])
    stages: dict[str, list[float]] = {
        k: [] for k in ("pillarise", "pointnet", "scatter", "unet", "head", "total")
    }
    with torch.inference_mode():
        for i in range(args.repeats + 3):
            t0 = time.perf_counter()
            batch = collate_pillars([pillarize(points)])
            t1 = time.perf_counter()
            pf = net.pillar_net(batch.point_features, batch.point_pillar, batch.num_pillars)
            t2 = time.perf_counter()
            bev = scatter_to_bev(
                pf, batch.pillar_cell, batch_size=1, grid_shape=batch.grid_shape
            ).contiguous()
            t3 = time.perf_counter()
            features = net.unet(bev)
            t4 = time.perf_counter()
            mu, sigma = net.head(features, speed)
            t5 = time.perf_counter()
            if i >= 3:
                for key, value in zip(
                    stages, (t1 - t0, t2 - t1, t3 - t2, t4 - t3, t5 - t4, t5 - t0), strict=True
                ):
                    value_ms = value * 1e3
                    stages[key].append(value_ms)
    assert mu.shape == sigma.shape == (1, 200, 200)
    parameters = sum(x.numel() for x in net.parameters())
    print(f"cost network ({parameters} parameters, {args.threads} torch threads), median ms:")
    for key, values in stages.items():
        print(f"  {key:>9}: {statistics.median(values):7.2f}")


if __name__ == "__main__":
    main()
