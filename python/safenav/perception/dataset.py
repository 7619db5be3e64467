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

Each sample also carries `never_driven`: the cells of the same grid whose ground-truth
terrain is too steep to drive (`safenav.perception.geometry_costmap`'s `track`: slope of
the ~1 m-smoothed surface above 0.8, i.e. banks and walls), from the episode's scenario
and terrain seed. No controller drives there, so these are the "terrain never driven"
negatives of the anomaly evaluation; they come from the simulator's heights, not from
the sweep, so they are independent of the features the anomaly model sees.

`record_drive` drives a scenario with a pure-pursuit follower of its reference path
(a lateral offset that varies along the path, a per-episode target speed) to record
episodes for the dataset.

On disk (`save_cost_dataset` / `load_cost_dataset`): one uncompressed `.npz`, written
atomically: `manifest` (UTF-8 JSON: format, version, `pillar_config`,
`horizon_secs`), `points` `(P, 4)` and `point_offsets` `(S+1,)`, `label_cost` and
`label_speed` `(S, rows, cols)`, `speed_mps`, `time_secs` `(S,)`, `world_from_sensor`
`(S, 7)`, `env_family`, `scenario`, `episode` `(S,)` unicode, `never_driven`
`(S, rows, cols)` uint8 and `has_never_driven` `(S,)` bool. Version 1 files (without
the last three) still load, with `episode` = `scenario` and no `never_driven`.
"""

from __future__ import annotations

import dataclasses
import io
import json
import math
import os
import zipfile
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from safenav import _core
from safenav.costmap import Costmap
from safenav.errors import ConfigError, InvalidValueError, RecordingError
from safenav.io import atomic_write
from safenav.perception.baselines import planar_pose
from safenav.perception.ground_truth import geometry_costmap
from safenav.perception.labels import CwtCost, LabelGrid, WelchCost, label_cells, traverse_cost
from safenav.perception.pillars import PillarConfig
from safenav.sim.env import IMU_COLUMNS, TRUTH_COLUMNS, OffroadEnv, SimConfig
from safenav.sim.recorder import EpisodeRecorder, RecordedEpisode, read_episode
from safenav.sim.scenarios import SimScenario
from safenav.vehicle import WHEELBASE_M, rear_axle_position, wheels_about_centre_of_mass

__all__ = [
    "DATASET_FORMAT",
    "DATASET_FORMAT_VERSION",
    "CostDatasetSample",
    "build_cost_dataset",
    "episode_samples",
    "grid_cell_centres",
    "load_cost_dataset",
    "nearest_layer",
    "record_drive",
    "save_cost_dataset",
]

DATASET_FORMAT = "safenav.cost_dataset"
DATASET_FORMAT_VERSION = 2
_READABLE_VERSIONS = (1, 2)

_F32 = npt.NDArray[np.float32]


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
        episode: which recorded episode the sweep came from (splits keep episodes'
            time blocks apart).
        never_driven: `(rows, cols)` bool ground-truth steep cells (module docs), or
            None where the terrain was not known.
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
    episode: str = ""
    never_driven: npt.NDArray[np.bool_] | None = None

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
    crop_to_window: bool = False,
    with_never_driven: bool = True,
) -> list[CostDatasetSample]:
    """The samples of one recorded episode (module docs). `crop_to_window` keeps only
    the points inside the grid's window and z range (all the network and the anomaly
    model use; a smaller file); `with_never_driven` rebuilds the episode's terrain for
    the `never_driven` mask."""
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
    episode_id = f"{scenario}-seed{episode.manifest.get('seed', 0)}"
    steep = _steep_map(episode) if with_never_driven else None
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
        points = episode.sweep(k)
        if crop_to_window:
            points = points[_in_window(points, config)]
        samples.append(
            CostDatasetSample(
                points=np.ascontiguousarray(points, dtype=np.float32),
                label_cost=labels.cost,
                label_speed=labels.speed_mps,
                speed_mps=speed,
                env_family=family,
                scenario=scenario,
                time_secs=t,
                world_from_sensor=np.asarray(pose, np.float32),
                episode=episode_id,
                never_driven=None if steep is None else _never_driven(steep, config, pose),
            )
        )
    return samples


def _in_window(points: _F32, config: PillarConfig) -> npt.NDArray[np.bool_]:
    x, y, z = points[:, 0], points[:, 1], points[:, 2]
    return np.asarray(
        (x >= config.x_range_m[0])
        & (x < config.x_range_m[1])
        & (y >= config.y_range_m[0])
        & (y < config.y_range_m[1])
        & (z >= config.z_range_m[0])
        & (z < config.z_range_m[1])
    )


def _steep_map(episode: RecordedEpisode) -> Costmap | None:
    """The world-frame ground-truth `track` map of the episode's terrain, or None when
    the manifest does not say which terrain it was."""
    try:
        scenario = episode.scenario()
        seed = int(episode.manifest["terrain_seed"])
    except (KeyError, TypeError, ValueError, ConfigError, InvalidValueError):
        return None
    terrain = _core.Terrain(scenario.terrain_dict(), seed=seed)
    return geometry_costmap(terrain)


def grid_cell_centres(config: PillarConfig, world_from_sensor: Any) -> npt.NDArray[np.float64]:
    """World `(x, y)` of the centre of every cell of the sensor grid at the sensor's
    planar pose, `(rows, cols, 2)` (the frame the labels are placed in)."""
    rows, cols = config.grid_shape
    res = float(config.resolution_m)
    x = config.origin_m[0] + (np.arange(cols) + 0.5) * res
    y = config.origin_m[1] + (np.arange(rows) + 0.5) * res
    gx, gy = np.meshgrid(x, y)
    px, py, yaw = planar_pose(world_from_sensor)
    c, s = np.cos(yaw), np.sin(yaw)
    return np.stack([px + c * gx - s * gy, py + s * gx + c * gy], axis=-1)


def nearest_layer(
    costmap: Costmap, name: str, xy: Any, *, outside: float | None = None
) -> npt.NDArray[np.float64]:
    """Nearest-cell values of a layer at world points `(..., 2)`; points off the map
    read `outside` (default: the map's outside value). Nearest, not bilinear: a 0/1
    layer stays 0/1 and unknown cells do not blend into known ones."""
    layer = costmap.layer(name)
    rows, cols = layer.shape
    res = costmap.resolution_m
    points = np.asarray(xy, np.float64)
    col = np.floor((points[..., 0] - costmap.origin_m[0]) / res).astype(np.int64)
    row = np.floor((points[..., 1] - costmap.origin_m[1]) / res).astype(np.int64)
    inside = (col >= 0) & (col < cols) & (row >= 0) & (row < rows)
    values = layer[np.clip(row, 0, rows - 1), np.clip(col, 0, cols - 1)]
    fill = costmap.outside_value if outside is None else outside
    return np.where(inside, values, fill).astype(np.float64)


def _never_driven(steep: Costmap, config: PillarConfig, pose: Any) -> npt.NDArray[np.bool_]:
    # Off the terrain there is no ground at all (nothing to see or drive): not steep.
    track = nearest_layer(steep, "track", grid_cell_centres(config, pose), outside=0.0)
    return np.asarray(track > 0.5)


def record_drive(
    scenario: str | SimScenario,
    *,
    seed: int,
    num_steps: int,
    target_speed_mps: float = 5.0,
    speed_swing_mps: float = 0.0,
    speed_period_secs: float = 15.0,
    lateral_amplitude_m: float = 0.0,
    lateral_wavelength_m: float = 40.0,
    lookahead_m: float = 6.0,
    lidar_columns: int | None = 512,
    lidar_rate_hz: float = 10.0,
) -> RecordedEpisode:
    """Records `num_steps` control steps of `scenario` driven by pure pursuit of its
    reference path shifted sideways by `lateral_amplitude_m * sin(2 pi s /
    lateral_wavelength_m + phase)` (arc length `s`, `phase` drawn from `seed`), at a
    speed command `target_speed_mps + speed_swing_mps * sin(2 pi t /
    speed_period_secs)` (speed is not constant within a drive). The episode ends
    early where the simulator ends it (goal, corridor left, rollover) and where the
    reference path ends (no drive runs off the end of the terrain). The path point is
    searched only a short way ahead of the last one, so a loop driven over laps never
    skips a lap. `lidar_rate_hz` below the 10 Hz default casts only the sweeps a
    strided dataset keeps (each sweep is instantaneous, so a sweep at 0.4 Hz is the
    one a 10 Hz LiDAR takes at that moment); the IMU keeps its rate."""
    if num_steps < 1:
        raise ConfigError(f"num_steps: must be >= 1, got {num_steps}")
    if not (math.isfinite(target_speed_mps) and target_speed_mps > 0):
        raise ConfigError(f"target_speed_mps: must be > 0, got {target_speed_mps}")
    if not (0 <= speed_swing_mps < target_speed_mps and speed_period_secs > 0):
        raise ConfigError(
            "speed_swing_mps/speed_period_secs: need 0 <= swing < target_speed_mps and "
            f"period > 0, got {speed_swing_mps}/{speed_period_secs}"
        )
    env = OffroadEnv(
        scenario, config=SimConfig(lidar_columns=lidar_columns, lidar_rate_hz=lidar_rate_hz)
    )
    try:
        recorder = EpisodeRecorder(env)
        obs, _ = recorder.reset(seed=seed)
        coarse = np.asarray(env.reference_path, np.float64)
        coarse_arc = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(coarse, axis=0).T))])
        # Resampled every 0.5 m: a centreline may be two points 180 m apart, and the
        # nearest-point progress (and the end-of-path stop) needs a fine one.
        arc = np.append(np.arange(0.0, coarse_arc[-1], 0.5), coarse_arc[-1])
        path = np.stack([np.interp(arc, coarse_arc, coarse[:, i]) for i in (0, 1)], axis=1)
        heading = np.arctan2(*np.diff(path, axis=0).T[::-1])
        heading = np.append(heading, heading[-1])
        phase = np.random.default_rng(seed).uniform(0.0, 2.0 * math.pi)
        offset = lateral_amplitude_m * np.sin(2.0 * math.pi * arc / lateral_wavelength_m + phase)
        target = path + offset[:, None] * np.stack([-np.sin(heading), np.cos(heading)], axis=1)
        # Start from the nearest point of the first lap (the rear axle sits behind a
        # loop's start line, nearest to the end of the last lap).
        start_xy = rear_axle_position(obs["state"])
        first_lap = path[arc <= arc[-1] / max(1, env.scenario.laps) - lookahead_m]
        index = int(np.argmin(np.hypot(*(first_lap - start_xy).T)))
        for step in range(num_steps):
            state = obs["state"]
            yaw = float(state[2])
            rear = rear_axle_position(state)
            ahead = slice(index, min(len(path), index + 60))
            index += int(np.argmin(np.hypot(*(path[ahead] - rear).T)))
            if arc[index] >= arc[-1] - lookahead_m:
                break
            goal = min(len(path) - 1, int(np.searchsorted(arc, arc[index] + lookahead_m)))
            dx, dy = target[goal] - rear
            alpha = math.atan2(dy, dx) - yaw
            steer = math.atan2(2.0 * WHEELBASE_M * math.sin(alpha), max(math.hypot(dx, dy), 1.0))
            speed = target_speed_mps + speed_swing_mps * math.sin(
                2.0 * math.pi * step * env.dt_secs / speed_period_secs
            )
            obs, _, terminated, truncated, _ = recorder.step([steer, speed])
            if terminated or truncated:
                break
        return recorder.episode()
    finally:
        env.close()


def build_cost_dataset(
    paths: Iterable[str | os.PathLike[str]],
    *,
    pillar_config: PillarConfig | None = None,
    horizon_secs: float = 3.0,
    cost_method: CwtCost | WelchCost | None = None,
    sweep_stride: int = 1,
    crop_to_window: bool = False,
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
                crop_to_window=crop_to_window,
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
        "episode": np.asarray([s.episode or s.scenario for s in samples], dtype=np.str_),
        "never_driven": np.asarray(
            [
                np.zeros(shape, np.uint8) if s.never_driven is None else s.never_driven
                for s in samples
            ],
            np.uint8,
        ).reshape(-1, *shape),
        "has_never_driven": np.asarray([s.never_driven is not None for s in samples], np.bool_),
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
        version = manifest.get("format_version")
        if version not in _READABLE_VERSIONS:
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
        if version >= 2:
            consistent = (
                consistent
                and arrays["episode"].shape == (count,)
                and arrays["never_driven"].shape == shape
                and arrays["has_never_driven"].shape == (count,)
            )
            episodes = [str(e) for e in arrays["episode"]]
            masks = [
                arrays["never_driven"][i].astype(bool) if arrays["has_never_driven"][i] else None
                for i in range(count)
            ]
        else:
            episodes = [str(e) for e in arrays["scenario"]]
            masks = [None] * count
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
            episode=episodes[i],
            never_driven=masks[i],
        )
        for i in range(count)
    ]
    return samples, config
