"""Terrain heights of the shipped scenario TOMLs (`tests/data/scenarios/`), the
built-ins and one generated course per family at a grid of points: recorded before
scenario TOML moved into the Rust core (`python tests/scenario_heights.py` writes
`tests/data/scenario_heights.json`), compared by `tests/test_scenario_files.py`."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from safenav import _core
from safenav.sim.courses import FAMILIES, generate_course
from safenav.sim.scenarios import SCENARIO_NAMES, SimScenario, get_scenario, load_scenario

DATA = Path(__file__).parent / "data"
SCENARIO_FILES = sorted((DATA / "scenarios").glob("*.toml"))
RECORD = DATA / "scenario_heights.json"


def scenarios() -> dict[str, SimScenario]:
    out = {f"file:{p.name}": load_scenario(p) for p in SCENARIO_FILES}
    out.update({f"builtin:{name}": get_scenario(name) for name in SCENARIO_NAMES})
    out.update({f"generated:{family}": generate_course(family, seed=0) for family in FAMILIES})
    return out


def heights(scenario: SimScenario) -> list[float]:
    """Heights at 24 x 12 points spread over the map (its edges inset by 1 %)."""
    terrain = _core.Terrain(scenario.terrain_dict(), seed=scenario.terrain_seed or 0)
    (x0, y0), (nx, ny) = terrain.origin_xy_m, terrain.grid_shape_xy
    res = terrain.resolution_m
    xs = x0 + (nx - 1) * res * np.linspace(0.01, 0.99, 24)
    ys = y0 + (ny - 1) * res * np.linspace(0.01, 0.99, 12)
    points = np.stack(np.meshgrid(xs, ys), axis=-1).reshape(-1, 2).astype(np.float32)
    return [float(h) for h in terrain.height_at(points)]


if __name__ == "__main__":
    record = {name: heights(s) for name, s in scenarios().items()}
    lines = [f"{json.dumps(name)}: {json.dumps(values)}" for name, values in record.items()]
    RECORD.write_text("{\n" + ",\n".join(lines) + "\n}\n")
    print(f"wrote {RECORD}: {len(record)} scenarios")
