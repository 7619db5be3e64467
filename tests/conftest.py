"""Shared fixtures: small, seeded scenes for the controller tests."""

from __future__ import annotations

import numpy as np
import pytest

import safenav


@pytest.fixture
def flat_costmap() -> safenav.Costmap:
    """A 40 m x 20 m map at 0.2 m with mild random `stable` cost and no track."""
    rng = np.random.default_rng(3)
    stable = rng.uniform(0.0, 0.2, size=(100, 200)).astype(np.float32)
    return safenav.Costmap({"stable": stable}, resolution_m=0.2, origin_m=(-5.0, -10.0))


@pytest.fixture
def straight_path() -> np.ndarray:
    return np.stack([np.linspace(0, 30, 61), np.zeros(61)], axis=1).astype(np.float32)
