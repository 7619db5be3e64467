"""File helpers. Every file safenav writes goes through `atomic_write`, so a crash
never leaves a half-written result in place of a good one."""

from __future__ import annotations

import dataclasses
import errno
import hashlib
import json
import os
import signal
import struct
import tempfile
import threading
from collections.abc import Callable, Iterator, Mapping
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import safetensors
import safetensors.numpy

from safenav.errors import CheckpointError, ConfigError


def atomic_write(path: str | os.PathLike[str], write: Callable[[Path], None]) -> Path:
    """Calls `write(tmp_path)` on a temporary file beside `path`, fsyncs it and
    renames it over `path` (atomic on POSIX). The temporary file is removed if
    `write` raises. Returns `path`."""
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp_name = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp", dir=target.parent)
    os.close(fd)
    tmp = Path(tmp_name)
    with _sigterm_unwinds():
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


def atomic_copy(source: str | os.PathLike[str], target: str | os.PathLike[str]) -> Path:
    """Copies `source` to `target` atomically (`atomic_write`); returns `target`."""
    import shutil

    def write(tmp: Path) -> None:
        shutil.copyfile(source, tmp)

    return atomic_write(target, write)


def atomic_write_text(path: str | os.PathLike[str], text: str) -> Path:
    """Writes `text` (UTF-8) to `path` atomically (`atomic_write`)."""

    def write(tmp: Path) -> None:
        tmp.write_text(text, encoding="utf-8")

    return atomic_write(path, write)


@contextmanager
def _sigterm_unwinds() -> Iterator[None]:
    """SIGTERM's default action ends the process on the spot, so no `except` or
    `finally` runs and a temporary file stays behind. While this is active (main
    thread, no handler of the caller's own), SIGTERM raises `SystemExit(143)`
    instead: the cleanup runs and the process still exits with the status a
    terminated one reports to a shell (128 + 15)."""
    if (
        threading.current_thread() is not threading.main_thread()
        or signal.getsignal(signal.SIGTERM) is not signal.SIG_DFL
    ):
        yield
        return

    def terminate(signum: int, _frame: object) -> None:
        raise SystemExit(128 + signum)

    signal.signal(signal.SIGTERM, terminate)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, signal.SIG_DFL)


def check_output_file(path: str | os.PathLike[str], *, option: str) -> Path:
    """Raises `ConfigError` naming `option` if a file cannot be written at `path`
    (a folder is there, or the folder it would go in cannot be created or written),
    so a command fails before its work rather than after it."""
    target = Path(path)
    if target.is_dir():
        raise ConfigError(f"{option}: {target} is a folder, expected a file path")
    _check_writable_folder(target.parent, option=option, what=str(target))
    return target


def check_output_folder(path: str | os.PathLike[str], *, option: str) -> Path:
    """Raises `ConfigError` naming `option` if `path` is a file or a folder that
    cannot be created or written."""
    target = Path(path)
    if target.exists() and not target.is_dir():
        raise ConfigError(f"{option}: {target} is a file, expected a folder")
    _check_writable_folder(target, option=option, what=str(target))
    return target


def _check_writable_folder(folder: Path, *, option: str, what: str) -> None:
    # The nearest folder that exists decides: the missing ones below it are created
    # by the write, which needs write access there.
    existing = folder if str(folder) else Path(".")
    while not existing.exists():
        if existing.parent == existing:
            break
        existing = existing.parent
    if not existing.is_dir():
        raise ConfigError(f"{option}: cannot write {what}: {existing} is not a folder")
    if not os.access(existing, os.W_OK | os.X_OK):
        raise ConfigError(f"{option}: cannot write {what}: {existing} is not writable")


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


def file_sha256(path: str | os.PathLike[str]) -> str:
    """The SHA-256 of a file's bytes, read in 1 MiB blocks."""
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        for block in iter(lambda: handle.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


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
    """Length prefix and JSON header, for messages clearer than safetensors' own.
    Every checkpoint is opened here first, so a file that exists but cannot be read
    (permissions, an I/O error) becomes a `CheckpointError` here, not a bare
    `OSError`; a missing one stays `FileNotFoundError`."""
    try:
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
    except FileNotFoundError:
        raise
    except OSError as error:
        raise CheckpointError(f"{path}: cannot be read ({error.strerror or error})") from None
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
