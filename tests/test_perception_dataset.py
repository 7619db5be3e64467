"""The cost dataset over a short simulated drive: labels along the driven path ahead
of the sensor, in [0, 1], and the .npz round trip."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from safenav.errors import ConfigError, RecordingError
from safenav.perception.baselines import planar_pose
from safenav.perception.dataset import (
    build_cost_dataset,
    load_cost_dataset,
    save_cost_dataset,
    wheels_about_centre_of_mass,
)
from safenav.perception.pillars import PillarConfig
from safenav.sim import EpisodeRecorder, OffroadEnv, SimConfig

GRID = PillarConfig(x_range_m=(-10.0, 20.0), y_range_m=(-10.0, 10.0))
SPEED_MPS = 4.0


@pytest.fixture(scope="module")
def episode_path(tmp_path_factory: pytest.TempPathFactory) -> Path:
    env = OffroadEnv("flat", config=SimConfig(lidar_columns=512))
    recorder = EpisodeRecorder(env)
    recorder.reset(seed=0)
    for _ in range(30):  # 3 s
        recorder.step([0.0, SPEED_MPS])
    path = recorder.save(tmp_path_factory.mktemp("episodes") / "flat.npz")
    env.close()
    return path


def cell_centres(grid: PillarConfig) -> tuple[np.ndarray, np.ndarray]:
    rows, cols = grid.grid_shape
    res = grid.resolution_m
    x = grid.origin_m[0] + (np.arange(cols) + 0.5) * res
    y = grid.origin_m[1] + (np.arange(rows) + 0.5) * res
    return np.meshgrid(x, y)


def test_labels_follow_the_driven_path_ahead_of_the_sensor(episode_path: Path) -> None:
    samples = build_cost_dataset([episode_path], pillar_config=GRID, horizon_secs=3.0)
    assert len(samples) >= 20
    wheels = wheels_about_centre_of_mass()
    x, y = cell_centres(GRID)
    res = GRID.resolution_m
    first = samples[0]
    assert first.scenario == "flat" and first.env_family
    assert first.points.shape[1] == 4 and first.points.shape[0] > 1000
    for index, sample in enumerate(samples):
        labelled = np.isfinite(sample.label_cost)
        assert labelled.any()
        assert (np.isfinite(sample.label_speed) == labelled).all()
        cost = sample.label_cost[labelled]
        assert (cost >= 0).all() and (cost <= 1).all()
        # Straight ahead: the wheels' lateral offsets, from the rear wheels behind
        # the sensor at t to at most horizon * speed ahead of the front wheels.
        half_track = float(np.abs(wheels[:, 1]).max())
        assert (np.abs(y[labelled]) <= half_track + res).all()
        rear = float(wheels[:, 0].min()) - 0.3 - res  # sensor 0.3 m ahead of the CoM
        assert (x[labelled] >= rear).all()
        assert (x[labelled] <= float(wheels[:, 0].max()) + 3.0 * 6.0).all()
        if index < 5:  # a full 3 s ahead: most of the path is in front
            assert (x[labelled] > 0).mean() > 0.7
    # Later sweeps see the car at cruise speed; the labels carry it.
    late = samples[-10]
    assert late.speed_mps == pytest.approx(SPEED_MPS, rel=0.25)
    np.testing.assert_allclose(
        late.label_speed[np.isfinite(late.label_speed)], SPEED_MPS, rtol=0.25
    )
    # The grid moves with the sensor: a sweep's labels start at its own position.
    yaw = planar_pose(late.world_from_sensor)[2]
    assert abs(yaw) < 0.05 and math.isfinite(late.time_secs)


def test_round_trip_and_corruption(tmp_path: Path, episode_path: Path) -> None:
    samples = build_cost_dataset([episode_path], pillar_config=GRID, sweep_stride=5)
    path = save_cost_dataset(samples, tmp_path / "data.npz", pillar_config=GRID, horizon_secs=3.0)
    loaded, config = load_cost_dataset(path)
    assert config == GRID and len(loaded) == len(samples)
    for a, b in zip(samples, loaded, strict=True):
        np.testing.assert_array_equal(a.points, b.points)
        np.testing.assert_array_equal(a.label_cost, b.label_cost)
        np.testing.assert_array_equal(a.label_speed, b.label_speed)
        assert a.speed_mps == pytest.approx(b.speed_mps)
        assert (a.env_family, a.scenario) == (b.env_family, b.scenario)
        np.testing.assert_array_equal(a.world_from_sensor, b.world_from_sensor)
    truncated = tmp_path / "truncated.npz"
    truncated.write_bytes(path.read_bytes()[:-200])
    with pytest.raises(RecordingError):
        load_cost_dataset(truncated)
    with pytest.raises(FileNotFoundError):
        load_cost_dataset(tmp_path / "missing.npz")
    empty = save_cost_dataset([], tmp_path / "empty.npz", pillar_config=GRID)
    assert load_cost_dataset(empty)[0] == []


def test_version_1_files_still_load(tmp_path: Path, episode_path: Path) -> None:
    """A v1 file (no episode ids, no never-driven masks) reads with `episode` =
    `scenario` and no mask; the v2 members round-trip."""
    import io
    import json

    samples = build_cost_dataset([episode_path], pillar_config=GRID, sweep_stride=10)
    assert all(s.episode.startswith("flat-seed") and s.never_driven is not None for s in samples)
    assert not any(s.never_driven.any() for s in samples if s.never_driven is not None)
    path = save_cost_dataset(samples, tmp_path / "v2.npz", pillar_config=GRID)
    loaded, _ = load_cost_dataset(path)
    assert [s.episode for s in loaded] == [s.episode for s in samples]
    with np.load(io.BytesIO(path.read_bytes())) as data:
        arrays = {k: data[k] for k in data.files}
    manifest = json.loads(bytes(arrays["manifest"]).decode())
    manifest["format_version"] = 1
    arrays["manifest"] = np.frombuffer(json.dumps(manifest).encode(), np.uint8)
    for name in ("episode", "never_driven", "has_never_driven"):
        del arrays[name]
    old = tmp_path / "v1.npz"
    np.savez(old, **arrays)
    loaded, _ = load_cost_dataset(old)
    assert len(loaded) == len(samples)
    assert all(s.episode == "flat" and s.never_driven is None for s in loaded)
    manifest["format_version"] = 3
    arrays["manifest"] = np.frombuffer(json.dumps(manifest).encode(), np.uint8)
    np.savez(old, **arrays)
    with pytest.raises(RecordingError):
        load_cost_dataset(old)


def test_record_drive_follows_the_path_and_stops_at_its_end() -> None:
    """Pure pursuit along a two-point centreline (open_ground's shape of course):
    progress all the way, weaving about the line, stopping before the path's end
    rather than driving off the terrain; the speed command swings."""
    from safenav.perception.dataset import record_drive

    episode = record_drive(
        "flat",
        seed=0,
        num_steps=400,
        target_speed_mps=8.0,
        speed_swing_mps=2.0,
        speed_period_secs=6.0,
        lateral_amplitude_m=3.0,
        lidar_columns=None,
    )
    x, y = episode.states[:, 0], episode.states[:, 1]
    assert 150.0 < x[-1] < 185.0  # the centreline ends at x = 185 m
    assert episode.num_steps < 400 and np.abs(y).max() < 6.0 and np.abs(y).max() > 1.0
    commands = episode.commanded_actions[:, 1]
    assert commands.max() == pytest.approx(10.0, abs=0.05)
    assert commands.min() == pytest.approx(6.0, abs=0.05)
    with pytest.raises(ConfigError):
        record_drive("flat", seed=0, num_steps=10, target_speed_mps=2.0, speed_swing_mps=3.0)
