"""The self-supervised cost dataset from recorded episodes: each LiDAR sweep in its own
sensor frame, with the traverse-cost labels of the cells the wheels cross over the
following `horizon_secs`, moved into that frame.

Per episode: the traverse cost of the whole z-acceleration series (IMU
`specific_force_z_mps2`, `labels.traverse_cost`) at every physics step, with the
ground-truth body pose (`x_m`, `y_m`, `yaw_rad`, the centre of mass) and speed
`|(vx, vy)|` of that step. For sweep `k`, completed during env step `s`, at time `t`
(the end of step `s`), the samples with time in `(t, t + horizon_secs]` are attached
to the cells under the four wheels (`WHEEL_FOOTPRINT_M`, shifted from the rear axle to
the centre of mass) by `labels.label_cells`, in the grid of `pillar_config` placed at
the sensor's planar pose (`baselines.planar_pose`: its position and heading, roll and
pitch dropped; the predictor places its grid the same way). Sweeps with no labelled
cell are skipped.

On disk (`save_cost_dataset` / `load_cost_dataset`): one uncompressed `.npz`, written
atomically: `manifest` (UTF-8 JSON: format, version, `pillar_config`,
`horizon_secs`), `points` `(P, 4)` and `point_offsets` `(S+1,)`, `label_cost` and
`label_speed` `(S, rows, cols)`, `speed_mps`, `time_secs` `(S,)`, `world_from_sensor`
`(S, 7)`, `env_family`, `scenario` `(S,)` unicode.
"""

from __future__ import annotations

import dataclasses
import io
import json
import os
import zipfile
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from safenav.control import WHEEL_FOOTPRINT_M
from safenav.errors import ConfigError, RecordingError
from safenav.io import atomic_write
from safenav.perception.baselines import planar_pose
from safenav.perception.labels import CwtCost, LabelGrid, WelchCost, label_cells, traverse_cost
from safenav.perception.pillars import PillarConfig
from safenav.sim.drive import REAR_AXLE_TO_CG_M
from safenav.sim.env import IMU_COLUMNS, TRUTH_COLUMNS
from safenav.sim.recorder import RecordedEpisode, read_episode

__all__ = [
    "DATASET_FORMAT",
    "DATASET_FORMAT_VERSION",
    "CostDatasetSample",
    "build_cost_dataset",
    "episode_samples",
    "load_cost_dataset",
    "save_cost_dataset",
    "wheels_about_centre_of_mass",
]

DATASET_FORMAT = "safenav.cost_dataset"
DATASET_FORMAT_VERSION = 1

_F32 = npt.NDArray[np.float32]


def wheels_about_centre_of_mass() -> _F32:
    """`(4, 2)` wheel contact points in the body frame about the centre of mass (the
    simulator's pose reference)."""
    wheels = np.asarray(WHEEL_FOOTPRINT_M, dtype=np.float32).copy()
    wheels[:, 0] -= REAR_AXLE_TO_CG_M
    return wheels


@dataclass(frozen=True, eq=False)
class CostDatasetSample:
    """One training sample.

    Attributes:
        points: `(N, 4)` float32 sweep `[x_m, y_m, z_m, intensity]`, sensor frame.
        label_cost: `(rows, cols)` float32 traverse cost in [0, 1], NaN unlabelled,
            on the sensor-frame grid of the dataset's `PillarConfig`.
        label_speed: `(rows, cols)` float32 speed (m/s) the cell was driven at, NaN
            where unlabelled.
        speed_mps: the vehicle's speed when the sweep was taken.
        env_family: the terrain family (`TerrainSpec.family`), e.g. "rough".
        scenario: the scenario name.
        time_secs: the sweep's time in its episode.
        world_from_sensor: `(7,)` `[x, y, z, qx, qy, qz, qw]` of the sweep.
    """

    points: _F32
    label_cost: _F32
    label_speed: _F32
    speed_mps: float
    env_family: str
    scenario: str
    time_secs: float = 0.0
    world_from_sensor: _F32 = dataclasses.field(
        default_factory=lambda: np.array([0, 0, 0, 0, 0, 0, 1], np.float32)
    )

    @property
    def num_labelled(self) -> int:
        return int(np.isfinite(self.label_cost).sum())


def _env_family(episode: RecordedEpisode) -> str:
    terrain = episode.manifest.get("scenario", {}).get("terrain", {})
    family = terrain.get("family") if isinstance(terrain, dict) else None
    return str(family) if family is not None else "unknown"


def episode_samples(
    episode: RecordedEpisode,
    *,
    pillar_config: PillarConfig | None = None,
    horizon_secs: float = 3.0,
    cost_method: CwtCost | WelchCost | None = None,
    sweep_stride: int = 1,
    min_labelled_cells: int = 1,
) -> list[CostDatasetSample]:
    """The samples of one recorded episode (module docs)."""
    config = PillarConfig() if pillar_config is None else pillar_config
    if not horizon_secs > 0:
        raise ConfigError(f"horizon_secs: must be > 0, got {horizon_secs}")
    if sweep_stride < 1:
        raise ConfigError(f"sweep_stride: must be >= 1, got {sweep_stride}")
    truth, imu = episode.truth, episode.imu
    if truth.shape[0] != imu.shape[0]:
        raise RecordingError(
            f"episode: {truth.shape[0]} ground-truth rows but {imu.shape[0]} IMU rows"
        )
    if truth.shape[0] < 2 or episode.num_sweeps == 0:
        return []
    col = TRUTH_COLUMNS.index
    time = truth[:, col("time_secs")].astype(np.float64)
    poses = truth[:, [col("x_m"), col("y_m"), col("yaw_rad")]]
    speeds = np.hypot(truth[:, col("vx_mps")], truth[:, col("vy_mps")])
    physics_dt = float(episode.manifest.get("physics_dt_secs", np.median(np.diff(time))))
    costs = traverse_cost(
        imu[:, IMU_COLUMNS.index("specific_force_z_mps2")], dt_secs=physics_dt, method=cost_method
    )
    grid = LabelGrid(
        shape=config.grid_shape, resolution_m=config.resolution_m, origin_m=config.origin_m
    )
    wheels = wheels_about_centre_of_mass()
    family, scenario = _env_family(episode), episode.scenario_name
    samples: list[CostDatasetSample] = []
    for k in range(0, episode.num_sweeps, sweep_stride):
        step = int(episode.sweep_steps[k])
        end = int(episode.step_offsets[step]) - 1  # last physics row of `step`
        t = float(time[end]) if end >= 0 else 0.0
        speed = float(speeds[end]) if end >= 0 else float(np.hypot(*episode.states[0, 3:5]))
        future = (time > t) & (time <= t + horizon_secs)
        if not future.any():
            continue
        pose = episode.sweep_poses[k]
        labels = label_cells(
            poses[future],
            costs[future],
            speeds[future],
            wheel_footprint_m=wheels,
            grid=grid,
            world_from_grid=planar_pose(pose),
        )
        if int(labels.labelled.sum()) < min_labelled_cells:
            continue
        samples.append(
            CostDatasetSample(
                points=np.ascontiguousarray(episode.sweep(k), dtype=np.float32),
                label_cost=labels.cost,
                label_speed=labels.speed_mps,
                speed_mps=speed,
                env_family=family,
                scenario=scenario,
                time_secs=t,
                world_from_sensor=np.asarray(pose, np.float32),
            )
        )
    return samples


def build_cost_dataset(
    paths: Iterable[str | os.PathLike[str]],
    *,
    pillar_config: PillarConfig | None = None,
    horizon_secs: float = 3.0,
    cost_method: CwtCost | WelchCost | None = None,
    sweep_stride: int = 1,
) -> list[CostDatasetSample]:
    """Samples from every recorded episode file in `paths` (`read_episode`), in order.

    Raises:
        FileNotFoundError, RecordingError: from `read_episode`.
    """
    samples: list[CostDatasetSample] = []
    for path in paths:
        samples.extend(
            episode_samples(
                read_episode(path),
                pillar_config=pillar_config,
                horizon_secs=horizon_secs,
                cost_method=cost_method,
                sweep_stride=sweep_stride,
            )
        )
    return samples


def save_cost_dataset(
    samples: Sequence[CostDatasetSample],
    path: str | os.PathLike[str],
    *,
    pillar_config: PillarConfig | None = None,
    horizon_secs: float | None = None,
) -> Path:
    """Writes `samples` (one grid shape) atomically to an `.npz` (module docs)."""
    config = PillarConfig() if pillar_config is None else pillar_config
    shape = config.grid_shape
    for index, sample in enumerate(samples):
        if sample.label_cost.shape != shape or sample.label_speed.shape != shape:
            raise ConfigError(
                f"samples[{index}]: labels of shape {sample.label_cost.shape}, the "
                f"pillar_config grid is {shape}"
            )
    sizes = [s.points.shape[0] for s in samples]
    manifest = {
        "format": DATASET_FORMAT,
        "format_version": DATASET_FORMAT_VERSION,
        "pillar_config": dataclasses.asdict(config),
        "horizon_secs": horizon_secs,
        "num_samples": len(samples),
    }
    arrays: dict[str, np.ndarray[Any, Any]] = {
        "manifest": np.frombuffer(json.dumps(manifest).encode("utf-8"), np.uint8),
        "points": (
            np.concatenate([s.points for s in samples]).astype(np.float32)
            if samples
            else np.zeros((0, 4), np.float32)
        ),
        "point_offsets": np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64),
        "label_cost": np.asarray([s.label_cost for s in samples], np.float32).reshape(-1, *shape),
        "label_speed": np.asarray([s.label_speed for s in samples], np.float32).reshape(-1, *shape),
        "speed_mps": np.asarray([s.speed_mps for s in samples], np.float32),
        "time_secs": np.asarray([s.time_secs for s in samples], np.float64),
        "world_from_sensor": np.asarray([s.world_from_sensor for s in samples], np.float32).reshape(
            -1, 7
        ),
        "env_family": np.asarray([s.env_family for s in samples], dtype=np.str_),
        "scenario": np.asarray([s.scenario for s in samples], dtype=np.str_),
    }

    def write(tmp: Path) -> None:
        with open(tmp, "wb") as handle:
            np.savez(handle, **arrays)  # type: ignore[arg-type]

    return atomic_write(path, write)


def load_cost_dataset(
    path: str | os.PathLike[str],
) -> tuple[list[CostDatasetSample], PillarConfig]:
    """The samples and grid of a file written by `save_cost_dataset`.

    Raises:
        FileNotFoundError: no file; RecordingError: truncated, corrupted, another
            format or version, or inconsistent arrays (the message names the file).
    """
    where = Path(path)
    if not where.exists():
        raise FileNotFoundError(2, "no cost dataset at this path", str(where))
    try:
        # Read first, so a failing parse leaves no file handle open.
        with np.load(io.BytesIO(where.read_bytes()), allow_pickle=False) as data:
            arrays = {name: data[name] for name in data.files}
    except (OSError, ValueError, EOFError, zipfile.BadZipFile, io.UnsupportedOperation) as error:
        raise RecordingError(f"{where}: unreadable cost dataset ({error})") from None
    try:
        manifest = json.loads(bytes(arrays["manifest"]).decode("utf-8"))
        if manifest.get("format") != DATASET_FORMAT:
            raise RecordingError(f"{where}: format {manifest.get('format')!r} is not a dataset")
        if manifest.get("format_version") != DATASET_FORMAT_VERSION:
            raise RecordingError(
                f"{where}: format_version {manifest.get('format_version')!r} is not supported"
            )
        fields: dict[str, Any] = {
            k: tuple(v) if isinstance(v, list) else v for k, v in manifest["pillar_config"].items()
        }
        config = PillarConfig(**fields)
        config.grid_shape  # noqa: B018 - validates the stored window
        offsets = arrays["point_offsets"]
        count = int(manifest["num_samples"])
        shape = (count, *config.grid_shape)
        consistent = (
            offsets.shape == (count + 1,)
            and int(offsets[0]) == 0
            and bool((np.diff(offsets) >= 0).all())
            and int(offsets[-1]) == arrays["points"].shape[0]
            and arrays["points"].ndim == 2
            and arrays["points"].shape[1] == 4
            and arrays["label_cost"].shape == shape
            and arrays["label_speed"].shape == shape
            and all(
                arrays[name].shape[0] == count
                for name in (
                    "speed_mps",
                    "time_secs",
                    "world_from_sensor",
                    "env_family",
                    "scenario",
                )
            )
        )
    except (KeyError, TypeError, ValueError, AttributeError, UnicodeDecodeError) as error:
        raise RecordingError(f"{where}: corrupted cost dataset ({error!r})") from None
    if not consistent:
        raise RecordingError(f"{where}: inconsistent cost dataset arrays")
    points = arrays["points"]
    samples = [
        CostDatasetSample(
            points=np.ascontiguousarray(points[offsets[i] : offsets[i + 1]], dtype=np.float32),
            label_cost=arrays["label_cost"][i],
            label_speed=arrays["label_speed"][i],
            speed_mps=float(arrays["speed_mps"][i]),
            env_family=str(arrays["env_family"][i]),
            scenario=str(arrays["scenario"][i]),
            time_secs=float(arrays["time_secs"][i]),
            world_from_sensor=arrays["world_from_sensor"][i],
        )
        for i in range(count)
    ]
    return samples, config
