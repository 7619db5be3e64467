"""Scenario files, read in the Rust core: every shipped TOML (`tests/data/scenarios/`)
loads, round-trips through its dict form and generates the terrain it generated
before scenario TOML moved from Python into the core (heights recorded at a grid of
points by `tests/scenario_heights.py`, with the built-ins and one generated course per
family); malformed files raise `ConfigError` naming the file, the key path and the
line; the dataclasses read their fields and defaults from the core."""

from __future__ import annotations

import dataclasses
import json
import time
from pathlib import Path

import numpy as np
import pytest

import safenav
from safenav import _core
from safenav.sim.scenarios import (
    Bump,
    Course,
    SimScenario,
    StartPose,
    TerrainSpec,
    get_scenario,
    load_scenario,
)
from scenario_heights import RECORD, SCENARIO_FILES, heights, scenarios

RECORDED: dict[str, list[float]] = json.loads(RECORD.read_text())


@pytest.fixture(scope="module")
def current() -> dict[str, SimScenario]:
    return scenarios()


def test_every_shipped_file_and_built_in_was_recorded(current: dict[str, SimScenario]) -> None:
    assert len(SCENARIO_FILES) >= 4
    assert set(current) == set(RECORDED)


@pytest.mark.parametrize("name", sorted(RECORDED))
def test_terrain_heights_are_those_recorded_before_the_change(
    current: dict[str, SimScenario], name: str
) -> None:
    np.testing.assert_array_equal(np.float32(heights(current[name])), np.float32(RECORDED[name]))


@pytest.mark.parametrize("path", SCENARIO_FILES, ids=lambda p: p.name)
def test_every_shipped_file_round_trips_through_its_dict_form(path: Path) -> None:
    scenario = load_scenario(path)
    data = scenario.to_dict()
    assert json.loads(json.dumps(data)) == data
    assert SimScenario.from_dict(data) == scenario
    assert SimScenario.from_dict(json.loads(json.dumps(data))).to_dict() == data


def test_the_every_key_file_loads_every_key() -> None:
    s = load_scenario(Path(__file__).parent / "data" / "scenarios" / "every_key.toml")
    assert (s.name, s.terrain_seed, s.laps, s.max_episode_secs) == ("every_key", 3, 1, 60.0)
    assert s.terrain.family == "rough" and s.terrain.num_classes == 2
    assert s.terrain.origin_xy_m == (-10.0, -20.0) and s.terrain.slope_xy == (0.01, 0.0)
    assert s.terrain.bank == {"width_m": 3.0, "height_m": 4.0}
    assert s.terrain.rough_patches is not None and s.terrain.rough_patches["count"] == 30
    assert [b.shape for b in s.terrain.bumps] == ["speed_bump", "ledges", "rock"]
    assert s.terrain.bumps[1] == Bump(
        "ledges",
        (60.0, 2.0),
        0.3,
        {"num_steps": 3, "step_height_m": 0.05, "step_length_m": 1.0, "width_m": 6.0},
    )
    assert s.terrain.classes is not None
    assert s.terrain.classes[1] == {
        **safenav.sim.scenarios.IDEAL_CLASS,
        "grip": 0.6,
        "micro_roughness_m": 0.01,
    }
    assert s.course.bank_width_m == 2.0 and s.course.goal == (180.0, 0.0)
    # Overrides keep the fields that differ from the car's defaults (1800 kg is one).
    assert s.vehicle == {}
    heavy = load_scenario(Path(__file__).parent / "data" / "scenarios" / "rock_course.toml")
    assert heavy.vehicle == {"mass_kg": 1500.0}
    corridor = s.terrain_dict()["corridor"]
    assert corridor["bank_width_m"] == 2.0 and corridor["half_width_m"] == 15.0


def test_the_dataclasses_read_their_fields_and_defaults_from_the_core() -> None:
    d = _core.default_scenario()
    assert [f.name for f in dataclasses.fields(TerrainSpec)] == list(d["terrain"])
    assert [f.name for f in dataclasses.fields(Course)] == list(d["course"])
    assert [f.name for f in dataclasses.fields(StartPose)] == list(d["start"])
    assert {f.name for f in dataclasses.fields(SimScenario)} == set(d)
    assert TerrainSpec().to_dict() == d["terrain"]
    assert Course(centreline_xy_m=()).to_dict() == d["course"]
    assert StartPose().to_dict() == d["start"]
    # One definition: the core's 100 m x 100 m plane (Python once said 100 m x 40 m).
    assert TerrainSpec().size_xy_m == (100.0, 100.0)
    line = ((0.0, 0.0), (10.0, 0.0))
    s = SimScenario(name="defaults", terrain=TerrainSpec(), course=Course(centreline_xy_m=line))
    assert {k: v for k, v in s.to_dict().items() if k not in ("terrain", "course", "start")} == {
        k: v for k, v in d.items() if k not in ("terrain", "course", "start", "name")
    } | {"name": "defaults"}
    # The raw dict path has the same defaults: the map is centred on the origin.
    terrain = _core.Terrain({}, seed=0)
    assert terrain.origin_xy_m == (-50.0, -50.0) and terrain.grid_shape_xy == (501, 501)


def test_a_builtin_is_its_own_file_form() -> None:
    q3 = get_scenario("q3")
    assert SimScenario.from_dict(q3.to_dict()) == q3
    assert q3.course.bank_width_m == 2.0 and q3.laps == 3


BASE = """name = "probe"
terrain_seed = 1
[terrain]
size_xy_m = [40.0, 20.0]
{terrain}
[course]
centreline_xy_m = {centreline}
"""


def _load(tmp_path: Path, terrain: str = "", centreline: str = "[[0.0, 0.0], [30.0, 0.0]]") -> None:
    path = tmp_path / "probe.toml"
    path.write_text(BASE.format(terrain=terrain, centreline=centreline))
    load_scenario(path)


BUMPS = """
[[terrain.bumps]]
shape = "rock"
center_xy_m = [5.0, 0.0]
height_m = 0.2
radius_m = 0.4
[[terrain.bumps]]
shape = "rock"
center_xy_m = [10.0, 0.0]
height_m = 0.2
radius_m = 0.4
[[terrain.bumps]]
shape = "rock"
center_xy_m = [15.0, 0.0]
height_m = "x"
radius_m = 0.4
"""


@pytest.mark.parametrize(
    ("terrain", "centreline", "message"),
    [
        (
            BUMPS,
            None,
            'probe.toml: terrain.bumps[2].height_m: invalid type: string "x", expected f32'
            " (line 19)",
        ),
        (
            "bumps = 5",
            None,
            "probe.toml: terrain.bumps: invalid type: integer `5`, expected a sequence",
        ),
        (
            "bumps = [5]",
            None,
            "probe.toml: terrain.bumps[0]: invalid type: integer `5`, expected a bump",
        ),
        ("classes = 5", None, "probe.toml: terrain.classes: invalid type: integer `5`"),
        ('bank = "x"', None, 'probe.toml: terrain.bank: invalid type: string "x"'),
        ("spped = 1", None, "probe.toml: terrain.spped: unknown field `spped`, expected one of"),
        ("", "[]", "probe.toml: course.centreline_xy_m: needs at least 2 points, got 0"),
        ("", "5", "probe.toml: course.centreline_xy_m: invalid type: integer `5`"),
        (
            "[terrain.rough_patches]\ncount = 1000000",
            None,
            "probe.toml: terrain.rough_patches.count: ",
        ),
        ('family = "mud"', None, "probe.toml: terrain.family: unknown variant `mud`"),
        ("x = ", None, "probe.toml: not valid TOML: "),
    ],
)
def test_malformed_files_name_the_file_the_key_and_the_line(
    tmp_path: Path, terrain: str, centreline: str | None, message: str
) -> None:
    begin = time.perf_counter()
    with pytest.raises(safenav.ConfigError) as caught:
        _load(tmp_path, terrain, centreline or "[[0.0, 0.0], [30.0, 0.0]]")
    assert time.perf_counter() - begin < 5.0
    assert message in str(caught.value), str(caught.value)
    assert str(tmp_path) in str(caught.value)


def test_values_out_of_range_are_invalid_values_naming_the_key(tmp_path: Path) -> None:
    with pytest.raises(safenav.InvalidValueError, match=r"probe\.toml: terrain\.resolution_m"):
        _load(tmp_path, "resolution_m = 0.0")
    with pytest.raises(
        safenav.InvalidValueError, match=r"probe\.toml: terrain\.bumps\[0\]: bump\.radius_m"
    ):
        _load(tmp_path, BUMPS.replace('"x"', "0.2").replace("radius_m = 0.4", "radius_m = -1.0", 1))
