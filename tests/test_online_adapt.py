"""Online adaptation (`safenav.perception.online`): the buffer labels a sweep only from
wheels that have already crossed its cells, as the training labels would; adaptation
runs every k sweeps from the meta-parameters and `reset` restores them; the navigator
feeds it the IMU and drives with it."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from safenav.dynamics import KinematicBicycle
from safenav.errors import ConfigError
from safenav.navigation import Navigator, NavigatorConfig
from safenav.perception.labels import LabelGrid, label_cells
from safenav.perception.meta import (
    ADAPTED_PARAMETERS,
    InnerLoopConfig,
    head_parameters,
    sweep_features,
)
from safenav.perception.network import CostNetwork, CostNetworkConfig
from safenav.perception.online import AdaptiveCostmapPredictor, OnlineAdaptationConfig
from safenav.perception.pillars import PillarConfig
from safenav.perception.predictor import CostmapPredictor
from safenav.sim.env import IMU_COLUMNS
from safenav.vehicle import wheels_about_centre_of_mass

GRID = PillarConfig(x_range_m=(-2.0, 14.0), y_range_m=(-4.0, 4.0))
SPEED = 4.0  # m/s along +x, from x = 0 at t = 0
IMU_HZ, CYCLE = 200, 0.1


def adaptive(**changes: float) -> AdaptiveCostmapPredictor:
    torch.manual_seed(0)
    network = CostNetwork(
        CostNetworkConfig(pillar_channels=2, head_channels=3, num_frequencies=2, unet_depth=1)
    )
    settings = {
        "horizon_secs": 1.0,
        "settle_secs": 0.5,
        "sweep_spacing_secs": 0.5,
        "adapt_every_sweeps": 5,
        "imu_window_secs": 6.0,
        "min_labelled_cells": 1,
        **changes,
    }
    return AdaptiveCostmapPredictor(
        CostmapPredictor(network, pillar_config=GRID),
        inner=InnerLoopConfig(steps=3, learning_rate=0.05, support_sweeps=3),
        config=OnlineAdaptationConfig(**settings),  # type: ignore[arg-type]
    )


def ground(rng: np.random.Generator) -> np.ndarray:
    n = 3000
    return np.column_stack(
        [
            rng.uniform(-1.5, 13.5, n),
            rng.uniform(-3.5, 3.5, n),
            rng.normal(-1.0, 0.05, n),
            rng.uniform(0, 1, n),
        ]
    ).astype(np.float32)


def cycle(k: int) -> tuple[np.ndarray, np.ndarray]:
    """IMU rows of cycle k (times (k*0.1, (k+1)*0.1]) and the state at its end."""
    rows = np.zeros((int(IMU_HZ * CYCLE), len(IMU_COLUMNS)), np.float32)
    t = k * CYCLE + np.arange(1, len(rows) + 1) / IMU_HZ
    rows[:, IMU_COLUMNS.index("time_secs")] = t
    rows[:, IMU_COLUMNS.index("specific_force_z_mps2")] = 9.81 + 2.0 * np.sin(2 * np.pi * 3 * t)
    end = (k + 1) * CYCLE
    return rows, np.array([SPEED * end, 0.0, 0.0, SPEED, 0.0, 0.0], np.float32)


def pose7(x: float) -> np.ndarray:
    return np.array([x, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0], np.float32)


def test_a_sweep_is_labelled_only_after_its_horizon_and_only_where_the_wheels_went() -> None:
    model = adaptive()
    rng = np.random.default_rng(0)
    wheels = wheels_about_centre_of_mass()
    front = float(wheels[:, 0].max())
    res = GRID.resolution_m
    sweep_time, sweep_x = None, None
    for k in range(40):
        rows, state = cycle(k)
        model.observe(rows, state)
        now = (k + 1) * CYCLE
        if k == 4:  # one sweep at t = 0.5 s, the vehicle at x = 2 m
            points = ground(rng)
            model.predict(points, speed_mps=SPEED, world_from_sensor=pose7(float(state[0])))
            sweep_time, sweep_x = now, float(state[0])
        labelled = model.labelled_sweeps()
        if sweep_time is None:
            continue
        if now < sweep_time + 1.0 + 0.5 - 1e-9:
            assert labelled == []
            continue
        assert len(labelled) == 1
        support = labelled[0][1]
        assert support is not None and support.num_cells > 0
    # The labelled cells are exactly those the wheels crossed in (t, t + 1 s], computed
    # here from the exact straight-line poses.
    assert sweep_time is not None and sweep_x is not None
    t = sweep_time + np.arange(1, IMU_HZ + 1) / IMU_HZ
    exact = label_cells(
        np.column_stack([SPEED * t, np.zeros_like(t), np.zeros_like(t)]),
        np.zeros_like(t),
        np.full_like(t, SPEED),
        wheel_footprint_m=wheels,
        grid=LabelGrid(shape=GRID.grid_shape, resolution_m=res, origin_m=GRID.origin_m),
        world_from_grid=(sweep_x, 0.0, 0.0),
    )
    support = model.labelled_sweeps()[0][1]
    assert support is not None
    assert support.num_cells == int(exact.labelled.sum())
    # The same cells, in the same order: the sweep's features at the exact mask.
    features = sweep_features(model.predictor, points)
    torch.testing.assert_close(
        support.features, features.permute(1, 2, 0)[torch.from_numpy(exact.labelled)]
    )
    # In the sweep's frame the vehicle moved SPEED * 1 s ahead: no cell beyond that
    # plus the front wheels (and one cell).
    cells_x = np.arange(GRID.grid_shape[1]) * res + GRID.origin_m[0] + res / 2
    labelled_cols = np.flatnonzero(exact.labelled.any(axis=0))
    assert cells_x[labelled_cols].max() <= SPEED * 1.0 + front + res
    assert cells_x[labelled_cols].min() >= wheels[:, 0].min() - res
    assert torch.all((support.cost >= 0) & (support.cost <= 1))


def test_adaptation_runs_every_k_sweeps_from_the_meta_parameters_and_reset_restores() -> None:
    model = adaptive()
    network = model.predictor.network
    meta = head_parameters(network)
    rng = np.random.default_rng(1)
    for k in range(60):
        rows, state = cycle(k)
        model.observe(rows, state)
        model.predict(ground(rng), speed_mps=SPEED, world_from_sensor=pose7(float(state[0])))
    # 60 sweeps, k = 5: the first adaptations wait for a labelled sweep (t >= 2 s).
    assert 6 <= model.adaptations <= 12
    assert len(model.adapt_ms) == model.adaptations and all(ms > 0 for ms in model.adapt_ms)
    assert model.last_support_cells > 0
    assert len([s for _, s in model.labelled_sweeps() if s is not None and s.num_cells]) <= 3
    live = dict(network.named_parameters())
    moved = max(float((live[k].detach() - meta[k]).abs().max()) for k in ADAPTED_PARAMETERS)
    assert moved > 1e-4
    # From the meta-parameters each time: the adapter's start never moved.
    for k in ADAPTED_PARAMETERS:
        torch.testing.assert_close(model.adapter.meta_parameters[k], meta[k])
    model.reset()
    for k in ADAPTED_PARAMETERS:
        torch.testing.assert_close(dict(network.named_parameters())[k].detach(), meta[k])
    assert model.labelled_sweeps() == [] and model.adaptations == 0


def test_config_rejects_a_window_shorter_than_the_horizon() -> None:
    with pytest.raises(ConfigError, match="imu_window_secs"):
        OnlineAdaptationConfig(horizon_secs=3.0, settle_secs=1.0, imu_window_secs=4.0)
    with pytest.raises(ConfigError, match="adapt_every_sweeps"):
        OnlineAdaptationConfig(adapt_every_sweeps=0)


# Jolts: pulses of +8 m/s^2 over 0.2 s (a wheel over a bump) on the base 2 m/s^2
# vibration, at 4 m/s. The first two, 2 m apart, are one obstacle under the front and
# then the rear wheels (closer than `impact_gap_m`); the third impact is the pulse at
# 6 s.
PULSES = (2.0, 2.5, 4.0, 6.0, 8.0)


def bumpy_cycle(k: int, pulses: tuple[float, ...]) -> tuple[np.ndarray, np.ndarray]:
    rows, state = cycle(k)
    t = rows[:, IMU_COLUMNS.index("time_secs")].astype(np.float64)
    for start in pulses:
        inside = (t > start) & (t <= start + 0.2)
        rows[inside, IMU_COLUMNS.index("specific_force_z_mps2")] += 8.0 * np.sin(
            np.pi * (t[inside] - start) / 0.2
        )
    return rows, state


def drive_bumps(model: AdaptiveCostmapPredictor, pulses: tuple[float, ...]) -> list[float]:
    """Twelve seconds of driving; the IMU times of the adaptations."""
    rng = np.random.default_rng(3)
    times = []
    for k in range(120):
        rows, state = bumpy_cycle(k, pulses)
        model.observe(rows, state)
        before = model.adaptations
        model.predict(ground(rng), speed_mps=SPEED, world_from_sensor=pose7(float(state[0])))
        if model.adaptations > before:
            times.append(model.now_secs)
    return times


def test_adaptation_starts_only_once_the_imu_has_felt_the_nth_impact() -> None:
    waiting = adaptive(start_after_impacts=3)
    times = drive_bumps(waiting, PULSES)
    since = waiting.adapting_since_secs
    assert waiting.impacts == 3
    assert since is not None and 6.0 < since <= 6.2, since  # the pulse at 6 s
    assert times and min(times) >= since  # nothing adapted before it
    summary = waiting.adaptation_summary()
    assert summary["impacts"] == 3 and summary["adaptations"] == len(times)
    # Without the gap the front and rear wheels would be two impacts.
    hasty = adaptive(start_after_impacts=3, impact_gap_m=0.0)
    drive_bumps(hasty, PULSES)
    assert hasty.adapting_since_secs is not None and 4.0 < hasty.adapting_since_secs <= 4.2
    # From the start (the default), the same drive adapts long before.
    eager = adaptive()
    assert min(drive_bumps(eager, PULSES)) < 4.0
    assert eager.adaptation_summary()["adapting_since_secs"] == 0.0
    # Without the pulses the base vibration is no impact: it never starts.
    calm = adaptive(start_after_impacts=1)
    assert drive_bumps(calm, ()) == [] and calm.impacts == 0
    assert calm.adaptation_summary()["adapting_since_secs"] is None
    # reset() forgets the impacts too.
    waiting.reset()
    assert waiting.impacts == 0 and waiting.adapting_since_secs is None


def test_impact_settings_are_checked() -> None:
    with pytest.raises(ConfigError, match="start_after_impacts"):
        OnlineAdaptationConfig(start_after_impacts=-1)
    with pytest.raises(ConfigError, match="impact_accel_mps2"):
        OnlineAdaptationConfig(impact_accel_mps2=0.0)
    with pytest.raises(ConfigError, match="impact_gap_m"):
        OnlineAdaptationConfig(impact_gap_m=math.nan)
    with pytest.raises(ConfigError, match="only"):
        Navigator.pretrained("ours", adaptation={"start_after_impacts": 3})
    with pytest.raises(ConfigError, match="unknown settings"):
        Navigator.pretrained("ours_adapt", adaptation={"start_after_bumps": 3})


@pytest.mark.parametrize("concurrent", [False, True])
def test_the_navigator_feeds_the_imu_and_adapts_while_driving(concurrent: bool) -> None:
    model = adaptive()
    config = NavigatorConfig(
        controller=NavigatorConfig().controller.replace(num_samples=64),
        concurrent_perception=concurrent,
    )
    navigator = Navigator(model, KinematicBicycle(), config=config, method="ours_adapt")
    navigator.reset(reference_path=np.array([[0.0, 0.0], [200.0, 0.0]]))
    rng = np.random.default_rng(2)
    for k in range(40):
        rows, state = cycle(k)
        navigator.act(
            {
                "state": state,
                "imu": rows,
                "imu_count": len(rows),
                "lidar_points": ground(rng),
                "lidar_pose": pose7(float(state[0])),
                "lidar_new": 1,
            }
        )
        assert navigator.last_info is not None
        assert navigator.last_info.fused_cells > 0 or (concurrent and k == 1)
    navigator.close()
    assert model.adaptations >= 3
    assert math.isfinite(model.adapt_ms[-1])
    navigator.reset(reference_path=np.array([[0.0, 0.0], [200.0, 0.0]]))
    assert model.adaptations == 0


def test_pretrained_ours_adapt_loads_the_shipped_meta_weights_and_their_inner_loop() -> None:
    navigator = Navigator.pretrained("ours_adapt", num_threads=1)
    model = navigator.perception
    assert isinstance(model, AdaptiveCostmapPredictor)
    assert model.inner.steps >= 1 and model.inner.support_sweeps >= 1
    assert model.config.horizon_secs == pytest.approx(3.0)
    assert model.predictor.anomaly is not None
    navigator.close()


def test_the_warm_up_at_construction_changes_no_weight_and_no_prediction() -> None:
    """The constructor runs one throw-away inner loop (so the first adaptation in the
    loop does not pay torch's set-up); the network's parameters and its predictions
    are those of a plain predictor with the same weights."""
    model = adaptive()
    torch.manual_seed(0)
    plain = CostmapPredictor(
        CostNetwork(
            CostNetworkConfig(pillar_channels=2, head_channels=3, num_frequencies=2, unet_depth=1)
        ),
        pillar_config=GRID,
    )
    for (name, a), (_, b) in zip(
        model.predictor.network.state_dict().items(),
        plain.network.state_dict().items(),
        strict=True,
    ):
        assert torch.equal(a, b), name
    points = ground(np.random.default_rng(3))
    got = model.predict(points, speed_mps=SPEED, world_from_sensor=pose7(0.0))
    want = plain.predict(points, speed_mps=SPEED, world_from_sensor=pose7(0.0))
    for layer in want.layer_names:
        np.testing.assert_array_equal(got.layer(layer), want.layer(layer), err_msg=layer)
    assert model.adaptations == 0 and model.adapt_ms == []
