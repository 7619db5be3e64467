"""Every setting of `safenav reproduce`, one TOML file: what each stage does, the
paper's value where the paper gives one, and the `quick` variant CI runs.

Sections (TOML tables) and the paper's names:

- `[pipeline]`: `seed`, `torch_threads` (per run of Table II and Q3, wherever it
  runs: results do not depend on the executor), `train_torch_threads` (the training
  stages, here), `workers` (local processes for drives and runs), `executor`
  (`"local"` or `"ray"`), `address` (a Ray cluster; empty: start one here).
- `[pretrain]`: the data and training of the cost network, the anomaly model and the
  PENN, `safenav.workflows.pretrain.PretrainProfile` field for field (courses per family,
  drive length, label horizon, network sizes, epochs, active-exploration rounds,
  `disagreement_weight` = w_D while exploring, ...); its `workers` is replaced by
  `pipeline.workers`.
- `[meta]`: MAML (Algorithm 1): `inner_steps` N_A, `inner_learning_rate` alpha,
  `support_sweeps` M, `query_sweeps` K, `tasks_per_batch` N, `outer_learning_rate`
  beta, `first_order`, `epochs`, `patience`.
- `[table1]`: `seeds` (a Baseline and a meta model trained per seed; the meta
  model of `pipeline.seed` drives "ours_adapt").
- `[navigation]`: the controller every method drives with: `num_samples` K,
  `horizon_steps` T, `track` a1, `track_lethal` (the `track` level a rollout may
  not touch; above 1: none), `stable` a2, `speed` a3, `stable_std`,
  `target_speed_mps` (30 km/h), `disagreement` w_D while deploying.
- `[table2]`: `runs` per method on Q2, `methods`, `max_steps` (0: the episode's own
  limit).
- `[q3]`: `runs` per method on Q3 (three laps), `methods`, `max_steps`,
  `adapt_after_impacts` ("ours_adapt" adapts once its IMU has felt this many
  impacts: the paper's vehicle starts after meeting three bumps).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from safenav.errors import ConfigError
from safenav.executor import EXECUTORS
from safenav.navigation.navigator import METHODS, NavigatorConfig
from safenav.workflows.meta_training import MetaTrainingSettings
from safenav.workflows.pretrain import PROFILES, PretrainProfile

__all__ = [
    "PAPER_VALUES",
    "MetaSettings",
    "NavigationSettings",
    "PipelineSettings",
    "Q3Settings",
    "ReproduceConfig",
    "RunsSettings",
    "Table1Settings",
    "dump_toml",
    "load_config",
]


@dataclass(frozen=True, kw_only=True)
class PipelineSettings:
    seed: int = 0
    torch_threads: int = 1
    train_torch_threads: int = 2
    workers: int = 2
    executor: str = "local"
    address: str = ""


_META = MetaTrainingSettings()


@dataclass(frozen=True, kw_only=True)
class MetaSettings:
    """Algorithm 1's settings, defaults from `MetaTrainingSettings` (the perception
    layer's); the pipeline's meta-training is shorter than the command's."""

    inner_steps: int = _META.inner_steps
    inner_learning_rate: float = _META.inner_learning_rate
    support_sweeps: int = _META.support_sweeps
    query_sweeps: int = _META.query_sweeps
    tasks_per_batch: int = _META.tasks_per_batch
    outer_learning_rate: float = _META.learning_rate
    first_order: bool = _META.first_order
    epochs: int = 5
    patience: int = 2


@dataclass(frozen=True, kw_only=True)
class Table1Settings:
    seeds: tuple[int, ...] = (0, 1)


_NAV = NavigatorConfig().controller


@dataclass(frozen=True, kw_only=True)
class NavigationSettings:
    """The navigator's controller, defaults from `NavigatorConfig` (`NAVIGATION_WEIGHTS`)."""

    num_samples: int = _NAV.num_samples
    horizon_steps: int = _NAV.horizon_steps
    track: float = _NAV.weights.track
    # A float (TOML has no null): above 1 (the default, 2) no `track` value reaches it.
    track_lethal: float = float(_NAV.weights.track_lethal or 2.0)
    stable: float = _NAV.weights.stable
    speed: float = _NAV.weights.speed
    stable_std: float = _NAV.weights.stable_std
    target_speed_mps: float = _NAV.weights.target_speed_mps
    disagreement: float = _NAV.weights.disagreement

    def overrides(self) -> tuple[tuple[str, Any], ...]:
        """As `RunSettings.controller` pairs (`track_lethal` above 1 as None: never)."""
        pairs = [(f.name, getattr(self, f.name)) for f in dataclasses.fields(self)]
        return tuple((k, None if k == "track_lethal" and v > 1.0 else v) for k, v in pairs)


@dataclass(frozen=True, kw_only=True)
class RunsSettings:
    runs: int = 15
    methods: tuple[str, ...] = ()
    max_steps: int = 0


def _table2() -> RunsSettings:
    return RunsSettings(methods=("elevation", "slope", "ours", "ours_adapt"))


@dataclass(frozen=True, kw_only=True)
class Q3Settings(RunsSettings):
    # The paper's vehicle starts adapting after meeting three bumps (impacts felt by
    # its IMU: `OnlineAdaptationConfig.start_after_impacts`).
    adapt_after_impacts: int = 3


def _q3() -> Q3Settings:
    return Q3Settings(methods=("ours", "ours_adapt"))


def _full_pretrain() -> PretrainProfile:
    # The settings the shipped weights were made with (results/pretrain/manifest.json).
    return dataclasses.replace(
        PROFILES["full"], courses_per_family=24, epochs=4, dynamics_steps_per_round=3000
    )


@dataclass(frozen=True, kw_only=True)
class ReproduceConfig:
    """The whole reproduction (module docs). `ReproduceConfig()` is the full run;
    `ReproduceConfig.quick()` the one CI runs."""

    pipeline: PipelineSettings = field(default_factory=PipelineSettings)
    pretrain: PretrainProfile = field(default_factory=_full_pretrain)
    meta: MetaSettings = field(default_factory=MetaSettings)
    table1: Table1Settings = field(default_factory=Table1Settings)
    navigation: NavigationSettings = field(default_factory=NavigationSettings)
    table2: RunsSettings = field(default_factory=_table2)
    q3: Q3Settings = field(default_factory=_q3)

    def __post_init__(self) -> None:
        p = self.pipeline
        if p.executor not in EXECUTORS:
            raise ConfigError(f"pipeline.executor: expected one of {EXECUTORS}, got {p.executor!r}")
        for name in ("torch_threads", "train_torch_threads", "workers"):
            if getattr(p, name) < 1:
                raise ConfigError(f"pipeline.{name}: must be >= 1, got {getattr(p, name)}")
        if p.seed not in self.table1.seeds:
            raise ConfigError(
                f"table1.seeds: must include pipeline.seed ({p.seed}), whose meta model "
                f"drives ours_adapt; got {list(self.table1.seeds)}"
            )
        if self.q3.adapt_after_impacts < 0:
            raise ConfigError(
                f"q3.adapt_after_impacts: must be >= 0, got {self.q3.adapt_after_impacts}"
            )
        for section in ("table2", "q3"):
            runs: RunsSettings = getattr(self, section)
            if runs.runs < 1:
                raise ConfigError(f"{section}.runs: must be >= 1, got {runs.runs}")
            if runs.max_steps < 0:
                raise ConfigError(f"{section}.max_steps: must be >= 0, got {runs.max_steps}")
            unknown = [m for m in runs.methods if m not in METHODS]
            if unknown or not runs.methods:
                raise ConfigError(
                    f"{section}.methods: expected some of {METHODS}, got {list(runs.methods)}"
                )
        nav = self.navigation
        for name in ("num_samples", "horizon_steps"):
            if getattr(nav, name) < 1:
                raise ConfigError(f"navigation.{name}: must be >= 1, got {getattr(nav, name)}")
        for f in dataclasses.fields(nav):
            value = getattr(nav, f.name)
            if not math.isfinite(value) or value < 0:
                raise ConfigError(f"navigation.{f.name}: must be finite and >= 0, got {value}")
        m = self.meta
        for name in ("inner_steps", "support_sweeps", "query_sweeps", "tasks_per_batch", "epochs"):
            if getattr(m, name) < 1:
                raise ConfigError(f"meta.{name}: must be >= 1, got {getattr(m, name)}")

    @classmethod
    def quick(cls) -> ReproduceConfig:
        """Every stage, tiny: minutes on 2 cores; the figures mean nothing."""
        return cls(
            pretrain=PROFILES["quick"],
            meta=MetaSettings(epochs=1, patience=1, tasks_per_batch=1),
            table1=Table1Settings(seeds=(0, 1)),
            navigation=NavigationSettings(num_samples=128, horizon_steps=20),
            table2=dataclasses.replace(_table2(), runs=1, max_steps=25),
            q3=dataclasses.replace(_q3(), runs=1, max_steps=80),  # meets the first bumps
        )

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(
        cls, data: Mapping[str, Any], *, base: ReproduceConfig | None = None
    ) -> ReproduceConfig:
        """`base` (default: the full run) with the keys of `data` changed; an unknown
        section or key is an error naming it."""
        base = cls() if base is None else base
        sections = {f.name: f for f in dataclasses.fields(cls)}
        changes: dict[str, Any] = {}
        for section, values in data.items():
            if section not in sections:
                raise ConfigError(f"config: unknown section [{section}]; known: {sorted(sections)}")
            if not isinstance(values, Mapping):
                raise ConfigError(f"config: [{section}] must be a table")
            current = getattr(base, section)
            known = {f.name: f for f in dataclasses.fields(current)}
            typed: dict[str, Any] = {}
            for key, value in values.items():
                if key not in known:
                    raise ConfigError(
                        f"config: unknown key {section}.{key}; known: {sorted(known)}"
                    )
                typed[key] = _coerce(f"{section}.{key}", getattr(current, key), value)
            try:
                changes[section] = dataclasses.replace(current, **typed)
            except (TypeError, ValueError) as error:
                raise ConfigError(f"config: [{section}]: {error}") from error
        return dataclasses.replace(base, **changes)


def _coerce(name: str, default: Any, value: Any) -> Any:
    """`value` in the type of `default` (TOML has arrays, not tuples)."""
    if isinstance(default, bool):
        if not isinstance(value, bool):
            raise ConfigError(f"config: {name} must be true or false, got {value!r}")
        return value
    if isinstance(default, int):
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"config: {name} must be an integer, got {value!r}")
        return value
    if isinstance(default, float):
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ConfigError(f"config: {name} must be a number, got {value!r}")
        return float(value)
    if isinstance(default, str):
        if not isinstance(value, str):
            raise ConfigError(f"config: {name} must be a string, got {value!r}")
        return value
    if isinstance(default, tuple):
        if not isinstance(value, list | tuple):
            raise ConfigError(f"config: {name} must be an array, got {value!r}")
        if default:
            return tuple(_coerce(f"{name}[{i}]", default[0], v) for i, v in enumerate(value))
        return tuple(value)
    return value


def load_config(path: str | Path | None, *, quick: bool = False) -> ReproduceConfig:
    """The full run (or `quick`), with the keys of the TOML file at `path` changed."""
    try:
        import tomllib
    except ImportError:  # Python 3.10
        import tomli as tomllib  # type: ignore[no-redef]

    base = ReproduceConfig.quick() if quick else ReproduceConfig()
    if path is None:
        return base
    file = Path(path)
    try:
        data = tomllib.loads(file.read_text(encoding="utf-8"))
    except FileNotFoundError as error:
        raise ConfigError(f"--config: no file {file}") from error
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as error:
        raise ConfigError(f"--config: {file} is not valid TOML ({error})") from error
    return ReproduceConfig.from_dict(data, base=base)


PAPER_VALUES: dict[str, tuple[Any, str]] = {
    "table2.runs": (15, "navigation is performed 15 times per method"),
    "q3.runs": (15, "navigation is performed 15 times per method"),
    "q3.adapt_after_impacts": (3, "the vehicle starts adaptation after encountering three bumps"),
    "navigation.target_speed_mps": (8.33, "30 km/h target speed"),
    "pillar grid": (0.2, "PointPillars grid size 0.2 m"),
    "driving data hours": (5.0, "approximately five hours of driving data"),
}
"""The settings the paper states (key: our config key or a derived figure)."""


def dump_toml(data: Mapping[str, Any], *, header: str = "") -> str:
    """Two-level TOML (tables of scalars and arrays), as `config.toml` needs."""
    lines = [f"# {line}" if line else "#" for line in header.splitlines()]
    scalars = {k: v for k, v in data.items() if not isinstance(v, Mapping)}
    for key, value in scalars.items():
        lines.append(f"{key} = {_toml_value(value)}")
    for section, values in data.items():
        if not isinstance(values, Mapping):
            continue
        lines += ["", f"[{section}]"]
        nested = []
        for key, value in values.items():
            if isinstance(value, Mapping):
                nested.append((key, value))
            elif value is not None:
                lines.append(f"{key} = {_toml_value(value)}")
        for key, value in nested:
            lines += ["", f"[{section}.{key}]"]
            lines += [f"{k} = {_toml_value(v)}" for k, v in value.items() if v is not None]
    return "\n".join(lines) + "\n"


def _toml_value(value: Any) -> str:
    import json

    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if math.isnan(value):
            return "nan"
        if math.isinf(value):
            return "inf" if value > 0 else "-inf"
        return repr(value)
    if isinstance(value, str):
        return json.dumps(value)  # a TOML basic string is a JSON string
    if isinstance(value, list | tuple):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    raise ConfigError(f"config: cannot write {value!r} as TOML")
