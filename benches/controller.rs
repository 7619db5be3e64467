//! Criterion benches of one full MPPI command (sampling, rollout, cost, update).
//!
//! - `controller/kinematic_2048x100`: kinematic bicycle, 2048 samples x 100 steps
//!   (Nav2's reference load), over a 200 x 200 costmap at 0.2 m with three layers,
//!   the default footprint (the body outline, 16 points), the default lethal `track`
//!   level and a reference path.
//! - `controller/kinematic_2048x100_centre`: the same with the defaults before 0.2
//!   (one point mid-wheelbase, no lethal level): the price of the safe defaults.
//! - `controller/kinematic_2048x100_4wheels`: the same, sampling under the four wheels.
//! - `controller/kinematic_2048x100_dense_path`: the same as the first with the
//!   reference path resampled at 0.1 m (a planner-resolution path), so rollouts
//!   cross several segments a step.
//! - `controller/penn_1024x30_e5`: Kim et al.'s PENN (5 members, 20-40-80-120-40-6
//!   ReLU, history 4), all members + JRD at every step, same map and path.
//!
//! Each runs with all cores and with one thread (`.../1_thread`) so the scaling is
//! read off one run. The CPU path the kernels take (`safenav_core::simd`,
//! `SAFENAV_SIMD`) is printed first, and after each case the median per-phase
//! times of its commands (`Timings`: sampling, rollout and cost in thread-ms summed
//! over chunks, update and total wall-clock ms). `SAFENAV_BENCH_CHECKPOINT`, if set, is ignored here: the
//! Python benchmark covers trained checkpoints.

mod common;

use std::hint::black_box;
use std::sync::Arc;

use criterion::{criterion_group, criterion_main, Criterion};
use safenav_core::costmap::Costmap;
use safenav_core::dynamics::{Dynamics, KinematicBicycle, Propagation};
use safenav_core::mppi::config::{CENTRE_FOOTPRINT_M, WHEEL_FOOTPRINT_M};
use safenav_core::mppi::{Controller, ControllerConfig, CostWeights, ReferencePath, Timings};

fn costmap() -> Costmap {
    let (rows, cols) = (200, 200);
    let mut rng = 42u64;
    let stable: Vec<f32> = common::fill(&mut rng, rows * cols, 0.5)
        .iter()
        .map(|v| v + 0.5)
        .collect();
    let std: Vec<f32> = common::fill(&mut rng, rows * cols, 0.1)
        .iter()
        .map(|v| v + 0.1)
        .collect();
    let track: Vec<f32> = (0..rows * cols)
        .map(|c| {
            if (c % cols) > 120 && (c / cols) % 50 < 10 {
                1.0
            } else {
                0.0
            }
        })
        .collect();
    Costmap::new(
        &[("stable", &stable), ("stable_std", &std), ("track", &track)],
        rows,
        cols,
        0.2,
        [-20.0, -20.0],
        1.0,
    )
    .expect("valid map")
}

fn controller(
    dynamics: Arc<dyn Dynamics>,
    samples: usize,
    horizon: usize,
    threads: Option<usize>,
    footprint_m: &[[f32; 2]],
    path_spacing_m: f32,
    track_lethal: Option<f32>,
) -> Controller {
    let config = ControllerConfig {
        num_samples: samples,
        horizon_steps: horizon,
        num_threads: threads,
        footprint_m: footprint_m.to_vec(),
        weights: CostWeights {
            track_lethal,
            ..CostWeights::default()
        },
        ..ControllerConfig::default()
    };
    let mut ctrl = Controller::new(dynamics, config).expect("valid config");
    ctrl.set_costmap(costmap());
    // The same line, x from -10 to 89 m, sampled every `path_spacing_m` along x.
    let count = (99.0 / path_spacing_m).round() as usize + 1;
    let path: Vec<[f32; 2]> = (0..count)
        .map(|i| {
            let s = i as f32 * path_spacing_m;
            [s - 10.0, 0.1 * s]
        })
        .collect();
    ctrl.set_reference_path(Some(ReferencePath::new(&path).expect("valid path")));
    ctrl
}

/// Median of each `Timings` field over `commands` commands, in ms.
fn print_phases(name: &str, ctrl: &mut Controller, state: &[f32; 6], commands: usize) {
    let timings: Vec<Timings> = (0..commands)
        .map(|_| ctrl.command(state).expect("valid state").timings)
        .collect();
    let median_ms = |field: fn(&Timings) -> f64| {
        let mut values: Vec<f64> = timings.iter().map(field).collect();
        values.sort_by(f64::total_cmp);
        values[values.len() / 2] * 1e3
    };
    println!(
        "phases {name}: sampling {:.3}, rollout {:.3}, cost {:.3} thread-ms; update {:.3}, total {:.3} ms (median of {commands})",
        median_ms(|t| t.sampling_secs),
        median_ms(|t| t.rollout_secs),
        median_ms(|t| t.cost_secs),
        median_ms(|t| t.update_secs),
        median_ms(|t| t.total_secs),
    );
}

fn bench(c: &mut Criterion) {
    common::print_simd_path();
    let state = [0.0, 0.0, 0.0, 6.0, 0.0, 0.0];
    let mut group = c.benchmark_group("controller");
    group.sample_size(30);
    let kinematic: Arc<dyn Dynamics> =
        Arc::new(KinematicBicycle::new(2.7, 0.6, 0.5).expect("valid"));
    let penn: Arc<dyn Dynamics> = Arc::new(common::kim_penn(7, Propagation::Mean));
    let defaults = ControllerConfig::default();
    let (body, lethal) = (
        defaults.footprint_m.as_slice(),
        defaults.weights.track_lethal,
    );
    let cases = [
        (
            "kinematic_2048x100",
            kinematic.clone(),
            2048,
            100,
            body,
            1.0,
            lethal,
        ),
        (
            "kinematic_2048x100_centre",
            kinematic.clone(),
            2048,
            100,
            CENTRE_FOOTPRINT_M.as_slice(),
            1.0,
            None,
        ),
        (
            "kinematic_2048x100_4wheels",
            kinematic.clone(),
            2048,
            100,
            WHEEL_FOOTPRINT_M.as_slice(),
            1.0,
            lethal,
        ),
        (
            "kinematic_2048x100_dense_path",
            kinematic,
            2048,
            100,
            body,
            0.1,
            lethal,
        ),
        ("penn_1024x30_e5", penn, 1024, 30, body, 1.0, lethal),
    ];
    for (name, dynamics, samples, horizon, footprint, spacing, lethal) in cases {
        for (suffix, threads) in [("", None), ("/1_thread", Some(1))] {
            let mut ctrl = controller(
                dynamics.clone(),
                samples,
                horizon,
                threads,
                footprint,
                spacing,
                lethal,
            );
            let id = format!("{name}{suffix}");
            let mut printed = false;
            group.bench_function(&id, |b| {
                b.iter(|| black_box(ctrl.command(black_box(&state)).expect("valid state")));
                // Once per case that runs (a filter skips this closure), after warm-up.
                if !printed {
                    print_phases(&id, &mut ctrl, &state, 30);
                    printed = true;
                }
            });
        }
    }
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
