"""Shared fixtures: small, seeded scenes for the controller and navigation tests."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import safenav
from fuzzing import profile


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    """Every hypothesis fuzz test is in the `fuzz` tier (`pytest -m fuzz`)."""
    for item in items:
        if item.name.startswith("test_fuzz"):
            item.add_marker(pytest.mark.fuzz)


def pytest_report_header() -> str:
    return f"safenav fuzz profile: {profile()} (SAFENAV_FUZZ=short|long)"


@pytest.fixture
def flat_costmap() -> safenav.Costmap:
    """A 40 m x 20 m map at 0.2 m with mild random `stable` cost and no track."""
    rng = np.random.default_rng(3)
    stable = rng.uniform(0.0, 0.2, size=(100, 200)).astype(np.float32)
    return safenav.Costmap({"stable": stable}, resolution_m=0.2, origin_m=(-5.0, -10.0))


@pytest.fixture
def straight_path() -> np.ndarray:
    return np.stack([np.linspace(0, 30, 61), np.zeros(61)], axis=1).astype(np.float32)


SHORT_COURSE = """
name = "short_bumpy_straight"
description = "A 45 m straight between banks with rough patches and two bumps (tests only)."
terrain_seed = 11
max_episode_secs = 25.0

[terrain]
size_xy_m = [80.0, 30.0]
origin_xy_m = [-15.0, -15.0]
undulation_amplitude_m = 0.05
undulation_wavelength_m = 20.0

[terrain.rough_patches]
count = 6
amplitude_range_m = [0.02, 0.05]
wavelength_range_m = [0.5, 1.5]
radius_range_m = [1.5, 3.0]

[[terrain.bumps]]
shape = "speed_bump"
center_xy_m = [18.0, 1.5]
yaw_rad = 0.0
height_m = 0.1
length_m = 0.8
width_m = 3.0

[course]
centreline_xy_m = [[-5.0, 0.0], [55.0, 0.0]]
half_width_m = 6.0
goal_xy_m = [45.0, 0.0]
goal_radius_m = 3.0
bank_width_m = 2.0
bank_height_m = 2.0

[start]
xy_m = [0.0, 0.0]
yaw_rad = 0.0
speed_mps = 0.0
"""


@pytest.fixture(scope="module")
def short_course(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("course") / "short.toml"
    path.write_text(SHORT_COURSE)
    return path
