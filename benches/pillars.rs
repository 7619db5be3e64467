//! Criterion benches of pillarisation on a synthetic OS1-128 sweep.
//!
//! `pillars/os1_128x1024`: 128 channels x 1024 columns (131 072 points, 45 deg vertical
//! field of view) from a sensor 1.8 m over a ground plane with a few boxes; beams that
//! hit nothing within 120 m are NaN (organised-cloud convention) and are dropped and
//! counted. The default window (6.4 m behind to 32 m ahead, 16 m to either side, 0.2 m:
//! 160 x 192 cells) as `pillarize` runs it: sweeps under 512k points stay on one
//! thread, where splitting them cost more than it saved.
//! `pillars/os1_128x1024_one_thread` runs the same work on one thread and
//! `pillars/os1_128x1024_window40` on the earlier centred 40 m x 40 m (200 x 200)
//! window. The numpy baseline and the ratio come from `benches/bench_perception.py`
//! (same sweep shape, same window).

use std::hint::black_box;

use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use safenav_core::pillars::{pillarize, pillarize_in_parts, PillarConfig};

const CHANNELS: usize = 128;
const COLUMNS: usize = 1024;
const SENSOR_HEIGHT_M: f32 = 1.8;
const MAX_RANGE_M: f32 = 120.0;

/// Axis-aligned boxes `[x_min, x_max, y_min, y_max, height]` standing on the ground.
const BOXES: [[f32; 5]; 4] = [
    [4.0, 6.0, -1.0, 1.0, 1.0],
    [-8.0, -7.0, 3.0, 9.0, 2.0],
    [10.0, 14.0, 6.0, 7.0, 0.5],
    [-3.0, 3.0, -12.0, -10.0, 1.5],
];

/// The first hit along the unit ray from the sensor, `None` if nothing within range.
fn cast(d: [f32; 3]) -> Option<(f32, f32)> {
    let origin = [0.0, 0.0, 0.0];
    let mut best: Option<(f32, f32)> = None;
    if d[2] < -1e-6 {
        let t = -SENSOR_HEIGHT_M / d[2];
        best = Some((t, 0.2));
    }
    for b in BOXES {
        let lo = [b[0], b[2], -SENSOR_HEIGHT_M];
        let hi = [b[1], b[3], -SENSOR_HEIGHT_M + b[4]];
        let (mut t0, mut t1) = (0.0f32, f32::INFINITY);
        for a in 0..3 {
            let inv = 1.0 / d[a];
            let (mut near, mut far) = ((lo[a] - origin[a]) * inv, (hi[a] - origin[a]) * inv);
            if near > far {
                std::mem::swap(&mut near, &mut far);
            }
            t0 = t0.max(near);
            t1 = t1.min(far);
        }
        if t0 <= t1 && best.is_none_or(|(t, _)| t0 < t) {
            best = Some((t0, 0.8));
        }
    }
    best.filter(|(t, _)| *t < MAX_RANGE_M)
}

fn os1_sweep() -> Vec<f32> {
    let mut points = Vec::with_capacity(CHANNELS * COLUMNS * 4);
    for column in 0..COLUMNS {
        let azimuth = std::f32::consts::TAU * column as f32 / COLUMNS as f32;
        for channel in 0..CHANNELS {
            let elevation = (22.5 - 45.0 * channel as f32 / (CHANNELS - 1) as f32).to_radians();
            let d = [
                elevation.cos() * azimuth.cos(),
                elevation.cos() * azimuth.sin(),
                elevation.sin(),
            ];
            match cast(d) {
                Some((t, intensity)) => points.extend([d[0] * t, d[1] * t, d[2] * t, intensity]),
                None => points.extend([f32::NAN; 4]),
            }
        }
    }
    points
}

fn bench(c: &mut Criterion) {
    let selection = safenav_core::simd::selection();
    println!(
        "simd path: {} (SAFENAV_SIMD={})",
        selection.path,
        selection.requested.as_deref().unwrap_or("unset")
    );
    let points = os1_sweep();
    let config = PillarConfig::default();
    let p = pillarize(&points, &config).expect("valid sweep");
    println!(
        "pillars/os1_128x1024: {} points, {} kept, {} pillars, {} non-finite, {} outside",
        p.stats.num_points,
        p.stats.num_kept,
        p.num_pillars(),
        p.stats.num_non_finite,
        p.stats.num_outside
    );
    let mut group = c.benchmark_group("pillars");
    group.throughput(Throughput::Elements((CHANNELS * COLUMNS) as u64));
    group.bench_function("os1_128x1024", |b| {
        b.iter(|| pillarize(black_box(&points), &config).expect("valid"))
    });
    group.bench_function("os1_128x1024_one_thread", |b| {
        b.iter(|| pillarize_in_parts(black_box(&points), &config, 1).expect("valid"))
    });
    let window40 = PillarConfig {
        x_range_m: [-20.0, 20.0],
        y_range_m: [-20.0, 20.0],
        ..PillarConfig::default()
    };
    group.bench_function("os1_128x1024_window40", |b| {
        b.iter(|| pillarize(black_box(&points), &window40).expect("valid"))
    });
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
