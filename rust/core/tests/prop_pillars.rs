//! Property tests of pillarisation: arbitrary point arrays (any length, NaN, inf,
//! huge values) and grid configs (zero, negative, non-finite, misaligned or
//! overflowing) give an `Error` or exactly what a naive per-point implementation
//! of the documented rules gives, with finite features, for any number of parts.
//!
//! Long run: `PROPTEST_CASES=10000 cargo test -p safenav-core --release --test prop_pillars`

mod common;

use std::collections::BTreeMap;

use proptest::prelude::*;
use safenav_core::pillars::{
    pillarize, pillarize_in_parts, PillarConfig, Pillars, MAX_CELLS, NUM_FEATURES, POINT_DIM,
};
use safenav_core::Error;

use common::fill;

#[global_allocator]
static ALLOCATOR: common::Recording = common::Recording;

const REGRESSIONS: &str = "proptest-regressions/prop_pillars.txt";

/// An axis range: mostly `cells` whole cells of `res` from `first * res`, sometimes
/// misaligned, huge, inverted or non-finite.
fn range(res: f32) -> impl Strategy<Value = [f32; 2]> {
    prop_oneof![
        8 => (-50i32..50, 1u32..30).prop_map(move |(first, cells)| {
            let lo = first as f32 * res;
            let hi = lo + cells as f32 * res;
            if lo.is_finite() && hi.is_finite() {
                [lo, hi]
            } else {
                // Huge cells: one to three of them ending at f32::MAX, where the
                // cell centres are finite but `x0 + (col + 0.5) * res` in float32
                // need not be.
                let k = f64::from(1 + first.rem_euclid(3));
                [(f64::from(f32::MAX) - k * f64::from(res)) as f32, f32::MAX]
            }
        }),
        1 => (common::wild_f32(), common::wild_f32()).prop_map(|(a, b)| [a, b]),
        1 => prop_oneof![
            Just([-f32::MAX, f32::MAX]),
            Just([f32::MAX / 2.0, f32::MAX]),
            Just([-1.0e30f32, 1.0e30]),
            Just([0.0f32, 5000.0]),
        ],
    ]
}

fn config() -> impl Strategy<Value = PillarConfig> {
    prop_oneof![
        10 => prop_oneof![Just(0.1f32), Just(0.2), Just(0.25), Just(0.5), Just(1.0), Just(3.0)],
        1 => common::wild_f32(),
        2 => prop_oneof![
            Just(f32::MAX),
            Just(f32::MAX / 1.2),
            Just(f32::MAX / 2.5),
            Just(1.0e38f32),
            Just(1.0e-38f32),
            Just(1.0e-45f32)
        ],
    ]
    .prop_flat_map(|res| {
        (
            range(res),
            range(res),
            prop_oneof![6 => Just([-3.0f32, 3.0]), 1 => (common::wild_f32(), common::wild_f32())
                .prop_map(|(a, b)| [a, b])],
            prop_oneof![
                4 => Just(None),
                1 => Just(Some(0u32)),
                2 => (1u32..4).prop_map(Some),
                1 => Just(Some(u32::MAX))
            ],
        )
            .prop_map(
                move |(x_range_m, y_range_m, z_range_m, max_points_per_pillar)| PillarConfig {
                    x_range_m,
                    y_range_m,
                    z_range_m,
                    resolution_m: res,
                    max_points_per_pillar,
                },
            )
    })
}

/// The documented config rules (`PillarConfig::grid_shape`): the grid, or None.
fn documented_grid(c: &PillarConfig) -> Option<(usize, usize)> {
    let res = c.resolution_m;
    let ordered = |[lo, hi]: [f32; 2]| lo.is_finite() && hi.is_finite() && lo < hi;
    if !(res.is_finite() && res > 0.0 && ordered(c.x_range_m) && ordered(c.y_range_m)) {
        return None;
    }
    let cells = |[lo, hi]: [f32; 2]| {
        let n = (f64::from(hi) - f64::from(lo)) / f64::from(res);
        ((n - n.round()).abs() <= 1e-3 && n.round() >= 1.0).then_some(n.round())
    };
    let (cols, rows) = (cells(c.x_range_m)?, cells(c.y_range_m)?);
    let fits = rows * cols <= MAX_CELLS as f64;
    (ordered(c.z_range_m) && fits && c.max_points_per_pillar != Some(0))
        .then_some((rows as usize, cols as usize))
}

/// The naive pillarisation: each point's cell by the documented float32 formula,
/// a map from cell to its points in input order, the cap, f64 means.
fn naive(points: &[f32], c: &PillarConfig, rows: usize, cols: usize) -> Pillars {
    let inv_res = 1.0 / c.resolution_m;
    let (x0, y0) = (c.x_range_m[0], c.y_range_m[0]);
    let mut out = Pillars::default();
    let mut cells: BTreeMap<usize, Vec<usize>> = BTreeMap::new();
    let mut cell_of = vec![usize::MAX; points.len() / POINT_DIM];
    for (i, p) in points.chunks_exact(POINT_DIM).enumerate() {
        out.stats.num_points += 1;
        if !p.iter().all(|v| v.is_finite()) {
            out.stats.num_non_finite += 1;
            continue;
        }
        let u = (p[0] - x0) * inv_res;
        let v = (p[1] - y0) * inv_res;
        let inside = u >= 0.0
            && u < cols as f32
            && v >= 0.0
            && v < rows as f32
            && p[2] >= c.z_range_m[0]
            && p[2] < c.z_range_m[1];
        if !inside {
            out.stats.num_outside += 1;
            continue;
        }
        let cell = v.floor() as usize * cols + u.floor() as usize;
        let members = cells.entry(cell).or_default();
        if members.len() < c.max_points_per_pillar.unwrap_or(u32::MAX) as usize {
            members.push(i);
            cell_of[i] = cell;
        } else {
            out.stats.num_capped += 1;
        }
    }
    let mut means = BTreeMap::new();
    for (pillar, (&cell, members)) in cells.iter().enumerate() {
        let (row, col) = (cell / cols, cell % cols);
        out.pillar_coords.extend([row as u32, col as u32]);
        out.pillar_num_points.push(members.len() as u32);
        let mean = |d: usize| {
            // From +0 (`Iterator::sum` starts from -0, which turns a mean of one
            // -0 point into -0).
            let sum = members
                .iter()
                .fold(0.0f64, |s, &i| s + f64::from(points[i * POINT_DIM + d]));
            (sum / members.len() as f64) as f32
        };
        // The documented centre: float32 maths, float64 where that overflows.
        let centre = |origin: f32, index: usize| {
            let c32 = origin + (index as f32 + 0.5) * c.resolution_m;
            if c32.is_finite() {
                c32
            } else {
                (f64::from(origin) + (index as f64 + 0.5) * f64::from(c.resolution_m)) as f32
            }
        };
        let (centre_x, centre_y) = (centre(x0, col), centre(y0, row));
        means.insert(
            cell,
            (pillar, [mean(0), mean(1), mean(2), centre_x, centre_y]),
        );
    }
    for (i, &cell) in cell_of.iter().enumerate() {
        if cell == usize::MAX {
            continue;
        }
        let (pillar, m) = means[&cell];
        let p = &points[i * POINT_DIM..][..POINT_DIM];
        out.point_features.extend([
            p[0],
            p[1],
            p[2],
            p[3],
            p[0] - m[0],
            p[1] - m[1],
            p[2] - m[2],
            p[0] - m[3],
            p[1] - m[4],
        ]);
        out.point_pillar.push(pillar as u32);
        out.point_index.push(i as u32);
    }
    out.stats.num_kept = out.point_index.len();
    out
}

/// Points in and around the window (from a seed), some poisoned with wild values.
fn points_for(c: &PillarConfig, seed: u64, n: usize, poisons: &[(usize, f32)]) -> Vec<f32> {
    // In f64: a span of huge cells overflows float32.
    let axis = |[lo, hi]: [f32; 2], seed: u64| {
        let finite_or = |v: f32, d: f64| if v.is_finite() { f64::from(v) } else { d };
        let (a, b) = (finite_or(lo, -10.0), finite_or(hi, 10.0));
        let (lo, hi) = (a.min(b), a.max(b));
        let margin = (hi - lo).min(1.0e30) * 0.2;
        fill(seed, n, 0.0, 1.0)
            .into_iter()
            .map(|t| {
                let v = (lo - margin) + (hi - lo + 2.0 * margin) * f64::from(t);
                v.clamp(-f64::from(f32::MAX), f64::from(f32::MAX)) as f32
            })
            .collect::<Vec<f32>>()
    };
    let (x, y, z) = (
        axis(c.x_range_m, seed),
        axis(c.y_range_m, seed ^ 1),
        axis(c.z_range_m, seed ^ 2),
    );
    let w = fill(seed ^ 3, n, 0.0, 1.0);
    let mut points: Vec<f32> = (0..n).flat_map(|i| [x[i], y[i], z[i], w[i]]).collect();
    // Repeats, so that pillars hold several points and the cap bites.
    for i in (4..n).step_by(3) {
        let (src, dst) = ((i / 2) * POINT_DIM, i * POINT_DIM);
        points.copy_within(src..src + 3, dst);
    }
    if !points.is_empty() {
        let len = points.len();
        for &(i, v) in poisons {
            points[i % len] = v;
        }
    }
    points
}

fn is_argument_error(err: &Error) -> bool {
    matches!(
        err,
        Error::Shape { .. } | Error::Value { .. } | Error::Config { .. }
    )
}

proptest! {
    #![proptest_config(common::config(256, REGRESSIONS))]

    #[test]
    fn pillarize_matches_the_naive_rules_or_errs(
        config in config(),
        seed in any::<u64>(),
        n in prop_oneof![4 => 0usize..60, 1 => 60usize..400],
        extra in prop_oneof![8 => Just(0usize), 1 => 1usize..4],
        poisons in proptest::collection::vec((any::<usize>(), common::wild_f32()), 0..6),
        parts in 1usize..5,
    ) {
        let mut points = points_for(&config, seed, n, &poisons);
        points.extend(std::iter::repeat_n(0.5, extra));
        let result = pillarize(&points, &config);
        common::no_absurd_allocation()?;
        let grid = documented_grid(&config);
        prop_assert_eq!(
            config.grid_shape().map(|g| (g.rows, g.cols)).ok(), grid,
            "{:?}", config.grid_shape()
        );
        let got = match result {
            Err(err) => {
                prop_assert!(is_argument_error(&err), "{:?}", err);
                prop_assert!(extra != 0 || grid.is_none(), "{}", err);
                prop_assert_eq!(pillarize_in_parts(&points, &config, parts), Err(err));
                return Ok(());
            }
            Ok(got) => got,
        };
        prop_assert!(extra == 0);
        let (rows, cols) = grid.expect("accepted: a documented grid");
        let s = got.stats;
        prop_assert_eq!(s.num_points, n);
        prop_assert_eq!(s.num_kept + s.num_non_finite + s.num_outside + s.num_capped, n);
        prop_assert_eq!(got.point_features.len(), s.num_kept * NUM_FEATURES);
        for (k, v) in got.point_features.iter().enumerate() {
            prop_assert!(v.is_finite(), "feature {} of point {}: {}", k % NUM_FEATURES,
                         got.point_index[k / NUM_FEATURES], v);
        }
        for p in got.pillar_coords.chunks(2) {
            prop_assert!((p[0] as usize) < rows && (p[1] as usize) < cols);
        }
        let want = naive(&points, &config, rows, cols);
        prop_assert_eq!(got.stats, want.stats);
        prop_assert_eq!(&got.pillar_coords, &want.pillar_coords);
        prop_assert_eq!(&got.pillar_num_points, &want.pillar_num_points);
        prop_assert_eq!(&got.point_index, &want.point_index);
        prop_assert_eq!(&got.point_pillar, &want.point_pillar);
        let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        prop_assert_eq!(bits(&got.point_features), bits(&want.point_features));
        let split = pillarize_in_parts(&points, &config, parts).expect("as pillarize");
        prop_assert_eq!(split, got);
    }
}
