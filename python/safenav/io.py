"""File helpers. Every file safenav writes goes through `atomic_write`, so a crash
never leaves a half-written result in place of a good one."""

from __future__ import annotations

import dataclasses
import errno
import hashlib
import json
import os
import struct
import tempfile
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import safetensors
import safetensors.numpy

from safenav.errors import CheckpointError


def atomic_write(path: str | os.PathLike[str], write: Callable[[Path], None]) -> Path:
    """Calls `write(tmp_path)` on a temporary file beside `path`, fsyncs it and
    renames it over `path` (atomic on POSIX). The temporary file is removed if
    `write` raises. Returns `path`."""
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp_name = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp", dir=target.parent)
    os.close(fd)
    tmp = Path(tmp_name)
    try:
        # mkstemp creates the file 0600; give the result the mode a plain open()
        # would (0666 less the umask), so figures and checkpoints stay shareable.
        os.chmod(tmp, 0o666 & ~_current_umask())
        write(tmp)
        with open(tmp, "rb+") as handle:
            os.fsync(handle.fileno())
        os.replace(tmp, target)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return target


def atomic_write_text(path: str | os.PathLike[str], text: str) -> Path:
    """Writes `text` (UTF-8) to `path` atomically (`atomic_write`)."""

    def write(tmp: Path) -> None:
        tmp.write_text(text, encoding="utf-8")

    return atomic_write(path, write)


def save_figure(fig: Any, path: str | os.PathLike[str], *, dpi: float | None = None) -> Path:
    """Writes a matplotlib figure as PNG atomically and closes it (also on failure).
    `dpi=None` keeps matplotlib's `savefig.dpi`."""
    import matplotlib.pyplot as plt

    def write(tmp: Path) -> None:
        fig.savefig(tmp, format="png", dpi=dpi)

    try:
        return atomic_write(path, write)
    finally:
        plt.close(fig)


def _current_umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


# Safetensors files with metadata: the one implementation behind every checkpoint
# safenav writes (PENN, anomaly model, cost predictor).

MAX_SAFETENSORS_HEADER_BYTES = 100_000_000


def tensors_digest(tensors: Mapping[str, npt.NDArray[Any]]) -> str:
    """sha256 over names, dtypes, shapes and bytes: catches flipped bits in the data,
    which the safetensors header does not."""
    digest = hashlib.sha256()
    for name in sorted(tensors):
        array = np.ascontiguousarray(tensors[name])
        digest.update(f"{name}|{array.dtype.str}|{array.shape}|".encode())
        digest.update(array.tobytes())
    return digest.hexdigest()


def check_safetensors_container(path: Path) -> None:
    """Length prefix and JSON header, for messages clearer than safetensors' own."""
    size = path.stat().st_size
    with open(path, "rb") as handle:
        prefix = handle.read(8)
        if len(prefix) < 8:
            raise CheckpointError(
                f"{path}: not a safetensors file ({size} bytes, shorter than the 8-byte "
                "header length)"
            )
        (header_bytes,) = struct.unpack("<Q", prefix)
        if header_bytes > min(size - 8, MAX_SAFETENSORS_HEADER_BYTES):
            raise CheckpointError(
                f"{path}: not a safetensors file, or truncated: the header length says "
                f"{header_bytes} bytes, the file has {size - 8} after it"
            )
        header = handle.read(header_bytes)
    try:
        decoded = json.loads(header.decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as error:
        raise CheckpointError(f"{path}: corrupted safetensors header ({error})") from None
    if not isinstance(decoded, dict):
        raise CheckpointError(f"{path}: corrupted safetensors header (not a JSON object)")
    ends = [
        entry["data_offsets"][1]
        for name, entry in decoded.items()
        if name != "__metadata__"
        and isinstance(entry, dict)
        and isinstance(entry.get("data_offsets"), list)
        and len(entry["data_offsets"]) == 2
        and isinstance(entry["data_offsets"][1], int)
    ]
    available = size - 8 - header_bytes
    if ends and max(ends) > available:
        raise CheckpointError(
            f"{path}: truncated: the tensors need {max(ends)} bytes of data, the file has "
            f"{available}"
        )


def save_safetensors(
    path: str | os.PathLike[str],
    tensors: Mapping[str, npt.NDArray[Any]],
    metadata: Mapping[str, str],
) -> Path:
    """Writes `tensors` with `metadata` plus `tensors_sha256`, atomically."""
    full = {**metadata, "tensors_sha256": tensors_digest(tensors)}

    def write(temporary: Path) -> None:
        safetensors.numpy.save_file(dict(tensors), str(temporary), metadata=full)

    return atomic_write(path, write)


def load_safetensors(
    path: str | os.PathLike[str], *, kind: str, format_version: str
) -> tuple[dict[str, npt.NDArray[Any]], dict[str, str], Path]:
    """The checked tensors and metadata of a file written by `save_safetensors`."""
    where = Path(path)
    if not where.exists():
        raise FileNotFoundError(errno.ENOENT, "no checkpoint at this path", str(where))
    if not where.is_file():
        raise CheckpointError(f"{where}: not a file")
    check_safetensors_container(where)
    try:
        with safetensors.safe_open(where, framework="numpy") as handle:
            metadata = dict(handle.metadata() or {})
            tensors = {name: handle.get_tensor(name) for name in handle.keys()}  # noqa: SIM118
    except (safetensors.SafetensorError, OSError, ValueError) as error:
        raise CheckpointError(f"{where}: unreadable safetensors file ({error})") from None
    if metadata.get("kind") != kind:
        raise CheckpointError(f"{where}: kind {metadata.get('kind')!r} is not {kind!r}")
    if metadata.get("format_version") != format_version:
        raise CheckpointError(
            f"{where}: format_version {metadata.get('format_version')!r} is not supported "
            f"(this safenav reads {format_version!r})"
        )
    if tensors_digest(tensors) != metadata.get("tensors_sha256"):
        raise CheckpointError(f"{where}: tensor data corrupted (sha256 mismatch)")
    for name, tensor in tensors.items():
        if tensor.dtype.kind == "f" and not np.isfinite(tensor).all():
            raise CheckpointError(f"{where}: tensor {name!r} has non-finite values")
    return tensors, metadata, where


def decoded_field(metadata: Mapping[str, str], key: str, *, path: Path) -> Any:
    if key not in metadata:
        raise CheckpointError(f"{path}: metadata has no {key!r}")
    try:
        return json.loads(metadata[key])
    except json.JSONDecodeError as error:
        raise CheckpointError(f"{path}: metadata {key!r} is not valid JSON ({error})") from None


def config_from(kind: type[Any], value: Any, *, path: Path) -> Any:
    """A frozen config dataclass from its `asdict` JSON (lists back to tuples)."""
    if not isinstance(value, dict):
        raise CheckpointError(f"{path}: {kind.__name__} must be a JSON object")
    names = {f.name for f in dataclasses.fields(kind)}
    if set(value) != names:
        raise CheckpointError(
            f"{path}: {kind.__name__} keys {sorted(value)} are not {sorted(names)}"
        )
    args = {k: tuple(v) if isinstance(v, list) else v for k, v in value.items()}
    try:
        return kind(**args)
    except (TypeError, ValueError) as error:
        raise CheckpointError(f"{path}: invalid {kind.__name__} ({error})") from None
