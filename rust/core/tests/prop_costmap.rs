//! Property tests of the costmap sampler through the public API, on arbitrary
//! grids (sizes whose cell count overflows, NaN/inf/subnormal/huge resolutions,
//! origins and values) and arbitrary query points: construction succeeds exactly
//! for a documented-valid grid; every sample is `outside_value` or a convex
//! combination of the layer's values (never NaN); `accumulate` adds the samples and
//! flags `track >= track_lethal`; interior samples equal a brute-force bilinear
//! interpolation between cell centres. (`src/costmap.rs` has the bit-for-bit
//! per-CPU-path and edge-of-map checks on small maps.)
//!
//! Long run: `PROPTEST_CASES=10000 cargo test -p safenav-core --release --test prop_costmap`

mod common;

use proptest::prelude::*;
use safenav_core::costmap::{
    Costmap, LAYER_NAMES, MAX_ABS_VALUE, MAX_CELLS, MAX_SIDE, NUM_LAYERS, STABLE, STABLE_STD, TRACK,
};
use safenav_core::Error;

use common::fill;

#[global_allocator]
static ALLOCATOR: common::Recording = common::Recording;

const REGRESSIONS: &str = "proptest-regressions/prop_costmap.txt";

fn side() -> impl Strategy<Value = usize> {
    prop_oneof![
        12 => 1usize..7,
        1 => Just(0usize),
        1 => Just(MAX_SIDE),
        1 => Just(MAX_SIDE + 1),
        1 => Just(1usize << 16),
        1 => Just(usize::MAX),
    ]
}

/// A layer value: mostly ordinary, sometimes anything (NaN, inf, huge, subnormal).
fn value() -> impl Strategy<Value = f32> {
    prop_oneof![
        6 => -10.0f32..10.0,
        1 => common::wild_f32(),
        1 => prop_oneof![Just(MAX_ABS_VALUE), Just(-MAX_ABS_VALUE)],
    ]
}

/// A query coordinate along an axis of `cells` cells of `res` from `origin`, as
/// `(kind, fraction)`: inside or near the map (in f64, so huge maps work), or any
/// f32 at all.
fn query(kind: u8, fraction: f64, wild: f32, origin: f32, cells: usize, res: f32) -> f32 {
    let at = |f: f64| {
        let v = f64::from(origin) + f * cells as f64 * f64::from(res);
        v.clamp(-f64::from(f32::MAX), f64::from(f32::MAX)) as f32
    };
    match kind {
        0..=5 => at(fraction),
        6 => at(0.0),
        7 => at(1.0),
        _ => wild,
    }
}

fn error_is_argument(err: &Error) -> bool {
    matches!(
        err,
        Error::Shape { .. } | Error::Value { .. } | Error::Config { .. }
    )
}

proptest! {
    #![proptest_config(common::config(512, REGRESSIONS))]

    #[test]
    fn any_grid_is_refused_or_samples_within_its_values(
        rows in side(),
        cols in side(),
        res in prop_oneof![4 => 0.05f32..5.0, 1 => common::wild_f32()],
        origin in (prop_oneof![4 => -100.0f32..100.0, 1 => common::wild_f32()],
                   prop_oneof![4 => -100.0f32..100.0, 1 => common::wild_f32()]),
        outside in prop_oneof![4 => -5.0f32..5.0, 1 => common::wild_f32()],
        names in proptest::collection::vec(
            prop_oneof![8 => 0usize..3, 1 => Just(3usize)], 0..4),
        values in proptest::collection::vec(value(), 3 * 36),
        len_delta in prop_oneof![8 => Just(0isize), 1 => -1isize..2],
        queries in proptest::collection::vec(
            ((0u8..10, -0.2f64..1.2, common::wild_f32()), (0u8..10, -0.2f64..1.2, common::wild_f32())),
            1..24,
        ),
        threshold in prop_oneof![-1.0f32..1.0, Just(f32::INFINITY), Just(f32::NEG_INFINITY)],
        initial in -3.0f32..3.0,
    ) {
        let origin = [origin.0, origin.1];
        let cells = rows.checked_mul(cols);
        let len = match cells {
            Some(c) if c <= 36 => (c as isize + len_delta).max(0) as usize,
            _ => 2,
        };
        let names: Vec<&str> =
            names.iter().map(|&i| LAYER_NAMES.get(i).copied().unwrap_or("elevation")).collect();
        let data: Vec<&[f32]> = (0..names.len()).map(|i| &values[i * 36..][..len.min(36)]).collect();
        let layers: Vec<(&str, &[f32])> = names.iter().copied().zip(data.iter().copied()).collect();
        let valid = res.is_finite() && res > 0.0
            && origin.iter().all(|v| v.is_finite())
            && outside.is_finite()
            && rows >= 1 && cols >= 1 && rows <= MAX_SIDE && cols <= MAX_SIDE
            && cells.is_some_and(|c| c <= MAX_CELLS)
            && !names.is_empty()
            && names.iter().all(|n| LAYER_NAMES.contains(n))
            && (0..names.len()).all(|i| !names[..i].contains(&names[i]))
            && layers.iter().all(|(_, d)| Some(d.len()) == cells
                && d.iter().all(|v| v.is_finite() && v.abs() <= MAX_ABS_VALUE));
        let result = Costmap::new(&layers, rows, cols, res, origin, outside);
        common::no_absurd_allocation()?;
        prop_assert_eq!(result.is_ok(), valid, "{:?}", result.as_ref().err());
        let map = match result {
            Err(err) => {
                prop_assert!(error_is_argument(&err), "{:?}", err);
                return Ok(());
            }
            Ok(map) => map,
        };
        let present: Vec<Option<&[f32]>> = (0..NUM_LAYERS)
            .map(|l| layers.iter().find(|(n, _)| *n == LAYER_NAMES[l]).map(|(_, d)| *d))
            .collect();
        let xs: Vec<f32> = queries.iter()
            .map(|&((k, f, w), _)| query(k, f, w, origin[0], cols, res)).collect();
        let ys: Vec<f32> = queries.iter()
            .map(|&(_, (k, f, w))| query(k, f, w, origin[1], rows, res)).collect();
        let n = xs.len();
        let (mut s, mut d, mut t) = (vec![initial; n], vec![initial; n], vec![initial; n]);
        let mut lethal = vec![false; n];
        map.accumulate(&xs, &ys, &mut s, &mut d, &mut t, threshold, &mut lethal);
        for k in 0..n {
            let sample = map.sample(xs[k], ys[k]);
            for l in 0..NUM_LAYERS {
                let v = sample[l];
                match present[l] {
                    None => prop_assert_eq!(v.to_bits(), 0.0f32.to_bits()),
                    Some(layer) => {
                        let lo = layer.iter().copied().fold(f32::INFINITY, f32::min);
                        let hi = layer.iter().copied().fold(f32::NEG_INFINITY, f32::max);
                        let slack = 4.0 * f32::EPSILON * lo.abs().max(hi.abs());
                        prop_assert!(
                            v == outside || (v >= lo - slack && v <= hi + slack),
                            "({}, {}) layer {}: {} is neither {} nor in [{}, {}]",
                            xs[k], ys[k], l, v, outside, lo, hi
                        );
                    }
                }
            }
            // `accumulate` adds exactly the samples, and flags the track sample.
            prop_assert_eq!(s[k].to_bits(), (initial + sample[STABLE]).to_bits());
            prop_assert_eq!(d[k].to_bits(), (initial + sample[STABLE_STD]).to_bits());
            prop_assert_eq!(t[k].to_bits(), (initial + sample[TRACK]).to_bits());
            prop_assert_eq!(lethal[k], sample[TRACK] >= threshold);
        }
    }

    /// Strictly inside the map (away from the edges, where either side is right),
    /// samples equal bilinear interpolation between the four surrounding cell
    /// centres, clamped to the edge cells, by brute force in f64.
    #[test]
    fn interior_samples_are_bilinear_between_cell_centres(
        rows in 1usize..40,
        cols in 1usize..40,
        res in prop_oneof![0.05f32..5.0, 5.0f32..500.0],
        origin in (-1.0e3f32..1.0e3, -1.0e3f32..1.0e3),
        seed in any::<u64>(),
        points in proptest::collection::vec((0.001f64..0.999, 0.001f64..0.999), 1..40),
    ) {
        let origin = [origin.0, origin.1];
        let layer = fill(seed, rows * cols, -2.0, 2.0);
        let map = Costmap::new(&[("stable", &layer)], rows, cols, res, origin, 99.0).unwrap();
        for &(fx, fy) in &points {
            let (res64, x0, y0) = (f64::from(res), f64::from(origin[0]), f64::from(origin[1]));
            let x = (x0 + fx * cols as f64 * res64) as f32;
            let y = (y0 + fy * rows as f64 * res64) as f32;
            // Continuous cell coordinates of the f32 point, centres at integers.
            let u = (f64::from(x) - x0) / res64 - 0.5;
            let v = (f64::from(y) - y0) / res64 - 0.5;
            let uc = u.clamp(0.0, cols as f64 - 1.0);
            let vc = v.clamp(0.0, rows as f64 - 1.0);
            let (j0, i0) = (uc.floor() as usize, vc.floor() as usize);
            let (j1, i1) = ((j0 + 1).min(cols - 1), (i0 + 1).min(rows - 1));
            let (a, b) = (uc - j0 as f64, vc - i0 as f64);
            let at = |i: usize, j: usize| f64::from(layer[i * cols + j]);
            let want = at(i0, j0) * (1.0 - a) * (1.0 - b)
                + at(i0, j1) * a * (1.0 - b)
                + at(i1, j0) * (1.0 - a) * b
                + at(i1, j1) * a * b;
            let got = f64::from(map.sample(x, y)[STABLE]);
            // f32 cell coordinates are off by a few ulps of the coordinates over
            // the resolution; times the largest corner difference (4), plus the
            // roundings of three fused multiply-adds.
            let coordinate_error = 4.0 * f64::from(f32::EPSILON)
                * (f64::from(x.abs().max(y.abs())) + f64::from(origin[0].abs().max(origin[1].abs())))
                / res64 + 4.0 * f64::from(f32::EPSILON) * (u.abs() + v.abs() + 1.0);
            let tol = 4.0 * 2.0 * coordinate_error + 8.0 * f64::from(f32::EPSILON) * 2.0;
            prop_assert!((got - want).abs() <= tol,
                         "({}, {}): {} vs {} (tol {})", x, y, got, want, tol);
        }
    }
}
