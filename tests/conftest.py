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


@pytest.fixture(scope="module")
def short_course() -> Path:
    """A 45 m straight between banks with rough patches and two bumps (a shipped file,
    `tests/data/scenarios/`, so `tests/test_scenario_files.py` checks it too)."""
    return Path(__file__).parent / "data" / "scenarios" / "short_bumpy_straight.toml"
