"""Self-supervised traverse-cost labels: the spectral recipes and the cells they land in."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from safenav.errors import ConfigError, ShapeError
from safenav.perception import (
    CwtCost,
    LabelGrid,
    WelchCost,
    band_power_welch,
    cwt_power,
    label_cells,
    traverse_cost,
)
from safenav.perception.labels import DYADIC_FREQUENCIES_HZ

DT = 0.01
TIME = np.arange(0.0, 20.0, DT)


@pytest.mark.parametrize("wavelet", ["morl", "cmor1.5-1.0"])
@pytest.mark.parametrize("frequency_hz", [0.16, 0.64, 1.1, 2.56, 3.3, 5.12])
def test_sinusoid_power_lands_in_the_nearest_band(wavelet: str, frequency_hz: float) -> None:
    signal = 9.81 + np.sin(2 * np.pi * frequency_hz * TIME)
    power = cwt_power(signal, dt_secs=DT, wavelet=wavelet)[:, 600:-600].mean(axis=1)
    nearest = int(np.argmin(np.abs(np.log2(np.array(DYADIC_FREQUENCIES_HZ) / frequency_hz))))
    assert int(np.argmax(power)) == nearest
    if frequency_hz in DYADIC_FREQUENCIES_HZ:
        assert power[nearest] > 20 * np.delete(power, nearest).max()


def test_cost_grows_with_bump_amplitude_and_is_zero_without_signal() -> None:
    burst = np.exp(-(((TIME - 10.0) / 0.15) ** 2)) * np.sin(2 * np.pi * 3.0 * TIME)
    peaks = [
        float(traverse_cost(9.81 + a * burst, dt_secs=DT).max()) for a in (0.0, 0.5, 1.0, 2.0, 4.0)
    ]
    assert peaks[0] == 0.0
    assert all(b > a for a, b in itertools.pairwise(peaks))
    assert max(peaks) <= 1.0
    # The cost is local: the burst raises it near t = 10 s only.
    cost = traverse_cost(9.81 + 1.0 * burst, dt_secs=DT)
    assert cost[int(10.0 / DT)] > 10 * max(cost[: int(5 / DT)].max(), 1e-9)
    assert (traverse_cost(np.zeros(500), dt_secs=DT) == 0).all()
    assert (traverse_cost(np.zeros(500), dt_secs=DT, method=WelchCost()) == 0).all()


def test_welch_band_power_matches_the_analytic_power() -> None:
    dt = 1 / 200
    t = np.arange(0.0, 10.0, dt)
    # In band (1-30 Hz): 5 and 12 Hz; out of band: 60 Hz and the mean (gravity).
    signal = (
        9.81
        + 1.0 * np.sin(2 * np.pi * 5 * t)
        + 0.5 * np.sin(2 * np.pi * 12 * t + 1)
        + 2.0 * np.sin(2 * np.pi * 60 * t)
    )
    power = band_power_welch(signal, dt_secs=dt)
    expected = 1.0**2 / 2 + 0.5**2 / 2
    np.testing.assert_allclose(np.median(power[200:-200]), expected, rtol=0.05)
    cost = traverse_cost(
        signal, dt_secs=dt, method=WelchCost(power_min=0.0, power_max=2 * expected)
    )
    np.testing.assert_allclose(np.median(cost[200:-200]), 0.5, rtol=0.05)


def test_bad_inputs_raise() -> None:
    with pytest.raises(ConfigError, match="frequencies_hz"):
        cwt_power(np.zeros(100), dt_secs=DT, frequencies_hz=(80.0,))
    with pytest.raises(ShapeError):
        traverse_cost(np.zeros((10, 2)), dt_secs=DT)
    with pytest.raises(ConfigError):
        traverse_cost(np.zeros(100), dt_secs=DT, method=CwtCost(power_scale=0.0))


def test_straight_drive_labels_the_cells_under_the_wheels_only() -> None:
    # Along +x at y = 0 from x = 1.1 to x = 8.9 with wheels 0.9 m either side.
    steps = 41
    poses = np.stack([np.linspace(1.1, 8.9, steps), np.zeros(steps), np.zeros(steps)], 1)
    costs = np.linspace(0.0, 1.0, steps)
    speeds = np.full(steps, 3.0)
    wheels = np.array([[0.0, 0.9], [0.0, -0.9]])
    grid = LabelGrid(shape=(50, 60), resolution_m=0.2, origin_m=(0.0, -5.0))
    labels = label_cells(poses, costs, speeds, wheel_footprint_m=wheels, grid=grid)
    expected = np.zeros(grid.shape, dtype=bool)
    rows = [29, 20]  # y = +-0.9 m
    expected[rows, 5:45] = True  # x in [1.1, 8.9] -> cols 5..44
    np.testing.assert_array_equal(labels.labelled, expected)
    assert np.isnan(labels.cost[~expected]).all() and np.isnan(labels.speed_mps[~expected]).all()
    np.testing.assert_allclose(labels.speed_mps[expected], 3.0)
    # The cost ramps along x like the input series (cell centre x -> cost).
    centre_x = (np.arange(6, 44) + 0.5) * 0.2
    np.testing.assert_allclose(labels.cost[rows[0], 6:44], (centre_x - 1.1) / 7.8, atol=0.01)
    # Driving back over the same cells with cost 1 averages the visits.
    both = label_cells(
        np.concatenate([poses, poses[::-1]]),
        np.concatenate([np.zeros(steps), np.ones(steps)]),
        np.full(2 * steps, 3.0),
        wheel_footprint_m=wheels,
        grid=grid,
    )
    np.testing.assert_allclose(both.cost[both.labelled], 0.5, atol=0.02)


def test_labels_in_a_vehicle_frame_grid() -> None:
    # The grid frame is the vehicle at (10, 5) facing +y: world (10, 7) is grid (2, 0).
    poses = np.array([[10.0, 7.0, 0.0]])
    grid = LabelGrid(shape=(10, 10), resolution_m=1.0, origin_m=(-5.0, -5.0))
    labels = label_cells(
        poses,
        [0.7],
        [1.0],
        wheel_footprint_m=[[0.0, 0.0]],
        grid=grid,
        world_from_grid=(10.0, 5.0, np.pi / 2),
    )
    assert labels.num_hits.sum() == 1
    assert labels.num_hits[5, 7] == 1 and labels.cost[5, 7] == pytest.approx(0.7)


@pytest.mark.parametrize("frequency_hz", [0.32, 1.28, 5.12])
def test_default_cwt_cost_weighs_every_band_equally_without_saturating(
    frequency_hz: float,
) -> None:
    """`CwtCost()` costs a sinusoid by its amplitude alone (~(A / 3.2 m/s^2)^2, the
    documented scale), so slow heave does not saturate the labels as the former
    default (`1/f` weighting, scale 16) did: it put a 1 m/s^2 0.32 Hz heave at 1.0."""
    costs = [
        float(
            np.median(
                traverse_cost(9.81 + a * np.sin(2 * np.pi * frequency_hz * TIME), dt_secs=DT)[
                    600:-600
                ]
            )
        )
        for a in (0.2, 1.0, 2.0)
    ]
    np.testing.assert_allclose(costs, [0.004, 0.1, 0.4], rtol=0.15)
    former = CwtCost(frequency_exponent=-1.0, power_scale=16.0)
    heave = 9.81 + np.sin(2 * np.pi * 0.32 * TIME)
    assert np.median(traverse_cost(heave, dt_secs=DT, method=former)[600:-600]) == 1.0
