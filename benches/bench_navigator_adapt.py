"""The navigator's cycle with online adaptation (`Navigator.pretrained("ours_adapt")`)
against the same navigator without it (`"ours"` perception built from the same
meta-trained checkpoint, so only the adaptation differs), on one held-out course,
same seed: p50/p95 of the cycle and of its perception stage, and every adaptation's
latency. Sequential perception (the adaptation runs inside the cycle that triggers
it: the worst case for the p95).

    python benches/bench_navigator_adapt.py [--steps 300] [--threads 2] [--family rough]
"""

from __future__ import annotations

import argparse
import statistics

import numpy as np
import torch

from safenav import pretrained
from safenav.navigation import Navigator
from safenav.navigation.episode import run_episode
from safenav.perception.online import AdaptiveCostmapPredictor
from safenav.sim.courses import HELD_OUT_SEEDS, held_out_course
from safenav.sim.env import OffroadEnv, SimConfig


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--steps", type=int, default=300)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--family", default="rough")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    scenario = held_out_course(args.family, seed=HELD_OUT_SEEDS.start)
    adaptive = Navigator.pretrained("ours_adapt", num_threads=args.threads)
    model = adaptive.perception
    assert isinstance(model, AdaptiveCostmapPredictor)
    plain = Navigator(
        AdaptiveCostmapPredictor.from_checkpoint(pretrained.path("costmodel_meta")).predictor,
        adaptive.controller.dynamics,
        config=adaptive.config,
        method="ours (meta weights, no adaptation)",
    )
    print(f"{scenario.name}, {args.steps} steps, {args.threads} threads")
    for navigator in (plain, adaptive):
        env = OffroadEnv(scenario, config=SimConfig(lidar_columns=1024))
        log = run_episode(env, navigator, seed=args.seed, max_steps=args.steps)
        total, perception = log.timings_ms["total"], log.timings_ms["perception"]
        print(
            f"{navigator.method:40s} cycle p50 {np.percentile(total, 50):6.1f} ms "
            f"p95 {np.percentile(total, 95):6.1f} ms | perception p50 "
            f"{np.percentile(perception, 50):6.1f} p95 {np.percentile(perception, 95):6.1f} ms"
            f" | {len(total)} cycles, {log.outcome}"
        )
    if model.adapt_ms:
        print(
            f"adaptations {model.adaptations}: median {statistics.median(model.adapt_ms):.1f} ms, "
            f"p95 {np.percentile(model.adapt_ms, 95):.1f} ms, max {max(model.adapt_ms):.1f} ms "
            f"on {model.last_support_cells} cells (last)"
        )
    else:
        print("no adaptation ran (no labelled sweep yet)")


if __name__ == "__main__":
    main()
