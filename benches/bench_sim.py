"""End-to-end simulator benchmark, all figures measured in this run:

- `OffroadEnv` steps/s and real-time factor on the Q2 course with the LiDAR at 10 Hz
  (128 x 1024) and the IMU at 100 Hz (physics at 200 Hz), against physics + IMU alone
  (the same env without LiDAR) and the bare `_core.Simulator` loops without the env
  (with and without the LiDAR: the difference to the env is the Python per-step cost);
- one 128 x 1024 LiDAR sweep (Rust, rayon) against a numpy heightfield ray marcher
  written here for the comparison (same rays, same terrain): ms per sweep, rays/s and
  the ratio.

Run: `python benches/bench_sim.py [--steps N] [--columns 1024]`. Ratios are the point;
absolute times depend on the machine (and on what else runs on it).
"""

from __future__ import annotations

import argparse
import math
import os
import time

import numpy as np

from machine import print_machine
from safenav import _core
from safenav.sim import OffroadEnv, SimConfig, get_scenario


def drive(env: OffroadEnv, steps: int) -> float:
    env.reset(seed=0)
    begin = time.perf_counter()
    for k in range(steps):
        _, _, terminated, truncated, _ = env.step([0.08 * math.sin(0.05 * k), 8.33])
        if terminated or truncated:
            env.reset(seed=k)
    return time.perf_counter() - begin


def bare_loop(env: OffroadEnv, steps: int) -> float:
    sim = env.sim
    sim.reset(0)
    action = np.float32([0.0, 8.33])
    begin = time.perf_counter()
    for _ in range(steps):
        out = sim.step(action)
        if out["termination"] is not None:
            sim.reset(1)
    return time.perf_counter() - begin


def numpy_sweep(
    heights: np.ndarray,
    origin_xy: tuple[float, float],
    resolution_m: float,
    sensor_xyz: np.ndarray,
    directions: np.ndarray,
    max_range_m: float,
    step_m: float,
) -> np.ndarray:
    """Fixed-step ray marching over the bilinear heightfield, all rays at once (the
    active set shrinks as rays hit or leave), then 12 bisection steps on each crossing.
    Returns ranges `(num_rays,)`, 0 = no return."""
    ny, nx = heights.shape
    x0, y0 = origin_xy
    h_max = float(heights.max())

    def ground(x: np.ndarray, y: np.ndarray) -> np.ndarray:
        gx = np.clip((x - x0) / resolution_m, 0.0, nx - 1.001)
        gy = np.clip((y - y0) / resolution_m, 0.0, ny - 1.001)
        ix, iy = gx.astype(np.int64), gy.astype(np.int64)
        fx, fy = gx - ix, gy - iy
        h00 = heights[iy, ix]
        h10 = heights[iy, ix + 1]
        h01 = heights[iy + 1, ix]
        h11 = heights[iy + 1, ix + 1]
        return (h00 * (1 - fx) + h10 * fx) * (1 - fy) + (h01 * (1 - fx) + h11 * fx) * fy

    n = len(directions)
    ranges = np.zeros(n, np.float32)
    active = np.arange(n)
    t = np.zeros(n, np.float32)
    o = sensor_xyz.astype(np.float32)
    while len(active) and t[active[0]] < max_range_m:
        t_next = t[active] + step_m
        d = directions[active]
        p = o + d * t_next[:, None]
        inside = (p[:, 0] >= x0) & (p[:, 0] <= x0 + (nx - 1) * resolution_m)
        inside &= (p[:, 1] >= y0) & (p[:, 1] <= y0 + (ny - 1) * resolution_m)
        inside &= ~((d[:, 2] >= 0) & (p[:, 2] > h_max))
        below = inside & (p[:, 2] <= ground(p[:, 0], p[:, 1]))
        hit = active[below]
        if len(hit):
            lo, hi = t[hit].copy(), t_next[below].copy()
            dh = directions[hit]
            for _ in range(12):
                mid = 0.5 * (lo + hi)
                q = o + dh * mid[:, None]
                above = q[:, 2] > ground(q[:, 0], q[:, 1])
                lo = np.where(above, mid, lo)
                hi = np.where(above, hi, mid)
            ranges[hit] = 0.5 * (lo + hi)
        keep = inside & ~below
        t[active[keep]] = t_next[keep]
        active = active[keep]
    return ranges


def main() -> None:
    print_machine()
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=200, help="env steps (0.1 s each)")
    parser.add_argument("--columns", type=int, default=1024)
    parser.add_argument("--imu-rate-hz", type=float, default=100.0)
    args = parser.parse_args()
    scenario = get_scenario("q2")
    print(f"machine: {os.cpu_count()} CPUs; scenario q2 (0.1 m grid); {args.steps} env steps")

    imu_hz = args.imu_rate_hz
    with_lidar = OffroadEnv(
        scenario, config=SimConfig(lidar_columns=args.columns, imu_rate_hz=imu_hz)
    )
    physics = OffroadEnv(scenario, config=SimConfig(lidar_columns=None, imu_rate_hz=imu_hz))
    drive(with_lidar, 5)
    drive(physics, 5)
    secs_lidar = drive(with_lidar, args.steps)
    secs_physics = drive(physics, args.steps)
    secs_bare_lidar = bare_loop(with_lidar, args.steps)
    secs_bare = bare_loop(physics, args.steps)
    sim_secs = args.steps * with_lidar.dt_secs

    def line(label: str, secs: float) -> None:
        print(
            f"{label:44s} {args.steps / secs:8.1f} steps/s, real-time factor "
            f"{sim_secs / secs:6.1f}x"
        )

    line(f"env, LiDAR 10 Hz 128x{args.columns} + IMU {imu_hz:.0f} Hz:", secs_lidar)
    line(f"env, physics + IMU {imu_hz:.0f} Hz only:", secs_physics)
    line("bare _core.Simulator loop with LiDAR (no env):", secs_bare_lidar)
    line("bare _core.Simulator loop, physics (no env):", secs_bare)
    print(
        f"LiDAR share of the env step: {1 - secs_physics / secs_lidar:.0%}; Python env "
        f"overhead per step: {(secs_lidar - secs_bare_lidar) / args.steps * 1e3:.2f} ms with "
        f"LiDAR, {(secs_physics - secs_bare) / args.steps * 1e3:.2f} ms without"
    )

    # One sweep from a sensor pose on the course, Rust vs numpy, the same rays.
    terrain = _core.Terrain(scenario.terrain_dict(), seed=scenario.terrain_seed or 0)
    cfg = {"columns": args.columns, "range_noise_std_m": 0.0, "dropout_probability": 0.0}
    lidar = _core.Lidar(cfg, seed=0)
    yaw = 0.3
    pose = np.float32([60.0, 0.0, 1.9, 0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2)])
    lidar.sweep(terrain, pose)
    reps = 10
    begin = time.perf_counter()
    for k in range(reps):
        points, ranges = lidar.sweep(terrain, pose, sweep_index=k)
    rust_secs = (time.perf_counter() - begin) / reps
    channels, columns = lidar.shape
    rays = channels * columns
    el = lidar.elevations_rad().astype(np.float64)[:, None]
    az = lidar.azimuths_rad().astype(np.float64)[None, :] + yaw
    z = np.broadcast_to(np.sin(el), (channels, columns))
    directions = np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), z], axis=-1)
    directions = directions.reshape(-1, 3).astype(np.float32)  # (channels * columns, 3)
    heights = terrain.heights_m()
    begin = time.perf_counter()
    marched = numpy_sweep(
        heights,
        terrain.origin_xy_m,
        terrain.resolution_m,
        pose[:3],
        directions,
        lidar.max_range_m,
        step_m=0.5 * terrain.resolution_m,
    )
    numpy_secs = time.perf_counter() - begin
    rust_ranges = ranges.reshape(-1)
    both = (marched > 0) & (rust_ranges > 0)
    agree = np.mean(np.abs(marched[both] - rust_ranges[both]) < 0.05 + 0.01 * rust_ranges[both])
    print(
        f"sweep 128x{columns}: Rust {rust_secs * 1e3:7.2f} ms = {rays / rust_secs / 1e6:6.2f} "
        f"Mrays/s ({len(points)} returns); numpy ray marcher {numpy_secs * 1e3:8.1f} ms = "
        f"{rays / numpy_secs / 1e6:6.3f} Mrays/s ({int((marched > 0).sum())} returns); "
        f"Rust {numpy_secs / rust_secs:.0f}x faster; ranges agree on {agree:.1%} of common hits"
    )


if __name__ == "__main__":
    main()
