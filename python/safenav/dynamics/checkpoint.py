"""PENN checkpoints: one safetensors file, the state dict plus JSON metadata.

Reading and checking a checkpoint needs numpy only, so the Rust controller can be fed
from a file without torch (:meth:`EnsembleDynamics.from_checkpoint`); torch is
imported when a ``PENN`` is built (:func:`load_checkpoint`).

Metadata (all strings): ``kind`` = ``"safenav.penn"``, ``format_version`` = ``"1"``,
``safenav_version``, ``architecture`` (JSON: ``num_members``, ``hidden_sizes``,
``history_steps``, ``activation``, ``log_std_min``, ``log_std_max``),
``training_config`` (JSON or ``null``), ``extra`` (JSON or ``null``) and
``tensors_sha256``, a digest of every tensor's name, dtype, shape and bytes, so a
corrupted payload is caught, not only a corrupted header. The normalisation is in the
tensors (the model's buffers).
"""

from __future__ import annotations

import dataclasses
import errno
import json
import math
import os
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt
import safetensors
import safetensors.numpy

from safenav import _core
from safenav.errors import CheckpointError, ConfigError
from safenav.io import atomic_write, check_safetensors_container, tensors_digest

if TYPE_CHECKING:
    from safenav.dynamics.penn import PENN

__all__ = [
    "ACTIVATION_NAMES",
    "FORMAT_VERSION",
    "KIND",
    "CheckpointMetadata",
    "expected_tensor_shapes",
    "load_checkpoint",
    "read_checkpoint",
    "save_checkpoint",
]

KIND = "safenav.penn"
FORMAT_VERSION = "1"
_ARCHITECTURE_KEYS = (
    "num_members",
    "hidden_sizes",
    "history_steps",
    "activation",
    "log_std_min",
    "log_std_max",
)
_STEP_FEATURES = 5  # penn.STEP_FEATURES, without importing torch
_PREDICTED_DIM = 3  # penn.PREDICTED_DIM
_BUFFERS = ("input_mean", "input_std", "output_mean", "output_std")
#: penn.ACTIVATIONS' names (a test keeps them equal), checked without torch.
ACTIVATION_NAMES = ("relu", "silu", "tanh")
# safetensors' own limit on the JSON header; a larger length prefix is not a header.


@dataclass(frozen=True, kw_only=True)
class CheckpointMetadata:
    """The metadata of a checkpoint, decoded.

    Attributes:
        path: the file it was read from.
        format_version: ``"1"``.
        safenav_version: the version that wrote it.
        architecture: ``num_members``, ``hidden_sizes`` (tuple), ``history_steps``,
            ``activation``, ``log_std_min``, ``log_std_max`` (the keywords of ``PENN``).
        training_config: the ``TrainingConfig`` fields it was trained with, if saved.
        extra: whatever the caller saved as ``extra``.
    """

    path: Path
    format_version: str
    safenav_version: str
    architecture: dict[str, Any]
    training_config: dict[str, Any] | None
    extra: dict[str, Any] | None


def _architecture(model: PENN) -> dict[str, Any]:
    return {
        "num_members": model.num_members,
        "hidden_sizes": list(model.hidden_sizes),
        "history_steps": model.history_steps,
        "activation": model.activation,
        "log_std_min": float(model.log_std_min),
        "log_std_max": float(model.log_std_max),
    }


def expected_tensor_shapes(architecture: Mapping[str, Any]) -> dict[str, tuple[int, ...]]:
    """The state-dict names and shapes a ``PENN`` of ``architecture`` has."""
    members = int(architecture["num_members"])
    input_dim = int(architecture["history_steps"]) * _STEP_FEATURES
    sizes = [input_dim, *(int(size) for size in architecture["hidden_sizes"]), 2 * _PREDICTED_DIM]
    shapes: dict[str, tuple[int, ...]] = {}
    for index in range(len(sizes) - 1):
        shapes[f"layers.{index}.weight"] = (members, sizes[index], sizes[index + 1])
        shapes[f"layers.{index}.bias"] = (members, sizes[index + 1])
    shapes["input_mean"] = shapes["input_std"] = (input_dim,)
    shapes["output_mean"] = shapes["output_std"] = (_PREDICTED_DIM,)
    return shapes


def _json(value: Any, *, name: str) -> str:
    try:
        return json.dumps(value, sort_keys=True, allow_nan=False)
    except (TypeError, ValueError) as error:
        raise ConfigError(f"{name}: must be JSON-serialisable ({error})") from None


def save_checkpoint(
    model: PENN,
    path: str | os.PathLike[str],
    *,
    training_config: Any = None,
    extra: Mapping[str, Any] | None = None,
) -> Path:
    """Writes ``model`` (float32) to ``path`` atomically; returns ``path``.

    Args:
        model: a ``safenav.dynamics.PENN``.
        path: the ``.safetensors`` file to write; parent folders are created.
        training_config: a ``TrainingConfig`` or a mapping of JSON-ready values.
        extra: any JSON-serialisable mapping (dataset names, metrics, ...).
    """
    from safenav.dynamics.penn import PENN

    if not isinstance(model, PENN):
        raise ConfigError(f"model: expected a safenav PENN, got {type(model)}")
    if training_config is not None and dataclasses.is_dataclass(training_config):
        training_config = dataclasses.asdict(training_config)  # type: ignore[arg-type]
    if training_config is not None and not isinstance(training_config, Mapping):
        raise ConfigError(
            f"training_config: expected a TrainingConfig or a mapping, got {type(training_config)}"
        )
    if extra is not None and not isinstance(extra, Mapping):
        raise ConfigError(f"extra: expected a mapping, got {type(extra)}")
    tensors = {
        name: np.ascontiguousarray(value.detach().cpu().numpy(), dtype=np.float32)
        for name, value in model.state_dict().items()
    }
    metadata = {
        "kind": KIND,
        "format_version": FORMAT_VERSION,
        "safenav_version": _core.__version__,
        "architecture": _json(_architecture(model), name="architecture"),
        "training_config": _json(
            None if training_config is None else dict(training_config), name="training_config"
        ),
        "extra": _json(None if extra is None else dict(extra), name="extra"),
        "tensors_sha256": tensors_digest(tensors),
    }

    def write(temporary: Path) -> None:
        safetensors.numpy.save_file(tensors, str(temporary), metadata=metadata)

    return atomic_write(path, write)


def _field(metadata: Mapping[str, str], key: str, *, path: Path) -> str:
    if key not in metadata:
        raise CheckpointError(f"{path}: metadata has no {key!r}")
    return metadata[key]


def _decoded(metadata: Mapping[str, str], key: str, *, path: Path) -> Any:
    try:
        return json.loads(_field(metadata, key, path=path))
    except json.JSONDecodeError as error:
        raise CheckpointError(f"{path}: metadata {key!r} is not valid JSON ({error})") from None


def _checked_architecture(value: Any, *, path: Path) -> dict[str, Any]:
    if not isinstance(value, dict):
        raise CheckpointError(f"{path}: metadata 'architecture' must be a JSON object")
    missing = [key for key in _ARCHITECTURE_KEYS if key not in value]
    unknown = sorted(set(value) - set(_ARCHITECTURE_KEYS))
    if missing or unknown:
        raise CheckpointError(
            f"{path}: architecture: missing keys {missing}, unknown keys {unknown}"
        )

    def whole(number: Any, *, name: str) -> int:
        if isinstance(number, bool) or not isinstance(number, int) or number < 1:
            raise CheckpointError(f"{path}: architecture {name} must be an integer >= 1")
        return number

    def real(number: Any, *, name: str) -> float:
        if isinstance(number, bool) or not isinstance(number, int | float):
            raise CheckpointError(f"{path}: architecture {name} must be a number")
        if not math.isfinite(number):
            raise CheckpointError(f"{path}: architecture {name} must be finite")
        return float(number)

    hidden = value["hidden_sizes"]
    if not isinstance(hidden, list):
        raise CheckpointError(f"{path}: architecture hidden_sizes must be a list")
    architecture = {
        "num_members": whole(value["num_members"], name="num_members"),
        "hidden_sizes": tuple(
            whole(size, name=f"hidden_sizes[{index}]") for index, size in enumerate(hidden)
        ),
        "history_steps": whole(value["history_steps"], name="history_steps"),
        "activation": value["activation"],
        "log_std_min": real(value["log_std_min"], name="log_std_min"),
        "log_std_max": real(value["log_std_max"], name="log_std_max"),
    }
    if architecture["activation"] not in ACTIVATION_NAMES:
        raise CheckpointError(
            f"{path}: architecture activation {architecture['activation']!r} is not one of "
            f"{ACTIVATION_NAMES}"
        )
    if not architecture["log_std_min"] < architecture["log_std_max"]:
        raise CheckpointError(f"{path}: architecture log_std_min must be < log_std_max")
    return architecture


def read_checkpoint(
    path: str | os.PathLike[str],
) -> tuple[dict[str, npt.NDArray[np.float32]], CheckpointMetadata]:
    """The checked tensors (float32 numpy, by state-dict name) and metadata of a file.

    Raises:
        FileNotFoundError: no file at ``path``.
        CheckpointError: not a safenav PENN checkpoint, truncated or corrupted, an
            unknown format version, or tensors that do not match the architecture.
    """
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(errno.ENOENT, "no checkpoint at this path", str(path))
    if not path.is_file():
        raise CheckpointError(f"{path}: not a file")
    check_safetensors_container(path)
    try:
        with safetensors.safe_open(path, framework="numpy") as handle:
            raw_metadata = handle.metadata()
            tensors = {name: handle.get_tensor(name) for name in handle.keys()}  # noqa: SIM118
    except (safetensors.SafetensorError, OSError, ValueError) as error:
        raise CheckpointError(f"{path}: unreadable safetensors file ({error})") from None

    if not raw_metadata:
        raise CheckpointError(f"{path}: no metadata; not a safenav checkpoint")
    kind = raw_metadata.get("kind")
    if kind != KIND:
        raise CheckpointError(f"{path}: kind {kind!r} is not a safenav PENN ({KIND!r})")
    version = _field(raw_metadata, "format_version", path=path)
    if version != FORMAT_VERSION:
        raise CheckpointError(
            f"{path}: format_version {version!r} is not supported (this safenav "
            f"{_core.__version__} reads {FORMAT_VERSION!r})"
        )
    architecture = _checked_architecture(
        _decoded(raw_metadata, "architecture", path=path), path=path
    )
    training_config = _decoded(raw_metadata, "training_config", path=path)
    extra = _decoded(raw_metadata, "extra", path=path)
    for key, value in (("training_config", training_config), ("extra", extra)):
        if value is not None and not isinstance(value, dict):
            raise CheckpointError(f"{path}: metadata {key!r} must be a JSON object or null")

    expected = expected_tensor_shapes(architecture)
    missing = sorted(set(expected) - set(tensors))
    unexpected = sorted(set(tensors) - set(expected))
    if missing or unexpected:
        raise CheckpointError(
            f"{path}: tensors do not match the architecture {architecture}: missing "
            f"{missing}, unexpected {unexpected}"
        )
    for name, shape in expected.items():
        tensor = tensors[name]
        if tensor.dtype != np.float32:
            raise CheckpointError(f"{path}: tensor {name!r} is {tensor.dtype}, expected float32")
        if tensor.shape != shape:
            raise CheckpointError(
                f"{path}: tensor {name!r} has shape {tensor.shape}, the architecture "
                f"{architecture} needs {shape}"
            )
    if tensors_digest(tensors) != _field(raw_metadata, "tensors_sha256", path=path):
        raise CheckpointError(f"{path}: tensor data corrupted (sha256 mismatch)")
    for name, tensor in tensors.items():
        if not np.isfinite(tensor).all():
            raise CheckpointError(f"{path}: tensor {name!r} has non-finite values")
    for name in ("input_std", "output_std"):
        if not (tensors[name] > 0).all():
            raise CheckpointError(f"{path}: tensor {name!r} must be > 0")
    metadata = CheckpointMetadata(
        path=path,
        format_version=version,
        safenav_version=_field(raw_metadata, "safenav_version", path=path),
        architecture=architecture,
        training_config=training_config,
        extra=extra,
    )
    return tensors, metadata


def load_checkpoint(path: str | os.PathLike[str]) -> tuple[PENN, CheckpointMetadata]:
    """A ``PENN`` (CPU, evaluation mode) and the metadata from a checkpoint file.

    Raises the errors of :func:`read_checkpoint`; an architecture that ``PENN`` rejects
    (e.g. an unknown activation) is a ``CheckpointError`` too.
    """
    import torch

    from safenav.dynamics.penn import PENN

    tensors, metadata = read_checkpoint(path)
    try:
        options: dict[str, Any] = {name: tensors[name] for name in _BUFFERS}
        model = PENN(**metadata.architecture, **options)
    except ConfigError as error:
        raise CheckpointError(f"{metadata.path}: invalid architecture ({error})") from None
    model.load_state_dict(
        {name: torch.from_numpy(np.array(array)) for name, array in tensors.items()}, strict=True
    )
    return model.eval(), metadata
