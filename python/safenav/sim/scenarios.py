"""Simulator scenarios: a terrain spec, a course (reference path, corridor, goal), a
start pose and optional vehicle overrides, as frozen dataclasses that load from TOML.

Built-ins (`SCENARIO_NAMES`, defined once in the Rust core's `safenav_sim::scenario`
and converted here): `flat` (tests), `open_ground` (dynamics data collection), `q2`
(the paper's Q2 course: an S-shaped off-road track between banks with large bumps and
random rough patterns from a start to a goal) and `q3` (a stadium loop with several
bump types met on every lap, driven over three laps; its log, kerb, ruts and ledges
are shapes no training course has, `safenav.sim.courses.UNSEEN_SHAPES`).

TOML layout (every key optional unless marked; units in the names)::

    name = "my_course"                 # required
    description = "..."
    terrain_seed = 3                   # default 0; -1 for a fresh terrain per episode seed
    max_episode_secs = 60.0
    laps = 1                           # the reference path repeats a closed centreline

    [terrain]                          # defaults: a 100 m x 100 m flat plane
    size_xy_m = [200.0, 40.0]
    resolution_m = 0.2                 # > 0
    origin_xy_m = [-10.0, -20.0]       # world xy of grid node (0, 0); omit to centre
    undulation_amplitude_m = 0.1
    undulation_wavelength_m = 25.0
    slope_xy = [0.0, 0.0]              # dz/dx, dz/dy
    family = "rough"                   # unpaved | rough | grassland | profiled_road | synthetic
    num_classes = 1
    class_region_size_m = 12.0
    [terrain.rough_patches]            # random rough patches
    count = 30
    amplitude_range_m = [0.02, 0.07]
    wavelength_range_m = [0.4, 2.0]
    radius_range_m = [2.0, 6.0]
    [terrain.bank]                     # steep banks along the map edges
    width_m = 3.0
    height_m = 4.0
    [[terrain.bumps]]                  # shape: speed_bump | gaussian_mound | ramp |
    shape = "speed_bump"               #   pothole | rock | washboard | log | kerb |
    center_xy_m = [20.0, 0.0]          #   ruts | ledges; the remaining keys are the
                                       #   shape's parameters (the Rust BumpShape's)
    yaw_rad = 0.0
    height_m = 0.12
    length_m = 0.8
    width_m = 6.0
    [[terrain.classes]]                # explicit class properties (num_classes of them;
                                       #   omit to draw them from the family)
    grip = 1.0
    side_friction_stiffness = 1.0
    micro_roughness_m = 0.0
    micro_wavelength_m = 0.5
    compliance = 0.0
    reflectivity = 0.3

    [course]
    centreline_xy_m = [[-5.0, 0.0], [185.0, 0.0]]   # required, >= 2 points
    half_width_m = 15.0                # leaving the corridor ends the episode
    goal_xy_m = [180.0, 0.0]           # default: the centreline's last point
    goal_radius_m = 3.0
    goal_min_travel_m = 0.0            # the goal counts only after driving this far
    bank_width_m = 2.0                 # banks following the corridor's edges (omit: none)
    bank_height_m = 3.0

    [start]
    xy_m = [0.0, 0.0]
    yaw_rad = 0.0
    speed_mps = 0.0

    [vehicle]                          # overrides of the car's parameters
    mass_kg = 1800.0

The layout is the Rust core's `safenav_sim::scenario::ScenarioSpec` (its serde form;
defaults and checks live there once): the core reads the TOML (`_core.load_scenario`)
and dicts (`_core.spec_from_dict`), and the dataclasses here read their defaults and
fields from it (`_core.default_scenario()`). Bad TOML, an unknown key or a wrong type
raise `ConfigError` naming the file, the key path and the line (`s.toml:
terrain.bumps[2].height_m: invalid type: string "x", expected f32 (line 14)`); bad
values (`resolution_m = 0`, `mass_kg = -1`) raise `InvalidValueError` naming the key.
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from safenav import _core
from safenav._conv import FloatArray
from safenav.errors import ConfigError

__all__ = [
    "IDEAL_CLASS",
    "SCENARIO_NAMES",
    "Bump",
    "Course",
    "SimScenario",
    "StartPose",
    "TerrainSpec",
    "get_scenario",
    "load_scenario",
]

IDEAL_CLASS: Mapping[str, float] = _core.ideal_class()
"""A rigid, grippy, smooth terrain class (the flat plane's; `ClassProperties::ideal()`
in the Rust core)."""

# The defaults live in the Rust core (`ScenarioSpec`, `TerrainSpec`, `CourseSpec`,
# `StartPose`); read them once.
_DEFAULTS = _core.default_scenario()
_TERRAIN = _DEFAULTS["terrain"]
_COURSE = _DEFAULTS["course"]
_START = _DEFAULTS["start"]


def _pair(value: Sequence[float]) -> tuple[float, float]:
    """A canonical `[a, b]` from the core as a tuple."""
    return (value[0], value[1])


def _maybe_pair(value: Sequence[float] | None) -> tuple[float, float] | None:
    return None if value is None else _pair(value)


def _plain(value: Any) -> Any:
    """A tuple as a list (the dict form is JSON-able); anything else as given, so the
    core names what is wrong with it."""
    return [_plain(v) for v in value] if isinstance(value, tuple | list) else value


@dataclass(frozen=True)
class Bump:
    """One bump: `shape` (see `_core.BUMP_SHAPES`), its centre, the yaw of its local x
    axis, and the shape's parameters (e.g. `height_m`, `length_m`, `width_m`)."""

    shape: str
    center_xy_m: tuple[float, float]
    yaw_rad: float = 0.0
    params: Mapping[str, float] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        return {
            "shape": self.shape,
            "center_xy_m": _plain(self.center_xy_m),
            "yaw_rad": self.yaw_rad,
            **dict(self.params),
        }

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> Bump:
        """Checked in the core (`ConfigError` / `InvalidValueError` naming the key)."""
        return cls._from_core(_core.spec_from_dict("bump", data))

    @classmethod
    def _from_core(cls, data: Mapping[str, Any]) -> Bump:
        params = {k: v for k, v in data.items() if k not in ("shape", "center_xy_m", "yaw_rad")}
        return cls(data["shape"], _pair(data["center_xy_m"]), data["yaw_rad"], params)


@dataclass(frozen=True)
class TerrainSpec:
    """The terrain generator's input (see the module docs for every key; the defaults
    are the core's `TerrainSpec::default()`). `rough_patches` and `bank` are dicts of
    their keys or None; `classes` overrides the family's draws."""

    size_xy_m: tuple[float, float] = _pair(_TERRAIN["size_xy_m"])
    resolution_m: float = _TERRAIN["resolution_m"]
    origin_xy_m: tuple[float, float] | None = _maybe_pair(_TERRAIN["origin_xy_m"])
    undulation_amplitude_m: float = _TERRAIN["undulation_amplitude_m"]
    undulation_wavelength_m: float = _TERRAIN["undulation_wavelength_m"]
    slope_xy: tuple[float, float] = _pair(_TERRAIN["slope_xy"])
    bumps: tuple[Bump, ...] = ()
    rough_patches: Mapping[str, Any] | None = _TERRAIN["rough_patches"]
    # None in the core too (tests/test_scenario_files.py compares every default).
    bank: Mapping[str, float] | None = None
    family: str = _TERRAIN["family"]
    num_classes: int = _TERRAIN["num_classes"]
    classes: tuple[Mapping[str, float], ...] | None = None
    class_region_size_m: float = _TERRAIN["class_region_size_m"]

    def to_dict(self) -> dict[str, Any]:
        return {
            "size_xy_m": _plain(self.size_xy_m),
            "resolution_m": self.resolution_m,
            "origin_xy_m": _plain(self.origin_xy_m),
            "undulation_amplitude_m": self.undulation_amplitude_m,
            "undulation_wavelength_m": self.undulation_wavelength_m,
            "slope_xy": _plain(self.slope_xy),
            "bumps": [b.to_dict() if isinstance(b, Bump) else b for b in self.bumps],
            "rough_patches": self.rough_patches,
            "bank": self.bank,
            "family": self.family,
            "num_classes": self.num_classes,
            "classes": None if self.classes is None else _plain(self.classes),
            "class_region_size_m": self.class_region_size_m,
        }

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> TerrainSpec:
        """Checked in the core (`ConfigError` / `InvalidValueError` naming the key)."""
        return cls._from_core(_core.spec_from_dict("terrain", data))

    @classmethod
    def _from_core(cls, data: Mapping[str, Any]) -> TerrainSpec:
        classes = data["classes"]
        return cls(
            size_xy_m=_pair(data["size_xy_m"]),
            resolution_m=data["resolution_m"],
            origin_xy_m=_maybe_pair(data["origin_xy_m"]),
            undulation_amplitude_m=data["undulation_amplitude_m"],
            undulation_wavelength_m=data["undulation_wavelength_m"],
            slope_xy=_pair(data["slope_xy"]),
            bumps=tuple(Bump._from_core(b) for b in data["bumps"]),
            rough_patches=data["rough_patches"],
            bank=data["bank"],
            family=data["family"],
            num_classes=data["num_classes"],
            classes=None if classes is None else tuple(classes),
            class_region_size_m=data["class_region_size_m"],
        )


@dataclass(frozen=True)
class Course:
    """A reference path with a corridor and a goal (the core's `CourseSpec`). A closed
    centreline (first point equal to the last) is a loop; `bank_width_m` adds banks
    along the corridor edges."""

    centreline_xy_m: tuple[tuple[float, float], ...]
    half_width_m: float = _COURSE["half_width_m"]
    goal_xy_m: tuple[float, float] | None = _maybe_pair(_COURSE["goal_xy_m"])
    goal_radius_m: float = _COURSE["goal_radius_m"]
    goal_min_travel_m: float = _COURSE["goal_min_travel_m"]
    bank_width_m: float | None = _COURSE["bank_width_m"]
    bank_height_m: float = _COURSE["bank_height_m"]

    @property
    def goal(self) -> tuple[float, float]:
        return self.goal_xy_m if self.goal_xy_m is not None else self.centreline_xy_m[-1]

    def to_dict(self) -> dict[str, Any]:
        return {
            "centreline_xy_m": _plain(self.centreline_xy_m),
            "half_width_m": self.half_width_m,
            "goal_xy_m": _plain(self.goal_xy_m),
            "goal_radius_m": self.goal_radius_m,
            "goal_min_travel_m": self.goal_min_travel_m,
            "bank_width_m": self.bank_width_m,
            "bank_height_m": self.bank_height_m,
        }

    def rust_dict(self) -> dict[str, Any]:
        """The course as `_core.Simulator` takes it: `to_dict()`, the core's
        `CourseSpec` (the core defaults the goal; the banks are the terrain's)."""
        return self.to_dict()

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> Course:
        """Checked in the core (`ConfigError` / `InvalidValueError` naming the key)."""
        return cls._from_core(_core.spec_from_dict("course", data))

    @classmethod
    def _from_core(cls, data: Mapping[str, Any]) -> Course:
        return cls(
            centreline_xy_m=tuple(_pair(p) for p in data["centreline_xy_m"]),
            half_width_m=data["half_width_m"],
            goal_xy_m=_maybe_pair(data["goal_xy_m"]),
            goal_radius_m=data["goal_radius_m"],
            goal_min_travel_m=data["goal_min_travel_m"],
            bank_width_m=data["bank_width_m"],
            bank_height_m=data["bank_height_m"],
        )


@dataclass(frozen=True)
class StartPose:
    """Where the car starts (the core's `StartPose`; default at rest at the origin,
    facing +x)."""

    xy_m: tuple[float, float] = _pair(_START["xy_m"])
    yaw_rad: float = _START["yaw_rad"]
    speed_mps: float = _START["speed_mps"]

    def to_dict(self) -> dict[str, Any]:
        return {"xy_m": _plain(self.xy_m), "yaw_rad": self.yaw_rad, "speed_mps": self.speed_mps}

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> StartPose:
        """Missing keys keep the defaults; `ConfigError` naming an unknown key."""
        return cls._from_core(_core.spec_from_dict("start", data))

    @classmethod
    def _from_core(cls, data: Mapping[str, Any]) -> StartPose:
        return cls(xy_m=_pair(data["xy_m"]), yaw_rad=data["yaw_rad"], speed_mps=data["speed_mps"])


@dataclass(frozen=True)
class SimScenario:
    """A simulator scenario (the core's `ScenarioSpec`). `terrain_seed=None` draws a
    fresh terrain from each episode's seed; otherwise the course is the same every
    episode. `vehicle` overrides the car's parameters by name. Checked in the core on
    construction (`ConfigError` / `InvalidValueError` naming the key)."""

    name: str
    terrain: TerrainSpec
    course: Course
    start: StartPose = field(default_factory=StartPose)
    terrain_seed: int | None = _DEFAULTS["terrain_seed"]
    max_episode_secs: float = _DEFAULTS["max_episode_secs"]
    laps: int = _DEFAULTS["laps"]
    vehicle: Mapping[str, Any] = field(default_factory=dict)
    description: str = _DEFAULTS["description"]

    def __post_init__(self) -> None:
        _core.spec_from_dict("scenario", self.to_dict())

    def terrain_dict(self) -> dict[str, Any]:
        """The terrain spec as `_core.Terrain` takes it, corridor banks included (the
        core's `ScenarioSpec::terrain_spec`)."""
        return dict(_core.scenario_terrain(self.to_dict()))

    @property
    def reference_path(self) -> FloatArray:
        """The centreline, repeated `laps` times for a loop, `(N, 2)` float32."""
        line = np.asarray(self.course.centreline_xy_m, np.float32)
        if self.laps > 1:
            line = np.concatenate([line] + [line[1:]] * (self.laps - 1))
        return line

    @property
    def goal_xy_m(self) -> tuple[float, float]:
        return self.course.goal

    def to_dict(self) -> dict[str, Any]:
        """Plain data (JSON-able; the scenario TOML layout) that `from_dict` rebuilds
        exactly."""
        return {
            "name": self.name,
            "description": self.description,
            "terrain_seed": -1 if self.terrain_seed is None else self.terrain_seed,
            "max_episode_secs": self.max_episode_secs,
            "laps": self.laps,
            "terrain": self.terrain.to_dict(),
            "course": self.course.to_dict(),
            "start": self.start.to_dict(),
            "vehicle": dict(self.vehicle),
        }

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> SimScenario:
        """Checked in the core (`ConfigError` / `InvalidValueError` naming the key)."""
        return cls._from_core(_core.spec_from_dict("scenario", data))

    @classmethod
    def _from_core(cls, data: Mapping[str, Any]) -> SimScenario:
        seed = data["terrain_seed"]
        return cls(
            name=data["name"],
            description=data["description"],
            terrain=TerrainSpec._from_core(data["terrain"]),
            course=Course._from_core(data["course"]),
            start=StartPose._from_core(data["start"]),
            terrain_seed=None if seed < 0 else seed,
            max_episode_secs=data["max_episode_secs"],
            laps=data["laps"],
            vehicle=dict(data["vehicle"]),
        )

    def with_start(self, start: StartPose) -> SimScenario:
        return replace(self, start=start)


def load_scenario(path: str | os.PathLike[str]) -> SimScenario:
    """Reads a scenario TOML file (layout in the module docs; read and checked in the
    core). Raises `FileNotFoundError`, or `ConfigError` / `InvalidValueError` naming
    the file and the key."""
    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"scenario file not found: {p}")
    try:
        text = p.read_text(encoding="utf-8")
    except UnicodeDecodeError as error:
        raise ConfigError(f"{p}: not valid TOML: {error}") from error
    return SimScenario._from_core(_core.load_scenario(text, str(p)))


# ---- built-ins ------------------------------------------------------------------

SCENARIO_NAMES: tuple[str, ...] = tuple(_core.SCENARIO_NAMES)


def get_scenario(name: str) -> SimScenario:
    """A built-in scenario by name (defined once, in the Rust core's
    `safenav_sim::scenario`); an unknown name raises `ConfigError` listing them."""
    if not isinstance(name, str):
        raise ConfigError(f"scenario: expected a name, got {name!r}")
    return SimScenario._from_core(_core.builtin_scenario(name))
