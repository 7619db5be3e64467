"""Synthetic OS1-128-shaped sweeps (ground plane plus boxes) for tests and benches."""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

__all__ = ["synthetic_os1_sweep"]

# Axis-aligned boxes [x_min, x_max, y_min, y_max, height_m] standing on the ground.
_BOXES = np.array(
    [
        [4.0, 6.0, -1.0, 1.0, 1.0],
        [-8.0, -7.0, 3.0, 9.0, 2.0],
        [10.0, 14.0, 6.0, 7.0, 0.5],
        [-3.0, 3.0, -12.0, -10.0, 1.5],
    ]
)


def synthetic_os1_sweep(
    *,
    channels: int = 128,
    columns: int = 1024,
    vertical_fov_deg: float = 45.0,
    sensor_height_m: float = 1.8,
    max_range_m: float = 120.0,
    range_noise_m: float = 0.01,
    seed: int = 0,
) -> npt.NDArray[np.float32]:
    """`(channels * columns, 4)` float32 `[x, y, z, intensity]` in the sensor frame,
    column-major (all channels of column 0 first) like an Ouster sweep. Beams that hit
    nothing within `max_range_m` are NaN (the organised-cloud convention)."""
    rng = np.random.default_rng(seed)
    azimuth = 2 * np.pi * np.arange(columns) / columns
    half = np.deg2rad(vertical_fov_deg / 2)
    elevation = half - 2 * half * np.arange(channels) / max(channels - 1, 1)
    az, el = np.meshgrid(azimuth, elevation, indexing="ij")
    d = np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)], -1)
    d = d.reshape(-1, 3)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where(d[:, 2] < -1e-6, -sensor_height_m / d[:, 2], np.inf)
        intensity = np.full(t.shape, 0.2)
        for x0, x1, y0, y1, h in _BOXES:
            lo = np.array([x0, y0, -sensor_height_m])
            hi = np.array([x1, y1, -sensor_height_m + h])
            near, far = lo / d, hi / d
            t0 = np.minimum(near, far).max(axis=1).clip(min=0.0)
            t1 = np.maximum(near, far).min(axis=1)
            hit = (t0 <= t1) & (t0 < t)
            t = np.where(hit, t0, t)
            intensity = np.where(hit, 0.8, intensity)
    miss = ~(t < max_range_m)
    t = np.where(miss, 0.0, t + rng.normal(0.0, range_noise_m, t.shape))
    points = np.concatenate([d * t[:, None], intensity[:, None]], axis=1)
    points[miss] = np.nan
    return points.astype(np.float32)
