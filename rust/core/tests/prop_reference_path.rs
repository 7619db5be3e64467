//! Property tests of `ReferencePath`: arbitrary point lists (empty, one point,
//! duplicates, NaN, inf, huge coordinates, thousands of points) give an `Error` or
//! a path whose projections of finite points are finite, on the path, and the
//! nearest (against an f64 brute force); local tracking from any hint never
//! panics and never does better than the global projection.
//!
//! Long run: `PROPTEST_CASES=10000 cargo test -p safenav-core --release --test prop_reference_path`

mod common;

use proptest::prelude::*;
use safenav_core::mppi::path::MAX_ABS_COORD_M;
use safenav_core::mppi::ReferencePath;
use safenav_core::Error;

use common::fill;

#[global_allocator]
static ALLOCATOR: common::Recording = common::Recording;

const REGRESSIONS: &str = "proptest-regressions/prop_reference_path.txt";

fn point(coordinate: impl Strategy<Value = f32> + Clone) -> impl Strategy<Value = [f32; 2]> {
    (coordinate.clone(), coordinate).prop_map(|(x, y)| [x, y])
}

/// Point lists: wild values, ordinary ones with repeats, huge coordinates, and
/// long random walks (from a seed).
fn points() -> impl Strategy<Value = Vec<[f32; 2]>> {
    prop_oneof![
        3 => proptest::collection::vec(point(common::wild_f32()), 0..12),
        4 => proptest::collection::vec((point(-100.0f32..100.0), 1usize..4), 1..30)
            .prop_map(|runs| runs.into_iter().flat_map(|(p, n)| vec![p; n]).collect()),
        2 => proptest::collection::vec(
            point(prop_oneof![-1.0e30f32..1.0e30, Just(f32::MAX), Just(-f32::MAX),
                              -1.0e19f32..1.0e19, Just(MAX_ABS_COORD_M), Just(-MAX_ABS_COORD_M),
                              -MAX_ABS_COORD_M..MAX_ABS_COORD_M]),
            1..8,
        ),
        1 => (any::<u64>(), 1000usize..5000, prop_oneof![Just(1.0e-7f32), Just(0.5f32)])
            .prop_map(|(seed, n, step)| {
                let dx = fill(seed, n, -step, step);
                let dy = fill(!seed, n, -step, step);
                let (mut x, mut y) = (0.0f32, 0.0f32);
                dx.iter().zip(&dy).map(|(a, b)| { x += a; y += b; [x, y] }).collect()
            }),
    ]
}

/// Squared distance from `q` to the segment `a`-`b` and the arc length along it
/// of the nearest point, in f64.
fn segment_distance_sq(a: [f32; 2], b: [f32; 2], q: [f32; 2]) -> (f64, f64) {
    let f = |v: f32| f64::from(v);
    let (dx, dy) = (f(b[0]) - f(a[0]), f(b[1]) - f(a[1]));
    let (rx, ry) = (f(q[0]) - f(a[0]), f(q[1]) - f(a[1]));
    let len_sq = dx * dx + dy * dy;
    let s = if len_sq > 0.0 {
        ((rx * dx + ry * dy) / len_sq).clamp(0.0, 1.0)
    } else {
        0.0
    };
    let (px, py) = (rx - s * dx, ry - s * dy);
    (px * px + py * py, s * len_sq.sqrt())
}

/// The documented rule: at least one point, every coordinate finite and within
/// `MAX_ABS_COORD_M`.
fn valid(points: &[[f32; 2]]) -> bool {
    !points.is_empty() && points.iter().flatten().all(|v| v.abs() <= MAX_ABS_COORD_M)
}

proptest! {
    #![proptest_config(common::config(256, REGRESSIONS))]

    #[test]
    fn paths_are_refused_or_project_finite_points_finitely(
        points in points(),
        queries in proptest::collection::vec(
            (prop_oneof![3 => Just(None), 1 => (0usize..64).prop_map(Some)],
             point(common::wild_f32()), -3.0f32..3.0),
            1..12,
        ),
        hints in proptest::collection::vec(
            prop_oneof![0usize..8, Just(usize::MAX), any::<usize>()], 1..4),
    ) {
        let result = ReferencePath::new(&points);
        common::no_absurd_allocation()?;
        let path = match result {
            Err(err) => {
                prop_assert!(matches!(&err, Error::Shape { name, .. } | Error::Value { name, .. }
                                      if name == "waypoints_xy"), "{:?}", err);
                prop_assert!(!valid(&points), "{}", err);
                return Ok(());
            }
            Ok(path) => path,
        };
        prop_assert!(valid(&points));
        let kept = path.points();
        prop_assert!(!kept.is_empty());
        prop_assert_eq!(kept[0], points[0]);
        prop_assert_eq!(path.goal(), kept[kept.len() - 1]);
        let length = path.length_m();
        prop_assert!(length.is_finite() && length >= 0.0, "length {}", length);
        let f = f64::from;
        let mut arc = 0.0f64;
        for w in kept.windows(2) {
            let d = (f(w[1][0]) - f(w[0][0])).hypot(f(w[1][1]) - f(w[0][1]));
            prop_assert!(d > 0.0, "repeated point {:?}", w[0]);
            arc += d;
        }
        let eps = f64::from(f32::EPSILON);
        prop_assert!((f(length) - arc).abs() <= 4.0 * eps * arc * kept.len() as f64,
                     "length {} vs {}", length, arc);
        let scale = kept.iter().flatten().fold(0.0f64, |m, v| m.max(f(v.abs())));
        for &(near, q, offset) in &queries {
            // Near a waypoint, or anywhere (NaN and infinities included).
            let q = match near {
                Some(i) => {
                    let p = kept[i % kept.len()];
                    [p[0] + offset, p[1] - offset]
                }
                None => q,
            };
            let got = path.project(q[0], q[1]);
            let segments = kept.len().saturating_sub(1).max(1);
            prop_assert!(got.segment < segments);
            let tracked: Vec<_> = hints.iter().map(|&h| path.track(h, q[0], q[1])).collect();
            for t in &tracked {
                prop_assert!(t.segment < segments);
            }
            if !(q[0].is_finite() && q[1].is_finite()) {
                continue;
            }
            prop_assert!(got.arc_m.is_finite() && got.arc_m >= 0.0
                         && f(got.arc_m) <= f(length) * (1.0 + 4.0 * eps) + 1e-6,
                         "{:?}: arc {} of {}", q, got.arc_m, length);
            prop_assert!(!got.distance_sq_m2.is_nan() && got.distance_sq_m2 >= 0.0,
                         "{:?}: {:?}", q, got);
            // The nearest segment by brute force in f64 (a one-point path is a
            // degenerate segment).
            let best = (0..segments)
                .map(|i| segment_distance_sq(kept[i], kept[(i + 1).min(kept.len() - 1)], q))
                .fold(f64::INFINITY, |m, (d, _)| m.min(d));
            let extent = scale.max(f(q[0].abs())).max(f(q[1].abs()));
            // Relative to the extent squared; squares below f32's normal range
            // underflow (a path within 1e-19 m of the query reads 0).
            let tol = 64.0 * eps * 4.0 * extent * extent + 4.0 * f64::from(f32::MIN_POSITIVE);
            if best + tol <= f(f32::MAX) {
                prop_assert!(got.distance_sq_m2.is_finite(), "{:?}: {:?}", q, got);
            }
            prop_assert!((f(got.distance_sq_m2) - best).abs() <= tol || (best > f(f32::MAX) / 2.0),
                         "{:?}: distance_sq {} vs {} (tol {})", q, got.distance_sq_m2, best, tol);
            for t in &tracked {
                prop_assert!(t.arc_m.is_finite() && t.arc_m >= 0.0, "{:?}: {:?}", q, t);
                prop_assert!(!t.distance_sq_m2.is_nan());
                prop_assert!(f(t.distance_sq_m2) >= best - tol, "{:?}: {:?} beats {}", q, t, best);
            }
        }
    }
}
