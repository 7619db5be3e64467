"""`safenav dynamics ...` end to end, and the learning-curve experiment at a tiny budget."""

from __future__ import annotations

import csv
import math

import numpy as np
import pytest
import torch

from safenav.cli import main
from safenav.dynamics.checkpoint import save_checkpoint
from safenav.dynamics.data import Episode, build_transitions
from safenav.dynamics.penn import PENN
from safenav.errors import ConfigError
from safenav.workflows.dynamics_experiments import (
    aggressive_mask,
    aggressive_states,
    plot_learning_curves,
    read_learning_curves,
    run_deployment_comparison,
    run_learning_curves,
)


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


@pytest.mark.slow
def test_learning_curves_at_a_tiny_budget(tmp_path) -> None:
    result = run_learning_curves(
        budget_steps=80,
        rounds=2,
        seeds=(0, 1),
        out_dir=tmp_path,
        epochs=1,
        steps_per_episode=40,
        held_out_episodes_per_kind=1,
        strategies=("active", "random", "sinusoidal", "task_only"),
        scenario="flat",
    )
    with open(result.csv_path) as handle:
        rows = list(csv.DictReader(handle))
    assert {row["strategy"] for row in rows} == {"active", "random", "sinusoidal", "task_only"}
    assert len(rows) == 4 * 2 * 2
    for row in rows:
        assert 0 < int(row["steps_collected"]) <= 80
        assert 0 < int(row["num_samples"]) <= int(row["steps_collected"])
        # A model trained one epoch cannot be exact, nor an ensemble of random inits
        # agree: both are positive and finite (a NaN, 0 or inf is a broken metric).
        assert 0 < float(row["rmse30_vx"]) < 100, row
        assert 0 < float(row["aggr_jrd"]) < 1e6, row
    # Round 0 of the MPPI strategies is random's round 0: same data, same model.
    by_key = {(r["strategy"], r["seed"], r["round"]): r for r in rows}
    for seed in ("0", "1"):
        for strategy in ("active", "task_only"):
            assert by_key[(strategy, seed, "0")]["nll"] == by_key[("random", seed, "0")]["nll"]
            assert by_key[(strategy, seed, "1")]["nll"] != by_key[("random", seed, "1")]["nll"]
    # Seeds differ in data, the held-out set does not: the metrics differ per seed.
    assert by_key[("random", "0", "1")]["nll"] != by_key[("random", "1", "1")]["nll"]
    with open(result.summary_csv_path) as handle:
        summary = list(csv.DictReader(handle))
    assert len(summary) == 4 * 2 and all(row["num_seeds"] == "2" for row in summary)
    row = next(r for r in summary if r["strategy"] == "random" and r["round"] == "1")
    values = [float(by_key[("random", s, "1")]["nll"]) for s in ("0", "1")]
    assert float(row["nll_mean"]) == pytest.approx(np.mean(values), rel=1e-5)
    assert float(row["nll_std"]) == pytest.approx(np.std(values, ddof=1), rel=1e-4, abs=1e-6)
    assert result.png_path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "active" in result.verdict and "2 seed(s)" in result.verdict
    # The CSV holds everything: the verdict and figure can be redone from it.
    png, verdict = plot_learning_curves(result.csv_path, tmp_path / "again.png")
    assert verdict == result.verdict and png.read_bytes()[:4] == b"\x89PNG"
    assert len(read_learning_curves(result.csv_path)) == len(result.points)
    assert set(result.checkpoints) == {
        (s, seed) for s in ("active", "random", "sinusoidal", "task_only") for seed in (0, 1)
    }


def test_learning_curves_reject_bad_seeds(tmp_path) -> None:
    for seeds in ([], [0, 0], [100], [-1]):
        with pytest.raises(ConfigError, match="seeds"):
            run_learning_curves(out_dir=tmp_path, seeds=seeds, scenario="flat")


def test_aggressive_samples_and_states_agree() -> None:
    steps = 40
    states = np.zeros((steps + 1, 6))
    states[:, 3] = np.linspace(0.0, 12.0, steps + 1)  # vx
    states[:, 5] = np.where(np.arange(steps + 1) % 3 == 0, 0.6, 0.0)  # yaw rate
    actions = np.zeros((steps, 2))
    episode = Episode(states, actions, 0.1, "ramp")
    flags = aggressive_states(episode)
    vx, yaw_rate = states[:, 3], states[:, 5]
    expected = (vx >= 8.0) | (np.abs(vx * yaw_rate) >= 3.0)
    np.testing.assert_array_equal(flags, expected)
    assert 0 < flags.sum() < steps + 1  # both kinds present: the test can tell them apart
    data = build_transitions([episode])
    np.testing.assert_array_equal(aggressive_mask(data), flags[data.step_index])


def test_deploy_compares_settings_on_the_same_seeds(tmp_path, capsys) -> None:
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(0)
        checkpoint = save_checkpoint(PENN(), tmp_path / "m.safetensors")
    args = ["dynamics", "deploy", "--checkpoint", str(checkpoint), "--scenario", "flat"]
    args += ["--runs", "2", "--max-steps", "12", "--num-samples", "32"]
    args += ["--disagreement-weight", "5", "50", "--disagreement-reject", "0.5"]
    assert main([*args, "--out", str(tmp_path / "deploy.csv"), "--quiet"]) == 0
    assert "reject>0.5" in capsys.readouterr().out
    with open(tmp_path / "deploy.csv") as handle:
        rows = list(csv.DictReader(handle))
    runs = [row for row in rows if row["seed"] != "mean"]
    assert [row["setting"] for row in rows if row["seed"] == "mean"] == [
        "w_D=0",
        "+w_D=5",
        "+w_D=50",
        "+w_D=5 reject>0.5",
    ]
    assert len(runs) == 8 and {row["seed"] for row in runs} == {"0", "1"}
    for row in runs:
        assert row["termination"] == "max_steps" and int(row["steps"]) == 12
        assert 0 <= float(row["mean_jrd"]) <= float(row["max_jrd"])
        # 12 steps of 0.1 s at no more than the 12 m/s speed limit, and a PENN
        # commanded from rest still moves the car.
        assert 0 < float(row["distance_m"]) <= 12 * 0.1 * 12.0 + 1e-3, row
    # w_D changes what the controller does (the same seeds, different paths).
    driven = {row["setting"]: row["mean_jrd"] for row in runs if row["seed"] == "0"}
    assert driven["w_D=0"] != driven["+w_D=50"], rows
    with pytest.raises(ConfigError, match="disagreement_weights"):
        run_deployment_comparison(checkpoint, disagreement_weights=[0.0], scenario="flat")


def test_deploy_target_speeds_and_percentile_reject(tmp_path, capsys) -> None:
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(0)
        checkpoint = save_checkpoint(PENN(), tmp_path / "m.safetensors")
    args = ["dynamics", "deploy", "--checkpoint", str(checkpoint), "--scenario", "flat"]
    args += ["--runs", "2", "--max-steps", "12", "--num-samples", "32"]
    args += ["--disagreement-weight", "5", "--target-speed", "2", "12", "--speed-weight", "3"]
    args += ["--reject-percentile", "90", "--out", str(tmp_path / "d.csv"), "--quiet"]
    assert main(args) == 0
    with open(tmp_path / "d.csv") as handle:
        rows = list(csv.DictReader(handle))
    means = [row for row in rows if row["seed"] == "mean"]
    # One comparison per target speed, each with its own percentile threshold.
    assert [(row["target_speed_mps"], row["setting"][:13]) for row in means] == [
        ("2", "w_D=0"),
        ("2", "+w_D=5"),
        ("2", "+w_D=5 reject"),
        ("12", "w_D=0"),
        ("12", "+w_D=5"),
        ("12", "+w_D=5 reject"),
    ]
    assert all(row["scenario"] == "flat" and row["speed_weight"] == "3" for row in rows)
    assert all(row["termination"].startswith("2 runs: max_steps 2") for row in means)
    for speed in ("2", "12"):
        runs = [r for r in rows if r["target_speed_mps"] == speed and r["seed"] != "mean"]
        base = [r for r in runs if r["setting"] == "w_D=0"]
        label = next(r["setting"] for r in runs if "reject" in r["setting"])
        assert label.endswith("(p90)")
        threshold = float(label.split("reject>")[1].split()[0])
        # The 90th percentile of the w_D = 0 per-step JRDs lies within their range.
        assert 0 < threshold <= max(float(r["max_jrd"]) for r in base) * 1.001
        rejects = {float(r["disagreement_reject"]) for r in runs if "reject" in r["setting"]}
        assert len(rejects) == 1 and rejects.pop() == pytest.approx(threshold, rel=5e-3)
    # The target reaches the controller: the same seeds drive differently.
    driven = {
        r["target_speed_mps"]: r["distance_m"]
        for r in rows
        if r["setting"] == "w_D=0" and r["seed"] == "0"
    }
    assert driven["2"] != driven["12"], rows
    with pytest.raises(ConfigError, match="target_speed_mps"):
        run_deployment_comparison(checkpoint, scenario="flat", target_speed_mps=-1.0)
    with pytest.raises(ConfigError, match="speed_weight"):
        run_deployment_comparison(checkpoint, scenario="flat", speed_weight=math.nan)
    with pytest.raises(ConfigError, match="reject_percentile"):
        run_deployment_comparison(checkpoint, scenario="flat", reject_percentile=100.0)


def test_collect_within_a_restricted_command_box(tmp_path, capsys) -> None:
    from safenav.workflows.dynamics_collection import read_episodes

    for policy in ("random", "sinusoidal"):
        out = tmp_path / policy
        args = ["dynamics", "collect", "--policy", policy, "--episodes", "2", "--steps", "40"]
        args += ["--scenario", "flat", "--speed-range", "1", "2.5", "--steer-limit", "0.1"]
        assert main([*args, "--out", str(out)]) == 0
        actions = np.concatenate([e.actions for e in read_episodes(out)])
        # The applied commands (what the recordings hold) stay in the requested box...
        assert np.abs(actions[:, 0]).max() <= 0.1 + 1e-6
        assert actions[:, 1].min() >= 1 - 1e-6 and actions[:, 1].max() <= 2.5 + 1e-6
        # ...and use it (not a constant command).
        assert np.ptp(actions[:, 0]) > 0.02 and np.ptp(actions[:, 1]) > 0.2
    base = ["dynamics", "collect", "--policy", "random", "--out", str(tmp_path / "bad")]
    for extra, name in (
        (["--speed-range", "5", "2"], "--speed-range"),
        (["--speed-range", "-1", "2"], "--speed-range"),
        (["--speed-range", "nan", "2"], "--speed-range"),
        (["--steer-limit", "0"], "--steer-limit"),
        (["--steer-limit", "inf"], "--steer-limit"),
    ):
        assert main([*base, *extra]) == 2, extra
        assert name in capsys.readouterr().err
    active = ["dynamics", "collect", "--policy", "active", "--out", str(tmp_path / "bad")]
    assert main([*active, "--steer-limit", "0.2"]) == 2
    assert "--steer-limit" in capsys.readouterr().err
    assert not (tmp_path / "bad").exists()


def test_jrd_by_speed_matches_the_one_step_metrics_per_bin(tmp_path, capsys) -> None:
    from safenav.dynamics.training import evaluate_one_step
    from safenav.workflows.dynamics_experiments import JRD_BY_SPEED_COLUMNS, jrd_by_speed

    rng = np.random.default_rng(4)
    steps = 60
    # Speeds spanning 0-7 m/s (and a little reversing), so several bins fill.
    vx = np.linspace(7.0, -0.5, steps + 1)[:, None]
    states = np.concatenate(
        [rng.normal(size=(steps + 1, 3)), vx, rng.normal(0, 0.2, size=(steps + 1, 2))], axis=1
    )
    actions = np.stack([rng.uniform(-0.5, 0.5, steps), rng.uniform(0, 8, steps)], axis=1)
    episodes = [Episode(states=states, actions=actions, dt_secs=0.1, name="e")]
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(1)
        model = PENN()
    rows = jrd_by_speed(model, episodes, bin_width_mps=2.0)
    dataset = build_transitions(episodes, history_steps=model.history_steps)
    assert [row["vx_low_mps"] for row in rows] == [-2.0, 0.0, 2.0, 4.0, 6.0]
    assert sum(row["samples"] for row in rows) == len(dataset)
    newest_vx = dataset.inputs[:, -5]
    for row in rows:
        mask = (newest_vx >= row["vx_low_mps"]) & (newest_vx < row["vx_high_mps"])
        assert row["samples"] == mask.sum()
        # The reference: evaluate_one_step's own code path on that bin's samples.
        reference = evaluate_one_step(model, dataset.subset(mask))
        assert row["mean_jrd"] == pytest.approx(reference.mean_jrd, rel=1e-5)
        assert row["median_jrd"] <= row["p90_jrd"]
        for name, value in zip(("vx", "vy", "yaw_rate"), reference.rmse, strict=True):
            assert row[f"rmse1_{name}"] == pytest.approx(value, rel=1e-5)
    with pytest.raises(ConfigError, match="bin_width_mps"):
        jrd_by_speed(model, episodes, bin_width_mps=0.0)
    # The CLI writes the same rows.
    checkpoint = save_checkpoint(model, tmp_path / "m.safetensors")
    data = tmp_path / "data"
    collect = ["dynamics", "collect", "--policy", "random", "--episodes", "2", "--steps", "30"]
    assert main([*collect, "--scenario", "flat", "--out", str(data)]) == 0
    out = tmp_path / "jrd.csv"
    evaluate = ["dynamics", "evaluate", "--checkpoint", str(checkpoint), "--data", str(data)]
    assert main([*evaluate, "--jrd-by-speed", str(out), "--bin-width", "0.5"]) == 0
    assert "csv" in capsys.readouterr().out
    with open(out) as handle:
        written = list(csv.DictReader(handle))
    assert tuple(written[0]) == JRD_BY_SPEED_COLUMNS
    assert sum(int(row["samples"]) for row in written) > 0
    assert main([*evaluate, "--jrd-by-speed", str(out), "--bin-width", "-1"]) == 2
    assert "bin_width_mps" in capsys.readouterr().err


def test_train_bounds_regulariser_tightens_the_log_std_bounds(tmp_path) -> None:
    from safenav.dynamics.checkpoint import load_checkpoint

    data = tmp_path / "data"
    collect = ["dynamics", "collect", "--policy", "random", "--episodes", "3", "--steps", "40"]
    assert main([*collect, "--scenario", "flat", "--out", str(data)]) == 0
    widths = {}
    for weight in ("0.01", "5"):
        out = tmp_path / f"m{weight}.safetensors"
        train = ["dynamics", "train", "--data", str(data), "--out", str(out), "--quiet"]
        assert main([*train, "--epochs", "20", "--bounds-regulariser", weight]) == 0
        model, metadata = load_checkpoint(out)
        assert metadata.training_config is not None
        assert metadata.training_config["bounds_regulariser"] == float(weight)
        widths[weight] = model.log_std_max - model.log_std_min
    assert widths["5"] < widths["0.01"], widths
    bad = ["dynamics", "train", "--data", str(data), "--out", str(tmp_path / "x.safetensors")]
    assert main([*bad, "--bounds-regulariser", "-1"]) == 2


def test_paired_failure_test_is_the_exact_mcnemar_test() -> None:
    from safenav.workflows.dynamics_experiments import DeploymentResult, paired_failure_test

    def result(terminations: list[str], seeds: tuple[int, ...] | None = None) -> DeploymentResult:
        n = len(terminations)
        return DeploymentResult(
            label="x",
            disagreement_weight=0.0,
            disagreement_reject=None,
            seeds=seeds or tuple(range(n)),
            terminations=tuple(terminations),
            mean_jrd=(0.0,) * n,
            max_jrd=(0.0,) * n,
            mean_speed_mps=(0.0,) * n,
            distance_m=(0.0,) * n,
            steps=(1,) * n,
        )

    ok, fail = "max_steps", "rollover"
    # (baseline, other) -> discordant counts and the two-sided exact binomial p-value
    # (textbook values: 2 * P[Bin(n, 1/2) <= min]).
    cases = [
        ([fail] * 6 + [ok] * 4, [ok] * 10, 6, 0, 2 / 64),
        (
            [fail] * 5 + [ok] * 3 + [fail] * 2,
            [ok] * 4 + [fail] + [ok] * 3 + [fail] * 2,
            4,
            0,
            2 / 16,
        ),
        ([fail] * 5 + [ok], [ok] * 5 + [fail], 5, 1, 2 * 7 / 64),
        ([ok] * 4, [ok] * 4, 0, 0, 1.0),
        ([fail] * 3 + [ok] * 3, [ok] * 3 + ["stuck"] * 3, 3, 3, 1.0),
    ]
    for base, other, only_a, only_b, p in cases:
        test = paired_failure_test(result(base), result(other))
        assert (test.only_baseline, test.only_other) == (only_a, only_b), (base, other)
        assert test.p_value == pytest.approx(p)
        # Symmetric: swapping the settings swaps the counts, not the p-value.
        swapped = paired_failure_test(result(other), result(base))
        assert (swapped.only_baseline, swapped.only_other) == (only_b, only_a)
        assert swapped.p_value == pytest.approx(p)
    with pytest.raises(ConfigError, match="seeds"):
        paired_failure_test(result([ok, ok]), result([ok, ok], seeds=(5, 6)))
