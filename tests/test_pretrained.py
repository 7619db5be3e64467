"""`safenav.pretrained`: the shipped weights load as what they claim to be, the manifest
describes them, and unknown names raise a `SafenavError`."""

from __future__ import annotations

import hashlib

import pytest

import safenav
from safenav import pretrained
from safenav.errors import ConfigError, SafenavError


def test_paths_of_the_shipped_weights_load_as_their_models() -> None:
    from safenav.perception import CostmapPredictor

    predictor = CostmapPredictor.from_checkpoint(pretrained.path("costmodel"))
    assert predictor.anomaly is not None
    dynamics = safenav.EnsembleDynamics.from_checkpoint(pretrained.path("penn"))
    assert dynamics.num_members >= 2
    for name in pretrained.NAMES:
        assert pretrained.path(name).stat().st_size < 20_000_000


def test_the_manifest_describes_the_shipped_files() -> None:
    manifest = pretrained.manifest()
    assert manifest["format"] == "safenav.pretrained"
    for name in pretrained.NAMES:
        entry = manifest["files"][name]
        data = pretrained.path(name).read_bytes()
        assert entry["bytes"] == len(data)
        assert entry["sha256"] == hashlib.sha256(data).hexdigest()
    assert manifest["command"].startswith("safenav pretrain")
    assert "q2" in manifest["seed_split"]["never"]


def test_unknown_name_is_a_safenav_error() -> None:
    with pytest.raises(ConfigError, match="costmodel") as caught:
        pretrained.path("resnet")
    assert isinstance(caught.value, SafenavError)
