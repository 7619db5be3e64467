"""Q3's re-encounter statistics: the paired sign-flip test against hand-counted
sign patterns, and the summary on encounters whose drop is known."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from safenav.navigation.episode import NavigationLog
from safenav.sim.env import TRUTH_COLUMNS
from safenav.workflows import q3


def test_the_sign_flip_p_value_counts_sign_patterns() -> None:
    # Five negative differences: only the all-negative pattern is as low: 1 / 32.
    assert q3.paired_sign_flip_p([-1.0, -2.0, -0.5, -3.0, -1.0]) == pytest.approx(1 / 32)
    # (-1, +1): pattern means 1, 0, 0, -1 against an observed 0 -> 3 of 4.
    assert q3.paired_sign_flip_p([-1.0, 1.0]) == pytest.approx(0.75)
    assert q3.paired_sign_flip_p([2.0, 3.0]) == pytest.approx(1.0)
    assert math.isnan(q3.paired_sign_flip_p([]))
    # Beyond 16 pairs the draws are seeded and agree with the exact answer 2^-20.
    assert q3.paired_sign_flip_p([-1.0] * 20) < 1e-3


def _log(method: str, seed: int) -> NavigationLog:
    empty = np.zeros((0, len(TRUTH_COLUMNS)), np.float32)
    return NavigationLog(
        method=method,
        scenario="q3",
        seed=seed,
        states=np.zeros((1, 6), np.float32),
        commands=np.zeros((0, 2), np.float32),
        truth=empty,
        timings_ms={"total": np.zeros(0)},
        faults=[],
        termination="goal_reached",
        truncated=False,
        wall_secs=0.0,
    )


def test_the_summary_finds_a_drop_with_adaptation_and_none_without(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    """ours_adapt's peaks halve on laps 2 and 3, ours' stay: -50 % against 0 %, and
    both tests see it (6 seeds: exact p = 1/64)."""
    seeds = range(6)
    logs = [_log(m, s) for m in ("ours", "ours_adapt") for s in seeds]
    rows: list[dict[str, Any]] = []
    for log in logs:
        for obstacle, unseen in ((0, True), (1, False)):
            for lap in (1, 2, 3):
                peak = 10.0 + log.seed
                if log.method == "ours_adapt" and lap > 1:
                    peak /= 2
                rows.append(
                    {
                        "method": log.method,
                        "seed": log.seed,
                        "obstacle": obstacle,
                        "shape": "log" if unseen else "rock",
                        "unseen": unseen,
                        "lap": lap,
                        "start_secs": float(lap),
                        "peak_vertical_accel_mps2": peak,
                        "peak_rotational_accel_radps2": peak / 2,
                    }
                )
    monkeypatch.setattr(q3, "encounter_rows", lambda _: rows)
    summary = q3.summarise_q3(logs)
    for group in q3.GROUPS:
        adapt = summary["methods"]["ours_adapt"]["groups"][group]
        plain = summary["methods"]["ours"]["groups"][group]
        key = "peak_vertical_accel_mps2"
        assert adapt[f"{key}_change_pct"] == {s: pytest.approx(-50.0) for s in seeds}
        assert plain[f"{key}_change_pct"] == {s: pytest.approx(0.0) for s in seeds}
        assert adapt[f"{key}_p_drop"] == pytest.approx(1 / 64)
        assert plain[f"{key}_p_drop"] == pytest.approx(1.0)
        assert summary["compare"][group, key] == pytest.approx(1 / 64)
        assert adapt["laps"][2]["encounters"] == (12 if group == "all" else 6)
    paths = q3.write_q3(logs, tmp_path)
    text = paths[0].read_text().splitlines()
    assert len(text) == 1 + 2 * 2 * 3  # header, methods x groups x laps
    assert "-50.0 % (p = 0.016)" in paths[2].read_text()
