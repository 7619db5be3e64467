"""The command line and the README, as a user runs them."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import numpy as np

from safenav.cli import main

README = Path(__file__).resolve().parents[1] / "README.md"


def test_costmap_demo_writes_a_png_and_reports(tmp_path, capsys) -> None:
    out = tmp_path / "drive.png"
    args = ["demo", "--scenario", "wall_course", "--out", str(out), "--num-samples", "512"]
    # Which side of the wall to pass is a bifurcation: across seeds the goal takes
    # 184-275 steps, and the rounding of the arithmetic alone can move one seed
    # across that range.
    code = main([*args, "--max-steps", "350"])
    text = capsys.readouterr().out
    assert code == 0, text
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "reached goal    yes" in text
    assert not list(tmp_path.glob(".*.tmp")), "the atomic write left a temporary file"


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


def test_readme_python_examples_run() -> None:
    blocks = re.findall(r"```python\n(.*?)```", README.read_text(), flags=re.S)
    assert blocks, "the README has no python example"
    for block in blocks:
        namespace: dict[str, object] = {"np": np}
        exec(compile(block, str(README), "exec"), namespace)
