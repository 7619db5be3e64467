"""Stage folders keyed by what decides them: a rerun reuses a finished stage and
redoes only what changed; an interrupted stage resumes in its own folder.

A stage `name` with settings `S` on the outputs of stages with keys `I` lives in
`ROOT/stages/<name>-<key[:16]>/`, `key = sha256(name, S, I, package version)`. Every
file in it is written atomically (a partial file never appears under its name), and
`stage.json`, written last, marks it finished: a folder without it is an interrupted
stage, which the rerun continues (the datasets, runs and seeds already written in it
are kept by the commands that wrote them).
"""

from __future__ import annotations

import hashlib
import json
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from safenav import __version__
from safenav.io import atomic_write_text

__all__ = ["Stage", "StageStore"]

MARKER = "stage.json"


@dataclass(frozen=True)
class Stage:
    """A finished stage: its folder, key, wall time (this run's, or the run that made
    it) and whether it was reused."""

    name: str
    key: str
    folder: Path
    wall_secs: float
    reused: bool
    record: dict[str, Any]


class StageStore:
    """The stages of one output folder."""

    def __init__(self, root: str | Path) -> None:
        self.root = Path(root)

    @staticmethod
    def key(name: str, settings: Mapping[str, Any], inputs: Mapping[str, str]) -> str:
        described = {"stage": name, "settings": settings, "inputs": dict(inputs)}
        described["version"] = __version__
        text = json.dumps(described, sort_keys=True, default=repr)
        return hashlib.sha256(text.encode()).hexdigest()

    def folder(self, name: str, key: str) -> Path:
        return self.root / "stages" / f"{name}-{key[:16]}"

    def run(
        self,
        name: str,
        *,
        settings: Mapping[str, Any],
        inputs: Mapping[str, Stage],
        work: Callable[[Path], Mapping[str, Any] | None],
        log: Callable[[str], None] = print,
    ) -> Stage:
        """The finished stage `name`: reused when its folder holds a marker of the same
        key, else `work(folder)` runs (continuing what an interrupted run left) and the
        marker is written."""
        key = self.key(name, settings, {k: v.key for k, v in inputs.items()})
        folder = self.folder(name, key)
        marker = folder / MARKER
        if marker.is_file():
            try:
                record = json.loads(marker.read_text(encoding="utf-8"))
            except (OSError, ValueError):
                record = {}
            if record.get("key") == key:
                log(f"[{name}] reused {folder} (made in {record.get('wall_secs', 0):.0f} s)")
                return Stage(name, key, folder, float(record.get("wall_secs", 0.0)), True, record)
        resumed = folder.is_dir()
        folder.mkdir(parents=True, exist_ok=True)
        log(f"[{name}] {'resuming' if resumed else 'running'} in {folder}")
        start = time.perf_counter()
        summary = work(folder) or {}
        wall = time.perf_counter() - start
        record = {
            "key": key,
            "stage": name,
            "settings": settings,
            "inputs": {k: v.key for k, v in inputs.items()},
            "wall_secs": round(wall, 1),
            "resumed": resumed,
            "summary": dict(summary),
        }
        text = json.dumps(record, indent=1, sort_keys=True, default=repr) + "\n"
        atomic_write_text(marker, text)
        log(f"[{name}] done in {wall:.0f} s")
        return Stage(name, key, folder, wall, False, record)
