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
    terrain_seed = 3                   # omit (or -1) for a fresh terrain per episode seed
    max_episode_secs = 60.0
    laps = 1                           # the reference path repeats a closed centreline

    [terrain]
    size_xy_m = [200.0, 40.0]
    resolution_m = 0.2                 # > 0
    origin_xy_m = [-10.0, -20.0]       # world xy of grid node (0, 0); omit to centre
    undulation_amplitude_m = 0.1
    undulation_wavelength_m = 25.0
    slope_xy = [0.0, 0.0]              # dz/dx, dz/dy
    family = "rough"                   # unpaved | rough | grassland | profiled_road | synthetic
    num_classes = 4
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
    [[terrain.classes]]                # explicit class properties (num_classes of them)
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

Values are checked when the scenario is built: unknown keys raise `ConfigError`, bad
values (`resolution_m = 0`, `mass_kg = -1`) raise `InvalidValueError`.
"""

from __future__ import annotations

import math
import os
import sys
from collections.abc import Mapping
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any

import numpy as np

from safenav import _core
from safenav._conv import FloatArray
from safenav.errors import ConfigError, InvalidValueError

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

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


def _pair(name: str, value: Any) -> tuple[float, float]:
    try:
        a, b = value
        return (float(a), float(b))
    except (TypeError, ValueError) as error:
        raise ConfigError(f"{name}: expected two numbers, got {value!r}") from error


def _points(name: str, value: Any) -> tuple[tuple[float, float], ...]:
    try:
        items = list(value)
    except TypeError as error:
        raise ConfigError(f"{name}: expected a list of [x, y] points") from error
    return tuple(_pair(f"{name}[{i}]", p) for i, p in enumerate(items))


def _tables(name: str, value: Any) -> list[Mapping[str, Any]]:
    """A TOML array of tables (`[[name]]`), each checked to be a table."""
    if not isinstance(value, list | tuple):
        raise ConfigError(f"{name}: expected an array of tables, got {value!r}")
    for i, item in enumerate(value):
        if not isinstance(item, Mapping):
            raise ConfigError(f"{name}[{i}]: expected a table, got {item!r}")
    return list(value)


def _table(name: str, value: Any) -> dict[str, Any]:
    if not isinstance(value, Mapping):
        raise ConfigError(f"{name}: expected a table, got {value!r}")
    return dict(value)


def _number(name: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ConfigError(f"{name}: expected a number, got {value!r}")
    return float(value)


def _check_keys(what: str, data: Mapping[str, Any], known: set[str]) -> None:
    unknown = sorted(set(data) - known)
    if unknown:
        raise ConfigError(f"{what}: unknown key(s) {unknown}; expected some of {sorted(known)}")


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
            "center_xy_m": list(self.center_xy_m),
            "yaw_rad": self.yaw_rad,
            **dict(self.params),
        }

    @classmethod
    def from_dict(cls, data: Mapping[str, Any], *, name: str = "bump") -> Bump:
        data = _table(name, data)
        if "shape" not in data or "center_xy_m" not in data:
            raise ConfigError(f"{name}: needs 'shape' and 'center_xy_m'")
        params = {
            k: _number(f"{name}.{k}", v)
            for k, v in data.items()
            if k not in ("shape", "center_xy_m", "yaw_rad")
        }
        return cls(
            shape=str(data["shape"]),
            center_xy_m=_pair(f"{name}.center_xy_m", data["center_xy_m"]),
            yaw_rad=_number(f"{name}.yaw_rad", data.get("yaw_rad", 0.0)),
            params=params,
        )


@dataclass(frozen=True)
class TerrainSpec:
    """The terrain generator's input (see the module docs for every key). `rough_patches`
    and `bank` are dicts of their keys or None; `classes` overrides the family's draws."""

    size_xy_m: tuple[float, float] = (100.0, 40.0)
    resolution_m: float = 0.2
    origin_xy_m: tuple[float, float] | None = None
    undulation_amplitude_m: float = 0.0
    undulation_wavelength_m: float = 20.0
    slope_xy: tuple[float, float] = (0.0, 0.0)
    bumps: tuple[Bump, ...] = ()
    rough_patches: Mapping[str, Any] | None = None
    bank: Mapping[str, float] | None = None
    family: str = "synthetic"
    num_classes: int = 1
    classes: tuple[Mapping[str, float], ...] | None = None
    class_region_size_m: float = 10.0

    def to_dict(self) -> dict[str, Any]:
        d: dict[str, Any] = {
            "size_xy_m": list(self.size_xy_m),
            "resolution_m": self.resolution_m,
            "undulation_amplitude_m": self.undulation_amplitude_m,
            "undulation_wavelength_m": self.undulation_wavelength_m,
            "slope_xy": list(self.slope_xy),
            "bumps": [b.to_dict() for b in self.bumps],
            "rough_patches": None if self.rough_patches is None else dict(self.rough_patches),
            "bank": None if self.bank is None else dict(self.bank),
            "family": self.family,
            "num_classes": self.num_classes,
            "classes": None if self.classes is None else [dict(c) for c in self.classes],
            "class_region_size_m": self.class_region_size_m,
        }
        if self.origin_xy_m is not None:
            d["origin_xy_m"] = list(self.origin_xy_m)
        return d

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> TerrainSpec:
        _check_keys("terrain", data, {f.name for f in fields(cls)})
        kw: dict[str, Any] = {}
        for key, value in data.items():
            name = f"terrain.{key}"
            if key in ("size_xy_m", "slope_xy") or (key == "origin_xy_m" and value is not None):
                kw[key] = _pair(name, value)
            elif key == "bumps":
                kw[key] = tuple(
                    Bump.from_dict(b, name=f"{name}[{i}]")
                    for i, b in enumerate(_tables(name, value))
                )
            elif key == "classes" and value is not None:
                kw[key] = tuple(dict(c) for c in _tables(name, value))
            elif key in ("rough_patches", "bank") and value is not None:
                kw[key] = _table(name, value)
            elif key == "family":
                kw[key] = str(value)
            elif key == "num_classes":
                if isinstance(value, bool) or not isinstance(value, int):
                    raise ConfigError(f"{name}: expected an integer, got {value!r}")
                kw[key] = value
            elif value is None:
                kw[key] = None
            else:
                kw[key] = _number(name, value)
        return cls(**kw)


@dataclass(frozen=True)
class Course:
    """A reference path with a corridor and a goal. A closed centreline (first point
    equal to the last) is a loop; `bank_width_m` adds banks along the corridor edges."""

    centreline_xy_m: tuple[tuple[float, float], ...]
    half_width_m: float = 10.0
    goal_xy_m: tuple[float, float] | None = None
    goal_radius_m: float = 3.0
    goal_min_travel_m: float = 0.0
    bank_width_m: float | None = None
    bank_height_m: float = 3.0

    @property
    def goal(self) -> tuple[float, float]:
        return self.goal_xy_m if self.goal_xy_m is not None else self.centreline_xy_m[-1]

    def to_dict(self) -> dict[str, Any]:
        return {
            "centreline_xy_m": [list(p) for p in self.centreline_xy_m],
            "half_width_m": self.half_width_m,
            "goal_xy_m": None if self.goal_xy_m is None else list(self.goal_xy_m),
            "goal_radius_m": self.goal_radius_m,
            "goal_min_travel_m": self.goal_min_travel_m,
            "bank_width_m": self.bank_width_m,
            "bank_height_m": self.bank_height_m,
        }

    def rust_dict(self) -> dict[str, Any]:
        """The course as `_core.Simulator` takes it (no bank keys)."""
        d = self.to_dict()
        del d["bank_width_m"], d["bank_height_m"]
        d["goal_xy_m"] = list(self.goal)
        return d

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> Course:
        _check_keys("course", data, {f.name for f in fields(cls)})
        if "centreline_xy_m" not in data:
            raise ConfigError("course: missing key 'centreline_xy_m'")
        kw: dict[str, Any] = {}
        for key, value in data.items():
            name = f"course.{key}"
            if key == "centreline_xy_m":
                kw[key] = _points(name, value)
                if len(kw[key]) < 2:
                    # The goal defaults to the last point and the path needs a segment.
                    raise ConfigError(f"{name}: needs at least 2 points, got {len(kw[key])}")
            elif key == "goal_xy_m" and value is not None:
                kw[key] = _pair(name, value)
            elif value is None:
                kw[key] = None
            else:
                kw[key] = _number(name, value)
        return cls(**kw)


@dataclass(frozen=True)
class StartPose:
    xy_m: tuple[float, float] = (0.0, 0.0)
    yaw_rad: float = 0.0
    speed_mps: float = 0.0

    def to_dict(self) -> dict[str, Any]:
        return {"xy_m": list(self.xy_m), "yaw_rad": self.yaw_rad, "speed_mps": self.speed_mps}

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> StartPose:
        _check_keys("start", data, {"xy_m", "yaw_rad", "speed_mps"})
        return cls(
            xy_m=_pair("start.xy_m", data.get("xy_m", (0.0, 0.0))),
            yaw_rad=_number("start.yaw_rad", data.get("yaw_rad", 0.0)),
            speed_mps=_number("start.speed_mps", data.get("speed_mps", 0.0)),
        )


@dataclass(frozen=True)
class SimScenario:
    """A simulator scenario. `terrain_seed=None` draws a fresh terrain from each
    episode's seed; otherwise the course is the same every episode. Checked on
    construction (`ConfigError` / `InvalidValueError`)."""

    name: str
    terrain: TerrainSpec
    course: Course
    start: StartPose = field(default_factory=StartPose)
    terrain_seed: int | None = 0
    max_episode_secs: float = 60.0
    laps: int = 1
    vehicle: Mapping[str, Any] = field(default_factory=dict)
    description: str = ""

    def __post_init__(self) -> None:
        if not (math.isfinite(self.max_episode_secs) and self.max_episode_secs > 0):
            raise ConfigError(f"max_episode_secs: must be > 0, got {self.max_episode_secs}")
        if self.laps < 1:
            raise ConfigError(f"laps: must be >= 1, got {self.laps}")
        if self.laps > 1 and self.course.centreline_xy_m[0] != self.course.centreline_xy_m[-1]:
            raise ConfigError("laps > 1 needs a closed centreline (first point == last)")
        _core.validate_sim_spec(
            self.terrain_dict(), vehicle=dict(self.vehicle), course=self.course.rust_dict()
        )

    def terrain_dict(self) -> dict[str, Any]:
        """The terrain spec as `_core.Terrain` takes it, corridor banks included."""
        d = self.terrain.to_dict()
        if self.course.bank_width_m is not None:
            d["corridor"] = {
                "centreline_xy_m": [list(p) for p in self.course.centreline_xy_m],
                "half_width_m": self.course.half_width_m,
                "bank_width_m": self.course.bank_width_m,
                "bank_height_m": self.course.bank_height_m,
            }
        return d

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
        """Plain data (JSON / TOML-able) that `from_dict` rebuilds exactly."""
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
        _check_keys("scenario", data, {f.name for f in fields(cls)})
        if "name" not in data or "course" not in data:
            raise ConfigError("scenario: needs at least 'name' and a [course] table")
        seed = data.get("terrain_seed", 0)
        if seed is not None and (isinstance(seed, bool) or not isinstance(seed, int)):
            raise ConfigError(f"terrain_seed: expected an integer, got {seed!r}")
        laps = data.get("laps", 1)
        if isinstance(laps, bool) or not isinstance(laps, int):
            raise ConfigError(f"laps: expected an integer, got {laps!r}")
        vehicle = data.get("vehicle", {})
        if not isinstance(vehicle, Mapping):
            raise ConfigError("vehicle: expected a table of parameter overrides")
        return cls(
            name=str(data["name"]),
            description=str(data.get("description", "")),
            terrain=TerrainSpec.from_dict(_table("terrain", data.get("terrain", {}))),
            course=Course.from_dict(_table("course", data["course"])),
            start=StartPose.from_dict(_table("start", data.get("start", {}))),
            terrain_seed=None if seed is None or seed < 0 else seed,
            max_episode_secs=_number("max_episode_secs", data.get("max_episode_secs", 60.0)),
            laps=laps,
            vehicle=dict(vehicle),
        )

    def with_start(self, start: StartPose) -> SimScenario:
        return replace(self, start=start)


def load_scenario(path: str | os.PathLike[str]) -> SimScenario:
    """Reads a scenario TOML file (layout in the module docs)."""
    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"scenario file not found: {p}")
    try:
        data = tomllib.loads(p.read_text(encoding="utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as error:
        raise ConfigError(f"{p}: not valid TOML: {error}") from error
    try:
        return SimScenario.from_dict(data)
    except (ConfigError, InvalidValueError) as error:
        raise type(error)(f"{p}: {error}") from error


# ---- built-ins ------------------------------------------------------------------

SCENARIO_NAMES: tuple[str, ...] = tuple(_core.SCENARIO_NAMES)


def get_scenario(name: str) -> SimScenario:
    """A built-in scenario by name (defined once, in the Rust core's
    `safenav_sim::scenario`); an unknown name raises `ConfigError` listing them."""
    if name not in SCENARIO_NAMES:
        raise ConfigError(
            f"unknown scenario {name!r}; built-in scenarios: {', '.join(SCENARIO_NAMES)}"
        )
    return SimScenario.from_dict(_core.builtin_scenario(name))
