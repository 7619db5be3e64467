"""`safenav pretrain --quick` end to end: datasets from training courses only, a
cost model and a PENN that load, a held-out evaluation on other courses, and a
manifest that describes the files."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import pytest

import safenav
from safenav.cli import main
from safenav.perception.dataset import load_cost_dataset
from safenav.sim.courses import HELD_OUT_SEEDS, TRAINING_SEEDS


def _seed(name: str) -> int:
    return int(name.rsplit("-", 1)[1])


@pytest.fixture(scope="module")
def run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("pretrain")
    weights = out / "installed"
    args = ["pretrain", "--quick", "--quiet", "--out", str(out), "--weights-dir", str(weights)]
    assert main([*args, "--torch-threads", "1"]) == 0
    return out


@pytest.mark.slow
def test_quick_pretrain_writes_loadable_weights_and_a_manifest(run: Path) -> None:
    from safenav.perception import CostmapPredictor

    manifest = json.loads((run / "manifest.json").read_text())
    assert manifest["profile"] == "quick"
    assert manifest["command"].startswith("safenav pretrain --out")
    assert manifest["package_version"] == safenav.__version__
    predictor = CostmapPredictor.from_checkpoint(run / "costmodel.safetensors")
    assert predictor.anomaly is not None
    dynamics = safenav.EnsembleDynamics.from_checkpoint(run / "penn.safetensors")
    assert dynamics.num_members == manifest["penn"]["members"]
    for key in ("costmodel", "penn"):
        entry = manifest["files"][key]
        installed = run / "installed" / entry["file"]
        assert hashlib.sha256(installed.read_bytes()).hexdigest() == entry["sha256"]
    assert (run / "installed" / "manifest.json").read_text() == (run / "manifest.json").read_text()
    assert manifest["costmodel"]["dataset"]["driving_hours"] > 0
    assert manifest["penn"]["transitions"] >= 100
    assert manifest["penn"]["held_out"]["held_out_episodes"] >= 1


@pytest.mark.slow
def test_training_data_comes_from_training_seeds_and_evaluation_from_held_out(run: Path) -> None:
    train, _ = load_cost_dataset(run / "cost_dataset.npz")
    held, _ = load_cost_dataset(run / "held_out_dataset.npz")
    train_names = {s.scenario for s in train}
    held_names = {s.scenario for s in held}
    assert train_names and held_names and train_names.isdisjoint(held_names)
    assert all(_seed(n) in TRAINING_SEEDS for n in train_names)
    assert all(_seed(n) in HELD_OUT_SEEDS for n in held_names)
    assert not {"q2", "q3"} & (train_names | held_names)
    rows = json.loads((run / "eval" / "metrics.json").read_text())["rows"]
    assert rows[-1]["family"] == "all" and rows[-1]["num_cells"] > 0
    manifest = json.loads((run / "manifest.json").read_text())
    assert set(manifest["costmodel_evaluation"]["dataset"]["courses"]) >= held_names
