"""`CostmapPredictor`: one LiDAR sweep to a world-frame `safenav.Costmap` with the
layers `stable` (predicted mean traverse cost, clipped to [0, 1]), `stable_std` (its
predicted std, clipped to [0, 1]: a cost in [0, 1] has a std of at most 0.5, and an
unclipped one let a few points of intensity 1e30 write 1e27 into the map) and
`track` (the anomaly model's unfamiliar-terrain probability, or 0 without one), from
a trained `CostNetwork` and its grid.

Frames. The network's BEV grid is the `PillarConfig` window in the sensor frame (x
forward, y left). `predict` places it in the world at the sensor's planar pose
(`baselines.planar_pose`: position and heading; roll and pitch dropped, as the
dataset's labels are placed) and resamples it onto the axis-aligned world grid that
covers the rotated window (plus a one-cell margin; origin on a multiple of the
resolution, so cells line up from sweep to sweep): each world cell takes the value of the
sensor cell that contains its centre (nearest; bilinear would blend the unknown
outside into the map and soften `track`, and the error of nearest is at most half a
cell). World cells outside the window read `stable` = 1, `stable_std` = 0 and
`track` = 1 (unknown).

Bad input: a sweep that is not a numeric `(N, 4)` array (any float or int dtype is
converted to float32) raises `ShapeError`; points with any NaN / inf value, outside
the window or the z range are dropped and counted (`last_stats`); a sweep with no
usable point (empty, all NaN, all outside) gives the all-unknown map. A non-finite
`speed_mps` raises `InvalidValueError`, a bad `world_from_sensor` `ShapeError` /
`InvalidValueError`. Memory is O(N) with small constants: the sweep, the Rust
pillarisation's output (~50 bytes per kept point) and one chunk of per-point PointNet
activations; a 10-million-point sweep is fine.

Speed: `predict` runs `CostNetwork.for_inference()` (batch norm folded, channels-last,
fused scatter; `network.InferenceCostNetwork`) with `num_threads` torch threads (1 by
default: on a shared 2-core machine, spinning OpenMP workers made 2 threads up to 10x
slower), and records the milliseconds of each stage in `last_timings_ms`.

Calibration: `stable_std` is the network's sigma times `sigma_scale`, a post-hoc
factor fitted on the validation split (`training.fit_sigma_scale`: the closed-form
minimiser of the validation NLL over one scale); 1 leaves sigma as the network gives it.

Checkpoint: one safetensors file (kind `safenav.costmap_predictor`, format 1), the
network's state dict under `network.` and the anomaly model's under `anomaly.`,
JSON metadata (`network_config`, `pillar_config`, `anomaly_config`, `sigma_scale`
(checkpoints written before it was added load with 1), `extra`) and a sha256 of
the tensors; written atomically, read back with `CheckpointError` on
anything truncated, corrupted or mismatched.
"""

from __future__ import annotations

import dataclasses
import math
import os
import time
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import torch

from safenav import _core
from safenav._conv import as_f32
from safenav.costmap import Costmap
from safenav.errors import CheckpointError, ConfigError, InvalidValueError
from safenav.io import config_from, decoded_field, load_safetensors, save_safetensors
from safenav.perception.anomaly import AnomalyConfig, AnomalyModel
from safenav.perception.baselines import SweepStats, as_world_from_sensor, planar_pose
from safenav.perception.network import CostNetwork, CostNetworkConfig, InferenceCostNetwork
from safenav.perception.pillars import PillarConfig, pillarize

__all__ = ["CostmapPredictor", "SensorPrediction", "resample_to_world", "world_cells"]

KIND = "safenav.costmap_predictor"
FORMAT_VERSION = "1"

_F32 = npt.NDArray[np.float32]

UNKNOWN_LAYERS: dict[str, float] = {"stable": 1.0, "stable_std": 0.0, "track": 1.0}
"""What each layer reads where nothing is known."""


@dataclass(frozen=True, eq=False)
class SensorPrediction:
    """The prediction on the sensor-frame grid: `mu`, `sigma`, `track` `(rows, cols)`
    float32 (`mu` unclipped), the sweep's point accounting and which cells' `track` is
    a score rather than the unobserved 1."""

    mu: _F32
    sigma: _F32
    track: _F32
    stats: SweepStats
    track_observed: npt.NDArray[np.bool_] | None = None
    """Cells whose `track` the anomaly model scored (None: every cell's is a score)."""


def resample_to_world(
    layers: Mapping[str, Any],
    *,
    sensor_grid: PillarConfig,
    world_from_sensor: Any,
    fill: Mapping[str, float] | None = None,
) -> Costmap:
    """Sensor-frame layers `(rows, cols)` on `sensor_grid` -> a world-frame `Costmap`
    (nearest cell; module docs). `fill` gives each layer's value outside the window
    (default `UNKNOWN_LAYERS`, else 1)."""
    rows, cols = sensor_grid.grid_shape
    arrays = {name: np.asarray(value, np.float32) for name, value in layers.items()}
    for name, array in arrays.items():
        if array.shape != (rows, cols):
            raise ConfigError(f"layers[{name!r}]: expected shape {(rows, cols)}, got {array.shape}")
    fill = UNKNOWN_LAYERS if fill is None else fill
    origin, inside, flat = world_cells(sensor_grid, world_from_sensor)
    out = {
        name: np.where(inside, array.reshape(-1)[flat], np.float32(fill.get(name, 1.0))).astype(
            np.float32
        )
        for name, array in arrays.items()
    }
    return Costmap(out, resolution_m=float(sensor_grid.resolution_m), origin_m=origin)


def world_cells(
    sensor_grid: PillarConfig, world_from_sensor: Any
) -> tuple[tuple[float, float], npt.NDArray[np.bool_], npt.NDArray[np.int64]]:
    """The world grid `resample_to_world` fills: its `origin_m`, which of its cells
    lie inside the sensor window (`(rows, cols)` bool) and, for those, the flat index
    of the sensor cell holding their centre (`(rows, cols)`, 0 outside)."""
    rows, cols = sensor_grid.grid_shape
    x, y, yaw = planar_pose(world_from_sensor)
    (x0, x1), (y0, y1) = sensor_grid.x_range_m, sensor_grid.y_range_m
    res = float(sensor_grid.resolution_m)
    c, s = math.cos(yaw), math.sin(yaw)
    # The world cells (origin on a multiple of res) covering the rotated window, plus
    # a one-cell margin that reads unknown.
    corners_x = [x + c * cx - s * cy for cx in (x0, x1) for cy in (y0, y1)]
    corners_y = [y + s * cx + c * cy for cx in (x0, x1) for cy in (y0, y1)]
    j0, j1 = math.floor(min(corners_x) / res) - 1, math.ceil(max(corners_x) / res) + 1
    i0, i1 = math.floor(min(corners_y) / res) - 1, math.ceil(max(corners_y) / res) + 1
    origin = (j0 * res, i0 * res)
    wx = origin[0] + (np.arange(j1 - j0) + 0.5) * res - x
    wy = origin[1] + (np.arange(i1 - i0) + 0.5) * res - y
    # sensor_from_world of each world cell centre, by outer sums (no meshgrid).
    sx = c * wx[None, :] + s * wy[:, None]
    sy = -s * wx[None, :] + c * wy[:, None]
    col = np.floor((sx - x0) / res).astype(np.int64)
    row = np.floor((sy - y0) / res).astype(np.int64)
    inside = (col >= 0) & (col < cols) & (row >= 0) & (row < rows)
    flat = np.where(inside, row * cols + col, 0)
    return origin, inside, flat


@contextmanager
def _torch_threads(num_threads: int | None) -> Iterator[None]:
    """Torch's intra-op thread count set to `num_threads` (None: unchanged) inside."""
    before = torch.get_num_threads()
    if num_threads is None or num_threads == before:
        yield
        return
    torch.set_num_threads(num_threads)
    try:
        yield
    finally:
        torch.set_num_threads(before)


class CostmapPredictor:
    """A trained `CostNetwork` (+ optional `AnomalyModel`) and its sensor-frame grid.

    Args:
        network: the cost network (put in evaluation mode here).
        pillar_config: the grid it was trained on (default `PillarConfig()`).
        anomaly: the PU anomaly model for `track`, or None (`track` = 0 in the window).
        num_threads: torch intra-op threads while predicting (restored afterwards);
            None leaves torch's setting. Pillarisation uses the Rust core's threads.
        sigma_scale: the calibration factor applied to the network's sigma
            (module docs); finite and > 0.

    `last_stats` holds the `SweepStats` of the latest `predict`, `last_timings_ms` the
    milliseconds of its stages: `pillarise`, `pointnet_scatter`, `unet`, `head`,
    `track` (the anomaly layer) and, for `predict`, `costmap` (world resampling and
    `Costmap` construction) and `total`. `last_known` is the `(rows, cols)` bool mask
    of the latest `predict`'s world cells that lie inside the sensor window (what a
    `safenav.navigation.LocalMap` fuses; none after a sweep with no usable point), and
    `last_track_known` those of them whose `track` the anomaly model scored (a cell
    without points reads track 1, "unknown", which a local map must not fuse as an
    observation of unfamiliar terrain).

    The fast evaluation copy of the network (`CostNetwork.for_inference`) is rebuilt
    when the network's weights change in place (an optimiser step), so a predictor
    may be kept across training for validation.
    """

    def __init__(
        self,
        network: CostNetwork,
        *,
        pillar_config: PillarConfig | None = None,
        anomaly: AnomalyModel | None = None,
        num_threads: int | None = 1,
        sigma_scale: float = 1.0,
    ) -> None:
        if not isinstance(network, CostNetwork):
            raise ConfigError(f"network: expected a CostNetwork, got {type(network).__name__}")
        if num_threads is not None and (isinstance(num_threads, bool) or num_threads < 1):
            raise InvalidValueError(f"num_threads: must be >= 1 or None, got {num_threads}")
        scale = float(sigma_scale)
        if not (math.isfinite(scale) and scale > 0):
            raise InvalidValueError(f"sigma_scale: must be finite and > 0, got {sigma_scale}")
        self.sigma_scale = scale
        self.network = network.eval()
        self.pillar_config = PillarConfig() if pillar_config is None else pillar_config
        self.anomaly = anomaly
        self.num_threads = num_threads
        self.last_stats: SweepStats | None = None
        self.last_known: npt.NDArray[np.bool_] | None = None
        self.last_track_known: npt.NDArray[np.bool_] | None = None
        self.last_timings_ms: dict[str, float] = {}
        self._inference: InferenceCostNetwork | None = None
        self._inference_key: tuple[int, ...] = ()

    def _weights_key(self) -> tuple[int, ...]:
        # Tensor version counters move on every in-place update (optimiser steps,
        # load_state_dict); identities change when a parameter is replaced.
        tensors = [*self.network.parameters(), *self.network.buffers()]
        return tuple(t._version for t in tensors) + tuple(id(t) for t in tensors)

    def inference_is_current(self) -> bool:
        """Whether the fast inference copy matches the network's weights now."""
        return self._inference is not None and self._inference_key == self._weights_key()

    def refresh_head(self) -> None:
        """After only the head's parameters changed in place (and the inference copy
        was current before): updates the copy's head without refolding the backbone."""
        if self._inference is None:
            return
        self._inference.load_head(self.network)
        self._inference_key = self._weights_key()

    def inference_network(self) -> InferenceCostNetwork:
        """The network folded for inference (`CostNetwork.for_inference`), refolded
        whenever the weights changed since (training, adaptation) or it is in training
        mode."""
        key = self._weights_key()
        if self._inference is None or key != self._inference_key or self.network.training:
            self.network.eval()
            self._inference = self.network.for_inference()
            self._inference_key = key
        return self._inference

    def predict_sensor(self, points: Any, *, speed_mps: float) -> SensorPrediction:
        """The prediction on the sensor-frame grid for one sweep `(N, 4)` (module docs
        for what is dropped, counted or rejected)."""
        clock = time.perf_counter
        start = clock()
        speed = float(speed_mps)
        if not math.isfinite(speed):
            raise InvalidValueError(f"speed_mps: must be finite, got {speed_mps}")
        sweep = as_f32("points", points, (None, 4), describe="(N, 4) [x_m, y_m, z_m, intensity]")
        config = self.pillar_config
        shape = config.grid_shape
        # The Rust core drops and counts non-finite points itself: no compaction here.
        pillars = pillarize(sweep, **config.as_kwargs())
        stats = SweepStats(
            num_points=pillars.num_points,
            num_non_finite=pillars.num_non_finite,
            num_outside=pillars.num_outside + pillars.num_capped,
            num_used=pillars.num_kept,
        )
        timings = {"pillarise": (clock() - start) * 1e3}
        if pillars.num_pillars == 0:
            self.last_timings_ms = timings
            return SensorPrediction(
                mu=np.full(shape, UNKNOWN_LAYERS["stable"], np.float32),
                sigma=np.full(shape, UNKNOWN_LAYERS["stable_std"], np.float32),
                track=np.full(shape, UNKNOWN_LAYERS["track"], np.float32),
                stats=stats,
                track_observed=np.zeros(shape, bool),
            )
        with _torch_threads(self.num_threads):
            mu, sigma = self.inference_network()(pillars, speed, timings_ms=timings)
            if self.sigma_scale != 1.0:
                sigma = sigma * self.sigma_scale
            before_track = clock()
            track_observed = None
            if self.anomaly is None:
                track = np.zeros(shape, np.float32)
            else:
                track, track_observed, _ = self.anomaly.track_layer_observed(sweep, grid=config)
            timings["track"] = (clock() - before_track) * 1e3
        self.last_timings_ms = timings
        return SensorPrediction(
            mu=np.ascontiguousarray(mu.numpy()),
            sigma=np.ascontiguousarray(sigma.numpy()),
            track=track,
            stats=stats,
            track_observed=track_observed,
        )

    def predict(self, points: Any, *, speed_mps: float, world_from_sensor: Any) -> Costmap:
        """World-frame `Costmap` (`stable`, `stable_std`, `track`) of one sweep
        `(N, 4)` in the sensor frame at `world_from_sensor` (`(4, 4)` or `(7,)`)."""
        start = time.perf_counter()
        as_world_from_sensor(world_from_sensor)  # check before the work
        prediction = self.predict_sensor(points, speed_mps=speed_mps)
        self.last_stats = prediction.stats
        before_costmap = time.perf_counter()
        costmap = resample_to_world(
            {
                "stable": np.clip(prediction.mu, 0.0, 1.0),
                "stable_std": np.clip(np.nan_to_num(prediction.sigma, nan=1.0), 0.0, 1.0),
                "track": prediction.track,
            },
            sensor_grid=self.pillar_config,
            world_from_sensor=world_from_sensor,
        )
        _, inside, flat = world_cells(self.pillar_config, world_from_sensor)
        # The network densifies the whole window from the points it has; a sweep
        # with no usable point observed nothing (its map is the all-unknown one).
        self.last_known = inside if prediction.stats.num_used > 0 else np.zeros_like(inside)
        if prediction.track_observed is None:
            self.last_track_known = self.last_known
        else:
            seen = prediction.track_observed.reshape(-1)[flat]
            self.last_track_known = self.last_known & seen
        end = time.perf_counter()
        self.last_timings_ms["costmap"] = (end - before_costmap) * 1e3
        self.last_timings_ms["total"] = (end - start) * 1e3
        return costmap

    # Checkpoints ------------------------------------------------------------------

    def save(self, path: str | os.PathLike[str], *, extra: Mapping[str, Any] | None = None) -> Path:
        """Writes network, grid and anomaly model atomically; returns `path`."""
        import json

        tensors: dict[str, npt.NDArray[Any]] = {}
        for name, value in self.network.state_dict().items():
            array = value.detach().cpu().numpy()
            dtype = np.float32 if array.dtype.kind == "f" else array.dtype
            tensors[f"network.{name}"] = np.ascontiguousarray(array, dtype=dtype)
        if self.anomaly is not None:
            tensors.update({f"anomaly.{k}": v for k, v in self.anomaly.tensors().items()})
        try:
            metadata = {
                "kind": KIND,
                "format_version": FORMAT_VERSION,
                "safenav_version": _core.__version__,
                "network_config": json.dumps(dataclasses.asdict(self.network.config)),
                "pillar_config": json.dumps(dataclasses.asdict(self.pillar_config)),
                "anomaly_config": json.dumps(
                    None if self.anomaly is None else dataclasses.asdict(self.anomaly.config)
                ),
                "sigma_scale": json.dumps(self.sigma_scale),
                "extra": json.dumps(None if extra is None else dict(extra), allow_nan=False),
            }
        except (TypeError, ValueError) as error:
            raise ConfigError(f"extra: must be JSON-serialisable ({error})") from None
        return save_safetensors(path, tensors, metadata)

    @classmethod
    def from_checkpoint(cls, path: str | os.PathLike[str]) -> CostmapPredictor:
        """A predictor (CPU, evaluation mode) from a file written by `save`.

        Raises:
            FileNotFoundError: no file; CheckpointError: truncated, corrupted, another
                kind or version, or tensors that do not match the stored configs.
        """
        tensors, metadata, where = load_safetensors(path, kind=KIND, format_version=FORMAT_VERSION)
        network_config = config_from(
            CostNetworkConfig, decoded_field(metadata, "network_config", path=where), path=where
        )
        pillar_config = config_from(
            PillarConfig, decoded_field(metadata, "pillar_config", path=where), path=where
        )
        try:
            pillar_config.grid_shape  # noqa: B018 - validates the window
        except (ConfigError, InvalidValueError) as error:
            raise CheckpointError(f"{where}: invalid pillar_config ({error})") from None
        anomaly_fields = decoded_field(metadata, "anomaly_config", path=where)
        # Absent in checkpoints written before calibration: those read as 1.
        sigma_scale = (
            decoded_field(metadata, "sigma_scale", path=where) if "sigma_scale" in metadata else 1.0
        )
        if not (
            isinstance(sigma_scale, (int, float))
            and not isinstance(sigma_scale, bool)
            and math.isfinite(sigma_scale)
            and sigma_scale > 0
        ):
            raise CheckpointError(f"{where}: sigma_scale must be a number > 0, got {sigma_scale!r}")
        try:
            network = CostNetwork(network_config)
        except (ConfigError, ValueError, RuntimeError) as error:
            raise CheckpointError(f"{where}: invalid network_config ({error})") from None
        state = network.state_dict()
        # safetensors stores 0-d tensors (BatchNorm's `num_batches_tracked`) as (1,).
        stored = {
            name: value.reshape(state[name].shape)
            if name in state and state[name].ndim == 0 and value.shape == (1,)
            else value
            for name, value in (
                (k[len("network.") :], v) for k, v in tensors.items() if k.startswith("network.")
            )
        }
        mismatched = sorted(
            name
            for name in set(state) | set(stored)
            if name not in state
            or name not in stored
            or tuple(state[name].shape) != tuple(stored[name].shape)
            or (state[name].dtype == torch.int64) != (stored[name].dtype == np.int64)
        )
        if mismatched:
            raise CheckpointError(
                f"{where}: network tensors do not match network_config: {mismatched[:8]}"
            )
        network.load_state_dict(
            {name: torch.from_numpy(np.array(value)) for name, value in stored.items()}
        )
        anomaly = None
        anomaly_tensors = {
            k[len("anomaly.") :]: v for k, v in tensors.items() if k.startswith("anomaly.")
        }
        if anomaly_fields is not None:
            anomaly_config = config_from(AnomalyConfig, anomaly_fields, path=where)
            anomaly = AnomalyModel.from_tensors(anomaly_tensors, anomaly_config, path=where)
        elif anomaly_tensors:
            raise CheckpointError(f"{where}: anomaly tensors without an anomaly_config")
        unknown = [k for k in tensors if not k.startswith(("network.", "anomaly."))]
        if unknown:
            raise CheckpointError(f"{where}: unexpected tensors {unknown[:8]}")
        return cls(
            network, pillar_config=pillar_config, anomaly=anomaly, sigma_scale=float(sigma_scale)
        )
