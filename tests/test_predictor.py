"""CostmapPredictor: world placement of the sensor grid, parity with the network,
checkpoint round trip, the baselines' common call shape, and bad input."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import torch
from hypothesis import given
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

import safenav
from fuzzing import fuzz
from safenav.errors import CheckpointError, ShapeError
from safenav.perception.anomaly import AnomalyConfig, AnomalyModel, cell_features
from safenav.perception.baselines import ElevationCostmap, SlopeCostmap
from safenav.perception.network import CostNetwork, CostNetworkConfig, collate_pillars
from safenav.perception.pillars import PillarConfig, pillarize
from safenav.perception.predictor import CostmapPredictor, resample_to_world

GRID = PillarConfig(x_range_m=(-4.0, 6.0), y_range_m=(-4.0, 4.0))
TINY = CostNetworkConfig(pillar_channels=8, unet_depth=1, num_frequencies=4, head_channels=8)


def yawed_pose(x: float, y: float, yaw: float, *, pitch: float = 0.0) -> np.ndarray:
    cz, sz, cp, sp = math.cos(yaw), math.sin(yaw), math.cos(pitch), math.sin(pitch)
    rz = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]])
    ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    pose = np.eye(4)
    pose[:3, :3] = rz @ ry
    pose[:3, 3] = (x, y, 1.9)
    return pose


def ground_sweep(seed: int = 0, n: int = 4000) -> np.ndarray:
    rng = np.random.default_rng(seed)
    xy = rng.uniform([-4, -4], [6, 4], size=(n, 2))
    z = -1.9 + 0.02 * rng.standard_normal(n)
    return np.column_stack([xy, z, rng.uniform(0, 1, n)]).astype(np.float32)


@pytest.fixture(scope="module")
def predictor() -> CostmapPredictor:
    torch.manual_seed(0)
    return CostmapPredictor(CostNetwork(TINY), pillar_config=GRID)


@pytest.mark.parametrize("yaw", [0.0, math.radians(60.0), -2.5])
def test_a_hot_cell_ahead_of_a_yawed_sensor_lands_at_its_world_position(yaw: float) -> None:
    rows, cols = GRID.grid_shape
    hot = np.zeros((rows, cols), np.float32)
    ahead_xy = (3.1, 1.1)  # sensor frame: 3.1 m ahead, 1.1 m left (a cell centre)
    r, c = int((ahead_xy[1] + 4.0) / 0.2), int((ahead_xy[0] + 4.0) / 0.2)
    hot[r - 1 : r + 2, c - 1 : c + 2] = 0.7  # a 0.6 m block around it
    pose = yawed_pose(10.0, -4.0, yaw, pitch=0.05)
    costmap = resample_to_world({"stable": hot}, sensor_grid=GRID, world_from_sensor=pose)
    expected = np.array([10.0, -4.0]) + np.array(
        [math.cos(yaw) * 3.1 - math.sin(yaw) * 1.1, math.sin(yaw) * 3.1 + math.cos(yaw) * 1.1]
    )
    layer = costmap.layer("stable")
    hot_cells = np.argwhere(layer == np.float32(0.7))
    centres = np.array([costmap.cell_center_m(i, j) for i, j in hot_cells])
    assert 5 <= len(centres) <= 14
    np.testing.assert_allclose(centres.mean(axis=0), expected, atol=0.1)
    assert np.linalg.norm(centres - expected, axis=1).max() < 0.3 * math.sqrt(2) + 0.15
    assert costmap.sample(expected[None])[0, 0] == pytest.approx(0.7, abs=1e-6)
    # The sensor's own position is inside the window; the far corner of the world
    # map is outside it (unknown: the fill value).
    assert costmap.sample(np.array([[10.0, -4.0]]))[0, 0] == 0.0
    assert layer[0, 0] == 1.0 and layer[-1, -1] == 1.0


def test_predict_matches_the_network_and_places_it_in_the_world(
    predictor: CostmapPredictor,
) -> None:
    points = ground_sweep()
    prediction = predictor.predict_sensor(points, speed_mps=3.0)
    with torch.no_grad():
        mu, sigma = predictor.network(
            collate_pillars([pillarize(points, **GRID.as_kwargs())]), torch.tensor([3.0])
        )
    np.testing.assert_allclose(prediction.mu, mu[0].numpy(), rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(prediction.sigma, sigma[0].numpy(), rtol=1e-5, atol=1e-6)
    pose = yawed_pose(2.0, 1.0, 0.0)
    costmap = predictor.predict(points, speed_mps=3.0, world_from_sensor=pose)
    assert isinstance(costmap, safenav.Costmap)
    assert costmap.layer_names == ["stable", "stable_std", "track"]
    # With yaw 0 the world grid holds the sensor grid as a block, shifted by the pose.
    i, j = 7, 11
    cx, cy = GRID.origin_m[0] + (j + 0.5) * 0.2 + 2.0, GRID.origin_m[1] + (i + 0.5) * 0.2 + 1.0
    value = costmap.sample(np.array([[cx, cy]]))[0]
    assert value[0] == pytest.approx(float(np.clip(prediction.mu[i, j], 0, 1)), abs=1e-6)
    assert value[1] == pytest.approx(float(prediction.sigma[i, j]), rel=1e-5)
    assert value[2] == 0.0
    stable = costmap.layer("stable")
    assert (stable >= 0).all() and (stable <= 1).all()
    assert predictor.last_stats is not None and predictor.last_stats.num_used == len(points)


def test_speed_changes_the_prediction(predictor: CostmapPredictor) -> None:
    points = ground_sweep()
    slow = predictor.predict_sensor(points, speed_mps=1.0).mu
    fast = predictor.predict_sensor(points, speed_mps=12.0).mu
    assert np.abs(slow - fast).max() > 1e-4


def test_checkpoint_round_trip_with_an_anomaly_model(
    tmp_path: Path, predictor: CostmapPredictor
) -> None:
    points = ground_sweep()
    features = cell_features(points, grid=GRID)
    values = features.values[features.observed]
    anomaly = AnomalyModel.fit(values[:50], values[50:], config=AnomalyConfig(num_steps=5))
    full = CostmapPredictor(predictor.network, pillar_config=GRID, anomaly=anomaly)
    path = full.save(tmp_path / "predictor.safetensors", extra={"dataset": "unit"})
    loaded = CostmapPredictor.from_checkpoint(path)
    assert loaded.pillar_config == GRID and loaded.network.config == TINY
    assert loaded.anomaly is not None
    pose = yawed_pose(-3.0, 5.0, 1.0)
    a = full.predict(points, speed_mps=2.0, world_from_sensor=pose)
    b = loaded.predict(points, speed_mps=2.0, world_from_sensor=pose)
    for name in ("stable", "stable_std", "track"):
        np.testing.assert_array_equal(a.layer(name), b.layer(name))
    track, _ = anomaly.track_layer(points, grid=GRID)
    assert np.abs(full.predict_sensor(points, speed_mps=2.0).track - track).max() == 0

    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 0x55
    corrupted = tmp_path / "corrupted.safetensors"
    corrupted.write_bytes(bytes(data))
    with pytest.raises(CheckpointError):
        CostmapPredictor.from_checkpoint(corrupted)
    anomaly_path = anomaly.save(tmp_path / "anomaly.safetensors")
    with pytest.raises(CheckpointError, match="kind"):
        CostmapPredictor.from_checkpoint(anomaly_path)
    with pytest.raises(FileNotFoundError):
        CostmapPredictor.from_checkpoint(tmp_path / "missing.safetensors")


def test_bad_input(predictor: CostmapPredictor) -> None:
    pose = yawed_pose(0.0, 0.0, 0.3)
    empty = predictor.predict(np.zeros((0, 4), np.float32), speed_mps=1.0, world_from_sensor=pose)
    assert (empty.layer("track") == 1).all() and (empty.layer("stable") == 1).all()
    points = ground_sweep(n=500).astype(np.float64)  # other dtypes are converted
    points[:7, 1] = np.nan
    points[7, 3] = -np.inf
    predictor.predict(points, speed_mps=1.0, world_from_sensor=pose)
    stats = predictor.last_stats
    assert stats is not None and stats.num_non_finite == 8 and stats.num_used == 492
    with pytest.raises(ShapeError, match=r"\(N, 4\)"):
        predictor.predict(np.zeros((5, 3)), speed_mps=1.0, world_from_sensor=pose)
    with pytest.raises(ShapeError):
        predictor.predict(np.zeros((5, 4)), speed_mps=1.0, world_from_sensor=np.eye(3))
    with pytest.raises(ValueError, match="speed_mps"):
        predictor.predict(np.zeros((5, 4)), speed_mps=math.nan, world_from_sensor=pose)


def test_the_baselines_share_the_call_shape() -> None:
    points = ground_sweep()
    pose = yawed_pose(1.0, 2.0, 0.4)
    for model in (ElevationCostmap(), SlopeCostmap()):
        costmap = model.predict(points, speed_mps=2.0, world_from_sensor=pose)
        assert isinstance(costmap, safenav.Costmap)
        assert {"stable", "track"} <= set(costmap.layer_names)


def test_the_fast_path_follows_weight_updates_and_restores_torch_threads() -> None:
    torch.manual_seed(1)
    network = CostNetwork(TINY)
    predictor = CostmapPredictor(network, pillar_config=GRID, num_threads=1)
    points = ground_sweep()
    before = predictor.predict_sensor(points, speed_mps=3.0).mu
    threads = torch.get_num_threads()
    with torch.no_grad():
        network.head_out.bias.add_(0.25)  # an in-place update, as an optimiser step
    after = predictor.predict_sensor(points, speed_mps=3.0).mu
    np.testing.assert_allclose(after, before + 0.25, atol=1e-5)
    assert torch.get_num_threads() == threads
    timings = predictor.last_timings_ms
    assert {"pillarise", "pointnet_scatter", "unet", "head", "track"} <= set(timings)
    with pytest.raises(ValueError, match="num_threads"):
        CostmapPredictor(network, num_threads=0)


def test_a_checkpoint_of_another_architecture_is_a_checkpoint_error(
    tmp_path: Path, predictor: CostmapPredictor
) -> None:
    """Tensors written for one `CostNetworkConfig` under the metadata of another (an
    old file after the default widths changed) fail loudly, naming the tensors."""
    import dataclasses
    import json

    from safenav.io import load_safetensors, save_safetensors

    path = predictor.save(tmp_path / "tiny.safetensors")
    tensors, metadata, _ = load_safetensors(
        path, kind="safenav.costmap_predictor", format_version="1"
    )
    wider = dataclasses.replace(TINY, pillar_channels=16)
    metadata = {**metadata, "network_config": json.dumps(dataclasses.asdict(wider))}
    other = save_safetensors(tmp_path / "other.safetensors", tensors, metadata)
    with pytest.raises(CheckpointError, match="do not match network_config"):
        CostmapPredictor.from_checkpoint(other)


TEN_MILLION_POINTS = """
import numpy as np, torch
from safenav.perception import AnomalyModel, CostmapPredictor
from safenav.perception.network import CostNetwork

def status(key):
    line = next(l for l in open("/proc/self/status") if l.startswith(key))
    return int(line.split()[1]) * 1024

# A raster over the default window, every other point NaN (as an Ouster sweep's sky
# beams): 10 M points, 5 M kept, built without temporaries.
n = 10_000_000
points = np.empty((n, 4), np.float32)
row = np.linspace(-6.4, 32.0, 4000, endpoint=False, dtype=np.float32)
column = np.linspace(-16.0, 16.0, n // 4000, endpoint=False, dtype=np.float32)
points[:, 0] = np.tile(row, n // 4000)
points[:, 1] = np.repeat(column, 4000)
points[:, 2] = -1.8
points[:, 3] = 0.5
points[1::2] = np.nan
torch.manual_seed(0)
predictor = CostmapPredictor(CostNetwork(), anomaly=AnomalyModel())  # untrained: same work
predictor.predict(points[:4000], speed_mps=5.0, world_from_sensor=np.eye(4))  # warm up
try:  # reset the peak to the current RSS (Linux >= 4.0)
    with open("/proc/self/clear_refs", "w") as handle:
        handle.write("5")
except OSError:
    pass
before = status("VmRSS")
costmap = predictor.predict(points, speed_mps=5.0, world_from_sensor=np.eye(4))
stats = predictor.last_stats
track = costmap.layer("track")
assert 0.0 < track.min() <= track.max() <= 1.0 and track.min() < 1.0  # cells were scored
print(status("VmHWM") - before, stats.num_points, stats.num_non_finite, stats.num_used)
"""


@pytest.mark.slow
def test_ten_million_points_run_in_bounded_memory() -> None:
    """10 M points (5 M kept) through pillarisation, the network and the anomaly
    (track) layer add under 480 MiB to the process's peak RSS (measured ~355 MiB: ~52
    bytes per kept point of pillarisation output and scratch, one chunk of PointNet
    activations; the anomaly features work per cell, in chunks of points). The former
    float64 per-point anomaly features (~648 MiB), a float64 `(N, 9)` copy of the point
    features (720 MB) or a float64 copy of the input plus the work (~620 MB) would
    exceed the bound."""
    import subprocess
    import sys

    result = subprocess.run(
        [sys.executable, "-c", TEN_MILLION_POINTS],
        capture_output=True,
        text=True,
        timeout=120,
        check=True,
    )
    extra, num_points, num_non_finite, num_used = map(int, result.stdout.split())
    assert (num_points, num_non_finite, num_used) == (10_000_000, 5_000_000, 5_000_000)
    assert extra < 480 << 20, f"peak RSS grew by {extra >> 20} MiB"


@fuzz(40)
@given(
    points=hnp.arrays(
        st.sampled_from([np.float32, np.float64]),
        hnp.array_shapes(min_dims=1, max_dims=3, min_side=0, max_side=40),
        elements=st.one_of(
            st.floats(-8, 8, width=32),
            # 2**100 (~1.3e30): huge, and exact in float32 and float64 alike.
            st.sampled_from([np.nan, np.inf, -np.inf, 2.0**100]),
        ),
    ),
    speed=st.one_of(st.floats(-5, 30), st.sampled_from([np.nan, np.inf])),
)
def test_fuzz_predict_gives_a_costmap_or_a_safenav_error(points, speed) -> None:  # type: ignore[no-untyped-def]
    torch.manual_seed(0)
    predictor = CostmapPredictor(CostNetwork(TINY), pillar_config=GRID)
    try:
        costmap = predictor.predict(points, speed_mps=speed, world_from_sensor=yawed_pose(1, 2, 3))
    except BaseException as error:  # a PanicException is a BaseException
        assert isinstance(error, safenav.SafenavError), f"{type(error).__name__}: {error}"
        assert points.ndim != 2 or points.shape[1] != 4 or not math.isfinite(speed)
        return
    stats = predictor.last_stats
    assert stats is not None
    assert stats.num_points == points.shape[0]
    assert stats.num_points == stats.num_non_finite + stats.num_outside + stats.num_used
    for name in ("stable", "stable_std", "track"):
        assert np.isfinite(costmap.layer(name)).all()
    assert ((costmap.layer("stable") >= 0) & (costmap.layer("stable") <= 1)).all()


def test_sigma_scale_multiplies_stable_std_and_round_trips(tmp_path: Path) -> None:
    """`sigma_scale` scales `stable_std` (not `stable`), is saved, and a checkpoint
    written before it existed (no `sigma_scale` metadata) loads with 1."""
    import json

    from safenav.errors import InvalidValueError
    from safenav.io import load_safetensors, save_safetensors

    torch.manual_seed(0)
    network = CostNetwork(TINY)
    plain = CostmapPredictor(network, pillar_config=GRID)
    scaled = CostmapPredictor(network, pillar_config=GRID, sigma_scale=0.4)
    points = ground_sweep()
    base, half = (
        plain.predict_sensor(points, speed_mps=3.0),
        scaled.predict_sensor(points, speed_mps=3.0),
    )
    np.testing.assert_array_equal(half.mu, base.mu)
    np.testing.assert_allclose(half.sigma, 0.4 * base.sigma, rtol=1e-6)
    path = scaled.save(tmp_path / "scaled.safetensors")
    assert CostmapPredictor.from_checkpoint(path).sigma_scale == pytest.approx(0.4)
    tensors, metadata, _ = load_safetensors(
        path, kind="safenav.costmap_predictor", format_version="1"
    )
    old = {k: v for k, v in metadata.items() if k != "sigma_scale"}
    legacy = save_safetensors(tmp_path / "legacy.safetensors", tensors, old)
    assert CostmapPredictor.from_checkpoint(legacy).sigma_scale == 1.0
    for bad in ("-1.0", "0", '"x"', "true"):
        broken = save_safetensors(
            tmp_path / "bad.safetensors", tensors, {**old, "sigma_scale": bad}
        )
        with pytest.raises(CheckpointError, match="sigma_scale"):
            CostmapPredictor.from_checkpoint(broken)
    for value in (0.0, -1.0, math.nan, math.inf):
        with pytest.raises(InvalidValueError, match="sigma_scale"):
            CostmapPredictor(network, sigma_scale=value)
    assert json.loads(metadata["sigma_scale"]) == pytest.approx(0.4)


def test_track_is_known_only_where_the_anomaly_model_had_points() -> None:
    """Cells without LiDAR points read track 1 ("unknown") in the costmap; the
    predictor says they were not scored (`last_track_known`), so a local map does not
    fuse them as unfamiliar terrain. The dense layers cover the whole window."""
    from safenav import pretrained

    predictor = CostmapPredictor.from_checkpoint(pretrained.path("costmodel"))
    rng = np.random.default_rng(0)
    patch = np.column_stack(
        [
            rng.uniform(5.0, 7.0, 3000),
            rng.uniform(-1.0, 1.0, 3000),
            np.full(3000, -1.8),
            np.ones(3000),
        ]
    ).astype(np.float32)
    pose = np.array([0.0, 0.0, 1.8, 0.0, 0.0, 0.0, 1.0], np.float32)
    costmap = predictor.predict(patch, speed_mps=3.0, world_from_sensor=pose)
    known, track_known = predictor.last_known, predictor.last_track_known
    assert known is not None and track_known is not None
    assert known.shape == track_known.shape == costmap.shape
    assert not (track_known & ~known).any()
    assert 0 < track_known.sum() < 0.05 * known.sum()
    # Far from the patch, track reads the unobserved 1 and is not marked known.
    far = costmap.sample(np.array([[25.0, 10.0]], np.float32))[0]
    assert far[costmap.layer_names.index("track")] == 1.0
