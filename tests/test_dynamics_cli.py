"""`safenav dynamics ...` end to end, and the learning-curve experiment at a tiny budget."""

from __future__ import annotations

import csv

from safenav.cli import main
from safenav.dynamics.experiments import run_learning_curves


def test_collect_train_evaluate(tmp_path, capsys) -> None:
    data, checkpoint = tmp_path / "data", tmp_path / "model.safetensors"
    args = [
        "dynamics",
        "collect",
        "--policy",
        "random",
        "--episodes",
        "2",
        "--steps",
        "40",
        "--scenario",
        "flat",
    ]
    assert main([*args, "--out", str(data)]) == 0
    assert len(list(data.glob("*.npz"))) == 2
    train = ["dynamics", "train", "--data", str(data), "--out", str(checkpoint)]
    assert main([*train, "--epochs", "2", "--quiet", "--held-out-fraction", "0.5"]) == 0
    assert checkpoint.is_file()
    capsys.readouterr()
    assert main(["dynamics", "evaluate", "--checkpoint", str(checkpoint), "--data", str(data)]) == 0
    text = capsys.readouterr().out
    for line in ("one-step RMSE", "NLL", "mean JRD", "30-step RMSE"):
        assert line in text
    assert not list(tmp_path.rglob(".*.tmp")), "an atomic write left a temporary file"


def test_active_collection_with_the_trained_checkpoint(tmp_path, capsys) -> None:
    data = tmp_path / "data"
    main(
        [
            "dynamics",
            "collect",
            "--policy",
            "random",
            "--episodes",
            "2",
            "--steps",
            "30",
            "--out",
            str(data),
        ]
    )
    checkpoint = tmp_path / "m.safetensors"
    main(
        [
            "dynamics",
            "train",
            "--data",
            str(data),
            "--out",
            str(checkpoint),
            "--epochs",
            "1",
            "--quiet",
            "--held-out-fraction",
            "0.5",
        ]
    )
    args = [
        "dynamics",
        "collect",
        "--policy",
        "active",
        "--episodes",
        "1",
        "--steps",
        "15",
        "--scenario",
        "flat",
    ]
    assert main([*args, "--out", str(tmp_path / "a"), "--checkpoint", str(checkpoint)]) == 0
    assert len(list((tmp_path / "a").glob("*.npz"))) == 1


def test_errors_exit_2_with_a_message(tmp_path, capsys) -> None:
    args = ["dynamics", "collect", "--policy", "active", "--episodes", "1", "--steps", "5"]
    assert main([*args, "--out", str(tmp_path)]) == 2
    assert "--checkpoint" in capsys.readouterr().err
    assert main(["dynamics", "train", "--data", str(tmp_path), "--out", str(tmp_path / "m")]) == 2
    assert "no episode recordings" in capsys.readouterr().err
    missing = str(tmp_path / "missing.safetensors")
    assert main(["dynamics", "evaluate", "--checkpoint", missing, "--data", str(tmp_path)]) == 2


def test_learning_curves_at_a_tiny_budget(tmp_path) -> None:
    result = run_learning_curves(
        budget_steps=80,
        rounds=2,
        seed=0,
        out_dir=tmp_path,
        epochs=1,
        steps_per_episode=40,
        held_out_episodes_per_kind=1,
        scenario="flat",
    )
    with open(result.csv_path) as handle:
        rows = list(csv.DictReader(handle))
    assert {row["strategy"] for row in rows} == {"active", "random", "sinusoidal"}
    assert len(rows) == 6
    for row in rows:
        assert 0 < int(row["steps_collected"]) <= 80
        assert float(row["rmse30_vx"]) >= 0 and float(row["aggr_jrd"]) >= 0
    assert result.png_path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "active" in result.verdict
    assert set(result.checkpoints) == {"active", "random", "sinusoidal"}
