"""PENN checkpoints: exact round trips, the Rust controller fed from a file, and every
way a file can be wrong raising a clear CheckpointError."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import safetensors.numpy
import torch

import safenav
from safenav import EnsembleDynamics
from safenav.dynamics.checkpoint import (
    ACTIVATION_NAMES,
    FORMAT_VERSION,
    KIND,
    expected_tensor_shapes,
    load_checkpoint,
    save_checkpoint,
)
from safenav.dynamics.penn import ACTIVATIONS, PENN
from safenav.dynamics.training import TrainingConfig
from safenav.errors import CheckpointError, ConfigError, SafenavError


def odd_model(seed: int = 0, **kwargs: Any) -> PENN:
    """Non-default everything, so a round trip that drops a field shows."""
    torch.manual_seed(seed)
    options: dict[str, Any] = {
        "num_members": 3,
        "hidden_sizes": (12, 7),
        "history_steps": 2,
        "activation": "silu",
        "log_std_min": -6.25,
        "log_std_max": 0.3,
        "input_mean": torch.randn(10),
        "input_std": torch.rand(10) + 0.5,
        "output_mean": torch.randn(3) * 0.1,
        "output_std": torch.rand(3) + 0.2,
    }
    options.update(kwargs)
    return PENN(**options)


@pytest.fixture
def saved(tmp_path: Path) -> tuple[PENN, Path]:
    model = odd_model()
    path = save_checkpoint(
        model,
        tmp_path / "nested" / "penn.safetensors",
        training_config=TrainingConfig(epochs=7, learning_rate=1e-4),
        extra={"episodes": ["a", "b"], "held_out_nll": -3.5},
    )
    return model, path


def rewrite(path: Path, *, tensors: dict[str, np.ndarray] | None = None, **metadata: Any) -> Path:
    """A copy of the checkpoint at ``path`` with metadata entries replaced (None drops)."""
    with safetensors.safe_open(path, framework="numpy") as handle:
        original = dict(handle.metadata())
        arrays = {name: handle.get_tensor(name) for name in handle.keys()}  # noqa: SIM118
    for key, value in metadata.items():
        if value is None:
            original.pop(key, None)
        else:
            original[key] = value if isinstance(value, str) else json.dumps(value)
    target = path.with_name("rewritten.safetensors")
    safetensors.numpy.save_file(arrays if tensors is None else tensors, str(target), original)
    return target


# --- round trip ---------------------------------------------------------------------------


def test_round_trip_is_exact(saved: tuple[PENN, Path]) -> None:
    model, path = saved
    loaded, metadata = load_checkpoint(path)
    original_state, loaded_state = model.state_dict(), loaded.state_dict()
    assert original_state.keys() == loaded_state.keys()
    for key, value in original_state.items():
        assert loaded_state[key].dtype == torch.float32
        assert torch.equal(loaded_state[key], value), key
    assert loaded.hidden_sizes == (12, 7) and loaded.activation == "silu"
    assert (loaded.log_std_min, loaded.log_std_max) == (-6.25, 0.3)
    assert not loaded.training
    raw = torch.randn(64, 10) * 3
    with torch.no_grad():
        for expected, got in zip(model.predict(raw), loaded.predict(raw), strict=True):
            assert torch.equal(expected, got)
    assert metadata.format_version == FORMAT_VERSION == "1"
    assert metadata.safenav_version == safenav.__version__
    assert metadata.architecture["hidden_sizes"] == (12, 7)
    assert metadata.training_config is not None
    assert metadata.training_config["epochs"] == 7
    assert metadata.training_config["learning_rate"] == 1e-4
    assert metadata.extra == {"episodes": ["a", "b"], "held_out_nll": -3.5}
    assert metadata.path == path


def test_file_layout_is_plain_safetensors(saved: tuple[PENN, Path]) -> None:
    model, path = saved
    with safetensors.safe_open(path, framework="numpy") as handle:
        metadata = handle.metadata()
        assert set(handle.keys()) == set(model.state_dict())
    assert metadata["kind"] == KIND == "safenav.penn"
    assert metadata["format_version"] == "1"
    assert json.loads(metadata["architecture"]) == {
        "num_members": 3,
        "hidden_sizes": [12, 7],
        "history_steps": 2,
        "activation": "silu",
        "log_std_min": -6.25,
        "log_std_max": 0.3,
    }
    # No temporary file is left beside it.
    assert [entry.name for entry in path.parent.iterdir()] == ["penn.safetensors"]


def test_rust_dynamics_from_checkpoint_matches_torch(saved: tuple[PENN, Path]) -> None:
    model, path = saved
    dynamics = EnsembleDynamics.from_checkpoint(path, propagation="random_member_per_step")
    assert dynamics.propagation == "random_member_per_step"
    assert (dynamics.num_members, dynamics.history_steps) == (3, 2)
    raw = (torch.randn(128, 10) * 3).numpy()
    rust_mean, rust_std = dynamics.forward(raw)
    with torch.no_grad():
        torch_mean, torch_std = model.predict(torch.from_numpy(raw))
    np.testing.assert_allclose(rust_mean, torch_mean.numpy(), rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(rust_std, torch_std.numpy(), rtol=1e-5, atol=1e-6)
    # Reading with numpy and exporting the loaded torch model feed the core identically.
    loaded, _ = load_checkpoint(path)
    via_module = EnsembleDynamics.from_module(loaded)
    for left, right in zip(
        EnsembleDynamics.from_checkpoint(path).forward(raw), via_module.forward(raw), strict=True
    ):
        np.testing.assert_array_equal(left, right)
    controls = np.zeros((4, 5, 2), np.float32)
    states, _ = EnsembleDynamics.from_checkpoint(path).rollout(
        np.zeros(6, np.float32), controls, dt_secs=0.1
    )
    assert states.shape == (4, 6, 6)


def test_from_checkpoint_does_not_import_torch(saved: tuple[PENN, Path]) -> None:
    _, path = saved
    script = (
        "import sys, safenav\n"
        f"d = safenav.EnsembleDynamics.from_checkpoint({str(path)!r})\n"
        "assert d.num_members == 3\n"
        "assert 'torch' not in sys.modules, 'torch was imported'\n"
    )
    subprocess.run([sys.executable, "-c", script], check=True, timeout=60)


def test_expected_shapes_match_penn() -> None:
    for kwargs in (
        {},
        {"num_members": 1, "hidden_sizes": (3,), "history_steps": 1},
        {"num_members": 2, "hidden_sizes": (), "history_steps": 3},
    ):
        model = PENN(**kwargs)  # type: ignore[arg-type]
        architecture = {
            "num_members": model.num_members,
            "hidden_sizes": model.hidden_sizes,
            "history_steps": model.history_steps,
        }
        assert expected_tensor_shapes(architecture) == {
            name: tuple(value.shape) for name, value in model.state_dict().items()
        }


def test_save_overwrites_atomically_and_validates_first(saved: tuple[PENN, Path]) -> None:
    _, path = saved
    before = path.read_bytes()
    with pytest.raises(ConfigError, match="extra"):
        save_checkpoint(odd_model(1), path, extra={"bad": object()})
    with pytest.raises(ConfigError, match="model"):
        save_checkpoint(torch.nn.Linear(2, 2), path)  # type: ignore[arg-type]
    assert path.read_bytes() == before
    save_checkpoint(odd_model(2), path)
    loaded, metadata = load_checkpoint(path)
    assert torch.equal(loaded.input_mean, odd_model(2).input_mean)
    assert metadata.training_config is None and metadata.extra is None
    assert len(list(path.parent.iterdir())) == 1


# --- broken files -------------------------------------------------------------------------


def test_missing_file_is_file_not_found(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError):
        load_checkpoint(tmp_path / "absent.safetensors")
    with pytest.raises(FileNotFoundError):
        EnsembleDynamics.from_checkpoint(tmp_path / "absent.safetensors")
    with pytest.raises(CheckpointError, match="not a file"):
        load_checkpoint(tmp_path)


@pytest.mark.parametrize("keep", ["empty", "prefix", "header", "data-half", "data-minus-one"])
def test_truncated_file_raises(saved: tuple[PENN, Path], keep: str) -> None:
    _, path = saved
    data = path.read_bytes()
    header_end = 8 + int.from_bytes(data[:8], "little")
    length = {
        "empty": 0,
        "prefix": 5,
        "header": header_end - 10,
        "data-half": (header_end + len(data)) // 2,
        "data-minus-one": len(data) - 1,
    }[keep]
    path.write_bytes(data[:length])
    with pytest.raises(CheckpointError, match=str(path)) as error:
        load_checkpoint(path)
    assert "truncated" in str(error.value) or "shorter than" in str(error.value)
    with pytest.raises(CheckpointError):
        EnsembleDynamics.from_checkpoint(path)


def test_flipped_header_bytes_raise(saved: tuple[PENN, Path]) -> None:
    _, path = saved
    data = bytearray(path.read_bytes())
    header_end = 8 + int.from_bytes(data[:8], "little")
    rng = np.random.default_rng(0)
    for _ in range(20):
        corrupted = bytearray(data)
        for position in rng.integers(8, header_end, size=3):
            corrupted[position] ^= 0xFF
        path.write_bytes(bytes(corrupted))
        with pytest.raises(CheckpointError, match=str(path)):
            load_checkpoint(path)


def test_flipped_tensor_bytes_raise(saved: tuple[PENN, Path]) -> None:
    _, path = saved
    data = bytearray(path.read_bytes())
    data[-3] ^= 0x01  # one bit of the payload: the header still parses
    path.write_bytes(bytes(data))
    with pytest.raises(CheckpointError, match="sha256"):
        load_checkpoint(path)


@pytest.mark.parametrize("size", [3, 64, 4096])
def test_random_bytes_raise(tmp_path: Path, size: int) -> None:
    path = tmp_path / "noise.safetensors"
    path.write_bytes(np.random.default_rng(size).bytes(size))
    with pytest.raises(CheckpointError, match="not a safetensors file"):
        load_checkpoint(path)


def test_wrong_architecture_raises(saved: tuple[PENN, Path]) -> None:
    _, path = saved
    wider = rewrite(
        path,
        architecture={
            "num_members": 3,
            "hidden_sizes": [12, 8],
            "history_steps": 2,
            "activation": "silu",
            "log_std_min": -6.25,
            "log_std_max": 0.3,
        },
    )
    with pytest.raises(CheckpointError, match=r"'layers\.1\.weight' has shape \(3, 12, 7\)"):
        load_checkpoint(wider)
    with pytest.raises(CheckpointError, match="needs"):
        EnsembleDynamics.from_checkpoint(wider)
    deeper = rewrite(
        path,
        architecture={
            "num_members": 3,
            "hidden_sizes": [12, 7, 5],
            "history_steps": 2,
            "activation": "silu",
            "log_std_min": -6.25,
            "log_std_max": 0.3,
        },
    )
    with pytest.raises(CheckpointError, match=r"missing \['layers\.3\.bias'"):
        load_checkpoint(deeper)
    unknown = rewrite(
        path,
        architecture={
            "num_members": 3,
            "hidden_sizes": [12, 7],
            "history_steps": 2,
            "activation": "gelu",
            "log_std_min": -6.25,
            "log_std_max": 0.3,
        },
    )
    with pytest.raises(CheckpointError, match="activation 'gelu'"):
        load_checkpoint(unknown)
    with pytest.raises(CheckpointError, match="activation 'gelu'"):
        EnsembleDynamics.from_checkpoint(unknown)
    assert set(ACTIVATION_NAMES) == set(ACTIVATIONS)


def test_missing_or_extra_tensors_raise(saved: tuple[PENN, Path]) -> None:
    model, path = saved
    arrays = {name: value.numpy() for name, value in model.state_dict().items()}
    without = dict(arrays)
    del without["output_std"]
    with pytest.raises(CheckpointError, match=r"missing \['output_std'\]"):
        load_checkpoint(rewrite(path, tensors=without))
    with pytest.raises(CheckpointError, match=r"unexpected \['spare'\]"):
        load_checkpoint(rewrite(path, tensors={**arrays, "spare": np.zeros(2, np.float32)}))
    doubled = {**arrays, "input_mean": arrays["input_mean"].astype(np.float64)}
    with pytest.raises(CheckpointError, match="float64"):
        load_checkpoint(rewrite(path, tensors=doubled))


@pytest.mark.parametrize(
    ("metadata", "message"),
    [
        ({"kind": "someone.else"}, "kind 'someone.else'"),
        ({"kind": None}, "kind None"),
        ({"format_version": "2"}, "format_version '2' is not supported"),
        ({"format_version": None}, "no 'format_version'"),
        ({"architecture": "{not json"}, "'architecture' is not valid JSON"),
        ({"architecture": {"num_members": 3}}, "missing keys"),
        ({"tensors_sha256": "0" * 64}, "sha256"),
        ({"extra": "[1, 2]"}, "'extra' must be a JSON object"),
    ],
)
def test_bad_metadata_raises(
    saved: tuple[PENN, Path], metadata: dict[str, Any], message: str
) -> None:
    _, path = saved
    with pytest.raises(CheckpointError, match=message):
        load_checkpoint(rewrite(path, **metadata))


def test_safetensors_without_metadata_raises(tmp_path: Path) -> None:
    path = tmp_path / "bare.safetensors"
    safetensors.numpy.save_file({"weight": np.zeros((2, 2), np.float32)}, str(path))
    with pytest.raises(CheckpointError, match="no metadata"):
        load_checkpoint(path)


def test_checkpoint_error_is_a_safenav_error() -> None:
    assert issubclass(CheckpointError, SafenavError)
