"""Evaluation of a trained `CostmapPredictor` on the held-out block of a cost dataset,
against the elevation-map and slope baselines, and the figures.

Metrics, per environment family and over all (`evaluate_predictor`):

- MSE of the predicted mean `mu` (unclipped) against the labelled cost of every
  held-out labelled cell.
- The baselines answer in their own units (a geometric cost in [0, 1]), so each is
  mapped to the label scale by least squares on the *training* cells: `label ~ a + b *
  stable` on the cells where the baseline has a cost, and a separate constant `c` on
  the cells where it has none (it reads `stable = track = 1`: unknown, or a slope over
  its limit). The fit is global (one `(a, b, c)` for all families) and the held-out
  MSE uses it unchanged. `constant` is the training mean label: the floor any model
  must beat.
- Calibration of `sigma`: the fraction of held-out labels within `mu +- sigma` and
  `mu +- 2 sigma` (a calibrated Gaussian gives 68.3% / 95.4%).
- Anomaly AUROC: positives (label 1, "unfamiliar") are held-out cells on terrain never
  driven, `CostDatasetSample.never_driven` (ground-truth steep: banks, walls);
  negatives are the held-out driven (labelled) cells; both only where the sweep has
  at least one point, since an empty cell reads `track` = 1 by construction. The
  score is the `track` layer; `auroc_slope` scores the same cells by the slope
  baseline's `stable` (how hard the negatives are for plain geometry). `auroc` is the
  Mann-Whitney statistic
  (`safenav.perception.anomaly.auroc`, checked against a brute-force pairwise count
  in the tests). Families with no never-driven cells in view report NaN.
"""

from __future__ import annotations

import csv
import json
import math
import os
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from safenav import _core
from safenav.errors import ShapeError
from safenav.io import atomic_write, save_figure
from safenav.perception.anomaly import auroc, cell_features
from safenav.perception.baselines import ElevationCostmap, SlopeCostmap
from safenav.perception.dataset import (
    CostDatasetSample,
    grid_cell_centres,
    nearest_layer,
)
from safenav.perception.labels import LabelGrid, label_cells, traverse_cost
from safenav.perception.pillars import PillarConfig
from safenav.perception.predictor import CostmapPredictor
from safenav.sim.env import IMU_COLUMNS, TRUTH_COLUMNS
from safenav.sim.render import hillshade
from safenav.vehicle import wheels_about_centre_of_mass

__all__ = [
    "BASELINES",
    "AffineMap",
    "EvaluationReport",
    "FamilyMetrics",
    "baseline_stable",
    "evaluate_predictor",
    "fit_baseline_map",
    "nan_to_none",
    "plot_labelled_drive",
    "plot_sample",
    "sigma_coverage",
    "write_report",
]

_F64 = npt.NDArray[np.float64]
_F32 = npt.NDArray[np.float32]
_BOOL = npt.NDArray[np.bool_]

BASELINES: dict[str, Callable[[], ElevationCostmap | SlopeCostmap]] = {
    "elevation": ElevationCostmap,
    "slope": SlopeCostmap,
}


def sigma_coverage(labels: Any, mu: Any, sigma: Any) -> tuple[float, float]:
    """Fractions of `labels` within `mu +- sigma` and `mu +- 2 sigma` (NaN if empty)."""
    c, m, s = (np.asarray(v, np.float64).reshape(-1) for v in (labels, mu, sigma))
    if not (c.shape == m.shape == s.shape):
        raise ShapeError(
            f"labels/mu/sigma: expected one shape, got {c.shape}, {m.shape}, {s.shape}"
        )
    if c.size == 0:
        return math.nan, math.nan
    error = np.abs(c - m)
    return float((error <= s).mean()), float((error <= 2 * s).mean())


def baseline_stable(
    baseline: ElevationCostmap | SlopeCostmap, sample: CostDatasetSample, config: PillarConfig
) -> tuple[_F64, _BOOL]:
    """A baseline's `stable` on the sample's sensor grid `(rows, cols)` and where it
    has no cost (`stable = track = 1`)."""
    costmap = baseline.predict(
        sample.points, speed_mps=sample.speed_mps, world_from_sensor=sample.world_from_sensor
    )
    centres = grid_cell_centres(config, sample.world_from_sensor)
    stable = nearest_layer(costmap, "stable", centres)
    track = nearest_layer(costmap, "track", centres)
    return stable, (stable >= 1.0) & (track >= 1.0)


@dataclass(frozen=True)
class AffineMap:
    """`label ~ intercept + slope * stable` where the baseline has a cost, `no_cost`
    where it has none."""

    intercept: float
    slope: float
    no_cost: float

    def __call__(self, stable: Any, missing: Any) -> _F64:
        s = np.asarray(stable, np.float64)
        return np.where(np.asarray(missing, bool), self.no_cost, self.intercept + self.slope * s)


def fit_baseline_map(stable: Any, missing: Any, labels: Any) -> AffineMap:
    """Least squares of `labels` on `[1, stable]` over the cells with a cost, and the
    mean label of the cells without (module docs)."""
    s = np.asarray(stable, np.float64).reshape(-1)
    m = np.asarray(missing, bool).reshape(-1)
    y = np.asarray(labels, np.float64).reshape(-1)
    mean = float(y.mean()) if y.size else 0.0
    known = ~m
    if known.sum() >= 2 and np.ptp(s[known]) > 0:
        design = np.stack([np.ones(int(known.sum())), s[known]], axis=1)
        (a, b), *_ = np.linalg.lstsq(design, y[known], rcond=None)
    else:
        a, b = (float(y[known].mean()) if known.any() else mean), 0.0
    c = float(y[m].mean()) if m.any() else mean
    return AffineMap(float(a), float(b), c)


@dataclass
class FamilyMetrics:
    """One row of the table (module docs); MSEs keyed by model."""

    family: str
    num_samples: int
    num_cells: int
    mse: dict[str, float]
    within_1_sigma: float
    within_2_sigma: float
    mean_sigma: float
    auroc: float
    auroc_slope: float
    num_never_driven: int
    num_driven_observed: int


@dataclass
class EvaluationReport:
    """The table (`rows`, the last one `all`), the baseline maps and the held-out
    predictions kept for the figures."""

    rows: list[FamilyMetrics]
    baseline_maps: dict[str, AffineMap]
    train_mean_label: float
    predictions: dict[int, dict[str, _F32]] = field(default_factory=dict)

    def as_dict(self) -> dict[str, Any]:
        return {
            "rows": [asdict(r) for r in self.rows],
            "baseline_maps": {k: asdict(v) for k, v in self.baseline_maps.items()},
            "train_mean_label": self.train_mean_label,
        }

    def table(self) -> str:
        """A plain-text table."""
        models = list(self.rows[0].mse) if self.rows else []
        head = f"{'family':14s} {'sweeps':>6s} {'cells':>7s} " + " ".join(
            f"{'MSE ' + m:>15s}" for m in models
        )
        head += f" {'in 1σ':>6s} {'in 2σ':>6s} {'mean σ':>7s} {'AUROC':>6s} {'(slope)':>7s}"
        head += f" {'steep/driven':>13s}"
        lines = [head]
        for r in self.rows:
            line = f"{r.family:14s} {r.num_samples:6d} {r.num_cells:7d} " + " ".join(
                f"{r.mse[m]:15.4f}" for m in models
            )
            line += (
                f" {r.within_1_sigma:6.3f} {r.within_2_sigma:6.3f} {r.mean_sigma:7.3f}"
                f" {r.auroc:6.3f} {r.auroc_slope:7.3f}"
                f" {f'{r.num_never_driven}/{r.num_driven_observed}':>13s}"
            )
            lines.append(line)
        return "\n".join(lines)


def _labelled(sample: CostDatasetSample) -> _BOOL:
    return np.asarray(np.isfinite(sample.label_cost))


def evaluate_predictor(
    predictor: CostmapPredictor,
    samples: Sequence[CostDatasetSample],
    *,
    train: Sequence[CostDatasetSample],
    held_out: Sequence[int],
    baseline_fit_samples: int = 120,
    keep_predictions: Sequence[int] = (),
    progress: Callable[[Sequence[Any]], Any] | None = None,
) -> EvaluationReport:
    """The metrics of the module docs on `samples[held_out]`; baselines fitted on (up
    to `baseline_fit_samples`, evenly spaced) `train` samples. `keep_predictions`:
    held-out indices whose maps are kept for `plot_sample`."""
    config = predictor.pillar_config
    if not train:
        raise ShapeError("train: the baseline maps need at least one training sample")
    labels_train = np.concatenate([s.label_cost[_labelled(s)] for s in train])
    train_mean = float(labels_train.mean()) if labels_train.size else 0.0
    step = max(1, math.ceil(len(train) / baseline_fit_samples))
    baseline_maps: dict[str, AffineMap] = {}
    for name, make in BASELINES.items():
        stables, missing, ys = [], [], []
        for sample in train[::step]:
            stable, none = baseline_stable(make(), sample, config)
            mask = _labelled(sample)
            stables.append(stable[mask])
            missing.append(none[mask])
            ys.append(sample.label_cost[mask])
        baseline_maps[name] = fit_baseline_map(
            np.concatenate(stables), np.concatenate(missing), np.concatenate(ys)
        )

    per: dict[str, dict[str, list[Any]]] = {}
    keep = set(keep_predictions)
    predictions: dict[int, dict[str, _F32]] = {}
    indices = list(held_out)
    for index in progress(indices) if progress is not None else indices:
        sample = samples[index]
        mask = _labelled(sample)
        pred = predictor.predict_sensor(sample.points, speed_mps=sample.speed_mps)
        observed = cell_features(sample.points, grid=config).observed
        row = per.setdefault(
            sample.env_family,
            {
                k: []
                for k in (
                    *("label", "mu", "sigma", "elevation", "slope"),
                    *("score", "slope_score", "anomalous"),
                )
            },
        )
        row.setdefault("count", []).append(1)
        row["label"].append(sample.label_cost[mask])
        row["mu"].append(pred.mu[mask])
        row["sigma"].append(pred.sigma[mask])
        answers: dict[str, tuple[_F64, _BOOL]] = {}
        for name, make in BASELINES.items():
            answers[name] = baseline_stable(make(), sample, config)
            stable, none = answers[name]
            row[name].append(baseline_maps[name](stable[mask], none[mask]))
        if sample.never_driven is not None:
            negatives = observed & mask & ~sample.never_driven
            positives = observed & sample.never_driven
            cells = negatives | positives
            row["score"].append(pred.track[cells])
            row["slope_score"].append(answers["slope"][0][cells])
            row["anomalous"].append(positives[cells])
        if index in keep:
            predictions[index] = {
                "mu": pred.mu,
                "sigma": pred.sigma,
                "track": pred.track,
                "observed": observed.astype(np.float32),
            }

    def metrics(family: str, rows: list[dict[str, list[Any]]]) -> FamilyMetrics:
        def cat(key: str) -> _F64:
            parts = [np.asarray(p, np.float64).reshape(-1) for r in rows for p in r[key]]
            return np.concatenate(parts) if parts else np.zeros(0)

        label, mu, sigma = cat("label"), cat("mu"), cat("sigma")
        score, anomalous = cat("score"), cat("anomalous").astype(bool)
        slope_score = cat("slope_score")

        def mse(prediction: _F64) -> float:
            return float(np.mean((prediction - label) ** 2)) if label.size else math.nan

        one, two = sigma_coverage(label, mu, sigma)
        return FamilyMetrics(
            family=family,
            num_samples=sum(len(r["count"]) for r in rows),
            num_cells=int(label.size),
            mse={
                "network": mse(mu),
                "elevation": mse(cat("elevation")),
                "slope": mse(cat("slope")),
                "constant": mse(np.full_like(label, train_mean)),
            },
            within_1_sigma=one,
            within_2_sigma=two,
            mean_sigma=float(sigma.mean()) if sigma.size else math.nan,
            auroc=auroc(score, anomalous) if score.size else math.nan,
            auroc_slope=auroc(slope_score, anomalous) if score.size else math.nan,
            num_never_driven=int(anomalous.sum()),
            num_driven_observed=int((~anomalous).sum()),
        )

    rows = [metrics(family, [per[family]]) for family in sorted(per)]
    rows.append(metrics("all", list(per.values())))
    return EvaluationReport(rows, baseline_maps, train_mean, predictions)


def write_report(report: EvaluationReport, out_dir: str | os.PathLike[str]) -> tuple[Path, Path]:
    """`metrics.csv` (one row per family) and `metrics.json`, written atomically."""
    out = Path(out_dir)
    models = list(report.rows[0].mse) if report.rows else []
    columns = ["family", "num_samples", "num_cells", *[f"mse_{m}" for m in models]]
    columns += ["within_1_sigma", "within_2_sigma", "mean_sigma", "auroc", "auroc_slope"]
    columns += ["num_never_driven", "num_driven_observed"]

    def write_csv(tmp: Path) -> None:
        with open(tmp, "w", newline="") as handle:
            writer = csv.writer(handle)
            writer.writerow(columns)
            for r in report.rows:
                writer.writerow(
                    [
                        r.family,
                        r.num_samples,
                        r.num_cells,
                        *[r.mse[m] for m in models],
                        r.within_1_sigma,
                        r.within_2_sigma,
                        r.mean_sigma,
                        r.auroc,
                        r.auroc_slope,
                        r.num_never_driven,
                        r.num_driven_observed,
                    ]
                )

    def write_json(tmp: Path) -> None:
        # NaN (e.g. no steep cell in view) is written as null: strict JSON.
        text = json.dumps(nan_to_none(report.as_dict()), indent=2, allow_nan=False)
        tmp.write_text(text + "\n")

    return atomic_write(out / "metrics.csv", write_csv), atomic_write(
        out / "metrics.json", write_json
    )


def nan_to_none(value: Any) -> Any:
    """`value` with every non-finite float (nested in dicts / lists) as None."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: nan_to_none(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [nan_to_none(v) for v in value]
    return value


def plot_sample(
    sample: CostDatasetSample,
    prediction: dict[str, _F32],
    *,
    config: PillarConfig,
    path: str | os.PathLike[str],
    title: str = "",
) -> Path:
    """Five panels on the sensor grid: the sweep (points by height), predicted mean,
    predicted sigma, anomaly map (`track`), and the driven cells with their labels
    over the never-driven (steep) cells."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    (x0, x1), (y0, y1) = config.x_range_m, config.y_range_m
    extent = (x0, x1, y0, y1)
    fig, axes = plt.subplots(1, 5, figsize=(19, 4.2))
    pts = sample.points
    inside = (pts[:, 0] >= x0) & (pts[:, 0] < x1) & (pts[:, 1] >= y0) & (pts[:, 1] < y1)
    pts = pts[inside][:: max(1, int(inside.sum()) // 20000)]
    scatter = axes[0].scatter(pts[:, 0], pts[:, 1], c=pts[:, 2], s=0.3, cmap="viridis")
    axes[0].set_xlim(x0, x1)
    axes[0].set_ylim(y0, y1)
    fig.colorbar(scatter, ax=axes[0], fraction=0.046, label="z [m]")
    axes[0].set_title("sweep (sensor frame)")
    panels = [
        ("predicted mean cost", np.clip(prediction["mu"], 0, 1), "magma", 0.0, 1.0),
        ("predicted σ", prediction["sigma"], "cividis", 0.0, None),
        ("anomaly (track)", prediction["track"], "Reds", 0.0, 1.0),
    ]
    for ax, (name, image, cmap, lo, hi) in zip(axes[1:4], panels, strict=True):
        shown = ax.imshow(image, origin="lower", extent=extent, cmap=cmap, vmin=lo, vmax=hi)
        fig.colorbar(shown, ax=ax, fraction=0.046)
        ax.set_title(name)
    ax = axes[4]
    if sample.never_driven is not None:
        ax.imshow(
            np.ma.masked_equal(sample.never_driven.astype(np.float32), 0.0),
            origin="lower",
            extent=extent,
            cmap="Greys",
            vmin=0,
            vmax=2,
        )
    labels = ax.imshow(
        np.ma.masked_invalid(sample.label_cost),
        origin="lower",
        extent=extent,
        cmap="magma",
        vmin=0,
        vmax=1,
    )
    fig.colorbar(labels, ax=ax, fraction=0.046)
    ax.set_title("driven cells: label (grey: steep)")
    for a in axes:
        a.set_aspect("equal")
        a.set_xlabel("x [m]")
        a.plot([0], [0], marker=">", color="cyan", ms=6)
    axes[0].set_ylabel("y [m]")
    fig.suptitle(title or f"{sample.scenario} ({sample.env_family}) t = {sample.time_secs:.1f} s")
    fig.tight_layout()
    return save_figure(fig, path, dpi=80)


def plot_labelled_drive(
    episode: Any,
    *,
    path: str | os.PathLike[str],
    cost_method: Any = None,
    resolution_m: float = 0.2,
) -> Path:
    """One recorded drive, labelled: top, the terrain (hillshade) with the cells under
    the wheels coloured by traverse cost; bottom, the IMU z specific force and the
    cost over time. Kept small (README figure)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    col = TRUTH_COLUMNS.index
    truth, imu = episode.truth, episode.imu
    time = truth[:, col("time_secs")]
    poses = truth[:, [col("x_m"), col("y_m"), col("yaw_rad")]]
    speeds = np.hypot(truth[:, col("vx_mps")], truth[:, col("vy_mps")])
    z = imu[:, IMU_COLUMNS.index("specific_force_z_mps2")]
    dt = float(episode.manifest["physics_dt_secs"])
    cost = traverse_cost(z, dt_secs=dt, method=cost_method)
    margin = 6.0
    lo = poses[:, :2].min(axis=0) - margin
    hi = poses[:, :2].max(axis=0) + margin
    shape = (
        math.ceil((hi[1] - lo[1]) / resolution_m),
        math.ceil((hi[0] - lo[0]) / resolution_m),
    )
    grid = LabelGrid(shape=shape, resolution_m=resolution_m, origin_m=(float(lo[0]), float(lo[1])))
    labels = label_cells(
        poses, cost, speeds, wheel_footprint_m=wheels_about_centre_of_mass(), grid=grid
    )
    scenario = episode.scenario()
    terrain = _core.Terrain(scenario.terrain_dict(), seed=int(episode.manifest["terrain_seed"]))
    heights = terrain.heights_m()
    tres = terrain.resolution_m
    tx0, ty0 = terrain.origin_xy_m
    j0, j1 = (max(0, int((v - tx0) / tres)) for v in (lo[0], hi[0]))
    i0, i1 = (max(0, int((v - ty0) / tres)) for v in (lo[1], hi[1]))
    stride = max(1, math.ceil(max(i1 - i0, j1 - j0) / 1200))
    shade = hillshade(heights[i0:i1:stride, j0:j1:stride], tres * stride)
    extent_t = (tx0 + j0 * tres, tx0 + j1 * tres, ty0 + i0 * tres, ty0 + i1 * tres)
    width = float(hi[0] - lo[0])
    height = float(hi[1] - lo[1])
    fig_w = 12.0
    top_h = min(6.0, max(1.6, fig_w * height / width))
    fig, (top, bottom) = plt.subplots(
        2, 1, figsize=(fig_w, top_h + 2.2), height_ratios=[top_h, 2.0]
    )
    top.imshow(shade, origin="lower", extent=extent_t, cmap="gray", vmin=0, vmax=1)
    extent = (
        grid.origin_m[0],
        grid.origin_m[0] + shape[1] * resolution_m,
        grid.origin_m[1],
        grid.origin_m[1] + shape[0] * resolution_m,
    )
    # Cells as markers a few pixels wide: at the scale of a whole course a 0.2 m
    # cell is about one pixel and the wheel tracks would vanish. Costly cells on top.
    rows_l, cols_l = np.nonzero(labels.labelled)
    values = labels.cost[rows_l, cols_l]
    order = np.argsort(values)
    shown = top.scatter(
        extent[0] + (cols_l[order] + 0.5) * resolution_m,
        extent[2] + (rows_l[order] + 0.5) * resolution_m,
        c=values[order],
        s=3,
        marker="s",
        linewidths=0,
        cmap="magma",
        vmin=0,
        vmax=1,
    )
    fig.colorbar(shown, ax=top, fraction=0.025, label="traverse cost")
    top.set_xlim(lo[0], hi[0])
    top.set_ylim(lo[1], hi[1])
    top.set_aspect("equal")
    top.set_xlabel("x [m]")
    top.set_ylabel("y [m]")
    speed = float(np.mean(speeds))
    top.set_title(
        f"labelled drive: {episode.scenario_name}, {time[-1]:.0f} s at {speed:.1f} m/s mean: "
        "cells under the wheels coloured by the CWT traverse cost"
    )
    bottom.plot(time, z, lw=0.4, color="tab:blue", label="IMU z specific force [m/s²]")
    bottom.set_xlabel("time [s]")
    bottom.set_ylabel("z accel [m/s²]")
    twin = bottom.twinx()
    twin.plot(time, cost, lw=1.0, color="tab:red", label="traverse cost")
    twin.set_ylim(-0.02, 1.05)
    twin.set_ylabel("cost", color="tab:red")
    bottom.set_xlim(float(time[0]), float(time[-1]))
    fig.tight_layout()
    return save_figure(fig, path, dpi=80)
