"""The weights shipped in the package, produced by `safenav pretrain` (see
`safenav.workflows.pretrain`): the cost network with its anomaly model (`"costmodel"`, a
`CostmapPredictor` checkpoint) and the PENN (`"penn"`, an `EnsembleDynamics`
checkpoint), with a manifest of how they were made.

    >>> from safenav.perception import CostmapPredictor
    >>> predictor = CostmapPredictor.from_checkpoint(safenav.pretrained.path("costmodel"))
    >>> dynamics = safenav.EnsembleDynamics.from_checkpoint(safenav.pretrained.path("penn"))
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

from safenav.errors import CheckpointError, ConfigError

__all__ = ["MANIFEST_FILE", "NAMES", "directory", "manifest", "path"]

NAMES: dict[str, str] = {
    "costmodel": "costmodel.safetensors",
    "costmodel_meta": "costmodel_meta.safetensors",
    "penn": "penn.safetensors",
}
"""Shipped weight names and their files."""
MANIFEST_FILE = "manifest.json"


def directory() -> Path:
    """The folder holding the shipped files (inside the installed package)."""
    return Path(__file__).resolve().parent


def path(name: str, *, weights_dir: str | os.PathLike[str] | None = None) -> Path:
    """The file of the shipped weights `name` (`"costmodel"`, `"costmodel_meta"`, the
    meta-trained cost network of `Navigator.pretrained("ours_adapt")`, or `"penn"`);
    with `weights_dir`, the file of that name in a folder laid out like this one
    (e.g. the weights `safenav reproduce` trained).

    Raises:
        ConfigError: an unknown name (the message lists the known ones).
        FileNotFoundError: the package was installed without its weights, or
            `weights_dir` lacks them.
    """
    if name not in NAMES:
        raise ConfigError(
            f"unknown pretrained weights {name!r}; shipped: {', '.join(sorted(NAMES))}"
        )
    folder = directory() if weights_dir is None else Path(weights_dir)
    file = folder / NAMES[name]
    if not file.is_file():
        where = "the package" if weights_dir is None else str(folder)
        raise FileNotFoundError(2, f"weights {name!r} missing from {where}", str(file))
    return file


def manifest() -> dict[str, Any]:
    """The provenance of the shipped weights (command, data hours, seeds, training wall
    time, package version, file sizes and SHA-256), as written by `safenav pretrain`.

    Raises:
        FileNotFoundError: no manifest in the package; CheckpointError: not valid JSON.
    """
    file = directory() / MANIFEST_FILE
    if not file.is_file():
        raise FileNotFoundError(2, "pretrained manifest missing from the package", str(file))
    try:
        data = json.loads(file.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as error:
        raise CheckpointError(f"{file}: not a valid manifest ({error})") from error
    if not isinstance(data, dict):
        raise CheckpointError(f"{file}: the manifest is not a JSON object")
    return data
