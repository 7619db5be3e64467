"""Seeded training courses for each terrain family (the paper's Table I columns), and
the one place that splits course seeds into training and held-out ranges.

`generate_course(family, seed=...)` -> a `SimScenario`, deterministic in `(family,
seed)`: a winding centreline (arc length, curvature from a few random sinusoids, the
family's minimum radius), a corridor (with banks in the families that have them),
bumps placed along the course at random gaps and lateral offsets, random rough
patches and terrain classes drawn from the family (`TerrainSpec.family`). Each family
has its own distributions:

- `unpaved`: a dirt track, 5-8 m half width, banks on half of them; potholes,
  mounds, washboard, some rocks and ramps; moderate undulation, low rough patches.
- `rough`: a twisty track, 5-9 m, banks on most; rocks, large mounds, ramps,
  potholes, washboard; many rough patches, strong undulation.
- `grassland`: an open field, 10-18 m, no banks; low broad mounds, a few rocks and
  potholes; long-wave undulation, few rough patches.
- `profiled_road`: a road, 4-6 m, gentle bends, banks; speed bumps, ramps,
  washboard and potholes across the lane; nearly flat and smooth.
- `synthetic`: anything: any layout, any shape, any size.

Seed split (`TRAINING_SEEDS`, `HELD_OUT_SEEDS`): disjoint ranges; `training_course`
and `held_out_course` refuse a seed from the other range. The built-in `q2` and `q3`
courses are never generated: their hand-placed layouts are not a family draw, and
`tests/test_courses.py` checks that no training course equals or contains them.

Unseen shapes (`UNSEEN_SHAPES`: log, kerb, ruts, ledges): bump shapes the core knows
that no family here ever places, `synthetic` included; Q3 has them, so a model trained
on these courses meets them there first.
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Sequence
from typing import Any

import numpy as np

from safenav.errors import ConfigError
from safenav.sim.scenarios import Bump, Course, SimScenario, StartPose, TerrainSpec

__all__ = [
    "FAMILIES",
    "HELD_OUT_SEEDS",
    "TRAINING_SEEDS",
    "UNSEEN_SHAPES",
    "generate_course",
    "held_out_course",
    "held_out_courses",
    "training_course",
    "training_courses",
]

FAMILIES: tuple[str, ...] = ("unpaved", "rough", "grassland", "profiled_road", "synthetic")
"""The terrain families, in the paper's Table I order (`synthetic` = Simulation)."""

TRAINING_SEEDS = range(0, 1_000_000)
"""Course seeds for training data (cost network, anomaly model, PENN)."""
HELD_OUT_SEEDS = range(1_000_000, 1_001_000)
"""Course seeds for held-out evaluation only; never in any training data."""

_FAMILY_KEY = {name: 7919 * (k + 1) for k, name in enumerate(FAMILIES)}

UNSEEN_SHAPES: frozenset[str] = frozenset({"log", "kerb", "ruts", "ledges"})
"""Bump shapes (of `_core.BUMP_SHAPES`) that no generated course has, training or
held out: Q3's obstacles that no model has seen."""

# Bump shapes with their parameter ranges (uniform), per family. Never one of
# `UNSEEN_SHAPES` (tests/test_courses.py draws every family to check). Sizes overlap across
# families on purpose and reach the large bumps of the evaluation courses.
_Ranges = dict[str, tuple[float, float]]
_SHAPES: dict[str, _Ranges] = {
    "speed_bump": {"height_m": (0.06, 0.18), "length_m": (0.4, 1.2), "width_m": (5.0, 9.0)},
    "gaussian_mound": {"height_m": (0.1, 0.5), "sigma_m": (0.6, 2.0)},
    "ramp": {
        "height_m": (0.1, 0.35),
        "ramp_length_m": (1.0, 3.0),
        "plateau_length_m": (0.5, 2.5),
        "width_m": (4.0, 8.0),
    },
    "pothole": {"depth_m": (0.06, 0.22), "radius_m": (0.4, 1.2)},
    "rock": {"height_m": (0.08, 0.28), "radius_m": (0.25, 0.6)},
    "washboard": {
        "amplitude_m": (0.02, 0.07),
        "wavelength_m": (0.4, 1.0),
        "length_m": (4.0, 12.0),
        "width_m": (4.0, 8.0),
    },
}
# Shapes that span the lane and face along the path.
_ACROSS = ("speed_bump", "ramp", "washboard")


def _family_settings(family: str) -> dict[str, Any]:
    """Per-family distributions: `(low, high)` uniform ranges, shape weights, and the
    scale of bump sizes within the shape ranges (`size` in [0, 1] picks the part of
    each range)."""
    common: dict[str, Any] = {"resolution_m": 0.1}
    table: dict[str, dict[str, Any]] = {
        "unpaved": {
            "length_m": (140.0, 240.0),
            "half_width_m": (5.0, 8.0),
            "min_radius_m": (30.0, 60.0),
            "bank_probability": 0.5,
            "shapes": {"pothole": 3, "gaussian_mound": 2, "washboard": 2, "rock": 1, "ramp": 1},
            "size": (0.0, 0.8),
            "bump_gap_m": (8.0, 22.0),
            "undulation_m": (0.06, 0.2),
            "undulation_wavelength_m": (15.0, 35.0),
            "rough_count": (10, 30),
            "rough_amplitude_m": (0.01, 0.05),
            "num_classes": (2, 5),
            "class_region_m": (8.0, 20.0),
        },
        "rough": {
            "length_m": (140.0, 240.0),
            "half_width_m": (5.0, 9.0),
            "min_radius_m": (22.0, 45.0),
            "bank_probability": 0.8,
            "shapes": {
                "rock": 3,
                "gaussian_mound": 3,
                "ramp": 1,
                "pothole": 2,
                "washboard": 1,
                "speed_bump": 1,
            },
            "size": (0.2, 1.0),
            "bump_gap_m": (6.0, 20.0),
            "undulation_m": (0.1, 0.25),
            "undulation_wavelength_m": (12.0, 30.0),
            "rough_count": (25, 55),
            "rough_amplitude_m": (0.02, 0.08),
            "num_classes": (3, 6),
            "class_region_m": (8.0, 16.0),
        },
        "grassland": {
            "length_m": (140.0, 240.0),
            "half_width_m": (10.0, 18.0),
            "min_radius_m": (30.0, 70.0),
            "bank_probability": 0.0,
            "shapes": {"gaussian_mound": 5, "rock": 1, "pothole": 1},
            "size": (0.0, 0.6),
            "bump_gap_m": (10.0, 30.0),
            "undulation_m": (0.15, 0.35),
            "undulation_wavelength_m": (20.0, 45.0),
            "rough_count": (5, 20),
            "rough_amplitude_m": (0.01, 0.04),
            "num_classes": (2, 4),
            "class_region_m": (12.0, 25.0),
        },
        "profiled_road": {
            "length_m": (150.0, 250.0),
            "half_width_m": (4.0, 6.0),
            "min_radius_m": (40.0, 90.0),
            "bank_probability": 0.9,
            "shapes": {"speed_bump": 4, "ramp": 2, "washboard": 2, "pothole": 2},
            "size": (0.0, 0.9),
            "bump_gap_m": (10.0, 30.0),
            "undulation_m": (0.0, 0.06),
            "undulation_wavelength_m": (20.0, 40.0),
            "rough_count": (0, 6),
            "rough_amplitude_m": (0.005, 0.02),
            "num_classes": (2, 4),
            "class_region_m": (10.0, 25.0),
        },
        "synthetic": {
            "length_m": (120.0, 250.0),
            "half_width_m": (4.0, 15.0),
            "min_radius_m": (22.0, 80.0),
            "bank_probability": 0.5,
            "shapes": {name: 1 for name in _SHAPES},
            "size": (0.0, 1.0),
            "bump_gap_m": (5.0, 30.0),
            "undulation_m": (0.0, 0.3),
            "undulation_wavelength_m": (10.0, 45.0),
            "rough_count": (0, 50),
            "rough_amplitude_m": (0.005, 0.08),
            "num_classes": (1, 6),
            "class_region_m": (6.0, 25.0),
        },
    }
    if family not in table:
        raise ConfigError(f"family: unknown {family!r}; expected one of {', '.join(FAMILIES)}")
    return {**common, **table[family]}


def _centreline(
    rng: np.random.Generator, *, length_m: float, min_radius_m: float
) -> np.ndarray[Any, np.dtype[np.float64]]:
    """`(N, 2)` points 4 m apart from (0, 0), heading +x at the start: the curvature is
    a sum of three sinusoids in arc length, scaled so its peak is `1 / min_radius_m`
    times a draw in [0.3, 1] (some courses nearly straight, some at the limit)."""
    s = np.arange(0.0, length_m + 1e-9, 1.0)
    curvature = np.zeros_like(s)
    for _ in range(3):
        wavelength = rng.uniform(40.0, 160.0)
        phase = rng.uniform(0, 2 * math.pi)
        curvature += rng.normal() * np.sin(2 * math.pi * s / wavelength + phase)
    # The first 15 m straight: the car starts from rest along +x.
    curvature *= np.clip((s - 10.0) / 10.0, 0.0, 1.0)
    peak = float(np.abs(curvature).max())
    if peak > 0:
        curvature *= rng.uniform(0.3, 1.0) / (min_radius_m * peak)
    heading = np.concatenate([[0.0], np.cumsum(curvature[:-1])])  # ds = 1 m
    xy = np.stack([np.cumsum(np.cos(heading)), np.cumsum(np.sin(heading))], axis=1)
    xy = np.concatenate([[[0.0, 0.0]], xy[:-1]])
    result: np.ndarray[Any, np.dtype[np.float64]] = xy[::4]
    return result


def _bumps(
    rng: np.random.Generator,
    settings: dict[str, Any],
    line: np.ndarray[Any, np.dtype[np.float64]],
    half_width_m: float,
) -> tuple[Bump, ...]:
    seg = np.diff(line, axis=0)
    arc = np.concatenate([[0.0], np.cumsum(np.hypot(*seg.T))])
    names = list(settings["shapes"])
    weights = np.asarray([settings["shapes"][n] for n in names], np.float64)
    weights /= weights.sum()
    size_lo, size_hi = settings["size"]
    bumps: list[Bump] = []
    s = rng.uniform(15.0, 25.0)
    while s < arc[-1] - 10.0:
        shape = str(rng.choice(names, p=weights))
        ranges = _SHAPES[shape]
        size = rng.uniform(size_lo, size_hi)
        params: dict[str, float] = {}
        for key, (low, high) in ranges.items():
            # Heights, depths and amplitudes follow the family's size draw; the rest
            # is uniform over the shape's range.
            if key in ("height_m", "depth_m", "amplitude_m"):
                value = low + (high - low) * float(np.clip(size + rng.normal(0, 0.1), 0, 1))
            else:
                value = rng.uniform(low, high)
            params[key] = round(float(value), 4)
        if "width_m" in params:
            params["width_m"] = round(min(params["width_m"], 2 * half_width_m), 4)
        x = float(np.interp(s, arc, line[:, 0]))
        y = float(np.interp(s, arc, line[:, 1]))
        k = min(int(np.searchsorted(arc, s)), len(seg)) - 1
        tangent = math.atan2(seg[max(k, 0), 1], seg[max(k, 0), 0])
        if shape in _ACROSS:
            offset = rng.uniform(-0.3, 0.3) * half_width_m
            yaw = tangent + rng.normal(0.0, 0.15)
        else:
            offset = rng.uniform(-0.85, 0.85) * half_width_m
            yaw = rng.uniform(-math.pi, math.pi)
        centre = (x - offset * math.sin(tangent), y + offset * math.cos(tangent))
        bumps.append(
            Bump(
                shape=shape,
                center_xy_m=(round(centre[0], 4), round(centre[1], 4)),
                yaw_rad=round(float(yaw), 4),
                params=params,
            )
        )
        s += rng.uniform(*settings["bump_gap_m"])
    return tuple(bumps)


def generate_course(family: str, *, seed: int) -> SimScenario:
    """The course of `family` for `seed` (module docs); the same `(family, seed)` gives
    the same scenario, terrain seed included. Any non-negative seed is accepted here:
    use `training_course` / `held_out_course` to stay in the split's ranges.

    Raises:
        ConfigError: an unknown family or a negative seed.
    """
    settings = _family_settings(family)
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
        raise ConfigError(f"seed: expected an integer >= 0, got {seed!r}")
    rng = np.random.default_rng([_FAMILY_KEY[family], int(seed)])
    uniform = rng.uniform
    half_width = round(float(uniform(*settings["half_width_m"])), 3)
    line = _centreline(
        rng,
        length_m=float(uniform(*settings["length_m"])),
        min_radius_m=float(uniform(*settings["min_radius_m"])),
    )
    banks = bool(rng.uniform() < settings["bank_probability"])
    bank_width = round(float(uniform(1.5, 3.0)), 3) if banks else None
    bank_height = round(float(uniform(1.5, 3.0)), 3)
    margin = half_width + (bank_width or 0.0) + 8.0
    low = line.min(axis=0) - margin
    high = line.max(axis=0) + margin
    resolution = float(settings["resolution_m"])
    size = np.ceil((high - low) / 2.0) * 2.0  # whole metres, a whole number of cells
    bumps = _bumps(rng, settings, line, half_width)
    rough_count = int(rng.integers(settings["rough_count"][0], settings["rough_count"][1] + 1))
    amp_lo, amp_hi = settings["rough_amplitude_m"]
    rough = (
        {
            "count": rough_count,
            "amplitude_range_m": [amp_lo, float(uniform(0.5 * (amp_lo + amp_hi), amp_hi))],
            "wavelength_range_m": [0.4, float(uniform(1.0, 2.5))],
            "radius_range_m": [1.5, float(uniform(3.0, 7.0))],
        }
        if rough_count > 0
        else None
    )
    lo_classes, hi_classes = settings["num_classes"]
    terrain = TerrainSpec(
        size_xy_m=(float(size[0]), float(size[1])),
        resolution_m=resolution,
        origin_xy_m=(float(low[0]), float(low[1])),
        undulation_amplitude_m=round(float(uniform(*settings["undulation_m"])), 4),
        undulation_wavelength_m=round(float(uniform(*settings["undulation_wavelength_m"])), 3),
        slope_xy=(0.0, 0.0),
        bumps=bumps,
        rough_patches=rough,
        bank=None if banks else {"width_m": 4.0, "height_m": 3.0},
        family=family,
        num_classes=int(rng.integers(lo_classes, hi_classes + 1)),
        class_region_size_m=round(float(uniform(*settings["class_region_m"])), 3),
    )
    points = tuple((round(float(x), 4), round(float(y), 4)) for x, y in line)
    course = Course(
        centreline_xy_m=points,
        half_width_m=half_width,
        goal_xy_m=points[-2],
        goal_radius_m=3.0,
        bank_width_m=bank_width,
        bank_height_m=bank_height,
    )
    heading = math.atan2(points[1][1] - points[0][1], points[1][0] - points[0][0])
    length = float(np.hypot(*np.diff(line, axis=0).T).sum())
    return SimScenario(
        name=f"{family}-{int(seed):07d}",
        description=f"generated {family} course, seed {int(seed)} ({length:.0f} m)",
        terrain=terrain,
        course=course,
        start=StartPose(xy_m=(2.0 * math.cos(heading), 2.0 * math.sin(heading)), yaw_rad=heading),
        terrain_seed=int(rng.integers(0, 2**31 - 1)),
        # Long enough to finish at 2 m/s.
        max_episode_secs=round(length / 2.0 + 20.0, 1),
    )


def _check_seed(seed: int, seeds: range, what: str) -> None:
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed not in seeds:
        raise ConfigError(
            f"seed: {seed!r} is not a {what} seed (range {seeds.start}..{seeds.stop - 1})"
        )


def training_course(family: str, *, seed: int) -> SimScenario:
    """`generate_course` for a seed in `TRAINING_SEEDS` (ConfigError otherwise)."""
    _check_seed(seed, TRAINING_SEEDS, "training")
    return generate_course(family, seed=seed)


def held_out_course(family: str, *, seed: int) -> SimScenario:
    """`generate_course` for a seed in `HELD_OUT_SEEDS` (ConfigError otherwise)."""
    _check_seed(seed, HELD_OUT_SEEDS, "held-out")
    return generate_course(family, seed=seed)


def _courses(
    num_per_family: int, first: int, seeds: range, families: Sequence[str]
) -> Iterator[SimScenario]:
    if num_per_family < 0:
        raise ConfigError(f"num_per_family: must be >= 0, got {num_per_family}")
    for index in range(num_per_family):
        for family in families:
            seed = seeds.start + first + index
            _check_seed(seed, seeds, "training" if seeds == TRAINING_SEEDS else "held-out")
            yield generate_course(family, seed=seed)


def training_courses(
    num_per_family: int, *, first_index: int = 0, families: Sequence[str] = FAMILIES
) -> Iterator[SimScenario]:
    """`num_per_family` training courses of each family, interleaved by family (the
    seeds `TRAINING_SEEDS[first_index:first_index + num_per_family]`)."""
    return _courses(num_per_family, first_index, TRAINING_SEEDS, families)


def held_out_courses(
    num_per_family: int, *, first_index: int = 0, families: Sequence[str] = FAMILIES
) -> Iterator[SimScenario]:
    """As `training_courses`, from `HELD_OUT_SEEDS`."""
    return _courses(num_per_family, first_index, HELD_OUT_SEEDS, families)
