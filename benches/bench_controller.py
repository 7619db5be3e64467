"""End-to-end controller benchmark from Python, with baselines in the same process.

1. Boundary overhead of `Controller.command`: Python wall time minus the time the
   Rust core reports for the same call, on a tiny problem (target <= 50 us).
2. One kinematic MPPI command, 2048 samples x 100 steps over a costmap with a
   reference path: safenav against the same iteration written in vectorised numpy
   (noise, clamping, bicycle rollout, bilinear costmap, speed and path terms,
   softmin update), and 1 vs all threads.

Run: `python benches/bench_controller.py` (`--repeats`, `--samples`, `--horizon`).
"""

from __future__ import annotations

import argparse
import os
import statistics
import time
from collections.abc import Callable

import numpy as np

import safenav
from machine import print_machine


def median_secs(function: Callable[[], object], *, repeats: int, warmup: int = 3) -> float:
    for _ in range(warmup):
        function()
    samples = []
    for _ in range(repeats):
        begin = time.perf_counter()
        function()
        samples.append(time.perf_counter() - begin)
    return statistics.median(samples)


def boundary_overhead_us(repeats: int) -> tuple[float, float]:
    """Median Python-side time of `command` minus the core's own total, in us."""
    config = safenav.ControllerConfig(num_samples=1, horizon_steps=1, num_threads=1)
    ctrl = safenav.Controller(safenav.KinematicBicycle(), config=config)
    state = np.array([0, 0, 0, 5, 0, 0], np.float32)
    overheads, totals = [], []
    for i in range(repeats + 20):
        begin = time.perf_counter()
        ctrl.command(state)
        wall = time.perf_counter() - begin
        info = ctrl.last_info
        assert info is not None
        if i >= 20:
            overheads.append(wall - info.timings.total_secs)
            totals.append(wall)
    return statistics.median(overheads) * 1e6, statistics.median(totals) * 1e6


def course() -> tuple[safenav.Costmap, np.ndarray]:
    """What the timing needs of a course: a 120 m x 40 m map at 0.2 m (`stable` a
    smooth 0..1 texture, `track` banks beyond |y| > 15 m) and a 201-point curving
    reference path through it."""
    xs = -10.0 + (np.arange(600) + 0.5) * 0.2
    ys = -20.0 + (np.arange(200) + 0.5) * 0.2
    grid_x, grid_y = np.meshgrid(xs, ys)
    layers = {
        "stable": 0.5 + 0.5 * np.sin(grid_x / 3.0) * np.cos(grid_y / 2.0),
        "track": np.abs(grid_y) > 15.0,
    }
    costmap = safenav.Costmap(
        {name: a.astype(np.float32) for name, a in layers.items()},
        resolution_m=0.2,
        origin_m=(-10.0, -20.0),
        outside_value=1.0,
    )
    path_x = np.linspace(0.0, 100.0, 201)
    path = np.stack([path_x, 3.0 * np.sin(2.0 * np.pi * path_x / 100.0)], axis=1)
    return costmap, path.astype(np.float32)


class NumpyMPPI:
    """The reference iteration in vectorised numpy (the 'naive version' baseline)."""

    def __init__(
        self, config: safenav.ControllerConfig, costmap: safenav.Costmap, path: np.ndarray
    ) -> None:
        self.c = config
        self.map = costmap
        self.path = path.astype(np.float64)
        self.nominal = np.zeros((config.horizon_steps, 2))
        self.nominal[:, 1] = 5.0
        self.rng = np.random.default_rng(0)

    def command(self, state: np.ndarray) -> np.ndarray:
        c, k, t = self.c, self.c.num_samples, self.c.horizon_steps
        noise = self.rng.standard_normal((k, t, 2)) * np.asarray(c.noise_std)
        v = np.clip(self.nominal + noise, c.action_min, c.action_max)
        x = np.repeat(state[None, :].astype(np.float64), k, axis=0)
        blend = 1 - np.exp(-c.dt_secs / 0.5)
        cost = np.zeros(k)
        stable = self.map.layer("stable")
        track = self.map.layer("track")
        x0, y0 = self.map.origin_m
        res = self.map.resolution_m
        rows, cols = stable.shape
        a, b = self.path[:-1], self.path[1:]
        d = b - a
        len_sq = (d**2).sum(1)
        for step in range(t):
            delta = np.clip(v[:, step, 0], -0.6, 0.6)
            x[:, 3] += (v[:, step, 1] - x[:, 3]) * blend
            x[:, 5] = x[:, 3] * np.tan(delta) / 2.7
            x[:, 2] += x[:, 5] * c.dt_secs
            x[:, 0] += x[:, 3] * np.cos(x[:, 2]) * c.dt_secs
            x[:, 1] += x[:, 3] * np.sin(x[:, 2]) * c.dt_secs
            px = x[:, 0] + 1.35 * np.cos(x[:, 2])
            py = x[:, 1] + 1.35 * np.sin(x[:, 2])
            u = np.clip((px - x0) / res - 0.5, 0, cols - 1)
            w = np.clip((py - y0) / res - 0.5, 0, rows - 1)
            j0 = np.minimum(u.astype(int), cols - 2)
            i0 = np.minimum(w.astype(int), rows - 2)
            fu, fv = u - j0, w - i0
            for layer, weight in ((stable, c.weights.stable), (track, c.weights.track)):
                value = (
                    layer[i0, j0] * (1 - fu) * (1 - fv)
                    + layer[i0, j0 + 1] * fu * (1 - fv)
                    + layer[i0 + 1, j0] * (1 - fu) * fv
                    + layer[i0 + 1, j0 + 1] * fu * fv
                )
                cost += weight * value
            cost += c.weights.speed * (x[:, 3] - c.weights.target_speed_mps) ** 2
            # Distance to the path: the numpy way is all segments at once.
            rel = x[:, None, :2] - a[None]
            s = np.clip((rel * d[None]).sum(-1) / len_sq, 0, 1)
            dist_sq = ((rel - s[..., None] * d[None]) ** 2).sum(-1).min(1)
            cost += c.weights.path * dist_sq
        weights = np.exp(-(cost - cost.min()) / c.temperature)
        weights /= weights.sum()
        self.nominal = np.einsum("k,ktc->tc", weights, v)
        return self.nominal[0]


def main() -> None:
    print_machine()
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--samples", type=int, default=2048)
    parser.add_argument("--horizon", type=int, default=100)
    parser.add_argument(
        "--repeats", type=int, default=20, help="numpy runs 1/5 of these, safenav 10x"
    )
    args = parser.parse_args()
    print(f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores")

    overhead_us, total_us = boundary_overhead_us(max(args.repeats * 50, 500))
    print(
        f"boundary overhead per command: {overhead_us:.1f} us (whole tiny call {total_us:.1f} us)"
    )

    costmap, path = course()
    state = np.array([30.0, 3.0, 0.0, 7.0, 0.0, 0.0], np.float32)
    rows = []
    for threads in (1, None):
        config = safenav.ControllerConfig(
            num_samples=args.samples, horizon_steps=args.horizon, num_threads=threads
        )
        ctrl = safenav.Controller(safenav.KinematicBicycle(), config=config)
        ctrl.set_costmap(costmap)
        ctrl.set_reference_path(path)
        # A command is a millisecond or two: many repeats cost little and steady
        # the median on a noisy host (20 alone moved it by a quarter).
        secs = median_secs(lambda ctrl=ctrl: ctrl.command(state), repeats=args.repeats * 10)
        rows.append((f"safenav, {ctrl.num_threads} thread(s)", secs))
    baseline = NumpyMPPI(
        safenav.ControllerConfig(num_samples=args.samples, horizon_steps=args.horizon),
        costmap,
        path,
    )
    numpy_secs = median_secs(
        lambda: baseline.command(state), repeats=max(3, args.repeats // 5), warmup=1
    )
    rows.append(("numpy (vectorised, same iteration)", numpy_secs))
    print(f"\nkinematic MPPI command, {args.samples} samples x {args.horizon} steps:")
    print(f"{'implementation':40s} {'median ms':>10s} {'vs numpy':>10s}")
    for name, secs in rows:
        print(f"{name:40s} {secs * 1e3:10.3f} {numpy_secs / secs:9.1f}x")
    print(f"thread scaling: {rows[0][1] / rows[1][1]:.2f}x from 1 to {os.cpu_count()} threads")


if __name__ == "__main__":
    main()
