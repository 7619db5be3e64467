"""Perception benchmark on one 131k-point OS1-128-shaped sweep, every ratio measured in
this one process:

1. pillarisation: the Rust core (its own threads) against the numpy reference
   (`pillars_numpy`), default window;
2. sweep -> world-frame `Costmap` (`stable`, `stable_std`, `track`): `CostmapPredictor`
   against the original torch-eager path (NaN compaction, `collate_pillars`,
   `CostNetwork.eval()` under `no_grad`, the same anomaly layer and resampling), on the
   default 160 x 192 window and, for the original path, on the earlier 200 x 200 one
   and with 2 torch threads (torch's default here), with the predictor's per-stage
   breakdown (pillarise, PointNet, scatter, U-Net, head, anomaly/track, costmap).

Times are wall-clock medians and, in brackets, medians of the process CPU time (less
sensitive to other load on a shared machine). Run:
``python benches/bench_perception.py [--repeats 20] [--ten-million]``; `--ten-million`
also reports the peak RSS of a 10-million-point sweep through the predictor (in a
fresh subprocess).
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import time
from collections.abc import Callable

import numpy as np
import torch

from machine import print_machine
from safenav.perception import (
    AnomalyConfig,
    AnomalyModel,
    CostmapPredictor,
    PillarConfig,
    cell_features,
    pillarize,
    pillars_numpy,
    synthetic_os1_sweep,
)
from safenav.perception.baselines import checked_sweep
from safenav.perception.network import CostNetwork, collate_pillars
from safenav.perception.predictor import resample_to_world

WINDOW_40M = PillarConfig(x_range_m=(-20.0, 20.0), y_range_m=(-20.0, 20.0))

TEN_MILLION = """
import time, numpy as np, torch
from safenav.perception import CostmapPredictor
from safenav.perception.network import CostNetwork
def status(key):
    return int(next(l for l in open("/proc/self/status") if l.startswith(key)).split()[1]) >> 10
n = 10_000_000  # a raster over the default window, every other point NaN
points = np.empty((n, 4), np.float32)
points[:, 0] = np.tile(np.linspace(-6.4, 32.0, 4000, endpoint=False, dtype=np.float32), 2500)
points[:, 1] = np.repeat(np.linspace(-16.0, 16.0, 2500, endpoint=False, dtype=np.float32), 4000)
points[:, 2:] = (-1.8, 0.5)
points[1::2] = np.nan
torch.manual_seed(0)
predictor = CostmapPredictor(CostNetwork())
predictor.predict(points[:4000], speed_mps=5.0, world_from_sensor=np.eye(4))
with open("/proc/self/clear_refs", "w") as handle:
    handle.write("5")  # the peak restarts from the current RSS
before = status("VmRSS")
costmap = predictor.predict(points, speed_mps=5.0, world_from_sensor=np.eye(4))
stats = predictor.last_stats
print(f"10M points ({stats.num_used} used, {stats.num_non_finite} non-finite): RSS {before} MiB "
      f"before predict, peak {status('VmHWM')} MiB (+{status('VmHWM') - before} MiB); "
      f"{predictor.last_timings_ms['total']:.0f} ms")
"""


def timed(function: Callable[[], object], *, repeats: int, warmup: int = 3) -> tuple[float, float]:
    """Median wall-clock and process-CPU milliseconds of `function()`."""
    for _ in range(warmup):
        function()
    wall, cpu = [], []
    for _ in range(repeats):
        w, c = time.perf_counter(), time.process_time()
        function()
        wall.append((time.perf_counter() - w) * 1e3)
        cpu.append((time.process_time() - c) * 1e3)
    return statistics.median(wall), statistics.median(cpu)


def original_path(
    network: CostNetwork, anomaly: AnomalyModel, grid: PillarConfig, points: np.ndarray
) -> object:
    """The pre-optimisation predictor: NaN compaction, collate, eager network."""
    sweep, _ = checked_sweep(points)
    pillars = pillarize(sweep, **grid.as_kwargs())
    with torch.no_grad():
        mu, sigma = network(collate_pillars([pillars]), torch.tensor([5.0]))
    track, _ = anomaly.track_layer(sweep, grid=grid)
    return resample_to_world(
        {"stable": np.clip(mu[0].numpy(), 0, 1), "stable_std": sigma[0].numpy(), "track": track},
        sensor_grid=grid,
        world_from_sensor=np.eye(4),
    )


def main() -> None:
    print_machine()
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--repeats", type=int, default=20)
    parser.add_argument("--ten-million", action="store_true")
    args = parser.parse_args()
    print(f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores")
    points = synthetic_os1_sweep()
    grid = PillarConfig()
    p = pillarize(points)
    print(
        f"sweep: {p.num_points} points, {p.num_kept} kept, {p.num_pillars} pillars, "
        f"{p.num_non_finite} non-finite, {p.num_outside} outside; grid {p.grid_shape}"
    )
    rust = timed(lambda: pillarize(points), repeats=args.repeats * 10)
    numpy = timed(lambda: pillars_numpy(points), repeats=args.repeats)
    print(
        f"pillars/os1_128x1024: rust {rust[0]:.3f} ms [{rust[1]:.3f}], numpy {numpy[0]:.2f} ms "
        f"[{numpy[1]:.2f}], ratio {numpy[0] / rust[0]:.1f}x"
    )

    torch.manual_seed(0)
    network = CostNetwork().eval()
    features = cell_features(points, grid=grid)
    observed = features.values[features.observed]
    anomaly = AnomalyModel.fit(observed[:500], observed[500:], config=AnomalyConfig(num_steps=5))
    predictor = CostmapPredictor(network, pillar_config=grid, anomaly=anomaly, num_threads=1)
    pose = np.eye(4)
    stages: dict[str, list[float]] = {}

    def predict() -> object:
        costmap = predictor.predict(points, speed_mps=5.0, world_from_sensor=pose)
        for key, value in predictor.last_timings_ms.items():
            stages.setdefault(key, []).append(value)
        return costmap

    torch.set_num_threads(1)
    fast = timed(predict, repeats=args.repeats)
    rows = {
        "predictor, 160x192, 1 thread": fast,
        "original, 160x192, 1 thread": timed(
            lambda: original_path(network, anomaly, grid, points), repeats=args.repeats
        ),
        "original, 200x200, 1 thread": timed(
            lambda: original_path(network, anomaly, WINDOW_40M, points), repeats=args.repeats
        ),
    }
    torch.set_num_threads(2)
    rows["original, 200x200, 2 threads"] = timed(
        lambda: original_path(network, anomaly, WINDOW_40M, points), repeats=args.repeats
    )
    torch.set_num_threads(1)
    print(f"sweep -> Costmap ({sum(x.numel() for x in network.parameters())} parameters):")
    for name, (wall, cpu) in rows.items():
        print(
            f"  {name:>30}: {wall:7.1f} ms [{cpu:6.1f}]  ratio {wall / fast[0]:5.2f}x "
            f"[{cpu / fast[1]:5.2f}x]"
        )

    # The fused PointNet + scatter split into its two halves, for the breakdown.
    inference = network.for_inference()
    cells = p.pillar_coords[:, 0].astype(np.int64) * p.grid_shape[1] + p.pillar_coords[:, 1]
    point_cell = torch.from_numpy(cells[p.point_pillar])
    point_features = torch.from_numpy(p.point_features)
    h = inference.pointnet(point_features)  # (C, M)
    pointnet = timed(lambda: inference.pointnet(point_features), repeats=args.repeats)
    scatter = timed(lambda: inference.scatter(h, point_cell, p.grid_shape), repeats=args.repeats)
    print("predictor breakdown, median wall ms:")
    for key, values in stages.items():
        print(f"  {key:>16}: {statistics.median(values):7.2f}")
    print(f"  {'(pointnet':>16}: {pointnet[0]:7.2f}, scatter {scatter[0]:.2f})")

    if args.ten_million:
        result = subprocess.run(
            [sys.executable, "-c", TEN_MILLION], capture_output=True, text=True, check=True
        )
        print(result.stdout.strip())


if __name__ == "__main__":
    main()
