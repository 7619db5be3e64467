"""The command line and the README, as a user runs them."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from safenav.cli import main

README = Path(__file__).resolve().parents[1] / "README.md"


@pytest.mark.slow
def test_simulator_demo_reaches_the_goal_and_reports_table_ii_motion(tmp_path, capsys) -> None:
    out = tmp_path / "sim.png"
    code = main(["demo", "--out", str(out), "--num-samples", "512"])
    text = capsys.readouterr().out
    assert code == 0, text
    assert "outcome         goal_reached" in text
    for quantity in ("vertical_velocity_mps", "vertical_accel_mps2", "roll_accel_radps2"):
        assert quantity in text
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_version_flag() -> None:
    result = subprocess.run(
        [sys.executable, "-m", "safenav.cli", "--version"],
        capture_output=True,
        text=True,
        check=True,
    )
    assert result.stdout.startswith("safenav ")


@pytest.mark.slow
def test_readme_python_examples_run() -> None:
    blocks = re.findall(r"```python\n(.*?)```", README.read_text(), flags=re.S)
    assert blocks, "the README has no python example"
    for block in blocks:
        namespace: dict[str, object] = {"np": np}
        exec(compile(block, str(README), "exec"), namespace)


def test_ground_truth_demo_is_labelled_privileged(tmp_path, capsys) -> None:
    out = tmp_path / "gt.png"
    main(["demo", "--method", "ground_truth", "--out", str(out), "--max-steps", "20"])
    text = capsys.readouterr().out
    assert "PRIVILEGED" in text
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_demo_rejects_a_bad_step_count_before_driving(tmp_path, capsys) -> None:
    out = tmp_path / "never.png"
    # argparse rejects it (exit status 2) before anything is built or driven.
    with pytest.raises(SystemExit) as exited:
        main(["demo", "--out", str(out), "--max-steps", "0"])
    assert exited.value.code == 2
    assert "--max-steps" in capsys.readouterr().err
    assert not out.exists()


@pytest.mark.slow
def test_table2_command_writes_every_row_and_column(tmp_path, capsys) -> None:
    import csv

    out = tmp_path / "t2"
    args = ["experiment", "table2", "--runs", "2", "--max-steps", "15", "--quiet"]
    assert main([*args, "--out", str(out), "--methods", "ours", "slope"]) == 0
    with open(out / "table2.csv") as handle:
        rows = list(csv.DictReader(handle))
    assert [row["method"] for row in rows] == ["ours", "slope"]
    for row in rows:
        assert row["runs"] == "2"
        for key, value in row.items():
            if key.endswith(("_mean", "_max", "_ms", "_mps")):
                assert np.isfinite(float(value)), (key, value)
    with open(out / "table2_runs.csv") as handle:
        runs = list(csv.DictReader(handle))
    assert [(r["method"], r["seed"]) for r in runs] == [
        ("ours", "0"),
        ("ours", "1"),
        ("slope", "0"),
        ("slope", "1"),
    ]
    text = (out / "table2.md").read_text()
    assert "paper: Slope Based | 6/15" in text and "safenav: ours" in text
    assert (out / "table2_trajectories.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_track_lethal_flag_reaches_every_runs_controller() -> None:
    from safenav.cli import build_parser
    from safenav.cli.navigation import _controller_overrides
    from safenav.workflows.navigation_runs import RunSettings, navigator_config

    for command in ("table2", "q3"):
        args = build_parser().parse_args(["experiment", command, "--track-lethal", "0.99"])
        settings = RunSettings(controller=_controller_overrides(args))
        assert navigator_config(settings).controller.weights.track_lethal == 0.99
        default = build_parser().parse_args(["experiment", command])
        assert _controller_overrides(default) == ()
    assert navigator_config(RunSettings()).controller.weights.track_lethal is None


def test_q3_adapts_after_three_impacts_unless_told_otherwise() -> None:
    from safenav.cli import build_parser

    assert build_parser().parse_args(["experiment", "q3"]).adapt_after_impacts == 3
    args = build_parser().parse_args(["experiment", "q3", "--adapt-after-impacts", "0"])
    assert args.adapt_after_impacts == 0
