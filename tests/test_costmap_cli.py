"""`safenav costmap build-dataset | train | evaluate | calibrate-anomaly | plot-drive` end
to end in quick mode, the metrics it writes against a direct recomputation, and bad input."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from safenav.cli import main
from safenav.errors import CheckpointError, InvalidValueError
from safenav.io import load_safetensors
from safenav.perception.dataset import load_cost_dataset, save_cost_dataset
from safenav.perception.predictor import FORMAT_VERSION, KIND, CostmapPredictor
from safenav.perception.training import split_samples, train_cost_model


@pytest.fixture(scope="module")
def pipeline(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("costmap")
    data, model, report = root / "data.npz", root / "model.safetensors", root / "eval"
    assert main(["costmap", "build-dataset", "--quick", "--out", str(data)]) == 0
    assert (
        main(["costmap", "train", "--quick", "--quiet", "--data", str(data), "--out", str(model)])
        == 0
    )
    args = ["costmap", "evaluate", "--quick", "--quiet", "--checkpoint", str(model)]
    assert main([*args, "--out", str(report)]) == 0
    return {"root": root, "data": data, "model": model, "report": report}


@pytest.mark.slow
def test_quick_pipeline_writes_dataset_checkpoint_metrics_and_figures(
    pipeline: dict[str, Path],
) -> None:
    samples, config = load_cost_dataset(pipeline["data"])
    # The default data are generated training courses (never q2 or q3): one rough and
    # one grassland course in quick mode.
    assert {s.env_family for s in samples} == {"rough", "grassland"}
    assert {s.scenario for s in samples} == {"rough-0000000", "grassland-0000000"}
    assert all(s.num_labelled > 0 for s in samples)
    # The rough course has banks in view: the never-driven mask is there and not
    # empty, and the wheels never touch it (it is ground truth the driver avoids).
    masks: dict[str, list[np.ndarray]] = {s.scenario: [] for s in samples}
    for s in samples:
        assert s.never_driven is not None and s.never_driven.shape == s.label_cost.shape
        masks[s.scenario].append(s.never_driven)
    assert np.any(masks["rough-0000000"])
    driven = np.stack([np.isfinite(s.label_cost) for s in samples])
    steep = np.stack([s.never_driven for s in samples if s.never_driven is not None])
    assert (driven & steep).sum() <= 0.01 * driven.sum()
    predictor = CostmapPredictor.from_checkpoint(pipeline["model"])
    assert predictor.pillar_config == config and predictor.anomaly is not None
    sample = samples[0]
    costmap = predictor.predict(
        sample.points, speed_mps=sample.speed_mps, world_from_sensor=sample.world_from_sensor
    )
    assert {"stable", "stable_std", "track"} <= set(costmap.layer_names)
    report = pipeline["report"]
    rows = json.loads((report / "metrics.json").read_text())["rows"]
    assert [r["family"] for r in rows] == ["grassland", "rough", "all"]
    csv_lines = (report / "metrics.csv").read_text().strip().splitlines()
    assert len(csv_lines) == 4 and csv_lines[0].startswith("family,")
    for name in ("rough-0000000", "grassland-0000000"):
        png = report / "figures" / f"{name}.png"
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.slow
def test_reported_network_metrics_match_a_direct_recomputation(pipeline: dict[str, Path]) -> None:
    """The table's network MSE and sigma coverage, recomputed here from the checkpoint
    and the split (quick mode thins the held-out block to 6 evenly spaced sweeps)."""
    samples, _ = load_cost_dataset(pipeline["data"])
    predictor = CostmapPredictor.from_checkpoint(pipeline["model"])
    split = split_samples(samples, validation_fraction=0.2, held_out_fraction=0.3, gap_secs=1.0)
    held = list(split.held_out)
    held = held[:: max(1, math.ceil(len(held) / 6))]
    errors, sigmas = [], []
    for i in held:
        s = samples[i]
        pred = predictor.predict_sensor(s.points, speed_mps=s.speed_mps)
        mask = np.isfinite(s.label_cost)
        errors.append((pred.mu - s.label_cost)[mask].astype(np.float64))
        sigmas.append(pred.sigma[mask].astype(np.float64))
    error, sigma = np.concatenate(errors), np.concatenate(sigmas)
    row = json.loads((pipeline["report"] / "metrics.json").read_text())["rows"][-1]
    assert row["num_cells"] == error.size
    assert row["mse"]["network"] == pytest.approx(np.mean(error**2), rel=1e-4)
    assert row["within_1_sigma"] == pytest.approx(np.mean(np.abs(error) <= sigma), abs=1e-6)
    assert row["within_2_sigma"] == pytest.approx(np.mean(np.abs(error) <= 2 * sigma), abs=1e-6)


@pytest.mark.slow
def test_calibrate_anomaly_flags_the_false_alarm_rate_of_validation_driven_cells(
    pipeline: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "calibrated.safetensors"
    args = ["costmap", "calibrate-anomaly", "--checkpoint", str(pipeline["model"])]
    assert main([*args, "--out", str(out), "--false-alarm-rate", "0.1"]) == 0
    assert "flagged" in capsys.readouterr().out
    anomaly = CostmapPredictor.from_checkpoint(out).anomaly
    assert anomaly is not None and anomaly.false_alarm_rate == pytest.approx(0.1)
    _, metadata, _ = load_safetensors(out, kind=KIND, format_version=FORMAT_VERSION)
    report = json.loads(metadata["extra"])["anomaly_calibration"]
    assert report["driven_cells"] > 0 and report["flagged_driven"] <= 0.1 + 1e-3
    # The training command calibrates too, on the same validation drives.
    trained = CostmapPredictor.from_checkpoint(pipeline["model"]).anomaly
    assert trained is not None and trained.false_alarm_rate == pytest.approx(0.05)
    assert main([*args, "--false-alarm-rate", "1.5"]) == 2
    assert "--false-alarm-rate" in capsys.readouterr().err
    assert main([*args, "--gap-secs", "1.0"]) == 2
    assert "give all three" in capsys.readouterr().err


def test_plot_drive(tmp_path: Path) -> None:
    out = tmp_path / "drive.png"
    assert (
        main(["costmap", "plot-drive", "--scenario", "flat", "--steps", "30", "--out", str(out)])
        == 0
    )
    assert out.read_bytes()[:4] == b"\x89PNG" and out.stat().st_size < 300_000


def test_missing_dataset_is_an_error_naming_the_file(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    missing = tmp_path / "nope.npz"
    assert main(["costmap", "train", "--data", str(missing), "--out", str(tmp_path / "m")]) == 2
    assert str(missing) in capsys.readouterr().err
    with pytest.raises(FileNotFoundError):
        load_cost_dataset(missing)


@pytest.mark.slow
def test_corrupted_checkpoint_raises_checkpoint_error(
    pipeline: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    raw = bytearray(pipeline["model"].read_bytes())
    raw[len(raw) // 2] ^= 0xFF
    bad = tmp_path / "bad.safetensors"
    bad.write_bytes(bytes(raw))
    with pytest.raises(CheckpointError):
        CostmapPredictor.from_checkpoint(bad)
    truncated = tmp_path / "truncated.safetensors"
    truncated.write_bytes(bytes(raw[:100]))
    with pytest.raises(CheckpointError):
        CostmapPredictor.from_checkpoint(truncated)
    args = ["costmap", "evaluate", "--checkpoint", str(bad), "--out", str(tmp_path / "e")]
    assert main(args) == 2
    assert "bad.safetensors" in capsys.readouterr().err


def test_empty_dataset_is_rejected(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    empty = save_cost_dataset([], tmp_path / "empty.npz")
    assert main(["costmap", "train", "--data", str(empty), "--out", str(tmp_path / "m")]) == 2
    assert "no samples" in capsys.readouterr().err
    from safenav.perception.pillars import PillarConfig

    with pytest.raises(InvalidValueError):
        train_cost_model([], pillar_config=PillarConfig())


@pytest.mark.slow
def test_checkpoint_of_another_kind_is_rejected(pipeline: dict[str, Path], tmp_path: Path) -> None:
    from safenav.perception.anomaly import AnomalyModel

    predictor = CostmapPredictor.from_checkpoint(pipeline["model"])
    assert predictor.anomaly is not None
    other = predictor.anomaly.save(tmp_path / "anomaly.safetensors")
    with pytest.raises(CheckpointError):
        CostmapPredictor.from_checkpoint(other)
    assert isinstance(AnomalyModel.load(other), AnomalyModel)


def test_the_cli_registers_every_command_without_importing_torch() -> None:
    """`safenav --help` (and so `safenav demo`) does not pay torch's import: the
    costmap and dynamics commands import their heavy modules inside the handlers."""
    import subprocess
    import sys

    script = (
        "import sys\n"
        "from safenav.cli import main\n"
        "for argv in (['--help'], ['costmap', 'train', '--help'], ['dynamics', '--help']):\n"
        "    try:\n"
        "        main(argv)\n"
        "    except SystemExit:\n"
        "        pass\n"
        "print(sorted(m for m in sys.modules if m.split('.')[0] == 'torch')[:3])\n"
    )
    result = subprocess.run(
        [sys.executable, "-c", script], capture_output=True, text=True, timeout=60, check=True
    )
    assert result.stdout.strip().splitlines()[-1] == "[]", result.stdout[-500:]


@pytest.mark.slow
def test_sigma_scale_is_the_validation_nll_minimiser(pipeline: dict[str, Path]) -> None:
    """The checkpoint's `sigma_scale` is sqrt(mean(r^2 / sigma^2)) over the validation
    cells of the raw network, and no other scale gives a lower validation NLL."""
    from safenav.perception.training import predict_batch

    samples, config = load_cost_dataset(pipeline["data"])
    predictor = CostmapPredictor.from_checkpoint(pipeline["model"])
    split = split_samples(samples, validation_fraction=0.2, held_out_fraction=0.3, gap_secs=1.0)
    validation = [samples[i] for i in split.validation]
    mu, sigma = predict_batch(predictor.network, validation, config)
    cost = np.stack([s.label_cost for s in validation])
    mask = np.isfinite(cost)
    z2 = ((cost[mask] - mu[mask]) / sigma[mask]).astype(np.float64) ** 2
    assert predictor.sigma_scale == pytest.approx(math.sqrt(z2.mean()), rel=1e-4)
    assert predictor.sigma_scale != 1.0

    def nll(scale: float) -> float:
        return float(np.mean(np.log(scale * sigma[mask]) + z2 / (2 * scale**2)))

    best = nll(predictor.sigma_scale)
    for factor in (0.5, 0.9, 0.99, 1.01, 1.1, 2.0):
        assert best < nll(predictor.sigma_scale * factor)
