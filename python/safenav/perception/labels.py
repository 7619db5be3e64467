"""Self-supervised traverse-cost labels from IMU z-acceleration, attached to the BEV
cells under the wheels along the driven path.

Two recipes turn a z-acceleration series into a cost series in [0, 1]:

- `CwtCost` (the paper's: spectral power of a continuous wavelet transform; the
  METAVerse recipe, REFERENCE §5): the series minus its mean (gravity) is transformed
  with a Morlet wavelet at a few frequencies (default 6 dyadic ones, 0.16..5.12 Hz);
  `power(t) = sum_f |W(f, t)|^2 * f^frequency_exponent` and
  `cost = clip(power / power_scale, 0, 1)` with a fixed, dataset-independent
  `power_scale`. With pywt's CWT normalisation `|W|^2` of a sinusoid of amplitude A at
  a band's frequency f is proportional to `A^2 / f`, so the default
  `frequency_exponent = +1` weighs every band equally (cost ~ A^2 whatever the
  frequency); the METAVerse-style `-1` (`sum_f |W|^2 / f`) makes it go as `A^2 / f^2`,
  which lets the slow heave of undulating ground dominate: with it (and scale 16) ~98%
  of the rough course's (q2's) labels saturate at 1, leaving nothing to regress.
- `WelchCost` (Castro et al. 2022): Welch PSD of the 1 s window centred on each sample,
  band power over 1-30 Hz, `cost = clip((power - power_min) / (power_max - power_min),
  0, 1)` with the dataset's statistics.

`label_cells` then rasterises the wheel footprint along the path into a grid.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt
import pywt

from safenav._conv import as_f32
from safenav.errors import ConfigError, InvalidValueError, ShapeError

__all__ = [
    "DYADIC_FREQUENCIES_HZ",
    "CellLabels",
    "CwtCost",
    "LabelGrid",
    "WelchCost",
    "band_power_welch",
    "cwt_power",
    "label_cells",
    "traverse_cost",
    "welch_psd",
]

_F64 = npt.NDArray[np.float64]
_F32 = npt.NDArray[np.float32]

DYADIC_FREQUENCIES_HZ: tuple[float, ...] = (0.16, 0.32, 0.64, 1.28, 2.56, 5.12)


@dataclass(frozen=True)
class CwtCost:
    """CWT spectral-power cost (see the module docs).

    `power_scale` maps power to cost 1: the default (for the default, flat band
    weighting) makes a sinusoidal vibration of amplitude A in any band cost about
    `(A / 3.2 m/s^2)^2`: 2 m/s^2 (a rough trail at speed) ~0.4, 1 m/s^2 ~0.1 and
    0.2 m/s^2 ~0.004; cost 1 from ~3.2 m/s^2. `wavelet` is
    any pywt continuous wavelet. The default is the complex Morlet 'cmor1.5-1.0':
    its `|W|^2` is the local energy envelope, while the real 'morl' (also accepted)
    oscillates at twice the signal frequency and reads ~0 at zero crossings.
    """

    wavelet: str = "cmor1.5-1.0"
    frequencies_hz: tuple[float, ...] = DYADIC_FREQUENCIES_HZ
    frequency_exponent: float = 1.0
    power_scale: float = 250.0


@dataclass(frozen=True)
class WelchCost:
    """Welch band-power cost (Castro et al. 2022). `power_min`/`power_max` are the
    dataset's statistics of the band power (m^2/s^4), e.g. its 1st and 99th percentiles.
    The window of `window_secs` is split into Hann segments of half its length with 50%
    overlap (three segments)."""

    window_secs: float = 1.0
    band_hz: tuple[float, float] = (1.0, 30.0)
    power_min: float = 0.0
    power_max: float = 4.0


def _series(name: str, values: Any) -> _F64:
    array = np.asarray(values, dtype=np.float64)
    if array.ndim != 1:
        raise ShapeError(f"{name}: expected shape (T,), got {array.shape}")
    if not np.isfinite(array).all():
        raise InvalidValueError(f"{name}: must be finite")
    return array


def _check_dt(dt_secs: float) -> float:
    if not (np.isfinite(dt_secs) and dt_secs > 0):
        raise InvalidValueError(f"dt_secs: must be finite and > 0, got {dt_secs}")
    return float(dt_secs)


def cwt_power(
    z_accel_mps2: Any,
    *,
    dt_secs: float,
    wavelet: str = "morl",
    frequencies_hz: Sequence[float] = DYADIC_FREQUENCIES_HZ,
) -> _F64:
    """`(F, T)` CWT power `|W(f, t)|^2` of the mean-removed series at each frequency."""
    dt = _check_dt(dt_secs)
    signal = _series("z_accel_mps2", z_accel_mps2)
    freqs = np.asarray(frequencies_hz, dtype=np.float64)
    nyquist = 0.5 / dt
    if freqs.ndim != 1 or freqs.size == 0 or not ((freqs > 0) & (freqs < nyquist)).all():
        raise ConfigError(
            f"frequencies_hz: expected positive frequencies below Nyquist {nyquist} Hz, "
            f"got {tuple(freqs)}"
        )
    if signal.size == 0:
        return np.zeros((freqs.size, 0))
    scales = pywt.frequency2scale(wavelet, freqs * dt)
    coefs, _ = pywt.cwt(signal - signal.mean(), scales, wavelet, sampling_period=dt, method="fft")
    return np.asarray(np.abs(coefs) ** 2, dtype=np.float64)


def welch_psd(segment: Any, *, dt_secs: float, nperseg: int, noverlap: int) -> tuple[_F64, _F64]:
    """One-sided Welch PSD (m^2/s^4/Hz) of the last axis: periodic Hann segments,
    constant detrend, density scaling (scipy.signal.welch's defaults).
    Returns `(frequencies_hz (nperseg // 2 + 1,), psd (..., same))`."""
    x = np.asarray(segment, dtype=np.float64)
    fs = 1.0 / _check_dt(dt_secs)
    if not 0 <= noverlap < nperseg <= x.shape[-1]:
        raise ConfigError(
            f"nperseg/noverlap: need 0 <= noverlap < nperseg <= {x.shape[-1]}, "
            f"got {nperseg}/{noverlap}"
        )
    step = nperseg - noverlap
    starts = range(0, x.shape[-1] - nperseg + 1, step)
    window = np.hanning(nperseg + 1)[:-1]
    scale = 1.0 / (fs * (window**2).sum())
    psd = np.zeros((*x.shape[:-1], nperseg // 2 + 1))
    for start in starts:
        piece = x[..., start : start + nperseg]
        piece = piece - piece.mean(axis=-1, keepdims=True)
        psd += np.abs(np.fft.rfft(piece * window, axis=-1)) ** 2
    psd *= scale / len(starts)
    # One-sided: double everything but DC (and Nyquist for even lengths).
    psd[..., 1 : (nperseg + 1) // 2] *= 2
    freqs: _F64 = np.fft.rfftfreq(nperseg, 1.0 / fs).astype(np.float64)
    return freqs, psd


def band_power_welch(
    z_accel_mps2: Any,
    *,
    dt_secs: float,
    window_secs: float = 1.0,
    band_hz: tuple[float, float] = (1.0, 30.0),
) -> _F64:
    """`(T,)` Welch band power (m^2/s^4) over the `window_secs` window centred on each
    sample (edge-padded at the ends)."""
    dt = _check_dt(dt_secs)
    signal = _series("z_accel_mps2", z_accel_mps2)
    window = round(window_secs / dt)
    if window < 4:
        raise ConfigError(f"window_secs: needs >= 4 samples, got {window}")
    if signal.size == 0:
        return np.zeros(0)
    padded = np.pad(signal, (window // 2, window - 1 - window // 2), mode="edge")
    windows = np.lib.stride_tricks.sliding_window_view(padded, window)
    nperseg = window // 2
    freqs, psd = welch_psd(windows, dt_secs=dt, nperseg=nperseg, noverlap=nperseg // 2)
    in_band = (freqs >= band_hz[0]) & (freqs <= band_hz[1])
    df = freqs[1] - freqs[0]
    return np.asarray(psd[:, in_band].sum(axis=1) * df, dtype=np.float64)


def traverse_cost(
    z_accel_mps2: Any, *, dt_secs: float, method: CwtCost | WelchCost | None = None
) -> _F32:
    """`(T,)` float32 traverse cost in [0, 1] from z-acceleration sampled every
    `dt_secs`; `method` defaults to `CwtCost()`."""
    method = CwtCost() if method is None else method
    if isinstance(method, CwtCost):
        if not method.power_scale > 0:
            raise ConfigError(f"power_scale: must be > 0, got {method.power_scale}")
        power = cwt_power(
            z_accel_mps2,
            dt_secs=dt_secs,
            wavelet=method.wavelet,
            frequencies_hz=method.frequencies_hz,
        )
        freqs = np.asarray(method.frequencies_hz, dtype=np.float64)
        weighted = (power * freqs[:, None] ** method.frequency_exponent).sum(axis=0)
        cost: _F32 = np.clip(weighted / method.power_scale, 0.0, 1.0).astype(np.float32)
        return cost
    if isinstance(method, WelchCost):
        span = method.power_max - method.power_min
        if not span > 0:
            raise ConfigError(
                f"power_min/power_max: need power_max > power_min, got "
                f"{method.power_min}/{method.power_max}"
            )
        power = band_power_welch(
            z_accel_mps2, dt_secs=dt_secs, window_secs=method.window_secs, band_hz=method.band_hz
        )
        return np.clip((power - method.power_min) / span, 0.0, 1.0).astype(np.float32)
    raise ConfigError(f"method: expected CwtCost or WelchCost, got {type(method).__name__}")


@dataclass(frozen=True)
class LabelGrid:
    """A BEV grid in some frame (the costmap cell convention): `shape` `(rows, cols)`,
    `origin_m` the frame's `(x, y)` of the outer corner of cell `(0, 0)`; row along +y,
    column along +x."""

    shape: tuple[int, int]
    resolution_m: float
    origin_m: tuple[float, float] = (0.0, 0.0)


@dataclass(frozen=True, eq=False)
class CellLabels:
    """Per-cell labels: `cost` and `speed_mps` `(rows, cols)` float32, NaN where no wheel
    passed; `num_hits` `(rows, cols)` int32, the wheel samples averaged in each cell."""

    cost: _F32
    speed_mps: _F32
    num_hits: npt.NDArray[np.int32]

    @property
    def labelled(self) -> npt.NDArray[np.bool_]:
        return np.asarray(self.num_hits > 0)


def label_cells(
    poses_world: Any,
    costs: Any,
    speeds_mps: Any,
    *,
    wheel_footprint_m: Any,
    grid: LabelGrid,
    world_from_grid: tuple[float, float, float] = (0.0, 0.0, 0.0),
) -> CellLabels:
    """Attaches the cost and speed at each time to the cells under the wheels.

    Args:
        poses_world: `(T, 3)` `[x_m, y_m, yaw_rad]` body poses in the world frame.
        costs: `(T,)` traverse cost at each pose (e.g. `traverse_cost`).
        speeds_mps: `(T,)` speed at each pose.
        wheel_footprint_m: `(W, 2)` wheel contact points in the body frame.
        grid: the output grid, in the grid frame.
        world_from_grid: `[x_m, y_m, yaw_rad]` pose of the grid frame in the world
            (identity: a world-frame grid; the vehicle pose at t: a vehicle-frame one).

    Consecutive poses are interpolated linearly (cost, speed and yaw too) so that no
    wheel moves more than half a cell between samples; every wheel sample adds to its
    cell, and each labelled cell holds the mean over its samples (all visits).
    """
    poses = as_f32("poses_world", poses_world, (None, 3), finite=True).astype(np.float64)
    count = poses.shape[0]
    cost = as_f32("costs", costs, (count,), finite=True).astype(np.float64)
    speed = as_f32("speeds_mps", speeds_mps, (count,), finite=True).astype(np.float64)
    wheels = as_f32("wheel_footprint_m", wheel_footprint_m, (None, 2), finite=True)
    wheels = wheels.astype(np.float64)
    rows, cols = grid.shape
    res = float(grid.resolution_m)
    if not (res > 0 and rows > 0 and cols > 0):
        raise ConfigError(f"grid: expected positive shape and resolution, got {grid}")
    sums = np.zeros((2, rows * cols))
    hits = np.zeros(rows * cols, dtype=np.int64)
    if count > 0 and wheels.shape[0] > 0:
        yaw = np.unwrap(poses[:, 2])
        reach = float(np.abs(wheels).sum(axis=1).max())
        if count > 1:
            step = np.hypot(*np.diff(poses[:, :2], axis=0).T) + reach * np.abs(np.diff(yaw))
            sub = np.maximum(1, np.ceil(step / (0.5 * res)).astype(np.int64))
            knots = np.concatenate([[0.0], np.cumsum(sub)])
            fine = np.arange(int(knots[-1]) + 1, dtype=np.float64)

            def interp(values: _F64) -> _F64:
                return np.asarray(np.interp(fine, knots, values), dtype=np.float64)

            x, y, yaw = interp(poses[:, 0]), interp(poses[:, 1]), interp(yaw)
            cost, speed = interp(cost), interp(speed)
        else:
            x, y = poses[:, 0], poses[:, 1]
        gx, gy, gyaw = (float(v) for v in world_from_grid)
        # Body -> world -> grid frame, for every (sample, wheel).
        c, s = np.cos(yaw)[:, None], np.sin(yaw)[:, None]
        wx = x[:, None] + c * wheels[None, :, 0] - s * wheels[None, :, 1]
        wy = y[:, None] + s * wheels[None, :, 0] + c * wheels[None, :, 1]
        cg, sg = np.cos(gyaw), np.sin(gyaw)
        px = cg * (wx - gx) + sg * (wy - gy)
        py = -sg * (wx - gx) + cg * (wy - gy)
        col = np.floor((px - grid.origin_m[0]) / res)
        row = np.floor((py - grid.origin_m[1]) / res)
        inside = (col >= 0) & (col < cols) & (row >= 0) & (row < rows)
        flat = (row * cols + col)[inside].astype(np.int64)
        per_sample = np.broadcast_to
        hits = np.bincount(flat, minlength=rows * cols)
        sums[0] = np.bincount(
            flat, weights=per_sample(cost[:, None], inside.shape)[inside], minlength=rows * cols
        )
        sums[1] = np.bincount(
            flat, weights=per_sample(speed[:, None], inside.shape)[inside], minlength=rows * cols
        )
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = np.where(hits > 0, sums / hits, np.nan)
    return CellLabels(
        cost=mean[0].reshape(rows, cols).astype(np.float32),
        speed_mps=mean[1].reshape(rows, cols).astype(np.float32),
        num_hits=hits.reshape(rows, cols).astype(np.int32),
    )
