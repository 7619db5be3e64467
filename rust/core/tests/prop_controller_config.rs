//! Property tests of `ControllerConfig::validate` and the controller it admits:
//! arbitrary field values (NaN, inf, negative, zero, huge counts) are refused with
//! an error naming a bad field, buffer sizes past the limit are refused before
//! anything is allocated, and every config that passes builds a controller whose
//! commands are finite and within the action bounds, on a small map.
//!
//! Long run: `PROPTEST_CASES=10000 cargo test -p safenav-core --release --test prop_controller_config`

mod common;

use std::sync::Arc;

use proptest::prelude::*;
use safenav_core::costmap::Costmap;
use safenav_core::dynamics::ensemble::{OUTPUT_DIM, PREDICTED_DIM, STEP_FEATURES};
use safenav_core::dynamics::{
    Activation, Dynamics, EnsembleLayer, EnsembleModel, EnsembleSpec, KinematicBicycle, Propagation,
};
use safenav_core::mppi::config::MAX_BUFFER_BYTES;
use safenav_core::mppi::{
    Controller, ControllerConfig, CostWeights, Mode, ReferencePath, CHUNK_SAMPLES,
};
use safenav_core::Error;

use common::fill;

#[global_allocator]
static ALLOCATOR: common::Recording = common::Recording;

const REGRESSIONS: &str = "proptest-regressions/prop_controller_config.txt";

/// Mostly a value from `sane`, sometimes any f32 at all.
fn or_wild(sane: impl Strategy<Value = f32>) -> impl Strategy<Value = f32> {
    prop_oneof![12 => sane, 1 => common::wild_f32()]
}

fn count(sane: std::ops::Range<usize>) -> impl Strategy<Value = usize> {
    prop_oneof![
        12 => sane,
        1 => Just(0usize),
        1 => Just(1usize << 20),
        1 => Just(1usize << 26),
        1 => Just(u32::MAX as usize),
        1 => Just(u32::MAX as usize + 1),
        1 => Just(1usize << 40),
        1 => Just(usize::MAX),
    ]
}

fn pair(sane: impl Strategy<Value = f32> + Clone) -> impl Strategy<Value = [f32; 2]> {
    (or_wild(sane.clone()), or_wild(sane)).prop_map(|(a, b)| [a, b])
}

fn option(value: impl Strategy<Value = f32>) -> impl Strategy<Value = Option<f32>> {
    prop_oneof![Just(None), value.prop_map(Some)]
}

fn weights() -> impl Strategy<Value = CostWeights> {
    let w = || or_wild(prop_oneof![Just(0.0f32), 0.0f32..10.0]);
    (
        (
            w(),
            option(or_wild(0.0f32..2.0)),
            w(),
            or_wild(-2.0f32..2.0),
        ),
        (w(), or_wild(0.0f32..15.0), (w(), w()), w()),
        (w(), option(or_wild(0.01f32..5.0)), w(), w(), w()),
    )
        .prop_map(
            |(
                (track, track_lethal, stable, stable_std),
                (speed, target_speed_mps, control, noise),
                (disagreement, disagreement_reject, path, progress, terminal),
            )| CostWeights {
                track,
                track_lethal,
                stable,
                stable_std,
                speed,
                target_speed_mps,
                control: [control.0, control.1],
                noise,
                disagreement,
                disagreement_reject,
                path,
                progress,
                terminal,
            },
        )
}

fn arbitrary_config() -> impl Strategy<Value = ControllerConfig> {
    (
        (
            count(1..300),
            count(1..40),
            or_wild(0.01f32..0.5),
            any::<u64>(),
        ),
        (or_wild(0.01f32..10.0), pair(0.0f32..2.0)),
        (pair(-1.0f32..0.0), pair(0.0f32..12.0), pair(0.1f32..5.0)),
        (
            or_wild(prop_oneof![Just(0.0f32), 0.0f32..0.5]),
            any::<bool>(),
        ),
        (
            prop_oneof![Just(None), Just(Some(0usize)), Just(Some(1)), Just(Some(2))],
            prop_oneof![Just(Mode::Deploy), Just(Mode::Explore)],
        ),
        proptest::collection::vec(pair(-1.0f32..3.0), 0..4),
        weights(),
        option(or_wild(0.05f32..10.0)),
    )
        .prop_map(
            |(
                (num_samples, horizon_steps, dt_secs, seed),
                (temperature, noise_std),
                (action_min, action_max, action_rate_max),
                (pure_noise_fraction, smoothing),
                (num_threads, mode),
                footprint_m,
                weights,
                max_costmap_age_secs,
            )| ControllerConfig {
                num_samples,
                horizon_steps,
                dt_secs,
                seed,
                temperature,
                noise_std,
                action_min,
                action_max,
                action_rate_max,
                pure_noise_fraction,
                smoothing,
                num_threads,
                mode,
                footprint_m,
                weights,
                max_costmap_age_secs,
            },
        )
}

/// Bytes the controller's buffers take, as `validate` counts them against
/// `MAX_BUFFER_BYTES`: per sample-step (states, controls, disagreement, scratch),
/// per sample (the cost pass's rows), per chunk-step (its per-step rows), with the
/// optimal sequence's one-sample chunk.
fn buffer_bytes(num_samples: usize, horizon_steps: usize) -> u128 {
    let samples = num_samples as u128 + 1;
    let chunks = num_samples.div_ceil(CHUNK_SAMPLES) as u128 + 1;
    let steps = horizon_steps as u128 + 1;
    samples * (steps * 40 + 256) + chunks * steps * 48
}

/// The fields the documented rules find bad (named as `validate` names them).
fn bad_fields(c: &ControllerConfig) -> Vec<&'static str> {
    let mut bad = Vec::new();
    let positive = |v: f32| v.is_finite() && v > 0.0;
    let non_negative = |v: f32| v.is_finite() && v >= 0.0;
    if c.num_samples == 0 || c.num_samples > u32::MAX as usize {
        bad.push("num_samples");
    }
    if c.horizon_steps == 0 {
        bad.push("horizon_steps");
    }
    if buffer_bytes(c.num_samples, c.horizon_steps) > MAX_BUFFER_BYTES as u128 {
        bad.push("num_samples");
    }
    if !positive(c.dt_secs) {
        bad.push("dt_secs");
    }
    if !positive(c.temperature) {
        bad.push("temperature");
    }
    if !c.noise_std.iter().all(|&v| non_negative(v)) {
        bad.push("noise_std");
    }
    if !c.action_min.iter().all(|v| v.is_finite()) {
        bad.push("action_min");
    }
    if !c.action_max.iter().all(|v| v.is_finite()) {
        bad.push("action_max");
    }
    if (0..2).any(|a| c.action_min[a] > c.action_max[a]) {
        bad.push("action_min");
    }
    if !c.action_rate_max.iter().all(|&v| positive(v)) {
        bad.push("action_rate_max");
    }
    if !(c.pure_noise_fraction >= 0.0 && c.pure_noise_fraction < 1.0) {
        bad.push("pure_noise_fraction");
    }
    if c.num_threads == Some(0) {
        bad.push("num_threads");
    }
    if c.footprint_m.is_empty() || !c.footprint_m.iter().flatten().all(|v| v.is_finite()) {
        bad.push("footprint_m");
    }
    let w = &c.weights;
    let plain = [
        w.track,
        w.stable,
        w.speed,
        w.control[0],
        w.control[1],
        w.noise,
        w.disagreement,
        w.path,
        w.progress,
        w.terminal,
    ];
    if !plain.iter().all(|&v| non_negative(v)) {
        bad.push("weights");
    }
    if !w.stable_std.is_finite() {
        bad.push("weights.stable_std");
    }
    if !w.target_speed_mps.is_finite() {
        bad.push("weights.target_speed_mps");
    }
    if w.track_lethal.is_some_and(|v| !v.is_finite()) {
        bad.push("weights.track_lethal");
    }
    if w.disagreement_reject.is_some_and(|v| !positive(v)) {
        bad.push("weights.disagreement_reject");
    }
    if c.max_costmap_age_secs.is_some_and(|v| !positive(v)) {
        bad.push("max_costmap_age_secs");
    }
    bad
}

fn error_name(err: &Error) -> &str {
    match err {
        Error::Shape { name, .. } | Error::Value { name, .. } | Error::Config { name, .. } => name,
    }
}

/// A valid config of small sizes, with edge values that validation admits: zero
/// noise, equal bounds, extreme temperatures, huge weights and targets, far
/// footprint points, tiny or huge rates.
fn runnable_config() -> impl Strategy<Value = ControllerConfig> {
    let weight = || prop_oneof![3 => 0.0f32..10.0, 1 => Just(0.0f32), 1 => Just(1.0e30f32)];
    let edge = |sane: std::ops::Range<f32>, tiny: f32, huge: f32| prop_oneof![6 => sane, 1 => Just(tiny), 1 => Just(huge)];
    (
        (
            1usize..300,
            1usize..16,
            edge(0.02..0.3, 1.0e-30, 1.0e3),
            any::<u64>(),
        ),
        (
            edge(0.05..5.0, 1.0e-30, 1.0e30),
            edge(0.0..2.0, 0.0, 1.0e30),
        ),
        (
            prop_oneof![4 => (-1.0f32..0.0, 0.0f32..1.0), 1 => Just((0.3f32, 0.3)),
                        1 => Just((-1.0e30f32, 1.0e30))],
            prop_oneof![4 => (-2.0f32..1.0, 1.0f32..12.0), 1 => Just((0.0f32, 0.0)),
                        1 => Just((-1.0e30f32, 1.0e30))],
            edge(0.1..5.0, 1.0e-30, 1.0e30),
        ),
        (
            prop_oneof![Just(0.0f32), 0.0f32..0.99, Just(0.999_999)],
            any::<bool>(),
        ),
        (
            1usize..3,
            prop_oneof![Just(Mode::Deploy), Just(Mode::Explore)],
        ),
        proptest::collection::vec(
            prop_oneof![8 => (-1.0f32..3.0, -1.0f32..1.0), 1 => Just((1.0e30f32, -1.0e30))],
            1..5,
        ),
        (
            (
                weight(),
                option(prop_oneof![-1.0f32..2.0, Just(1.0e30)]),
                weight(),
            ),
            (
                -1.0e30f32..1.0e30,
                weight(),
                prop_oneof![0.0f32..15.0, Just(-1.0e30), Just(1.0e30)],
            ),
            (weight(), weight(), weight(), weight()),
            (
                option(edge(0.01..5.0, 1.0e-30, 1.0e30)),
                weight(),
                weight(),
                weight(),
            ),
        ),
        option(edge(0.05..10.0, 1.0e-30, 1.0e30)),
    )
        .prop_map(
            |(
                (num_samples, horizon_steps, dt_secs, seed),
                (temperature, noise),
                (steer, speed, rate),
                (pure_noise_fraction, smoothing),
                (threads, mode),
                footprint,
                ((track, track_lethal, stable), (stable_std, speed_w, target), c, d),
                max_costmap_age_secs,
            )| ControllerConfig {
                num_samples,
                horizon_steps,
                dt_secs,
                seed,
                temperature,
                noise_std: [noise, noise * 5.0],
                action_min: [steer.0, speed.0],
                action_max: [steer.1, speed.1],
                action_rate_max: [rate, rate * 4.0],
                pure_noise_fraction,
                smoothing,
                num_threads: Some(threads),
                mode,
                footprint_m: footprint.into_iter().map(|(x, y)| [x, y]).collect(),
                weights: CostWeights {
                    track,
                    track_lethal,
                    stable,
                    stable_std,
                    speed: speed_w,
                    target_speed_mps: target,
                    control: [c.0, c.1],
                    noise: c.2,
                    disagreement: c.3,
                    disagreement_reject: d.0,
                    path: d.1,
                    progress: d.2,
                    terminal: d.3,
                },
                max_costmap_age_secs,
            },
        )
}

/// A small random PENN (2 members, 1 history step, one hidden layer of 8).
fn small_ensemble(seed: u64, propagation: Propagation) -> EnsembleModel {
    let d = STEP_FEATURES;
    let layers = vec![
        EnsembleLayer {
            in_dim: d,
            out_dim: 8,
            weight: fill(seed, 2 * d * 8, -0.5, 0.5),
            bias: fill(!seed, 2 * 8, -0.1, 0.1),
        },
        EnsembleLayer {
            in_dim: 8,
            out_dim: OUTPUT_DIM,
            weight: fill(seed ^ 1, 2 * 8 * OUTPUT_DIM, -0.3, 0.3),
            bias: fill(seed ^ 2, 2 * OUTPUT_DIM, -0.1, 0.1),
        },
    ];
    let spec = EnsembleSpec {
        num_members: 2,
        history_steps: 1,
        activation: Activation::Tanh,
        input_mean: vec![0.0; d],
        input_std: vec![1.0; d],
        output_mean: vec![0.0; PREDICTED_DIM],
        output_std: vec![0.5; PREDICTED_DIM],
        log_std_min: -10.0,
        log_std_max: 1.0,
        propagation,
    };
    EnsembleModel::new(spec, layers).expect("a valid small PENN")
}

/// A small map around the start with random layers (walls of `track` = 1 in places).
fn small_map(seed: u64, rows: usize, cols: usize, layers: u8) -> Costmap {
    let cells = rows * cols;
    let stable = fill(seed, cells, 0.0, 1.0);
    let std = fill(seed ^ 1, cells, 0.0, 0.3);
    let track: Vec<f32> = fill(seed ^ 2, cells, 0.0, 1.0)
        .into_iter()
        .map(|v| if v > 0.8 { 1.0 } else { 0.0 })
        .collect();
    let all = [
        ("stable", &stable[..]),
        ("stable_std", &std[..]),
        ("track", &track[..]),
    ];
    let chosen: Vec<(&str, &[f32])> = all
        .iter()
        .enumerate()
        .filter(|(l, _)| layers & (1 << l) != 0 || (layers & 7 == 0 && *l == 0))
        .map(|(_, &layer)| layer)
        .collect();
    let res = 40.0 / rows.max(cols) as f32;
    Costmap::new(&chosen, rows, cols, res, [-20.0, -20.0], 1.0).expect("a valid small map")
}

proptest! {
    #![proptest_config(common::config(1024, REGRESSIONS))]

    /// `validate` accepts exactly the configs the documented rules accept; a
    /// refusal names one of the bad fields. Nothing is allocated for a config,
    /// however large its counts.
    #[test]
    fn validate_names_a_bad_field(config in arbitrary_config()) {
        let bad = bad_fields(&config);
        let (bytes, result) = common::requested_by(|| config.validate());
        match result {
            Ok(()) => prop_assert!(bad.is_empty(), "accepted with bad {:?}: {:?}", bad, config),
            Err(err) => {
                prop_assert!(
                    bad.contains(&error_name(&err)),
                    "{} names none of the bad fields {:?}", err, bad
                );
                prop_assert!(!err.to_string().is_empty());
            }
        }
        // Error messages aside, validation allocates nothing sized by the config.
        prop_assert!(bytes < 4096, "validate requested {} bytes", bytes);
        common::no_absurd_allocation()?;
    }
}

proptest! {
    #![proptest_config(common::config(64, REGRESSIONS))]

    /// Every valid (small) config builds a controller, within the buffer budget
    /// `validate` counts, whose first commands are finite and within the bounds,
    /// for a kinematic bicycle or a PENN, with or without a path.
    #[test]
    fn valid_configs_command_finite_actions(
        config in runnable_config(),
        model in prop_oneof![3 => Just(None), 1 => Just(Some(Propagation::Mean)),
                             1 => Just(Some(Propagation::RandomMemberPerStep))],
        map in (any::<u64>(), 1usize..9, 1usize..9, any::<u8>(), any::<bool>()),
        path in prop_oneof![
            Just(None),
            proptest::collection::vec((-30.0f32..30.0, -30.0f32..30.0), 1..20).prop_map(Some),
        ],
        state in (
            (-25.0f32..25.0, -25.0f32..25.0),
            prop_oneof![4 => -3.2f32..3.2, 1 => Just(1.0e4f32), 1 => Just(-1.0e4f32)],
            prop_oneof![4 => -2.0f32..12.0, 1 => Just(1.0e30f32), 1 => Just(-1.0e30f32)],
            (-1.0f32..1.0, -1.0f32..1.0),
        ),
    ) {
        prop_assert_eq!(config.validate(), Ok(()));
        let dynamics: Arc<dyn Dynamics> = match model {
            None => Arc::new(KinematicBicycle::new(2.7, 0.6, 0.5).unwrap()),
            Some(propagation) => Arc::new(small_ensemble(map.0, propagation)),
        };
        let (bytes, controller) =
            common::requested_by(|| Controller::new(dynamics, config.clone()));
        let mut controller = controller.expect("a validated config builds");
        let budget = buffer_bytes(config.num_samples, config.horizon_steps);
        prop_assert!(
            bytes as u128 <= budget + (64 << 10),
            "{} x {}: the controller took {} bytes, validate counts {}",
            config.num_samples, config.horizon_steps, bytes, budget
        );
        if map.4 {
            controller.set_costmap(small_map(map.0, map.1, map.2, map.3));
        }
        if let Some(points) = path {
            let points: Vec<[f32; 2]> = points.into_iter().map(|(x, y)| [x, y]).collect();
            controller.set_reference_path(Some(ReferencePath::new(&points).unwrap()));
        }
        let ((x, y), yaw, vx, (vy, yaw_rate)) = state;
        let state = [x, y, yaw, vx, vy, yaw_rate];
        for _ in 0..2 {
            let info = controller.command(&state).expect("a finite state within the yaw bound");
            let within = |u: &[f32; 2]| {
                (0..2).all(|a| {
                    u[a].is_finite()
                        && u[a] >= config.action_min[a]
                        && u[a] <= config.action_max[a]
                })
            };
            prop_assert!(within(&info.command), "command {:?}", info.command);
            prop_assert_eq!(info.optimal_controls.len(), config.horizon_steps);
            for u in &info.optimal_controls {
                prop_assert!(within(u), "planned {:?} ({:?})", u, info.fallback);
            }
            prop_assert_eq!(info.optimal_trajectory.len(), config.horizon_steps + 1);
        }
        common::no_absurd_allocation()?;
    }
}

proptest! {
    #![proptest_config(common::config(64, REGRESSIONS))]

    /// What `Controller::new` allocates stays within what `validate` counts
    /// against `MAX_BUFFER_BYTES` (so the limit means what it says), at short
    /// horizons where the per-sample scratch dominates as well as long ones.
    #[test]
    fn controller_buffers_fit_the_counted_budget(
        (num_samples, horizon_steps) in prop_oneof![
            (1usize..300, prop_oneof![1usize..4, 4usize..200]),
            (300usize..5000, prop_oneof![1usize..4, 4usize..200]),
            // A few samples and a long horizon: the per-chunk rows dominate.
            (1usize..4, 200usize..3000),
        ],
    ) {
        let config = ControllerConfig {
            num_samples,
            horizon_steps,
            num_threads: Some(1),
            ..ControllerConfig::default()
        };
        let dynamics: Arc<dyn Dynamics> = Arc::new(KinematicBicycle::new(2.7, 0.6, 0.5).unwrap());
        let (bytes, controller) = common::requested_by(|| Controller::new(dynamics, config));
        controller.expect("a valid config");
        let budget = buffer_bytes(num_samples, horizon_steps);
        prop_assert!(
            bytes as u128 <= budget + (16 << 10),
            "{} x {}: the controller took {} bytes, validate counts {}",
            num_samples, horizon_steps, bytes, budget
        );
    }
}

/// `validate`'s limit is the count `controller_buffers_fit_the_counted_budget`
/// checks: the largest accepted `num_samples` at a few horizons is exactly where
/// `buffer_bytes` passes `MAX_BUFFER_BYTES`.
#[test]
fn validate_refuses_where_the_counted_buffers_pass_the_limit() {
    for horizon_steps in [1usize, 2, 30, 1600, 1 << 20, 1 << 24] {
        let accepts = |num_samples: usize| {
            ControllerConfig {
                num_samples,
                horizon_steps,
                ..ControllerConfig::default()
            }
            .validate()
            .is_ok()
        };
        let (mut lo, mut hi) = (1usize, u32::MAX as usize + 1);
        assert!(accepts(lo) && !accepts(hi));
        while hi - lo > 1 {
            let mid = lo + (hi - lo) / 2;
            if accepts(mid) {
                lo = mid;
            } else {
                hi = mid;
            }
        }
        let limit = MAX_BUFFER_BYTES as u128;
        assert!(
            buffer_bytes(lo, horizon_steps) <= limit,
            "{lo} x {horizon_steps}"
        );
        assert!(
            buffer_bytes(lo + 1, horizon_steps) > limit,
            "{lo} x {horizon_steps}"
        );
    }
}
