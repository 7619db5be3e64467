//! Pillarisation (PointPillars, dynamic/scatter layout): one LiDAR sweep in the
//! sensor/vehicle frame becomes per-point features and, for each point, the BEV pillar
//! (grid cell) it falls in. No dense `[pillars, max_points, features]` tensor: on an
//! OS1-128 sweep at 0.2 m that would be ~94% padding (REFERENCE §5).
//!
//! Grid and cells (the costmap convention, in the sensor frame): the window
//! `x in [x_min, x_max)`, `y in [y_min, y_max)` is cut into `rows x cols` square cells
//! of `resolution_m`; row `i` runs along +y and column `j` along +x, cell `(i, j)` covers
//! `[x_min + j*res, x_min + (j+1)*res) x [y_min + i*res, y_min + (i+1)*res)`. A point's
//! cell is `(floor((y - y_min) * r), floor((x - x_min) * r))` with `r = 1 / res`, all in
//! float32 (exactly these operations, so a numpy implementation agrees bit for bit;
//! a multiply rather than a divide, which costs ~4x more per point); it is kept
//! when that cell is in the grid and `z in [z_min, z_max)`.
//!
//! Dropped points are counted, never silent: points with any non-finite value (x, y,
//! z or intensity NaN/inf) in `num_non_finite`, finite points outside the window in
//! `num_outside`, and points over the optional per-pillar cap in `num_capped` (the cap
//! keeps the first points of each pillar in input order; default: no cap).
//!
//! Per-point features (`NUM_FEATURES = 9`, in `FEATURE_NAMES` order): `x, y, z,
//! intensity`, the offsets to the mean of the pillar's kept points `(x - x̄, y - ȳ,
//! z - z̄)` and the offsets to the pillar centre in the plane `(x - x_c, y - y_c)`, with
//! `x_c = x_min + (col + 0.5) * res` in float32 (float64 where that overflows). The
//! means are summed in float64 in input order, so results do not depend on the number
//! of threads.
//!
//! Order is deterministic: pillars sorted by row-major cell index `row * cols + col`;
//! kept points in input order. Memory is O(N): besides the input and the output, 4 bytes
//! per input point (cell ids), 4 per kept point (the pillar-sorted order) and one
//! `u32` count per cell for each worker part; a 10-million-point sweep needs no
//! special handling.

use std::mem::MaybeUninit;
use std::sync::atomic::{AtomicU32, Ordering};

use rayon::prelude::*;

use crate::error::{Error, Result};

/// Values per input point: `[x_m, y_m, z_m, intensity]` in the sensor/vehicle frame.
pub const POINT_DIM: usize = 4;
/// Features per kept point.
pub const NUM_FEATURES: usize = 9;
/// The per-point features, in column order of `Pillars::point_features`.
pub const FEATURE_NAMES: [&str; NUM_FEATURES] = [
    "x_m",
    "y_m",
    "z_m",
    "intensity",
    "x_minus_mean_m",
    "y_minus_mean_m",
    "z_minus_mean_m",
    "x_minus_centre_m",
    "y_minus_centre_m",
];
/// The most cells a grid may have (16.7 M: 4096 x 4096, an 819 m square at 0.2 m).
pub const MAX_CELLS: usize = 1 << 24;
/// The most points one sweep may have (indices are `u32`; three values are sentinels).
pub const MAX_POINTS: usize = (u32::MAX - 3) as usize;

// Sentinels in the per-point cell-id scratch (cell ids and pillar indices are < 2^24).
const NON_FINITE: u32 = u32::MAX;
const OUTSIDE: u32 = u32::MAX - 1;
const CAPPED: u32 = u32::MAX - 2;

/// Below this many points per worker part the threads cost more than they save:
/// on the 2-core development machine a 131k-point OS1 sweep (half of it NaN sky)
/// took 0.80 ms on one thread and 1.01 ms split in two (criterion, quiet machine).
const MIN_POINTS_PER_PART: usize = 256 * 1024;
/// Upper bound on the per-part cell histograms, all parts together.
const HISTOGRAM_BUDGET_BYTES: usize = 64 << 20;

/// The BEV window and grid. Ranges are `[min, max)` in metres in the sensor frame.
#[derive(Clone, Debug, PartialEq)]
pub struct PillarConfig {
    pub x_range_m: [f32; 2],
    pub y_range_m: [f32; 2],
    pub z_range_m: [f32; 2],
    pub resolution_m: f32,
    /// Keep at most this many points per pillar (the first in input order); `None`
    /// keeps all (the default).
    pub max_points_per_pillar: Option<u32>,
}

impl Default for PillarConfig {
    /// The paper's 0.2 m grid over a window sized for the controller: 32 m ahead
    /// (3 s at the 8.33 m/s target speed is 25 m, plus the footprint and a margin),
    /// 6.4 m behind and 16 m to either side (160 rows x 192 columns, divisible by the
    /// U-Net's stride 4); z from 3 m below to 3 m above the sensor, no cap.
    fn default() -> Self {
        Self {
            x_range_m: [-6.4, 32.0],
            y_range_m: [-16.0, 16.0],
            z_range_m: [-3.0, 3.0],
            resolution_m: 0.2,
            max_points_per_pillar: None,
        }
    }
}

/// Grid dimensions of a validated config.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct GridShape {
    pub rows: usize,
    pub cols: usize,
}

impl PillarConfig {
    /// Checks the config and returns its grid. Each span must be a whole number of
    /// cells (to 0.1% of a cell), so that the cell edges are where the ranges say.
    pub fn grid_shape(&self) -> Result<GridShape> {
        let res = self.resolution_m;
        if !(res.is_finite() && res > 0.0) {
            return Err(Error::value(
                "resolution_m",
                format!("must be finite and > 0, got {res}"),
            ));
        }
        let cells = |name: &str, range: [f32; 2]| -> Result<usize> {
            let [lo, hi] = range;
            if !(lo.is_finite() && hi.is_finite() && lo < hi) {
                return Err(Error::value(
                    name,
                    format!("expected finite (min, max) with min < max, got ({lo}, {hi})"),
                ));
            }
            let n = (f64::from(hi) - f64::from(lo)) / f64::from(res);
            let rounded = n.round();
            if (n - rounded).abs() > 1e-3 || rounded < 1.0 {
                return Err(Error::config(
                    name,
                    format!(
                        "the span {} m must be a whole number of cells of resolution_m = {res} m, got {n} cells",
                        hi - lo
                    ),
                ));
            }
            Ok(rounded as usize)
        };
        let cols = cells("x_range_m", self.x_range_m)?;
        let rows = cells("y_range_m", self.y_range_m)?;
        let [z_lo, z_hi] = self.z_range_m;
        if !(z_lo.is_finite() && z_hi.is_finite() && z_lo < z_hi) {
            return Err(Error::value(
                "z_range_m",
                format!("expected finite (min, max) with min < max, got ({z_lo}, {z_hi})"),
            ));
        }
        if rows.saturating_mul(cols) > MAX_CELLS {
            return Err(Error::config(
                "x_range_m/y_range_m",
                format!("at most {MAX_CELLS} cells, got {rows} x {cols}"),
            ));
        }
        if self.max_points_per_pillar == Some(0) {
            return Err(Error::value(
                "max_points_per_pillar",
                "must be >= 1 (or None for no cap), got 0",
            ));
        }
        Ok(GridShape { rows, cols })
    }
}

/// What happened to the input points; `num_points = num_kept + num_non_finite +
/// num_outside + num_capped`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct PillarStats {
    pub num_points: usize,
    pub num_kept: usize,
    pub num_non_finite: usize,
    pub num_outside: usize,
    pub num_capped: usize,
}

/// One pillarised sweep (M kept points, P non-empty pillars).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Pillars {
    pub grid: Option<GridShape>,
    /// `(M, NUM_FEATURES)` row-major, in `FEATURE_NAMES` order.
    pub point_features: Vec<f32>,
    /// `(M,)` index into the pillars of each kept point.
    pub point_pillar: Vec<u32>,
    /// `(M,)` index of each kept point in the input.
    pub point_index: Vec<u32>,
    /// `(P, 2)` `[row, col]` of each pillar, sorted by `row * cols + col`.
    pub pillar_coords: Vec<u32>,
    /// `(P,)` kept points in each pillar (>= 1, <= the cap).
    pub pillar_num_points: Vec<u32>,
    pub stats: PillarStats,
}

impl Pillars {
    pub fn num_pillars(&self) -> usize {
        self.pillar_num_points.len()
    }
}

/// Pillarises `points`, a row-major `(N, 4)` buffer `[x_m, y_m, z_m, intensity]` in the
/// sensor/vehicle frame. Runs on a module thread pool for large sweeps.
pub fn pillarize(points: &[f32], config: &PillarConfig) -> Result<Pillars> {
    let num_points = check_points(points)?;
    let grid = config.grid_shape()?;
    let parts = num_parts(num_points, grid, rayon_threads());
    if parts <= 1 {
        return Ok(run(points, config, grid, 1, false));
    }
    // The shared pool is fork-safe (`crate::pool`); where it cannot start, one part.
    match crate::pool::shared().get() {
        Ok(pool) => Ok(pool.install(|| run(points, config, grid, parts, true))),
        Err(_) => Ok(run(points, config, grid, 1, false)),
    }
}

/// Like `pillarize` with an explicit number of worker parts, run on the current
/// rayon pool, or the shared fork-safe one outside any (`parts = 1`:
/// single-threaded). The result does not depend on `parts`.
pub fn pillarize_in_parts(points: &[f32], config: &PillarConfig, parts: usize) -> Result<Pillars> {
    check_points(points)?;
    let grid = config.grid_shape()?;
    let parts = parts.clamp(1, points.len() / POINT_DIM + 1);
    Ok(crate::pool::run(|| {
        run(points, config, grid, parts, parts > 1)
    }))
}

fn check_points(points: &[f32]) -> Result<usize> {
    if !points.len().is_multiple_of(POINT_DIM) {
        return Err(Error::shape(
            "points",
            "(N, 4) [x_m, y_m, z_m, intensity]",
            format!("{} values (not a multiple of 4)", points.len()),
        ));
    }
    let n = points.len() / POINT_DIM;
    if n > MAX_POINTS {
        return Err(Error::shape(
            "points",
            format!("at most {MAX_POINTS} points"),
            format!("{n}"),
        ));
    }
    Ok(n)
}

fn rayon_threads() -> usize {
    crate::pool::shared().num_threads()
}

fn num_parts(num_points: usize, grid: GridShape, threads: usize) -> usize {
    let by_points = num_points / MIN_POINTS_PER_PART;
    let by_memory = HISTOGRAM_BUDGET_BYTES / (4 * grid.rows * grid.cols).max(1);
    threads.min(by_points).min(by_memory).max(1)
}

/// Runs `f` over the items, in parallel on the current pool when asked.
fn for_each<T: Send, F: Fn(&mut T) + Sync + Send>(parallel: bool, items: &mut [T], f: F) {
    if parallel {
        items.par_iter_mut().for_each(f);
    } else {
        items.iter_mut().for_each(f);
    }
}

/// Step 1's view of a part: its ids are still uninitialised.
struct Tally<'a> {
    first: usize,
    ids: &'a mut [MaybeUninit<u32>],
    histogram: Vec<u32>,
    non_finite: usize,
    outside: usize,
}

struct Part<'a> {
    first: usize,
    ids: &'a mut [u32],
    /// Points per cell in this part; after the merge, the number of points in the
    /// cell in earlier parts (the base of this part's in-pillar ranks).
    histogram: Vec<u32>,
    non_finite: usize,
    outside: usize,
    kept: usize,
    capped: usize,
}

#[derive(Clone, Copy)]
struct Geometry {
    x0: f32,
    y0: f32,
    z0: f32,
    z1: f32,
    res: f32,
    inv_res: f32,
    cols_f: f32,
    rows_f: f32,
}

impl Geometry {
    /// Cell ids (or sentinels) of `points` `(n, 4)` into `ids` `(n,)`; returns
    /// `(num_non_finite, num_outside)`.
    fn cell_ids(
        &self,
        points: &[[f32; POINT_DIM]],
        ids: &mut [MaybeUninit<u32>],
    ) -> (usize, usize) {
        cell_ids_kernel(self, points, ids)
    }
}

crate::simd::multiversion! {
/// The point-wise half of step 1, branch-free so that it vectorises (the AoS input is
/// de-interleaved in registers): on the OS1 sweep this loop was a third of the time
/// as scalar branches. `floor(u)` is in `[0, cols)` exactly when `u` is, and then
/// the truncating cast is the floor; NaN fails every comparison.
fn cell_ids_kernel(
    g: &Geometry,
    points: &[[f32; POINT_DIM]],
    ids: &mut [MaybeUninit<u32>],
) -> (usize, usize) {
    // u32 tallies keep the vector lanes narrow (`n <= MAX_POINTS < 2^32`).
    let (mut non_finite, mut outside) = (0u32, 0u32);
    for (id, p) in ids.iter_mut().zip(points) {
        let [x, y, z, w] = *p;
        let u = (x - g.x0) * g.inv_res;
        let v = (y - g.y0) * g.inv_res;
        let finite = x.is_finite() & y.is_finite() & z.is_finite() & w.is_finite();
        let inside =
            (u >= 0.0) & (u < g.cols_f) & (v >= 0.0) & (v < g.rows_f) & (z >= g.z0) & (z < g.z1);
        let keep = finite & inside;
        // The cell id in float32 is exact (integers below MAX_CELLS = 2^24), and the
        // unchecked conversion vectorises where `as` (saturating, NaN-aware) does not.
        let cell = if keep {
            v.trunc() * g.cols_f + u.trunc()
        } else {
            0.0
        };
        // SAFETY: `cell` is an integer in `[0, 2^24)`: finite, representable as i32.
        let cell = unsafe { cell.to_int_unchecked::<i32>() } as u32;
        let dropped = if finite { OUTSIDE } else { NON_FINITE };
        id.write(if keep { cell } else { dropped });
        non_finite += u32::from(!finite);
        outside += u32::from(finite & !inside);
    }
    (non_finite as usize, outside as usize)
}
}

/// The centre `origin + (index + 0.5) * res` of a cell, in float32 (as numpy
/// computes it); in float64 where that overflows, as it does for cells of a huge
/// resolution near f32::MAX whose centre is finite (it lies inside the window).
fn cell_centre(origin: f32, index: f32, res: f32) -> f32 {
    let centre = origin + (index + 0.5) * res;
    if centre.is_finite() {
        centre
    } else {
        (f64::from(origin) + (f64::from(index) + 0.5) * f64::from(res)) as f32
    }
}

fn run(
    points: &[f32],
    config: &PillarConfig,
    grid: GridShape,
    parts: usize,
    parallel: bool,
) -> Pillars {
    let n = points.len() / POINT_DIM;
    let cells = grid.rows * grid.cols;
    let cap = config.max_points_per_pillar.unwrap_or(u32::MAX);
    let geometry = Geometry {
        x0: config.x_range_m[0],
        y0: config.y_range_m[0],
        z0: config.z_range_m[0],
        z1: config.z_range_m[1],
        res: config.resolution_m,
        inv_res: 1.0 / config.resolution_m,
        cols_f: grid.cols as f32,
        rows_f: grid.rows as f32,
    };

    // 1. Cell id of every point and per-part cell histograms. `ids` is written once
    // into uninitialised capacity (every element, by the kernel).
    let part_len = n.div_ceil(parts).max(1);
    let mut ids: Vec<u32> = Vec::with_capacity(n);
    let mut tallies: Vec<Tally<'_>> = ids.spare_capacity_mut()[..n]
        .chunks_mut(part_len)
        .enumerate()
        .map(|(k, ids)| Tally {
            first: k * part_len,
            ids,
            histogram: Vec::new(),
            non_finite: 0,
            outside: 0,
        })
        .collect();
    for_each(parallel, &mut tallies, |tally| {
        let first = tally.first;
        let chunk = &points[first * POINT_DIM..(first + tally.ids.len()) * POINT_DIM];
        (tally.non_finite, tally.outside) =
            geometry.cell_ids(chunk.as_chunks::<POINT_DIM>().0, tally.ids);
        // SAFETY: `cell_ids` wrote every element of `ids`.
        let ids = unsafe { &*(&raw const *tally.ids as *const [u32]) };
        let mut histogram = vec![0u32; cells];
        for &cell in ids {
            // Predictable: dropped points come in runs (sky beams, out-of-window sectors).
            if cell < CAPPED {
                histogram[cell as usize] += 1;
            }
        }
        tally.histogram = histogram;
    });
    let tallies: Vec<(Vec<u32>, usize, usize)> = tallies
        .into_iter()
        .map(|t| (t.histogram, t.non_finite, t.outside))
        .collect();
    // SAFETY: the parts tile `0..n` and `cell_ids` wrote each of their elements.
    unsafe { ids.set_len(n) };
    let mut work: Vec<Part<'_>> = ids
        .chunks_mut(part_len)
        .zip(tallies)
        .enumerate()
        .map(|(k, (ids, (histogram, non_finite, outside)))| Part {
            first: k * part_len,
            ids,
            histogram,
            non_finite,
            outside,
            kept: 0,
            capped: 0,
        })
        .collect();

    // 2. Points per cell; each part's histogram becomes its rank base per cell.
    let mut count = vec![0u32; cells];
    for part in &mut work {
        for (base, total) in part.histogram.iter_mut().zip(count.iter_mut()) {
            let here = *base;
            *base = *total;
            *total += here;
        }
    }
    // Non-empty cells become pillars in cell order, by a branch-free scan (occupancy
    // is irregular): every cell writes its slot, only non-empty ones advance.
    // `count` becomes the cell's pillar index.
    // Both are written into uninitialised capacity: zero-filling two cell-sized arrays
    // cost more than the scan.
    let mut pillar_cell: Vec<u32> = Vec::with_capacity(cells + 1);
    let mut pillar_start: Vec<u32> = Vec::with_capacity(cells + 2);
    let (mut num_pillars, mut kept_total) = (0usize, 0u32);
    {
        let cell_out = pillar_cell.spare_capacity_mut();
        let start_out = pillar_start.spare_capacity_mut();
        for (cell, slot) in count.iter_mut().enumerate() {
            let points_here = *slot;
            cell_out[num_pillars].write(cell as u32);
            start_out[num_pillars].write(kept_total);
            *slot = num_pillars as u32;
            kept_total += points_here.min(cap);
            num_pillars += usize::from(points_here > 0);
        }
        start_out[num_pillars].write(kept_total);
    }
    // SAFETY: slot `j` was written in the iteration that advanced `num_pillars` past
    // `j` (and `pillar_start[num_pillars]` after the loop).
    unsafe {
        pillar_cell.set_len(num_pillars);
        pillar_start.set_len(num_pillars + 1);
    }
    let pillar_num_points: Vec<u32> = pillar_start.windows(2).map(|w| w[1] - w[0]).collect();
    let pillar_coords: Vec<u32> = pillar_cell
        .iter()
        .flat_map(|&c| [c / grid.cols as u32, c % grid.cols as u32])
        .collect();
    drop(pillar_cell);
    let num_kept = kept_total as usize;

    // 3. Stable counting sort of the kept points' coordinates by pillar (so that the
    // means read them in sequence rather than gathering); ids become pillar indices.
    // Parts write disjoint slots; relaxed atomic stores are plain stores.
    let order: Vec<AtomicU32> = (0..num_kept).map(|_| AtomicU32::new(0)).collect();
    for_each(parallel, &mut work, |part| {
        for (k, id) in part.ids.iter_mut().enumerate() {
            let cell = *id;
            if cell >= CAPPED {
                continue;
            }
            let rank = &mut part.histogram[cell as usize];
            let r = *rank;
            *rank += 1;
            let pillar = count[cell as usize];
            if r < cap {
                // Unique slot per point: the ranks of a cell are distinct across parts.
                let slot = pillar_start[pillar as usize] + r;
                order[slot as usize].store((part.first + k) as u32, Ordering::Relaxed);
                *id = pillar;
                part.kept += 1;
            } else {
                *id = CAPPED;
                part.capped += 1;
            }
        }
        part.histogram = Vec::new();
    });
    drop(count);

    // 4. Pillar means (float64 sums in input order) and centres.
    let mean_of = |pillar: usize| -> [f32; 5] {
        let (a, b) = (
            pillar_start[pillar] as usize,
            pillar_start[pillar + 1] as usize,
        );
        let mut sum = [0.0f64; 3];
        for entry in &order[a..b] {
            let i = entry.load(Ordering::Relaxed) as usize;
            let p = &points[i * POINT_DIM..i * POINT_DIM + 3];
            for d in 0..3 {
                sum[d] += f64::from(p[d]);
            }
        }
        let num = (b - a) as f64;
        let row = pillar_coords[2 * pillar] as f32;
        let col = pillar_coords[2 * pillar + 1] as f32;
        [
            (sum[0] / num) as f32,
            (sum[1] / num) as f32,
            (sum[2] / num) as f32,
            cell_centre(geometry.x0, col, geometry.res),
            cell_centre(geometry.y0, row, geometry.res),
        ]
    };
    // An indexed collect writes in place (no zero-fill) and splits into `parts` runs.
    let means: Vec<[f32; 5]> = if parallel {
        (0..num_pillars)
            .into_par_iter()
            .with_min_len(num_pillars.div_ceil(parts).max(1))
            .map(mean_of)
            .collect()
    } else {
        (0..num_pillars).map(mean_of).collect()
    };
    drop(order);

    // 5. Features of the kept points, in input order. The outputs are written once
    // into uninitialised capacity (zero-filling 36 bytes per point first would cost
    // as much as the writes).
    let mut point_features: Vec<[f32; NUM_FEATURES]> = Vec::with_capacity(num_kept);
    let mut point_pillar: Vec<u32> = Vec::with_capacity(num_kept);
    let mut point_index: Vec<u32> = Vec::with_capacity(num_kept);
    {
        let mut features_rest = &mut point_features.spare_capacity_mut()[..num_kept];
        let mut pillar_rest = &mut point_pillar.spare_capacity_mut()[..num_kept];
        let mut index_rest = &mut point_index.spare_capacity_mut()[..num_kept];
        let mut out_work = Vec::with_capacity(work.len());
        for part in &work {
            let (f, fr) = std::mem::take(&mut features_rest).split_at_mut(part.kept);
            let (p, pr) = std::mem::take(&mut pillar_rest).split_at_mut(part.kept);
            let (i, ir) = std::mem::take(&mut index_rest).split_at_mut(part.kept);
            features_rest = fr;
            pillar_rest = pr;
            index_rest = ir;
            out_work.push((part.first, &*part.ids, f, p, i));
        }
        for_each(
            parallel,
            &mut out_work,
            |(first, ids, features, pillars, indices)| {
                let kept = ids
                    .iter()
                    .enumerate()
                    .filter(|(_, &pillar)| pillar < CAPPED);
                let slots = features
                    .iter_mut()
                    .zip(pillars.iter_mut())
                    .zip(indices.iter_mut());
                for ((k, &pillar), ((feature, pillar_out), index_out)) in kept.zip(slots) {
                    let i = *first + k;
                    let p = &points[i * POINT_DIM..(i + 1) * POINT_DIM];
                    let m = &means[pillar as usize];
                    let values = [
                        p[0],
                        p[1],
                        p[2],
                        p[3],
                        p[0] - m[0],
                        p[1] - m[1],
                        p[2] - m[2],
                        p[0] - m[3],
                        p[1] - m[4],
                    ];
                    feature.write(values);
                    pillar_out.write(pillar);
                    index_out.write(i as u32);
                }
            },
        );
    }
    // SAFETY: part `k` has exactly `kept_k` ids below `CAPPED` (counted in step 3) and
    // wrote one row into each of its `kept_k` slots above; the parts' slots tile the
    // first `num_kept` rows, so every element up to the new lengths is initialised.
    unsafe {
        point_features.set_len(num_kept);
        point_pillar.set_len(num_kept);
        point_index.set_len(num_kept);
    }

    let sum = |f: fn(&Part<'_>) -> usize| work.iter().map(f).sum::<usize>();
    let stats = PillarStats {
        num_points: n,
        num_kept,
        num_non_finite: sum(|p| p.non_finite),
        num_outside: sum(|p| p.outside),
        num_capped: sum(|p| p.capped),
    };
    Pillars {
        grid: Some(grid),
        point_features: point_features.into_flattened(),
        point_pillar,
        point_index,
        pillar_coords,
        pillar_num_points,
        stats,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::collections::BTreeMap;

    /// Deterministic uniform values in `[0, 1)` (splitmix64).
    fn uniform(state: &mut u64) -> f32 {
        *state = state.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = *state;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^= z >> 31;
        (z >> 40) as f32 / (1u64 << 24) as f32
    }

    fn random_points(n: usize, seed: u64, span: f32) -> Vec<f32> {
        let mut s = seed;
        let mut out = Vec::with_capacity(n * 4);
        for _ in 0..n {
            out.push((uniform(&mut s) * 2.0 - 1.0) * span);
            out.push((uniform(&mut s) * 2.0 - 1.0) * span);
            out.push((uniform(&mut s) * 2.0 - 1.0) * 4.0);
            out.push(uniform(&mut s));
        }
        out
    }

    /// The obvious implementation: a map from cell to its points in input order.
    fn naive(points: &[f32], c: &PillarConfig) -> Pillars {
        let g = c.grid_shape().unwrap();
        let mut stats = PillarStats {
            num_points: points.len() / 4,
            ..PillarStats::default()
        };
        let mut by_cell: BTreeMap<u32, Vec<usize>> = BTreeMap::new();
        for (i, p) in points.chunks_exact(4).enumerate() {
            if p.iter().any(|v| !v.is_finite()) {
                stats.num_non_finite += 1;
                continue;
            }
            let inv_res = 1.0 / c.resolution_m;
            let u = ((p[0] - c.x_range_m[0]) * inv_res).floor();
            let v = ((p[1] - c.y_range_m[0]) * inv_res).floor();
            let ok = (0.0..g.cols as f32).contains(&u)
                && (0.0..g.rows as f32).contains(&v)
                && p[2] >= c.z_range_m[0]
                && p[2] < c.z_range_m[1];
            if !ok {
                stats.num_outside += 1;
                continue;
            }
            let members = by_cell
                .entry(v as u32 * g.cols as u32 + u as u32)
                .or_default();
            if members.len() < c.max_points_per_pillar.unwrap_or(u32::MAX) as usize {
                members.push(i);
            } else {
                stats.num_capped += 1;
            }
        }
        let mut out = Pillars {
            grid: Some(g),
            ..Pillars::default()
        };
        let mut rows: Vec<(usize, u32, [f32; 9])> = Vec::new();
        for (q, (cell, members)) in by_cell.iter().enumerate() {
            let (row, col) = (cell / g.cols as u32, cell % g.cols as u32);
            out.pillar_coords.extend([row, col]);
            out.pillar_num_points.push(members.len() as u32);
            let mut mean = [0.0f64; 3];
            for &i in members {
                for d in 0..3 {
                    mean[d] += f64::from(points[4 * i + d]);
                }
            }
            let m = mean.map(|s| (s / members.len() as f64) as f32);
            let xc = c.x_range_m[0] + (col as f32 + 0.5) * c.resolution_m;
            let yc = c.y_range_m[0] + (row as f32 + 0.5) * c.resolution_m;
            for &i in members {
                let p = &points[4 * i..4 * i + 4];
                let f = [
                    p[0],
                    p[1],
                    p[2],
                    p[3],
                    p[0] - m[0],
                    p[1] - m[1],
                    p[2] - m[2],
                    p[0] - xc,
                    p[1] - yc,
                ];
                rows.push((i, q as u32, f));
            }
        }
        rows.sort_by_key(|r| r.0);
        for (i, q, f) in rows {
            out.point_index.push(i as u32);
            out.point_pillar.push(q);
            out.point_features.extend(f);
        }
        stats.num_kept = out.point_index.len();
        out.stats = stats;
        out
    }

    /// Field-by-field equality that reports the first difference, not the arrays.
    fn assert_same(got: &Pillars, want: &Pillars) {
        assert_eq!(got.stats, want.stats);
        assert_eq!(got.grid, want.grid);
        fn first_diff<T: PartialEq + std::fmt::Debug>(name: &str, a: &[T], b: &[T]) {
            assert_eq!(a.len(), b.len(), "{name} length");
            if let Some(i) = (0..a.len()).find(|&i| a[i] != b[i]) {
                panic!("{name}[{i}]: {:?} != {:?}", a[i], b[i]);
            }
        }
        first_diff("pillar_coords", &got.pillar_coords, &want.pillar_coords);
        first_diff(
            "pillar_num_points",
            &got.pillar_num_points,
            &want.pillar_num_points,
        );
        first_diff("point_index", &got.point_index, &want.point_index);
        first_diff("point_pillar", &got.point_pillar, &want.point_pillar);
        first_diff("point_features", &got.point_features, &want.point_features);
    }

    #[test]
    fn matches_the_naive_implementation_for_any_number_of_parts() {
        let mut points = random_points(20_000, 7, 25.0);
        // A few non-finite points and points on cell edges.
        points[4 * 3] = f32::NAN;
        points[4 * 10 + 3] = f32::INFINITY;
        points[4 * 11 + 1] = f32::NEG_INFINITY;
        points[4 * 12..4 * 12 + 2].copy_from_slice(&[-20.0, 19.8]);
        points[4 * 13..4 * 13 + 2].copy_from_slice(&[20.0, 0.0]);
        let config = PillarConfig::default();
        let reference = naive(&points, &config);
        assert_eq!(reference.stats.num_non_finite, 3);
        for parts in [1, 2, 3, 7] {
            let got = pillarize_in_parts(&points, &config, parts).unwrap();
            assert_same(&got, &reference);
        }
        assert_same(&pillarize(&points, &config).unwrap(), &reference);
    }

    #[test]
    fn cap_keeps_the_first_points_and_counts_the_rest() {
        // Dense points in a small window: many per pillar.
        let points = random_points(30_000, 11, 2.0);
        let config = PillarConfig {
            x_range_m: [-2.0, 2.0],
            y_range_m: [-1.0, 2.0],
            max_points_per_pillar: Some(3),
            ..PillarConfig::default()
        };
        let reference = naive(&points, &config);
        assert!(reference.stats.num_capped > 1000);
        assert!(reference.pillar_num_points.iter().all(|&n| n <= 3));
        for parts in [1, 4] {
            assert_same(
                &pillarize_in_parts(&points, &config, parts).unwrap(),
                &reference,
            );
        }
        let s = reference.stats;
        assert_eq!(
            s.num_points,
            s.num_kept + s.num_non_finite + s.num_outside + s.num_capped
        );
    }

    #[test]
    fn features_are_offsets_to_the_pillar_mean_and_centre() {
        // Two points in cell (row 1, col 2) of a 1 m grid starting at (0, 0).
        let points = [2.2, 1.5, 0.0, 0.3, 2.6, 1.9, 1.0, 0.7];
        let config = PillarConfig {
            x_range_m: [0.0, 4.0],
            y_range_m: [0.0, 3.0],
            resolution_m: 1.0,
            ..PillarConfig::default()
        };
        let p = pillarize(&points, &config).unwrap();
        assert_eq!(p.pillar_coords, vec![1, 2]);
        assert_eq!(p.grid, Some(GridShape { rows: 3, cols: 4 }));
        let f = &p.point_features;
        let close = |a: f32, b: f32| (a - b).abs() < 1e-6;
        assert!(close(f[4], -0.2) && close(f[5], -0.2) && close(f[6], -0.5));
        assert!(close(f[7], -0.3) && close(f[8], 0.0));
        assert!(close(f[13], 0.2) && close(f[15], 0.5) && close(f[16], 0.1));
    }

    #[test]
    fn empty_and_all_dropped_sweeps() {
        let config = PillarConfig::default();
        let p = pillarize(&[], &config).unwrap();
        assert_eq!(p.num_pillars(), 0);
        assert_eq!(p.stats, PillarStats::default());
        let p = pillarize(&[f32::NAN, 0.0, 0.0, 0.0, 100.0, 0.0, 0.0, 0.0], &config).unwrap();
        assert_eq!((p.stats.num_non_finite, p.stats.num_outside), (1, 1));
        assert!(p.point_features.is_empty());
    }

    #[test]
    fn bad_input_is_rejected() {
        let ok = PillarConfig::default();
        assert!(matches!(
            pillarize(&[0.0; 5], &ok),
            Err(Error::Shape { .. })
        ));
        let bad = [
            PillarConfig {
                resolution_m: 0.0,
                ..ok.clone()
            },
            PillarConfig {
                resolution_m: 0.3,
                ..ok.clone()
            },
            PillarConfig {
                x_range_m: [1.0, -1.0],
                ..ok.clone()
            },
            PillarConfig {
                z_range_m: [f32::NAN, 1.0],
                ..ok.clone()
            },
            PillarConfig {
                max_points_per_pillar: Some(0),
                ..ok.clone()
            },
            PillarConfig {
                x_range_m: [-1000.0, 1000.0],
                y_range_m: [-1000.0, 1000.0],
                ..ok.clone()
            },
        ];
        for config in bad {
            assert!(pillarize(&[0.0; 4], &config).is_err(), "{config:?}");
        }
    }
}
