"""Online adaptation of a meta-trained cost network while driving (paper §II-B.3 at
deployment): a perception for `Navigator` that labels its own past sweeps from the IMU
and adapts the network's head on them every few sweeps.

`AdaptiveCostmapPredictor` has the predictor's `predict(points, *, speed_mps,
world_from_sensor)` and `reset()`, plus `observe(imu, state_com)`, which the navigator
calls each cycle with that cycle's IMU rows and its centre-of-mass state. It keeps

- the U-Net features of past sweeps (computed by `predict` anyway; the backbone never
  adapts, so they stay valid), one sweep per `sweep_spacing_secs` (the spacing of the
  training dataset's sweeps, which the meta-learned inner loop saw), with the sweep's
  pose, speed and time `t` (the newest IMU time when it was predicted);
- the IMU z specific force and the state poses of the last `imu_window_secs`.

A kept sweep is labelled as the training data is (`dataset.episode_samples`): the
traverse cost of the IMU samples in `(t, t + horizon_secs]` on the cells the wheels
crossed then, in the sweep's own grid. It is labelled only once the newest IMU sample
is `settle_secs` past `t + horizon_secs`: every label comes from wheels that have
already crossed the cell, and the CWT is read away from its window's newest edge.
Differences from training: the CWT runs on the last `imu_window_secs`, not the whole
drive, and poses are the state estimates of each cycle interpolated to the IMU times,
not ground truth per physics step.

Every `adapt_every_sweeps` sweeps, with at least one labelled sweep kept: N_A inner steps
(the checkpoint's `InnerLoopConfig`) on the cells of the last M labelled sweeps, always
from the meta-parameters (nothing compounds: an adaptation depends only on the current
support set), and the adapted head serves the next predictions. `reset()` (a new
drive) restores the meta-parameters and empties every buffer. The adaptation runs in
the call to `predict` that triggers it (on the navigator's perception thread with
`concurrent_perception`); `adapt_ms` lists every adaptation's wall time.

With `start_after_impacts = n > 0` nothing adapts until the vehicle has felt n
impacts (the paper's Q3: adaptation starts after meeting three bumps). An impact is
read from the IMU alone: a z specific force at least `impact_accel_mps2` away from
gravity, a new impact only once the vehicle has driven `impact_gap_m` since the last
such jolt (so the front and then the rear wheels over one obstacle, a wheelbase apart,
count once). Sweeps are kept and labelled meanwhile, so the first adaptation already
has the last M labelled sweeps. `impacts` counts them up to the n-th, and
`adapting_since_secs` is the IMU time of that one (None before it).
"""

from __future__ import annotations

import dataclasses
import json
import math
import threading
import time
from collections import deque
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt
from torch import Tensor

from safenav.costmap import Costmap
from safenav.errors import CheckpointError, ConfigError, ShapeError
from safenav.io import load_safetensors
from safenav.perception.baselines import planar_pose
from safenav.perception.labels import CwtCost, LabelGrid, WelchCost, label_cells, traverse_cost
from safenav.perception.meta import (
    CostAdapter,
    InnerLoopConfig,
    SupportSet,
    adapt,
    read_inner_loop_config,
    support_from_features,
)
from safenav.perception.predictor import FORMAT_VERSION, KIND, CostmapPredictor
from safenav.sim.env import GRAVITY_MPS2, IMU_COLUMNS
from safenav.vehicle import wheels_about_centre_of_mass

__all__ = ["AdaptiveCostmapPredictor", "OnlineAdaptationConfig"]

_TIME = IMU_COLUMNS.index("time_secs")
_FORCE_Z = IMU_COLUMNS.index("specific_force_z_mps2")


@dataclass(frozen=True, kw_only=True)
class OnlineAdaptationConfig:
    """When and on what the online adapter adapts (module docs).

    Attributes:
        adapt_every_sweeps: k, sweeps given to `predict` between adaptations.
        sweep_spacing_secs: keep one sweep per this many seconds for the support set.
        horizon_secs: the label horizon (the training dataset's).
        settle_secs: how long after `t + horizon_secs` a sweep is labelled.
        imu_window_secs: IMU and pose history kept (and the CWT's window).
        cost_method: the traverse-cost recipe (default `CwtCost()`, as in training).
        min_labelled_cells: a labelled sweep with fewer cells is not used.
        start_after_impacts: adapt only once this many impacts were felt (0: from
            the start).
        impact_accel_mps2: |f_z - g| from which an IMU sample is a jolt (a rough
            trail at speed shakes by about 2 m/s^2; a bump at 5 m/s lifts the wheels).
        impact_gap_m: jolts closer than this along the drive are one impact (more
            than the 2.7 m wheelbase).
    """

    adapt_every_sweeps: int = 10
    sweep_spacing_secs: float = 1.0
    horizon_secs: float = 3.0
    settle_secs: float = 1.0
    imu_window_secs: float = 12.0
    cost_method: CwtCost | WelchCost | None = None
    min_labelled_cells: int = 10
    start_after_impacts: int = 0
    impact_accel_mps2: float = 7.0
    impact_gap_m: float = 3.5

    def __post_init__(self) -> None:
        if self.adapt_every_sweeps < 1:
            raise ConfigError(f"adapt_every_sweeps: must be >= 1, got {self.adapt_every_sweeps}")
        if not 0 <= self.start_after_impacts <= 1_000_000:
            raise ConfigError(
                f"start_after_impacts: must be in 0..=1000000, got {self.start_after_impacts}"
            )
        if not (math.isfinite(self.impact_accel_mps2) and self.impact_accel_mps2 > 0):
            raise ConfigError(
                f"impact_accel_mps2: must be finite and > 0, got {self.impact_accel_mps2}"
            )
        names = ("sweep_spacing_secs", "horizon_secs", "settle_secs", "imu_window_secs")
        for name in (*names, "impact_gap_m"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ConfigError(f"{name}: must be finite and >= 0, got {value}")
        if not self.horizon_secs > 0:
            raise ConfigError(f"horizon_secs: must be > 0, got {self.horizon_secs}")
        if self.imu_window_secs < self.horizon_secs + 2 * self.settle_secs:
            raise ConfigError(
                "imu_window_secs: must cover horizon_secs + 2 settle_secs, got "
                f"{self.imu_window_secs} < {self.horizon_secs + 2 * self.settle_secs}"
            )

    def with_overrides(self, overrides: Mapping[str, Any]) -> OnlineAdaptationConfig:
        """This config with the fields named in `overrides` replaced (and checked).

        Raises:
            ConfigError: a name that is no field, or a value out of range.
        """
        known = {f.name for f in dataclasses.fields(self)}
        unknown = sorted(set(overrides) - known)
        if unknown:
            raise ConfigError(f"adaptation: unknown settings {unknown}; known: {sorted(known)}")
        return dataclasses.replace(self, **overrides)


@dataclass
class _KeptSweep:
    time_secs: float
    features: Tensor  # (1, C, rows, cols)
    world_from_sensor: Any
    speed_mps: float
    support: SupportSet | None = None  # set once labelled (possibly with 0 cells)


class AdaptiveCostmapPredictor:
    """A meta-trained `CostmapPredictor` that adapts its head online (module docs).

    Args:
        predictor: holds the meta-parameters now.
        inner: the inner loop (`meta.read_inner_loop_config` of its checkpoint).
        config: `OnlineAdaptationConfig`.
    """

    def __init__(
        self,
        predictor: CostmapPredictor,
        *,
        inner: InnerLoopConfig,
        config: OnlineAdaptationConfig | None = None,
    ) -> None:
        if not isinstance(predictor, CostmapPredictor):
            raise ConfigError(f"predictor: expected a CostmapPredictor, got {type(predictor)}")
        self.predictor = predictor
        self.inner = inner
        self.config = OnlineAdaptationConfig() if config is None else config
        self.adapter = CostAdapter(predictor, config=inner)
        self._lock = threading.Lock()
        self._grid = LabelGrid(
            shape=predictor.pillar_config.grid_shape,
            resolution_m=predictor.pillar_config.resolution_m,
            origin_m=predictor.pillar_config.origin_m,
        )
        self._wheels = wheels_about_centre_of_mass()
        self.reset()
        self._warm_up()

    def _warm_up(self) -> None:
        """One inner loop on a few made-up cells, its result thrown away: the first
        call pays torch's one-off set-up (about 2 s on 2 cores), which would otherwise
        stall the first adaptation in the control loop. Nothing is applied."""
        import torch

        channels = self.predictor.inference_network().channels
        cells = SupportSet(torch.zeros(8, channels), torch.full((8,), 5.0), torch.full((8,), 0.5))
        adapt(
            self.predictor.network,
            cells,
            steps=self.inner.steps,
            learning_rate=self.inner.learning_rate,
        )

    @classmethod
    def from_checkpoint(
        cls,
        path: Any,
        *,
        config: OnlineAdaptationConfig | None = None,
        overrides: Mapping[str, Any] | None = None,
    ) -> AdaptiveCostmapPredictor:
        """From a `costmap meta-train` checkpoint (its inner loop, and its dataset's
        label horizon unless `config` is given); `overrides` replaces fields of the
        config (e.g. `{"start_after_impacts": 3}`).

        Raises:
            CheckpointError: a checkpoint without an inner loop (not meta-trained).
        """
        inner = read_inner_loop_config(path)
        if inner is None:
            raise CheckpointError(f"{path}: no meta.inner in its extra; not from meta-train")
        if config is None:
            _, metadata, _ = load_safetensors(path, kind=KIND, format_version=FORMAT_VERSION)
            meta = (json.loads(metadata.get("extra", "null")) or {}).get("meta") or {}
            config = OnlineAdaptationConfig(horizon_secs=float(meta.get("horizon_secs", 3.0)))
        if overrides:
            config = config.with_overrides(overrides)
        return cls(CostmapPredictor.from_checkpoint(path), inner=inner, config=config)

    # What the navigator reads of a predictor.
    @property
    def pillar_config(self) -> Any:
        return self.predictor.pillar_config

    @property
    def last_known(self) -> npt.NDArray[np.bool_] | None:
        return self.predictor.last_known

    @property
    def last_timings_ms(self) -> dict[str, float]:
        return self.predictor.last_timings_ms

    def reset(self) -> None:
        """A new drive: the meta-parameters back, every buffer emptied."""
        with self._lock:
            self.adapter.reset()
            self._kept: deque[_KeptSweep] = deque()
            self._imu: deque[npt.NDArray[np.float64]] = deque()  # (n, 2) time, f_z
            self._states: deque[npt.NDArray[np.float64]] = deque()  # (5,) t, x, y, yaw, v
            self._since_adapt = 0
            self.adaptations = 0
            self.adapt_ms: list[float] = []
            self.last_support_cells = 0
            self.impacts = 0
            self._odometer_m = 0.0  # distance driven, from the state estimates
            self._last_xy: tuple[float, float] | None = None
            self._last_jolt_m = -math.inf  # the odometer at the latest jolt
            self.adapting_since_secs: float | None = (
                -math.inf if self.config.start_after_impacts == 0 else None
            )

    @property
    def now_secs(self) -> float:
        """The newest IMU time seen (-inf before any)."""
        return float(self._imu[-1][-1, 0]) if self._imu else -math.inf

    def observe(self, imu: Any, state_com: Any) -> None:
        """One cycle's IMU rows `(M, 10)` (`IMU_COLUMNS`) and the state `(6,)`
        `[x_m, y_m, yaw_rad, vx_mps, vy_mps, yaw_rate_radps]` of the centre of mass at
        the newest of them."""
        rows = np.asarray(imu, np.float64)
        state = np.asarray(state_com, np.float64)
        if rows.ndim != 2 or rows.shape[1] != len(IMU_COLUMNS):
            raise ShapeError(f"imu: expected (M, {len(IMU_COLUMNS)}), got {rows.shape}")
        if state.shape != (6,):
            raise ShapeError(f"state_com: expected (6,), got {state.shape}")
        rows = rows[np.isfinite(rows[:, _TIME]) & np.isfinite(rows[:, _FORCE_Z])]
        if len(rows) == 0 or not np.isfinite(state).all():
            return
        with self._lock:
            if self._imu and rows[0, _TIME] <= self.now_secs:
                rows = rows[rows[:, _TIME] > self.now_secs]
                if len(rows) == 0:
                    return
            self._imu.append(rows[:, [_TIME, _FORCE_Z]].copy())
            self._count_impacts(rows, state)
            now = float(rows[-1, _TIME])
            speed = math.hypot(state[3], state[4])
            self._states.append(np.array([now, state[0], state[1], state[2], speed]))
            oldest = now - self.config.imu_window_secs
            while self._imu and self._imu[0][-1, 0] < oldest:
                self._imu.popleft()
            while len(self._states) > 2 and self._states[1][0] < oldest:
                self._states.popleft()
            self._label_ready()

    def predict(self, points: Any, *, speed_mps: float, world_from_sensor: Any) -> Costmap:
        """The predictor's costmap of one sweep under the current (adapted) head; keeps
        the sweep for later labelling and adapts every `adapt_every_sweeps` calls.

        Only the buffers are locked (never the prediction or the inner loop), so
        `observe` on the control thread does not wait for a prediction in flight."""
        inference = self.predictor.inference_network()
        inference.last_features = None
        costmap = self.predictor.predict(
            points, speed_mps=speed_mps, world_from_sensor=world_from_sensor
        )
        features = inference.last_features
        support: list[SupportSet] = []
        with self._lock:
            now = self.now_secs
            spacing = self.config.sweep_spacing_secs
            if (
                features is not None
                and math.isfinite(now)
                and (not self._kept or now - self._kept[-1].time_secs >= spacing - 1e-6)
            ):
                self._kept.append(
                    _KeptSweep(now, features, np.array(world_from_sensor), float(speed_mps))
                )
            self._forget()
            self._since_adapt += 1
            if (
                self._since_adapt >= self.config.adapt_every_sweeps
                and self.adapting_since_secs is not None
            ):
                support = [s.support for s in self._kept if s.support and s.support.num_cells]
                support = support[-self.inner.support_sweeps :]
        if support:
            self._adapt(support)
        return costmap

    # Internals (`_series` .. `_forget` run under the lock) -------------------------

    def _series(self) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
        both = np.concatenate(list(self._imu))
        return both[:, 0], both[:, 1]

    def _label_ready(self) -> None:
        now = self.now_secs
        horizon, settle = self.config.horizon_secs, self.config.settle_secs
        ready = [
            s for s in self._kept if s.support is None and now >= s.time_secs + horizon + settle
        ]
        if not ready:
            return
        times, force_z = self._series()
        if len(times) < 2:
            return
        dt = float(np.median(np.diff(times)))
        costs = traverse_cost(force_z, dt_secs=dt, method=self.config.cost_method)
        states = np.stack(list(self._states))
        yaw = np.unwrap(states[:, 3])
        for sweep in ready:
            window = (times > sweep.time_secs) & (times <= sweep.time_secs + horizon)
            if not window.any() or times[0] > sweep.time_secs:
                # Its IMU is (partly) gone: too old to label as training did.
                sweep.support = _empty(sweep.features.shape[1])
                continue
            t = times[window]
            poses = np.column_stack(
                [
                    np.interp(t, states[:, 0], states[:, 1]),
                    np.interp(t, states[:, 0], states[:, 2]),
                    np.interp(t, states[:, 0], yaw),
                ]
            )
            labels = label_cells(
                poses,
                costs[window],
                np.interp(t, states[:, 0], states[:, 4]),
                wheel_footprint_m=self._wheels,
                grid=self._grid,
                world_from_grid=planar_pose(sweep.world_from_sensor),
            )
            if int(labels.labelled.sum()) < self.config.min_labelled_cells:
                sweep.support = _empty(sweep.features.shape[1])
                continue
            sweep.support = support_from_features(
                sweep.features, labels.cost, speed_mps=sweep.speed_mps
            )

    def _count_impacts(self, rows: npt.NDArray[np.float64], state: npt.NDArray[np.float64]) -> None:
        """Advances the odometer to `state` and counts a new impact in `rows`."""
        xy = (float(state[0]), float(state[1]))
        if self._last_xy is not None:
            self._odometer_m += math.hypot(xy[0] - self._last_xy[0], xy[1] - self._last_xy[1])
        self._last_xy = xy
        if self.adapting_since_secs is not None:
            return
        jolts = np.abs(rows[:, _FORCE_Z] - GRAVITY_MPS2) >= self.config.impact_accel_mps2
        if not jolts.any():
            return
        if self._odometer_m - self._last_jolt_m >= self.config.impact_gap_m:
            self.impacts += 1
            if self.impacts >= self.config.start_after_impacts:
                self.adapting_since_secs = float(rows[jolts][0, _TIME])
        self._last_jolt_m = self._odometer_m

    def _forget(self) -> None:
        """Drops sweeps no longer needed: labelled ones beyond the last M, and any
        whose IMU window has passed."""
        labelled = [s for s in self._kept if s.support is not None and s.support.num_cells > 0]
        keep_from = labelled[-self.inner.support_sweeps :][0].time_secs if labelled else -math.inf
        oldest = self.now_secs - self.config.imu_window_secs
        self._kept = deque(
            s
            for s in self._kept
            if (s.support is None and s.time_secs >= oldest)
            or (s.support is not None and s.support.num_cells > 0 and s.time_secs >= keep_from)
        )

    def _adapt(self, support: list[SupportSet]) -> None:
        start = time.perf_counter()
        params = self.adapter.adapt(support)  # from the meta-parameters, every time
        self.adapter.apply(params)
        with self._lock:
            self.adapt_ms.append((time.perf_counter() - start) * 1e3)
            self.adaptations += 1
            self.last_support_cells = sum(s.num_cells for s in support)
            self._since_adapt = 0

    def adaptation_summary(self) -> dict[str, Any]:
        """What adapted this drive: the adaptations, their wall times, the impacts
        felt before the start and the IMU time it started (None: it never did; 0:
        from the start). A `NavigationLog` keeps it."""
        with self._lock:
            ms = np.asarray(self.adapt_ms, np.float64)
            since = self.adapting_since_secs
            return {
                "adaptations": self.adaptations,
                "adapt_ms_median": float(np.median(ms)) if len(ms) else None,
                "adapt_ms_max": float(ms.max()) if len(ms) else None,
                "start_after_impacts": self.config.start_after_impacts,
                "impacts": self.impacts,
                "adapting_since_secs": None if since is None else max(since, 0.0),
            }

    def labelled_sweeps(self) -> list[tuple[float, SupportSet]]:
        """`(time_secs, cells)` of the kept sweeps labelled so far (for tests and
        reports)."""
        with self._lock:
            return [(s.time_secs, s.support) for s in self._kept if s.support is not None]


def _empty(channels: int) -> SupportSet:
    import torch

    return SupportSet(torch.zeros(0, channels), torch.zeros(0), torch.zeros(0))
