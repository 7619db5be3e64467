"""The navigator in the loop at the paper's rates (10 Hz LiDAR, 10 Hz control), on Q2
with the shipped weights: the per-cycle breakdown (perception = pillarise + network +
anomaly + world resampling; map = fusion + the controller's map; control = MPPI on
the PENN) with p50 / p95, and the loop's real-time factor with the env stepping.

Baseline in the same process: the same cycles with the map fused by the per-cell
reference of `tests/test_local_map.py` is far too slow to run, so the ratio reported
is fusion against the predictor (how much the local map adds to perception), and each
method's cycle against "ours". Run:
``python benches/bench_navigator.py [--steps 150] [--methods ours ours_adapt elevation slope]``.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from machine import print_machine
from safenav.navigation import Navigator, NavigatorConfig
from safenav.navigation.episode import run_episode
from safenav.sim.env import OffroadEnv, SimConfig


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--steps", type=int, default=150)
    parser.add_argument("--methods", nargs="+", default=["ours", "elevation", "slope"])
    parser.add_argument("--num-samples", type=int, nargs="+", default=[512])
    parser.add_argument("--lidar-columns", type=int, default=1024)
    args = parser.parse_args()
    print_machine()
    env = OffroadEnv("q2", config=SimConfig(lidar_columns=args.lidar_columns))
    reference_p95 = None
    for num_samples in args.num_samples:
        for method in args.methods:
            base = NavigatorConfig()
            config = NavigatorConfig(
                controller=base.controller.replace(num_samples=num_samples),
                local_map=base.local_map,
            )
            navigator = Navigator.pretrained(method, config=config)  # type: ignore[arg-type]
            start = time.perf_counter()
            log = run_episode(env, navigator, seed=0, max_steps=args.steps)
            wall = time.perf_counter() - start
            steps = len(log.commands)
            sim_secs = steps * config.controller.dt_secs
            t = log.timings_ms
            p95 = float(np.percentile(t["total"], 95))
            reference_p95 = reference_p95 or p95
            print(
                f"{method:10s} K={num_samples:5d} {steps:4d} cycles ({log.outcome}): "
                + "  ".join(
                    f"{k} p50 {np.percentile(v, 50):6.1f} p95 {np.percentile(v, 95):6.1f}"
                    for k, v in t.items()
                )
                + f" ms; loop {sim_secs / wall:4.2f}x real time; p95 {p95 / reference_p95:4.2f}x"
                f" the first row's"
            )
            adapt_ms = getattr(navigator.perception, "adapt_ms", None)
            if adapt_ms:  # "ours_adapt": the inner loop runs in line, inside perception
                rest = adapt_ms[1:] or adapt_ms
                print(
                    f"           {len(adapt_ms)} adaptations: the first {adapt_ms[0]:.1f} ms, "
                    f"the rest p50 {np.percentile(rest, 50):.1f} max {max(rest):.1f} ms"
                )
            fused = t["map"][t["perception"] > 0]
            if method == "ours" and len(fused):
                print(
                    f"           map (fusion + controller map) is "
                    f"{np.median(fused) / np.median(t['perception'][t['perception'] > 0]):.2f}x "
                    "of perception per sweep"
                )


if __name__ == "__main__":
    main()
