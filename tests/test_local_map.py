"""The rolling local map against a per-cell reference written as plain scalar code."""

from __future__ import annotations

import math

import numpy as np
import pytest

from safenav import Costmap
from safenav.errors import ConfigError, ShapeError
from safenav.navigation import LocalMap, LocalMapConfig

RES = 0.2


class ReferenceMap:
    """The module docs' rules, one world cell at a time, in float64 dicts."""

    def __init__(self, config: LocalMapConfig) -> None:
        self.c = config
        self.cells: dict[tuple[int, int], list[float]] = {}  # (col, row) -> [mu, var, track]

    def fuse(
        self, costmap: Costmap, observed: np.ndarray, track_observed: np.ndarray | None = None
    ) -> None:
        x0, y0 = costmap.origin_m
        col0, row0 = round(x0 / RES), round(y0 / RES)
        stable = costmap.layer("stable")
        std = costmap.layer("stable_std") if "stable_std" in costmap.layer_names else None
        track = costmap.layer("track")
        for r in range(costmap.shape[0]):
            for c in range(costmap.shape[1]):
                if not observed[r, c]:
                    continue
                s = self.c.default_std if std is None else float(std[r, c])
                vm = max(s, self.c.min_std) ** 2
                mm, tm = float(stable[r, c]), float(track[r, c])
                track_seen = track_observed is None or track_observed[r, c]
                key = (col0 + c, row0 + r)
                if key not in self.cells:
                    self.cells[key] = [mm, vm, tm if track_seen else 0.0]
                    continue
                mu, v, t = self.cells[key]
                new_t = tm if tm >= t else t + self.c.track_decay * (tm - t)
                new_t = new_t if track_seen else t
                self.cells[key] = [(vm * mu + v * mm) / (v + vm), v * vm / (v + vm), new_t]

    def advance(self, dt: float) -> None:
        for cell in self.cells.values():
            cell[1] += self.c.std_growth_per_sec**2 * dt

    def read(self, origin_m: tuple[float, float], shape: tuple[int, int]) -> dict[str, np.ndarray]:
        col0, row0 = round(origin_m[0] / RES), round(origin_m[1] / RES)
        out = {
            "stable": np.full(shape, self.c.prior_mean),
            "stable_std": np.full(shape, self.c.prior_std),
            "track": np.zeros(shape),
        }
        for (col, row), (mu, v, t) in self.cells.items():
            r, c = row - row0, col - col0
            if 0 <= r < shape[0] and 0 <= c < shape[1]:
                out["stable"][r, c], out["stable_std"][r, c], out["track"][r, c] = (
                    mu,
                    math.sqrt(v),
                    t,
                )
        return out


def random_prediction(
    rng: np.random.Generator, *, near_xy: tuple[float, float], with_std: bool = True
) -> tuple[Costmap, np.ndarray]:
    rows, cols = rng.integers(5, 40, 2)
    col0 = round(near_xy[0] / RES) + int(rng.integers(-30, 10))
    row0 = round(near_xy[1] / RES) + int(rng.integers(-30, 10))
    layers = {
        "stable": rng.uniform(0, 1, (rows, cols)),
        "track": (rng.uniform(0, 1, (rows, cols)) ** 4),
    }
    if with_std:
        layers["stable_std"] = rng.uniform(0.0, 0.4, (rows, cols))
    costmap = Costmap(layers, resolution_m=RES, origin_m=(col0 * RES, row0 * RES))
    return costmap, rng.uniform(0, 1, (rows, cols)) < 0.8


def test_fusion_matches_the_per_cell_reference_over_a_drive() -> None:
    """Random predictions with and without std, `track` scored on all or part of the
    observed cells, time passing and the vehicle moving far enough to recentre the map
    several times: every cell equals the reference."""
    config = LocalMapConfig(size_m=16.0, recentre_m=3.0)
    ours, ref = LocalMap(config), ReferenceMap(config)
    rng = np.random.default_rng(0)
    xy = np.array([0.3, -0.1])
    moved = set()
    for step in range(60):
        xy = xy + np.array([0.7, 0.25])
        ours.follow(xy)
        moved.add(ours.origin_m)
        ours.advance(0.1)
        ref.advance(0.1)
        costmap, observed = random_prediction(rng, near_xy=tuple(xy), with_std=step % 3 != 0)
        # Every other step, `track` is scored on a random part of the observed cells.
        track_observed = None if step % 2 else observed & (rng.random(observed.shape) < 0.6)
        ours.fuse(costmap, observed=observed, track_observed=track_observed)
        ref.fuse(costmap, observed, track_observed)
        # Cells that left the map are forgotten by ours: drop them from the reference.
        col0, row0 = round(ours.origin_m[0] / RES), round(ours.origin_m[1] / RES)
        n = config.cells
        ref.cells = {
            k: v
            for k, v in ref.cells.items()
            if col0 <= k[0] < col0 + n and row0 <= k[1] < row0 + n
        }
        want = ref.read(ours.origin_m, ours.shape)
        got = ours.layers()
        for name in ("stable", "stable_std", "track"):
            np.testing.assert_allclose(got[name], want[name], rtol=2e-5, atol=2e-6, err_msg=name)
    assert len(moved) >= 4, "the drive should have recentred the map"


def test_unknown_cells_read_the_prior_and_observed_ones_do_not() -> None:
    config = LocalMapConfig(size_m=8.0, recentre_m=2.0)
    local = LocalMap(config)
    local.follow((0.0, 0.0))
    layers = local.layers()
    assert (layers["stable"] == config.prior_mean).all()
    assert (layers["stable_std"] == config.prior_std).all()
    assert (layers["track"] == 0).all()
    wall = Costmap(
        {"stable": np.ones((2, 3)), "track": np.ones((2, 3))}, resolution_m=RES, origin_m=(0, 0)
    )
    assert local.fuse(wall) == 6
    costmap = local.costmap()
    assert costmap.sample([[0.3, 0.1]])[0].tolist() == pytest.approx([1.0, 0.15, 1.0])
    # A cell the next prediction misses (observed False) keeps its track.
    assert local.fuse(wall, observed=np.zeros((2, 3), bool)) == 0
    assert local.layers()["track"].max() == 1.0


def test_one_sweep_that_misses_an_obstacle_does_not_clear_it() -> None:
    local = LocalMap(LocalMapConfig(size_m=8.0, recentre_m=2.0, track_decay=0.3))
    local.follow((0.0, 0.0))

    def one(track: float) -> Costmap:
        return Costmap(
            {"stable": [[0.2]], "stable_std": [[0.1]], "track": [[track]]},
            resolution_m=RES,
            origin_m=(0.0, 0.0),
        )

    local.fuse(one(1.0))
    local.fuse(one(0.0))
    row, col = 20, 20
    assert local.layers()["track"][row, col] == pytest.approx(0.7)
    for _ in range(12):
        local.fuse(one(0.0))
    assert local.layers()["track"][row, col] < 0.02
    local.fuse(one(0.9))
    assert local.layers()["track"][row, col] == pytest.approx(0.9)


def test_stale_cells_lose_confidence() -> None:
    config = LocalMapConfig(size_m=8.0, recentre_m=2.0, std_growth_per_sec=0.1)
    local = LocalMap(config)
    local.follow((0.0, 0.0))
    local.fuse(
        Costmap({"stable": [[0.2]], "stable_std": [[0.1]], "track": [[0.0]]}, resolution_m=RES)
    )
    local.advance(3.0)
    assert local.layers()["stable_std"][20, 20] == pytest.approx(math.sqrt(0.01 + 0.03), rel=1e-5)


def test_bad_predictions_raise() -> None:
    local = LocalMap(LocalMapConfig(size_m=8.0, recentre_m=2.0))
    costmap = Costmap({"stable": [[0.2]], "track": [[0.0]]}, resolution_m=RES)
    with pytest.raises(ConfigError, match="follow"):
        local.fuse(costmap)
    local.follow((0.0, 0.0))
    with pytest.raises(ConfigError, match="resolution"):
        local.fuse(Costmap({"stable": [[0.2]], "track": [[0.0]]}, resolution_m=0.5))
    with pytest.raises(ConfigError, match="whole cell"):
        local.fuse(
            Costmap({"stable": [[0.2]], "track": [[0]]}, resolution_m=RES, origin_m=(0.1, 0))
        )
    with pytest.raises(ConfigError, match="track"):
        local.fuse(Costmap({"stable": [[0.2]]}, resolution_m=RES))
    with pytest.raises(ShapeError, match="observed"):
        local.fuse(costmap, observed=np.ones((2, 2), bool))
    with pytest.raises(ConfigError, match="recentre_m"):
        LocalMapConfig(size_m=8.0, recentre_m=5.0)
    with pytest.raises(ConfigError, match="size_m"):
        LocalMapConfig(size_m=float("nan"))
