"""One online adaptation of the cost network (`safenav.perception.meta.adapt`): N_A
inner steps on the labelled cells of the past M sweeps, at the shipped network size
(pillar 8, head 16 channels, U-Net depth 2), against the sweep -> costmap prediction
measured in the same run (the ratio is the figure to quote on a noisy host).

    python benches/bench_meta_adapt.py [--threads 2] [--cells-per-sweep 400] [--repeats 50]

Also times `sweep_features` (the U-Net features a support sweep needs, which the
navigator can keep from its own `predict` of that sweep instead).
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np
import torch

from safenav.perception.meta import CostAdapter, InnerLoopConfig, SupportSet, sweep_features
from safenav.perception.network import CostNetwork, CostNetworkConfig
from safenav.perception.predictor import CostmapPredictor


def _sweep(rng: np.random.Generator, n: int = 131_072) -> np.ndarray:
    azimuth = rng.uniform(-np.pi, np.pi, n)
    distance = rng.uniform(3.0, 40.0, n)
    return np.column_stack(
        [
            distance * np.cos(azimuth),
            distance * np.sin(azimuth),
            rng.normal(-1.8, 0.1, n),
            rng.uniform(0, 1, n),
        ]
    ).astype(np.float32)


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--cells-per-sweep", type=int, default=400)
    parser.add_argument("--repeats", type=int, default=50)
    parser.add_argument("--steps", type=int, default=5)
    parser.add_argument("--support-sweeps", type=int, default=4)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    network = CostNetwork(CostNetworkConfig(pillar_channels=8, head_channels=16, unet_depth=2))
    predictor = CostmapPredictor(network, num_threads=args.threads)
    adapter = CostAdapter(
        predictor,
        config=InnerLoopConfig(
            steps=args.steps, learning_rate=0.01, support_sweeps=args.support_sweeps
        ),
    )
    rng = np.random.default_rng(0)
    points = _sweep(rng)
    features = sweep_features(predictor, points)
    rows, cols = features.shape[1:]
    supports = []
    for _ in range(args.support_sweeps):
        flat = rng.choice(rows * cols, size=args.cells_per_sweep, replace=False)
        cells = features.permute(1, 2, 0).reshape(-1, features.shape[0])[torch.from_numpy(flat)]
        supports.append(
            SupportSet(
                cells.contiguous(),
                torch.full((args.cells_per_sweep,), 5.0),
                torch.rand(args.cells_per_sweep),
            )
        )

    def timed(fn: object, repeats: int) -> list[float]:
        out = []
        for _ in range(repeats):
            start = time.perf_counter()
            fn()  # type: ignore[operator]
            out.append((time.perf_counter() - start) * 1e3)
        return out

    for _ in range(3):
        adapter.apply(adapter.adapt(supports))
    adapt_ms = timed(lambda: adapter.adapt(supports), args.repeats)
    apply_ms = timed(lambda: adapter.apply(adapter.meta_parameters), args.repeats)

    def apply_and_rebuild() -> None:
        # After a swap the next predict finds its inference copy current (head refreshed).
        adapter.apply(adapter.meta_parameters)
        predictor.inference_network()

    rebuild_ms = timed(apply_and_rebuild, args.repeats)
    features_ms = timed(lambda: sweep_features(predictor, points), max(5, args.repeats // 5))
    predict_ms = timed(
        lambda: predictor.predict_sensor(points, speed_mps=5.0), max(5, args.repeats // 5)
    )
    cells = args.support_sweeps * args.cells_per_sweep

    def line(name: str, values: list[float]) -> str:
        p95 = float(np.percentile(values, 95))
        return f"{name:34s} median {statistics.median(values):7.2f} ms  p95 {p95:7.2f} ms"

    print(f"threads {args.threads}, {args.steps} steps on {cells} cells ({rows} x {cols} grid)")
    print(f"torch {torch.__version__}, {torch.get_num_threads()} intra-op threads")
    print(line("adapt (N_A steps)", adapt_ms))
    print(line("apply (swap into the predictor)", apply_ms))
    print(line("apply + next predict's inference lookup", rebuild_ms))
    print(line("sweep_features (one support sweep)", features_ms))
    print(line("predict_sensor (one sweep, same run)", predict_ms))
    print(
        f"adapt / predict_sensor: {statistics.median(adapt_ms) / statistics.median(predict_ms):.2f}"
    )


if __name__ == "__main__":
    main()
