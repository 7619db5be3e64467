"""The training-course generator: deterministic per (family, seed), family-specific
distributions, and a seed split that keeps Q2, Q3 and held-out courses out of every
training dataset."""

from __future__ import annotations

import numpy as np
import pytest

from safenav import _core
from safenav.errors import ConfigError
from safenav.sim import OffroadEnv, get_scenario
from safenav.sim.courses import (
    FAMILIES,
    HELD_OUT_SEEDS,
    TRAINING_SEEDS,
    UNSEEN_SHAPES,
    generate_course,
    held_out_course,
    held_out_courses,
    training_course,
    training_courses,
)
from safenav.workflows.costmap_collection import training_drive_jobs
from safenav.workflows.pretrain import DYNAMICS_FIRST_INDEX, PROFILES


def _bumps(scenario: object) -> list[dict[str, object]]:
    return [b.to_dict() for b in scenario.terrain.bumps]  # type: ignore[attr-defined]


def test_same_family_and_seed_give_the_same_course_and_others_differ() -> None:
    for family in FAMILIES:
        a = generate_course(family, seed=7).to_dict()
        assert a == generate_course(family, seed=7).to_dict()
        assert a != generate_course(family, seed=8).to_dict()
        assert a["terrain"]["family"] == family
    # The family is part of the key: two families never share a layout.
    assert (
        generate_course("rough", seed=3).course.centreline_xy_m
        != generate_course("unpaved", seed=3).course.centreline_xy_m
    )


def test_the_training_and_held_out_seed_ranges_are_disjoint_and_enforced() -> None:
    assert set(TRAINING_SEEDS).isdisjoint(HELD_OUT_SEEDS)
    assert len(TRAINING_SEEDS) > 0 and len(HELD_OUT_SEEDS) > 0
    with pytest.raises(ConfigError, match="training"):
        training_course("rough", seed=HELD_OUT_SEEDS.start)
    with pytest.raises(ConfigError, match="held-out"):
        held_out_course("rough", seed=TRAINING_SEEDS.start)
    with pytest.raises(ConfigError):
        generate_course("moon", seed=0)
    with pytest.raises(ConfigError):
        generate_course("rough", seed=-1)
    training = {s.name for s in training_courses(3)}
    held = {s.name for s in held_out_courses(3)}
    assert len(training) == 3 * len(FAMILIES) and training.isdisjoint(held)


def _training_courses_of_the_pipeline() -> list[object]:
    """The training courses the shipped pipeline drives: the cost data (the
    `build-dataset` default and the full profile) and the first dynamics courses."""
    profile = PROFILES["full"]
    cost = [job.scenario for job in training_drive_jobs(profile.courses_per_family)]
    dynamics = [
        generate_course(f, seed=TRAINING_SEEDS[DYNAMICS_FIRST_INDEX + k])
        for k in range(20)
        for f in FAMILIES
    ]
    return cost + dynamics


def test_no_training_course_equals_or_contains_q2_or_q3_or_a_held_out_course() -> None:
    courses = _training_courses_of_the_pipeline()
    evaluation = [get_scenario("q2"), get_scenario("q3")]
    held = list(held_out_courses(PROFILES["full"].held_out_courses_per_family))
    names = {s.name for s in courses}  # type: ignore[attr-defined]
    assert names.isdisjoint({"q2", "q3"} | {s.name for s in held})
    for other in [*evaluation, *held]:
        other_line = other.course.centreline_xy_m
        other_bumps = _bumps(other)
        other_terrain = other.terrain.to_dict()
        for course in courses:
            # Not equal: neither the layout nor the terrain spec.
            assert course.course.centreline_xy_m != other_line  # type: ignore[attr-defined]
            assert course.terrain.to_dict() != other_terrain  # type: ignore[attr-defined]
            # Not contained: no bump of the evaluation course is placed in a training
            # course, and no stretch of its centreline is reused (4 points in a row).
            mine = _bumps(course)
            assert not any(b in mine for b in other_bumps), (course.name, other.name)  # type: ignore[attr-defined]
            line = set(course.course.centreline_xy_m)  # type: ignore[attr-defined]
            # Generated courses share their first 20 m (straight along +x from the
            # origin) by construction; Q2's and Q3's are checked from their start.
            first = 0 if other in evaluation else 6
            for k in range(first, len(other_line) - 3):
                window = other_line[k : k + 4]
                assert not set(window) <= line, (course.name, other.name)  # type: ignore[attr-defined]


def test_families_have_their_own_distributions() -> None:
    def stats(family: str) -> dict[str, float]:
        courses = list(training_courses(12, families=(family,)))
        shapes = [b.shape for c in courses for b in c.terrain.bumps]
        heights = [
            b.params.get("height_m", b.params.get("depth_m", 0.0))
            for c in courses
            for b in c.terrain.bumps
        ]
        return {
            "half_width": float(np.mean([c.course.half_width_m for c in courses])),
            "banks": float(np.mean([c.course.bank_width_m is not None for c in courses])),
            "rocks": shapes.count("rock") / max(1, len(shapes)),
            "speed_bumps": shapes.count("speed_bump") / max(1, len(shapes)),
            "height": float(np.mean(heights)) if heights else 0.0,
            "undulation": float(np.mean([c.terrain.undulation_amplitude_m for c in courses])),
        }

    table = {f: stats(f) for f in FAMILIES}
    assert table["grassland"]["half_width"] > table["profiled_road"]["half_width"] + 4
    assert table["grassland"]["banks"] == 0 and table["profiled_road"]["banks"] > 0.6
    assert table["profiled_road"]["rocks"] == 0 and table["profiled_road"]["speed_bumps"] > 0.25
    assert table["rough"]["rocks"] > 0.15 and table["grassland"]["speed_bumps"] == 0
    assert table["rough"]["height"] > table["grassland"]["height"]
    assert table["grassland"]["undulation"] > 2 * table["profiled_road"]["undulation"]


def test_a_generated_course_drives_in_the_simulator() -> None:
    scenario = training_course("profiled_road", seed=0)
    env = OffroadEnv(scenario)
    try:
        obs, _ = env.reset(seed=0)
        path = env.reference_path
        assert np.allclose(path[0], scenario.course.centreline_xy_m[0])
        for _ in range(20):
            obs, _, terminated, truncated, _ = env.step([0.0, 4.0])
            assert not (terminated or truncated)
        # The start is on the course, heading along it: 20 steps straight ahead move
        # the car forward along +x (the first 15 m of every course are straight).
        assert obs["state"][0] > 2.5 and abs(obs["state"][1]) < 0.5
        assert obs["lidar_count"] > 0
    finally:
        env.close()


def test_training_drive_jobs_vary_speed_over_the_range() -> None:
    jobs = training_drive_jobs(6, speed_range_mps=(2.0, 10.0))
    speeds = np.array([j.target_speed_mps for j in jobs])
    assert len(jobs) == 6 * len(FAMILIES)
    assert speeds.min() >= 2.0 and speeds.max() <= 10.0 and np.ptp(speeds) > 4.0
    assert all(0 <= j.speed_swing_mps <= j.target_speed_mps / 3 for j in jobs)
    assert jobs == training_drive_jobs(6, speed_range_mps=(2.0, 10.0))


def test_no_generated_course_has_an_unseen_shape_and_q3_has_them_all() -> None:
    assert set(_core.BUMP_SHAPES) >= UNSEEN_SHAPES
    q3_shapes = {b.shape for b in get_scenario("q3").terrain.bumps}
    assert q3_shapes >= UNSEEN_SHAPES
    assert not UNSEEN_SHAPES & {b.shape for b in get_scenario("q2").terrain.bumps}
    courses = [
        *training_courses(40),
        *held_out_courses(40),
        *(generate_course(f, seed=TRAINING_SEEDS[-1 - k]) for k in range(5) for f in FAMILIES),
        *_training_courses_of_the_pipeline(),
    ]
    placed: set[str] = set()
    for course in courses:
        shapes = {b.shape for b in course.terrain.bumps}  # type: ignore[attr-defined]
        assert not shapes & UNSEEN_SHAPES, course.name  # type: ignore[attr-defined]
        placed |= shapes
    assert {c.terrain.family for c in courses} == set(FAMILIES)  # type: ignore[attr-defined]
    # Every other shape is placed somewhere: the unseen set is exactly the rest.
    assert placed == set(_core.BUMP_SHAPES) - UNSEEN_SHAPES
