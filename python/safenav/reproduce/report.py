"""The reproduction's report: `report.md` (the tables beside the paper's, the
figures, the data and wall time of every stage, where the settings differ from the
paper), `table1.csv`, `table2.csv`, `q3.csv`, the figures, and `config.toml` (every
setting and seed, the package version and git commit, the machine). Rebuilt from the
stage folders on every run; every file is written atomically."""

from __future__ import annotations

import json
import math
import os
import platform
import subprocess
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from safenav import __version__, _core
from safenav.io import atomic_copy, atomic_write_text
from safenav.reproduce.config import PAPER_VALUES, ReproduceConfig, dump_toml
from safenav.reproduce.stages import Stage

__all__ = ["machine", "write_report"]

_COPIED = {
    "table1": ("table1.csv",),
    "table2": ("table2.csv", "table2_runs.csv", "table2_trajectories.png"),
    "q3": ("q3.csv", "q3_encounters.csv", "q3_trajectories.png", "q3_vertical_accel.png"),
}


def machine() -> dict[str, Any]:
    """The CPU model, its logical cores, the SIMD path of the core, the OS, Python and
    torch."""
    import torch

    model = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as handle:
            for line in handle:
                if line.startswith("model name"):
                    model = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    return {
        "cpu": model,
        "cores": os.cpu_count() or 0,
        "simd_path": _core.simd_path(),
        "os": f"{platform.system()} {platform.release()}",
        "python": platform.python_version(),
        "torch": torch.__version__,
    }


def _git_commit() -> str:
    """The commit of the source tree safenav runs from (an editable install), else of
    the working directory (a checkout the package was installed from)."""
    for where in (Path(__file__).resolve().parent, Path.cwd()):
        try:
            head = subprocess.run(
                ["git", "-C", str(where), "rev-parse", "HEAD"],
                capture_output=True,
                text=True,
                timeout=10,
                check=False,
            )
            if head.returncode != 0:
                continue
            dirty = subprocess.run(
                ["git", "-C", str(where), "status", "--porcelain", "--untracked-files=no"],
                capture_output=True,
                text=True,
                timeout=10,
                check=False,
            ).stdout.strip()
        except (OSError, subprocess.SubprocessError):
            return "unknown (no git)"
        return head.stdout.strip() + (" (with uncommitted changes)" if dirty else "")
    return "unknown (not run from a git checkout)"


def _number(value: Any) -> str:
    """A metric that may be missing (None: undefined, e.g. an AUROC without positives)."""
    return "-" if value is None or not math.isfinite(value) else f"{value:.3f}"


def _read(path: Path) -> str:
    return path.read_text(encoding="utf-8") if path.is_file() else ""


def _manifest(stage: Stage) -> dict[str, Any]:
    path = stage.folder / "manifest.json"
    return json.loads(path.read_text(encoding="utf-8")) if path.is_file() else {}


def _differences(config: ReproduceConfig, hours: float) -> list[str]:
    ours = {
        "table2.runs": config.table2.runs,
        "q3.runs": config.q3.runs,
        "q3.adapt_after_impacts": config.q3.adapt_after_impacts,
        "navigation.target_speed_mps": config.navigation.target_speed_mps,
        "pillar grid": 0.2,
        "driving data hours": round(hours, 2),
    }
    lines = []
    for key, (paper, what) in PAPER_VALUES.items():
        mark = "same" if ours[key] == paper else "**differs**"
        lines.append(f"| {key} | {paper} ({what}) | {ours[key]} | {mark} |")
    lines.append(
        "| simulator | IPG CarMaker | safenav's rapier3d simulator (`safenav.sim`) | **differs** |"
    )
    given_none = (
        "navigation.num_samples (K), navigation.horizon_steps (T), navigation.track / "
        "stable / speed (a1-a3), navigation.disagreement and pretrain.disagreement_weight "
        "(w_D), meta.inner_steps (N_A), meta.support_sweeps (M), meta.query_sweeps (K), "
        "meta.inner_learning_rate (alpha), meta.outer_learning_rate (beta)"
    )
    lines.append(f"| {given_none} | not given | see `config.toml` | - |")
    return lines


def write_report(
    config: ReproduceConfig,
    out_dir: str | Path,
    stages: Mapping[str, Stage],
    *,
    command: str,
) -> Path:
    """Writes the report files (module docs) into `out_dir`; returns `report.md`."""
    out = Path(out_dir)
    for name, files in _COPIED.items():
        for file in files:
            source = stages[name].folder / file
            if source.is_file():
                atomic_copy(source, out / file)
    cost = _manifest(stages["costmodel"]).get("costmodel", {}).get("dataset", {})
    penn = _manifest(stages["dynamics"]).get("penn", {})
    evaluation = _manifest(stages["costmodel"]).get("costmodel_evaluation", {})
    hours = float(cost.get("driving_hours", 0.0)) + float(penn.get("driving_hours", 0.0))

    machine_info = machine()
    info = {
        "package_version": __version__,
        "git_commit": _git_commit(),
        "command": command,
        "machine": machine_info,
        "stage_wall_secs": {k: round(s.wall_secs, 1) for k, s in stages.items()},
        "stage_reused": {k: s.reused for k, s in stages.items()},
        "stage_keys": {k: s.key for k, s in stages.items()},
        "executor": {
            k: stages[k].record.get("summary", {}).get("executor", "") for k in ("table2", "q3")
        },
    }
    toml = dump_toml(
        {**config.to_dict(), "provenance": info},
        header=f"safenav reproduce settings and provenance\n{command}",
    )
    atomic_write_text(out / "config.toml", toml)
    total = sum(s.wall_secs for s in stages.values())
    m = machine_info
    wall_lines = [
        f"| {name} | {s.wall_secs / 60:.1f} min{' (reused)' if s.reused else ''} |"
        for name, s in stages.items()
    ]
    rows = evaluation.get("metrics", {}).get("rows", [])
    eval_lines = [
        f"| {r['family']} | {r['mse']['network']:.4f} | {r['mse']['elevation']:.4f} | "
        f"{r['mse']['slope']:.4f} | {r['mse']['constant']:.4f} | {_number(r.get('auroc'))} |"
        for r in rows
    ]
    figures = [
        f"![{f}]({f})"
        for files in _COPIED.values()
        for f in files
        if f.endswith(".png") and (out / f).is_file()
    ]
    text = "\n".join(
        [
            "# safenav reproduce: the paper's results",
            "",
            f"`{command}`, safenav {__version__} (commit {info['git_commit']}), on "
            f"{m['cpu']} ({m['cores']} logical cores, core SIMD path {m['simd_path']}), "
            f"torch {m['torch']}, Python {m['python']}. Stage wall time (this run's, or "
            f"the run that made a reused stage): {total / 60:.1f} min in all. Every "
            "setting and seed: `config.toml`.",
            "",
            "| stage | wall time |",
            "|---|---|",
            *wall_lines,
            "",
            "## Data",
            "",
            f"Cost model: {cost.get('driving_hours', 0):.3f} h driven on generated "
            f"training courses, {cost.get('labelled_sweeps', 0)} labelled sweeps. PENN: "
            f"{penn.get('driving_hours', 0):.3f} h of active exploration on other "
            "training courses. Evaluation drives are from held-out course seeds; Q2 "
            "and Q3 are never in training data.",
            "",
            "Held-out cost-model MSE per family (network against the baselines) and the "
            "anomaly model's AUROC:",
            "",
            "| family | network | elevation | slope | constant | AUROC |",
            "|---|---|---|---|---|---|",
            *eval_lines,
            "",
            "## Table I",
            "",
            _read(stages["table1"].folder / "table1.md"),
            "## Table II",
            "",
            _read(stages["table2"].folder / "table2.md"),
            "## Q3",
            "",
            _read(stages["q3"].folder / "q3.md"),
            "## Figures",
            "",
            *figures,
            "",
            "## Where the settings differ from the paper's",
            "",
            "| setting | paper | ours | |",
            "|---|---|---|---|",
            *_differences(config, hours),
            "",
        ]
    )
    report = out / "report.md"
    atomic_write_text(report, text)
    return report
