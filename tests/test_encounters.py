"""Q3's obstacle encounters (evaluation only) on a hand-built ground truth: a car
driven along the centreline over three laps with jolts of known size placed on one
obstacle per lap and one far from every obstacle."""

from __future__ import annotations

import math

import numpy as np
import pytest

import safenav
from safenav.sim import get_scenario
from safenav.sim.courses import UNSEEN_SHAPES
from safenav.sim.env import TRUTH_COLUMNS
from safenav.workflows.encounters import q3_obstacle_encounters

SPEED_MPS = 8.0
DT_SECS = 0.02


def _truth_along_q3() -> tuple[np.ndarray, np.ndarray]:
    """`(rows, 22)` truth of a car on Q3's three-lap reference path at 8 m/s, all
    accelerations zero, and its arc length per row."""
    path = get_scenario("q3").reference_path.astype(np.float64)
    arc = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(path, axis=0).T))])
    s = np.arange(0.0, arc[-1], SPEED_MPS * DT_SECS)
    truth = np.zeros((len(s), len(TRUTH_COLUMNS)))
    col = TRUTH_COLUMNS.index
    truth[:, col("time_secs")] = s / SPEED_MPS
    truth[:, col("x_m")] = np.interp(s, arc, path[:, 0])
    truth[:, col("y_m")] = np.interp(s, arc, path[:, 1])
    return truth, s


def test_encounters_find_each_lap_and_its_known_peaks() -> None:
    q3 = get_scenario("q3")
    truth, s = _truth_along_q3()
    col = TRUTH_COLUMNS.index
    lap_m = s[-1] / 3.0
    log_index = next(i for i, b in enumerate(q3.terrain.bumps) if b.shape == "log")
    log_xy = np.asarray(q3.terrain.bumps[log_index].center_xy_m)
    xy = truth[:, [col("x_m"), col("y_m")]]
    for lap in (1, 2, 3):
        in_lap = (s >= (lap - 1) * lap_m) & (s < lap * lap_m)
        row = np.flatnonzero(in_lap)[np.argmin(np.hypot(*(xy[in_lap] - log_xy).T))]
        truth[row, col("vertical_accel_mps2")] = -(3.0 + 2.0 * lap)  # |.| = 5, 7, 9
        truth[row, col("roll_accel_radps2")] = 3.0 * lap
        truth[row, col("pitch_accel_radps2")] = -4.0 * lap  # hypot = 5 * lap
    # A jolt on the top straight at x = 16 m, clear of the kerb and the washboard.
    far = np.argmin(np.hypot(xy[:, 0] - 16.0, xy[:, 1] - 20.0))
    truth[far, col("vertical_accel_mps2")] = 50.0
    truth[far, col("pitch_accel_radps2")] = 50.0

    rows = q3_obstacle_encounters("q3", truth)
    assert len(rows) == 3 * len(q3.terrain.bumps)
    assert all(r.met for r in rows), [r for r in rows if not r.met]
    assert [(r.obstacle_index, r.lap) for r in rows[:3]] == [(0, 1), (0, 2), (0, 3)]
    logs = [r for r in rows if r.obstacle_index == log_index]
    assert [r.lap for r in logs] == [1, 2, 3]
    assert [r.peak_vertical_accel_mps2 for r in logs] == [5.0, 7.0, 9.0]
    assert [r.peak_rotational_accel_radps2 for r in logs] == pytest.approx([5.0, 10.0, 15.0])
    assert all(r.shape == "log" and r.unseen for r in logs)
    # Each lap's window lies in that lap and lasts as long as the extent + margins at
    # 8 m/s: (2 * 0.12 + 2 * 1.5) m.
    for r in logs:
        assert (r.lap - 1) * lap_m / SPEED_MPS < r.start_secs < r.end_secs
        assert r.end_secs < r.lap * lap_m / SPEED_MPS
        assert r.end_secs - r.start_secs == pytest.approx(3.24 / SPEED_MPS, abs=2 * DT_SECS)
    # The far jolt is no obstacle's; everything else felt nothing.
    others = [r for r in rows if r.obstacle_index != log_index]
    assert max(r.peak_vertical_accel_mps2 for r in others) == 0.0
    assert {r.shape for r in rows if r.unseen} == UNSEEN_SHAPES
    assert not any(r.unseen for r in rows if r.shape not in UNSEEN_SHAPES)
    # Every obstacle's laps in time order.
    for index in range(len(q3.terrain.bumps)):
        mine = [r for r in rows if r.obstacle_index == index]
        assert mine[0].end_secs < mine[1].start_secs and mine[1].end_secs < mine[2].start_secs


def test_encounters_take_any_column_order_and_report_missed_laps() -> None:
    truth, s = _truth_along_q3()
    two_laps = truth[s < 2 * s[-1] / 3.0 - 30.0]
    order = list(reversed(TRUTH_COLUMNS))
    shuffled = two_laps[:, [TRUTH_COLUMNS.index(c) for c in order]]
    rows = q3_obstacle_encounters(get_scenario("q3"), shuffled, truth_columns=order)
    reference = q3_obstacle_encounters("q3", two_laps)
    assert [(r.obstacle_index, r.lap, r.met) for r in rows] == [
        (r.obstacle_index, r.lap, r.met) for r in reference
    ]
    lap3 = [r for r in rows if r.lap == 3]
    assert lap3 and not any(r.met for r in lap3)
    assert all(math.isnan(r.peak_vertical_accel_mps2) for r in lap3)
    # The ruts lie on the last 30 m before the start line: missed on lap 2 too.
    ruts = [r for r in rows if r.shape == "ruts"]
    assert [r.met for r in ruts] == [True, False, False]


def test_encounters_check_their_input() -> None:
    truth, _ = _truth_along_q3()
    with pytest.raises(safenav.ShapeError, match="truth"):
        q3_obstacle_encounters("q3", truth[:, :5])
    with pytest.raises(safenav.ConfigError, match="vertical_accel_mps2"):
        columns = [c if c != "vertical_accel_mps2" else "az" for c in TRUTH_COLUMNS]
        q3_obstacle_encounters("q3", truth, truth_columns=columns)
    with pytest.raises(safenav.ConfigError, match="scenario"):
        q3_obstacle_encounters("q9", truth)


@pytest.mark.slow
def test_a_closed_loop_drive_of_q3_crosses_every_unseen_obstacle_on_every_lap() -> None:
    # The PRIVILEGED ground-truth drive (kinematic MPPI) at its cruise speed: it meets
    # every unseen obstacle on every lap, none stops it, and it finishes three laps.
    # The log, kerb and ledges lie across the track and jolt the car (1 m/s^2 and
    # more) every time; the ruts lie along it, and a driver that sees them in its map
    # can straddle them (on lap 1 of seed 0 the wheels passed either side, 0.4 m/s^2),
    # so they must jolt it on some lap, not on each.
    # (Seed 7 finishes too: 899 steps. The former sim.drive loop, whose window read
    # every cell beyond 20 m as a wall, got it stuck on the first bend's outer bank.)
    from safenav.navigation.ground_truth import drive_on_ground_truth

    log, _ = drive_on_ground_truth("q3", safenav.KinematicBicycle(wheelbase_m=2.7), seed=0)
    assert log.reached_goal, (log.termination, log.states[-1])
    rows = [r for r in q3_obstacle_encounters("q3", log.truth) if r.unseen]
    assert {(r.shape, r.lap) for r in rows} == {
        (s, lap) for s in UNSEEN_SHAPES for lap in (1, 2, 3)
    }
    assert all(r.met for r in rows)
    for r in rows:
        assert r.shape == "ruts" or r.peak_vertical_accel_mps2 > 1.0, r
    assert max(r.peak_vertical_accel_mps2 for r in rows if r.shape == "ruts") > 1.0
