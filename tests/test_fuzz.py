"""Fuzzing of the boundaries not covered next to their own tests: the simulator env's
actions and resets, scenario TOML and checkpoint bytes. Anything but a
`SafenavError` (a `PanicException`, a bare `TypeError`) or a non-finite output
fails; the budget is `fuzzing.fuzz` (SAFENAV_FUZZ=long: 10,000 examples each)."""

from __future__ import annotations

import contextlib
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

import safenav
from fuzzing import fuzz, watchdog
from safenav.sim import OffroadEnv, SimConfig
from safenav.sim.scenarios import SimScenario, get_scenario, load_scenario

ENV = OffroadEnv("flat", config=SimConfig(lidar_columns=None))
numbers = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([0.0, -0.0, 1e-45, 1e30, -1e30]),
)
values: st.SearchStrategy[Any] = st.recursive(
    st.one_of(
        st.none(),
        st.booleans(),
        st.integers(-(2**40), 2**40),
        numbers,
        st.text(max_size=8),
    ),
    lambda inner: st.one_of(
        st.lists(inner, max_size=4), st.dictionaries(st.text(max_size=8), inner, max_size=4)
    ),
    max_leaves=12,
)


@fuzz(60)
@given(actions=st.lists(st.one_of(st.tuples(numbers, numbers), values), min_size=1, max_size=6))
def test_fuzz_env_actions(actions: list[Any]) -> None:
    ENV.reset(seed=0)
    for action in actions:
        try:
            obs, reward, terminated, truncated, _ = ENV.step(action)
        except safenav.SafenavError:
            ENV.reset(seed=0)
            continue
        assert np.all(np.isfinite(obs["state"])) and np.isfinite(reward)
        if terminated or truncated:
            ENV.reset(seed=0)


@fuzz(60)
@given(seed=st.one_of(st.none(), st.integers(-(2**70), 2**70), values), options=values)
def test_fuzz_env_resets(seed: Any, options: Any) -> None:
    try:
        obs, _ = ENV.reset(seed=seed, options=options)
    except safenav.SafenavError:
        return
    assert np.all(np.isfinite(obs["state"]))


BASE = get_scenario("flat").to_dict()


def _set(data: dict[str, Any], path: tuple[str, ...], value: Any) -> dict[str, Any]:
    out = {k: (dict(v) if isinstance(v, dict) else v) for k, v in data.items()}
    table = out
    for key in path[:-1]:
        table = table.setdefault(key, {}) if isinstance(table.get(key), dict) else {}
    table[path[-1]] = value
    return out


paths = st.sampled_from(
    [
        ("name",),
        ("max_episode_secs",),
        ("laps",),
        ("terrain_seed",),
        ("terrain", "size_xy_m"),
        ("terrain", "resolution_m"),
        ("terrain", "bumps"),
        ("terrain", "rough_patches"),
        ("terrain", "bank"),
        ("terrain", "classes"),
        ("terrain", "num_classes"),
        ("terrain", "family"),
        ("course", "centreline_xy_m"),
        ("course", "half_width_m"),
        ("course", "goal_xy_m"),
        ("start", "xy_m"),
        ("vehicle", "mass_kg"),
        ("terrain", "unknown"),
    ]
)


@fuzz(150)
@given(path=paths, value=values)
def test_fuzz_scenario_values(path: tuple[str, ...], value: Any) -> None:
    try:
        with watchdog():
            scenario = SimScenario.from_dict(_set(BASE, path, value))
    except safenav.SafenavError:
        return
    # Whatever is accepted is what a saved scenario file rebuilds.
    assert SimScenario.from_dict(scenario.to_dict()) == scenario


@fuzz(40)
@given(data=st.data())
def test_fuzz_scenario_toml_bytes(tmp_path_factory: pytest.TempPathFactory, data: Any) -> None:
    text = (
        b'name = "x"\n[terrain]\nsize_xy_m = [20.0, 10.0]\n[course]\n'
        b"centreline_xy_m = [[0.0, 0.0], [15.0, 0.0]]\n"
    )
    flips = data.draw(st.lists(st.tuples(st.integers(0, len(text) - 1), st.integers(0, 255))))
    raw = bytearray(text)
    for at, byte in flips:
        raw[at] = byte
    path = tmp_path_factory.mktemp("toml") / "s.toml"
    path.write_bytes(bytes(raw))
    with contextlib.suppress(safenav.SafenavError), watchdog():
        load_scenario(path)


@pytest.fixture(scope="module")
def checkpoint_bytes(tmp_path_factory: pytest.TempPathFactory) -> bytes:
    import torch

    from safenav.dynamics.checkpoint import save_checkpoint
    from safenav.dynamics.penn import PENN

    torch.manual_seed(0)
    path = save_checkpoint(PENN(hidden_sizes=(8,)), tmp_path_factory.mktemp("c") / "m.st")
    return Path(path).read_bytes()


@fuzz(60)
@given(data=st.data())
def test_fuzz_checkpoint_bytes(
    checkpoint_bytes: bytes, tmp_path_factory: pytest.TempPathFactory, data: Any
) -> None:
    from safenav.dynamics.checkpoint import load_checkpoint

    raw = bytearray(checkpoint_bytes)
    cut = data.draw(st.integers(0, len(raw)))
    flips = data.draw(st.lists(st.tuples(st.integers(0, len(raw) - 1), st.integers(0, 255))))
    for at, byte in flips:
        raw[at] = byte
    path = tmp_path_factory.mktemp("c") / "m.st"
    path.write_bytes(bytes(raw[:cut]))
    try:
        with watchdog():
            model, _ = load_checkpoint(path)
    except safenav.CheckpointError:
        return
    assert all(bool(p.isfinite().all()) for p in model.state_dict().values())
