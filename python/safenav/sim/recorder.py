"""Recording simulator episodes: the training data of the cost and dynamics models.

On-disk format (`FORMAT`, version `FORMAT_VERSION`): one uncompressed `.npz` (a zip of
`.npy` members, each CRC-checked on read), written atomically (temporary file, fsync,
rename). Members, with `T` env steps, `M` physics steps, `N` IMU samples (`N = M` at
the default IMU rate, the physics rate), `S` sweeps and `P` points:

- `manifest` `(bytes,)` uint8: UTF-8 JSON with `format`, `format_version`,
  `safenav_version`, `scenario_name`, `scenario` (`SimScenario.to_dict()`),
  `sim_config`, `seed` (noise seed), `terrain_seed`, `dt_secs`, `physics_dt_secs`,
  `imu_dt_secs`, `imu_columns`, `truth_columns`, `num_steps`, `num_sweeps`,
  `termination`.
- `states` `(T+1, 6)` float32: `[x_m, y_m, yaw_rad, vx_mps, vy_mps, yaw_rate_radps]`,
  row 0 after reset.
- `actions` `(T, 2)` float32: applied (clamped) `[steer_rad, speed_cmd_mps]`;
  `states[t+1]` follows `actions[t]`. `commanded_actions` `(T, 2)`: as passed to `step`.
- `rewards` `(T,)` float32.
- `imu` `(N, 10)` float32: every IMU sample (`IMU_COLUMNS`); `step_offsets` `(T+1,)`
  int64: step `t`'s IMU rows are `[off[t], off[t+1])`. `truth` `(M, 22)` float32: the
  ground truth of every physics step (`TRUTH_COLUMNS`); `truth_offsets` `(T+1,)` int64:
  step `t`'s truth rows; `initial_truth` `(22,)`: after reset. Version 1 files (IMU at
  the physics rate, no `truth_offsets`) are read with `truth_offsets = step_offsets`.
- `sweep_points` `(P, 4)` float32: all sweeps' points `[x, y, z, intensity]` in the
  sensor frame, concatenated; `sweep_offsets` `(S+1,)` int64: sweep `k` is
  `sweep_points[off[k]:off[k+1]]`; `sweep_poses` `(S, 7)` float32: world_from_sensor
  `[x, y, z, qx, qy, qz, qw]`; `sweep_steps` `(S,)` int64: the env step after which the
  sweep completed (0 = at reset); `sweep_indices` `(S,)` int64: the LiDAR's counter.

`read_episode` raises `RecordingError` (naming the file) for a truncated, corrupted or
inconsistent file and `FileNotFoundError` for a missing one.
"""

from __future__ import annotations

import io
import json
import os
import warnings
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt

from safenav import _core
from safenav._conv import FloatArray
from safenav.errors import RecordingError, SimulationError
from safenav.io import atomic_write
from safenav.sim.scenarios import SimScenario

if TYPE_CHECKING:
    from safenav.dynamics.data import Episode
    from safenav.sim.env import OffroadEnv

__all__ = ["FORMAT", "FORMAT_VERSION", "EpisodeRecorder", "RecordedEpisode", "read_episode"]

FORMAT = "safenav.episode"
FORMAT_VERSION = 2
IntArray = npt.NDArray[np.int64]

_MEMBERS: dict[str, tuple[type, int]] = {
    "states": (np.float32, 2),
    "actions": (np.float32, 2),
    "commanded_actions": (np.float32, 2),
    "rewards": (np.float32, 1),
    "imu": (np.float32, 2),
    "truth": (np.float32, 2),
    "step_offsets": (np.int64, 1),
    "truth_offsets": (np.int64, 1),
    "initial_truth": (np.float32, 1),
    "sweep_points": (np.float32, 2),
    "sweep_offsets": (np.int64, 1),
    "sweep_poses": (np.float32, 2),
    "sweep_steps": (np.int64, 1),
    "sweep_indices": (np.int64, 1),
}


@dataclass(frozen=True, eq=False)
class RecordedEpisode:
    """One recorded episode (array layout in the module docs)."""

    manifest: dict[str, Any]
    states: FloatArray
    actions: FloatArray
    commanded_actions: FloatArray
    rewards: FloatArray
    imu: FloatArray
    truth: FloatArray
    step_offsets: IntArray
    truth_offsets: IntArray
    initial_truth: FloatArray
    sweep_points: FloatArray
    sweep_offsets: IntArray
    sweep_poses: FloatArray
    sweep_steps: IntArray
    sweep_indices: IntArray

    @property
    def num_steps(self) -> int:
        return len(self.actions)

    @property
    def num_sweeps(self) -> int:
        return len(self.sweep_poses)

    @property
    def scenario_name(self) -> str:
        return str(self.manifest["scenario_name"])

    @property
    def seed(self) -> int:
        return int(self.manifest["seed"])

    @property
    def dt_secs(self) -> float:
        return float(self.manifest["dt_secs"])

    def imu_of_step(self, step: int) -> FloatArray:
        """The IMU samples `(n, 10)` of env step `step`."""
        return self.imu[self.step_offsets[step] : self.step_offsets[step + 1]]

    def truth_of_step(self, step: int) -> FloatArray:
        """The ground-truth rows `(n, 22)` of env step `step` (one per physics step)."""
        return self.truth[self.truth_offsets[step] : self.truth_offsets[step + 1]]

    def sweep(self, k: int) -> FloatArray:
        """Sweep `k`'s points `(N, 4)`."""
        return self.sweep_points[self.sweep_offsets[k] : self.sweep_offsets[k + 1]]

    def arrays(self) -> dict[str, np.ndarray[Any, Any]]:
        return {name: getattr(self, name) for name in _MEMBERS}

    def scenario(self) -> Any:
        """The `SimScenario` this episode ran on."""
        return SimScenario.from_dict(self.manifest["scenario"])

    def to_dynamics_episode(self) -> Episode:
        """Deprecated: `safenav.dynamics.data.Episode.from_recording(recording)` (the
        simulator does not depend on the dynamics models)."""
        warnings.warn(
            "RecordedEpisode.to_dynamics_episode() is deprecated; use "
            "safenav.dynamics.data.Episode.from_recording(recording)",
            DeprecationWarning,
            stacklevel=2,
        )
        # The one import of the dynamics layer from the simulator's, deprecated with
        # this method (and allowed by name in pyproject.toml's layer contract).
        from safenav.dynamics.data import Episode

        return Episode.from_recording(self)

    def save(self, path: str | os.PathLike[str]) -> Path:
        """Writes the episode atomically (format in the module docs)."""
        manifest = np.frombuffer(json.dumps(self.manifest).encode("utf-8"), np.uint8)
        arrays = {"manifest": manifest, **self.arrays()}

        def write(tmp: Path) -> None:
            with open(tmp, "wb") as handle:
                np.savez(handle, **arrays)  # type: ignore[arg-type]

        return atomic_write(path, write)


class EpisodeRecorder:
    """Drives an `OffroadEnv` and records what it does: call `reset` and `step` as on
    the env (same arguments and results), then `episode()` or `save(path)`."""

    def __init__(self, env: OffroadEnv) -> None:
        self.env = env
        self._started = False

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, Any], dict[str, Any]]:
        obs, info = self.env.reset(seed=seed, options=options)
        self._states = [obs["state"].copy()]
        self._actions: list[FloatArray] = []
        self._commanded: list[FloatArray] = []
        self._rewards: list[float] = []
        self._imu: list[FloatArray] = []
        self._truth: list[FloatArray] = []
        self._offsets = [0]
        self._truth_offsets = [0]
        self._initial_truth = np.asarray(info["ground_truth"][0], np.float32)
        self._sweeps: list[tuple[FloatArray, FloatArray, int, int]] = []
        self._add_sweeps(0)
        self._termination: str | None = None
        self._info = info
        self._started = True
        return obs, info

    def _add_sweeps(self, step: int) -> None:
        for points, pose, index in self.env.last_sweeps:
            self._sweeps.append((points, pose, step, int(index)))

    def step(self, action: Any) -> tuple[dict[str, Any], float, bool, bool, dict[str, Any]]:
        if not self._started:
            raise SimulationError("EpisodeRecorder.step before reset")
        commanded = np.asarray(action, np.float32).reshape(-1).copy()
        obs, reward, terminated, truncated, info = self.env.step(action)
        n = int(obs["imu_count"])
        self._states.append(obs["state"].copy())
        self._actions.append(np.asarray(info["applied_action"], np.float32))
        self._commanded.append(commanded)
        self._rewards.append(reward)
        self._imu.append(obs["imu"][:n].copy())
        self._truth.append(np.asarray(info["ground_truth"], np.float32))
        self._offsets.append(self._offsets[-1] + n)
        self._truth_offsets.append(self._truth_offsets[-1] + len(self._truth[-1]))
        self._add_sweeps(len(self._actions))
        self._termination = info["termination"]
        return obs, reward, terminated, truncated, info

    def episode(self) -> RecordedEpisode:
        if not self._started:
            raise SimulationError("EpisodeRecorder: nothing recorded yet (call reset first)")
        env = self.env
        cols_imu, cols_truth = len(_core.IMU_COLUMNS), len(_core.TRUTH_COLUMNS)
        sweep_sizes = [len(s[0]) for s in self._sweeps]
        manifest = {
            "format": FORMAT,
            "format_version": FORMAT_VERSION,
            "safenav_version": _core.__version__,
            "scenario_name": env.scenario.name,
            "scenario": env.scenario.to_dict(),
            "sim_config": env._config_dict,
            "seed": int(env.seed_used),
            "terrain_seed": int(env.terrain_seed_used),
            "dt_secs": float(env.dt_secs),
            "physics_dt_secs": float(env.sim.physics_dt_secs),
            "imu_dt_secs": float(env.sim.imu_dt_secs),
            "imu_columns": list(_core.IMU_COLUMNS),
            "truth_columns": list(_core.TRUTH_COLUMNS),
            "num_steps": len(self._actions),
            "num_sweeps": len(self._sweeps),
            "termination": self._termination,
        }

        def stack(rows: list[FloatArray], cols: int) -> FloatArray:
            return (
                np.concatenate(rows).astype(np.float32) if rows else np.zeros((0, cols), np.float32)
            )

        return RecordedEpisode(
            manifest=manifest,
            states=np.asarray(self._states, np.float32),
            actions=np.asarray(self._actions, np.float32).reshape(-1, 2),
            commanded_actions=np.asarray(self._commanded, np.float32).reshape(-1, 2),
            rewards=np.asarray(self._rewards, np.float32),
            imu=stack(self._imu, cols_imu),
            truth=stack(self._truth, cols_truth),
            step_offsets=np.asarray(self._offsets, np.int64),
            truth_offsets=np.asarray(self._truth_offsets, np.int64),
            initial_truth=self._initial_truth,
            sweep_points=stack([s[0] for s in self._sweeps], 4),
            sweep_offsets=np.concatenate([[0], np.cumsum(sweep_sizes)]).astype(np.int64),
            sweep_poses=np.asarray([s[1] for s in self._sweeps], np.float32).reshape(-1, 7),
            sweep_steps=np.asarray([s[2] for s in self._sweeps], np.int64),
            sweep_indices=np.asarray([s[3] for s in self._sweeps], np.int64),
        )

    def save(self, path: str | os.PathLike[str]) -> Path:
        """Writes the episode so far atomically; returns the path."""
        return self.episode().save(path)


def read_episode(path: str | os.PathLike[str]) -> RecordedEpisode:
    """Reads a recording written by `EpisodeRecorder.save` / `RecordedEpisode.save`."""
    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"recording not found: {p}")
    try:
        data = p.read_bytes()
        with np.load(io.BytesIO(data), allow_pickle=False) as npz:
            names = set(npz.files)
            if "truth_offsets" not in names and "step_offsets" in names:
                names.add("truth_offsets")  # version 1: IMU rows are truth rows
            missing = sorted(({"manifest"} | set(_MEMBERS)) - names)
            if missing:
                raise RecordingError(f"{p}: not a safenav episode (missing {missing})")
            manifest = json.loads(bytes(npz["manifest"]).decode("utf-8"))
            arrays = {name: npz[name] for name in _MEMBERS if name in npz.files}
            arrays.setdefault("truth_offsets", arrays["step_offsets"])
    except RecordingError:
        raise
    except (zipfile.BadZipFile, ValueError, OSError, EOFError, KeyError, UnicodeDecodeError) as e:
        raise RecordingError(f"{p}: truncated or corrupted recording ({e})") from e
    if not isinstance(manifest, dict) or manifest.get("format") != FORMAT:
        raise RecordingError(f"{p}: not a {FORMAT} file")
    if manifest.get("format_version") not in (1, FORMAT_VERSION):
        raise RecordingError(
            f"{p}: format version {manifest.get('format_version')}, this safenav reads "
            f"1 to {FORMAT_VERSION}"
        )
    _check_consistent(p, manifest, arrays)
    return RecordedEpisode(manifest=manifest, **arrays)


def _check_consistent(
    path: Path, manifest: dict[str, Any], a: dict[str, np.ndarray[Any, Any]]
) -> None:
    def bad(message: str) -> RecordingError:
        return RecordingError(f"{path}: inconsistent recording: {message}")

    for name, (dtype, ndim) in _MEMBERS.items():
        if a[name].dtype != dtype or a[name].ndim != ndim:
            raise bad(f"{name} is {a[name].dtype} with {a[name].ndim} dims")
    t = len(a["actions"])
    if t != manifest.get("num_steps") or a["states"].shape != (t + 1, 6):
        raise bad(f"states {a['states'].shape} vs {t} actions")
    if len(a["rewards"]) != t or a["commanded_actions"].shape != (t, 2):
        raise bad("rewards / commanded_actions length")
    off = a["step_offsets"]
    if len(off) != t + 1 or off[0] != 0 or np.any(np.diff(off) < 0) or off[-1] != len(a["imu"]):
        raise bad("step_offsets")
    to = a["truth_offsets"]
    if len(to) != t + 1 or to[0] != 0 or np.any(np.diff(to) < 0) or to[-1] != len(a["truth"]):
        raise bad("truth_offsets")
    s = len(a["sweep_poses"])
    so = a["sweep_offsets"]
    if s != manifest.get("num_sweeps") or len(so) != s + 1 or len(a["sweep_steps"]) != s:
        raise bad("sweep counts")
    if so[0] != 0 or np.any(np.diff(so) < 0) or so[-1] != len(a["sweep_points"]):
        raise bad("sweep_offsets")
