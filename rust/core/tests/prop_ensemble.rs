//! Property tests of the PENN ensemble: `EnsembleModel::new` and `forward` on
//! arbitrary shapes, sizes and values give an `Error` or finite outputs of the
//! documented shapes (never a panic, never an absurd allocation), and `forward`
//! matches a naive f64 scalar MLP + Gaussian head on every CPU path.
//!
//! Long run: `PROPTEST_CASES=10000 cargo test -p safenav-core --release --test prop_ensemble`

mod common;

use proptest::prelude::*;
use safenav_core::dynamics::ensemble::{OUTPUT_DIM, PREDICTED_DIM, STEP_FEATURES};
use safenav_core::dynamics::{Activation, EnsembleLayer, EnsembleModel, EnsembleSpec, Propagation};
use safenav_core::simd::{supported_paths, with_path};
use safenav_core::Error;

use common::fill;

#[global_allocator]
static ALLOCATOR: common::Recording = common::Recording;

const REGRESSIONS: &str = "proptest-regressions/prop_ensemble.txt";

/// A dimension: mostly small, sometimes 0 or big enough for products to overflow.
fn dim() -> impl Strategy<Value = usize> {
    prop_oneof![
        12 => 1usize..9,
        1 => Just(0usize),
        1 => Just(1usize << 40),
        1 => Just(usize::MAX / 3),
        1 => Just(usize::MAX),
    ]
}

/// A length error: mostly none.
fn delta() -> impl Strategy<Value = isize> {
    prop_oneof![12 => Just(0isize), 1 => -2isize..3]
}

fn activation() -> impl Strategy<Value = Activation> {
    prop_oneof![
        Just(Activation::Relu),
        Just(Activation::Silu),
        Just(Activation::Tanh)
    ]
}

/// `len + delta` for lengths small enough to hold, else 3 values (a huge declared
/// size cannot be backed by data, which is the point: it must be refused).
fn held_len(len: Option<usize>, delta: isize) -> usize {
    match len {
        Some(n) if n <= 4096 => (n as isize + delta).max(0) as usize,
        _ => 3,
    }
}

/// Writes each `(array, index, value)` poison into the arrays (index modulo the
/// array's length; empty arrays stay empty).
fn poison(arrays: &mut [&mut Vec<f32>], poisons: &[(usize, usize, f32)]) {
    for &(a, i, v) in poisons {
        let array = &mut arrays[a % arrays.len()];
        if !array.is_empty() {
            let n = array.len();
            array[i % n] = v;
        }
    }
}

/// An arbitrary model description and whether it is valid by the documented rules
/// (`EnsembleModel::new`'s doc and the layer layout).
#[derive(Debug, Clone)]
struct Raw {
    spec: EnsembleSpec,
    layers: Vec<EnsembleLayer>,
    valid: bool,
}

fn raw_model() -> impl Strategy<Value = Raw> {
    (
        prop_oneof![10 => 1usize..4, 1 => Just(0usize), 1 => Just(usize::MAX / 2)],
        prop_oneof![10 => 1usize..3, 1 => Just(0usize), 1 => Just(usize::MAX / 5 + 1)],
        activation(),
        (delta(), delta(), delta(), delta()),
        (
            prop_oneof![8 => -20.0f32..-1.0, 1 => common::wild_f32()],
            prop_oneof![8 => -1.0f32..2.0, 1 => common::wild_f32()],
        ),
        proptest::collection::vec(
            (
                dim(),
                prop_oneof![9 => Just(true), 1 => Just(false)],
                delta(),
                delta(),
            ),
            0..4,
        ),
        prop_oneof![9 => Just(true), 1 => Just(false)],
        any::<u64>(),
        proptest::collection::vec((0usize..12, any::<usize>(), common::wild_f32()), 0..3),
    )
        .prop_map(
            |(e, h, activation, deltas, log_std, hidden, last_ok, seed, poisons)| {
                let input_dim = h.checked_mul(STEP_FEATURES);
                let len = |d: isize| held_len(input_dim, d);
                let mut input_mean = fill(seed, len(deltas.0), -1.0, 1.0);
                let mut input_std = fill(seed ^ 1, len(deltas.1), 0.5, 2.0);
                let mut output_mean = fill(seed ^ 2, held_len(Some(3), deltas.2), -1.0, 1.0);
                let mut output_std = fill(seed ^ 3, held_len(Some(3), deltas.3), 0.1, 2.0);
                let mut valid = e >= 1
                    && h >= 1
                    && input_dim.is_some_and(|d| input_mean.len() == d && input_std.len() == d)
                    && output_mean.len() == PREDICTED_DIM
                    && output_std.len() == PREDICTED_DIM
                    && log_std.0.is_finite()
                    && log_std.1.is_finite()
                    && log_std.0 < log_std.1
                    && !hidden.is_empty();
                // `hidden[l]`: (out_dim unless the last, in_dim chained?, weight and
                // bias length errors); the last layer's out_dim is 6 when `last_ok`.
                let mut layers = Vec::new();
                let mut prev = input_dim.unwrap_or(usize::MAX);
                let num_layers = hidden.len();
                for (l, &(d, chained, dw, db)) in hidden.iter().enumerate() {
                    let in_dim = if chained { prev } else { d };
                    let out_dim = if l + 1 < num_layers {
                        d
                    } else if last_ok {
                        OUTPUT_DIM
                    } else {
                        d
                    };
                    let weight_len = e.checked_mul(in_dim).and_then(|v| v.checked_mul(out_dim));
                    let bias_len = e.checked_mul(out_dim);
                    let layer_seed = seed ^ (l as u64 + 10);
                    let weight = fill(layer_seed, held_len(weight_len, dw), -0.5, 0.5);
                    let bias = fill(!layer_seed, held_len(bias_len, db), -0.5, 0.5);
                    valid &= in_dim == prev
                        && out_dim >= 1
                        && (l + 1 < num_layers || out_dim == OUTPUT_DIM)
                        && weight_len == Some(weight.len())
                        && bias_len == Some(bias.len());
                    prev = out_dim;
                    layers.push(EnsembleLayer {
                        in_dim,
                        out_dim,
                        weight,
                        bias,
                    });
                }
                {
                    let mut arrays: Vec<&mut Vec<f32>> = vec![
                        &mut input_mean,
                        &mut input_std,
                        &mut output_mean,
                        &mut output_std,
                    ];
                    for layer in &mut layers {
                        arrays.push(&mut layer.weight);
                        arrays.push(&mut layer.bias);
                    }
                    poison(&mut arrays, &poisons);
                }
                let positive = |v: &[f32]| v.iter().all(|x| *x > 0.0);
                let finite = |v: &[f32]| v.iter().all(|x| x.is_finite());
                valid &= finite(&input_mean)
                    && finite(&input_std)
                    && finite(&output_mean)
                    && finite(&output_std)
                    && positive(&input_std)
                    && positive(&output_std)
                    && layers.iter().all(|l| finite(&l.weight) && finite(&l.bias));
                Raw {
                    spec: EnsembleSpec {
                        num_members: e,
                        history_steps: h,
                        activation,
                        input_mean,
                        input_std,
                        output_mean,
                        output_std,
                        log_std_min: log_std.0,
                        log_std_max: log_std.1,
                        propagation: Propagation::Mean,
                    },
                    layers,
                    valid,
                }
            },
        )
}

/// The error names a field a user can find (not empty) and is one of the kinds a
/// bad argument gives.
fn is_argument_error(err: &Error) -> bool {
    match err {
        Error::Shape { name, .. } | Error::Value { name, .. } | Error::Config { name, .. } => {
            !name.is_empty()
        }
    }
}

/// The network in f64, one sample and member at a time, straight from the
/// documented semantics. Returns `(mean, std, mean_tol, log_std_tol)`: the
/// tolerances bound f32 rounding through the layers (`sum |w| |x|` per neuron, ~8
/// ulps per operation), plus the ~1e-7 absolute error of the f32 `exp` in SiLU/tanh.
fn reference(
    model: &EnsembleModel,
    raw_input: &[f32],
    member: usize,
) -> ([f64; 3], [f64; 3], [f64; 3], [f64; 3]) {
    let spec = model.spec();
    let eps = 8.0 * f64::from(f32::EPSILON);
    let mut x: Vec<f64> = raw_input
        .iter()
        .zip(spec.input_mean.iter().zip(&spec.input_std))
        .map(|(&v, (&m, &s))| (f64::from(v) - f64::from(m)) / f64::from(s))
        .collect();
    let mut err: Vec<f64> = x.iter().map(|v| eps * v.abs()).collect();
    let last = model.layers().len() - 1;
    for (l, layer) in model.layers().iter().enumerate() {
        let (i_dim, o_dim) = (layer.in_dim, layer.out_dim);
        let w = &layer.weight[member * i_dim * o_dim..][..i_dim * o_dim];
        let b = &layer.bias[member * o_dim..][..o_dim];
        let mut y = vec![0.0f64; o_dim];
        let mut y_err = vec![0.0f64; o_dim];
        for o in 0..o_dim {
            let mut sum = f64::from(b[o]);
            let mut magnitude = sum.abs();
            let mut propagated = 0.0;
            for i in 0..i_dim {
                let wi = f64::from(w[i * o_dim + o]);
                sum += wi * x[i];
                magnitude += (wi * x[i]).abs();
                propagated += wi.abs() * err[i];
            }
            let mut e = propagated + eps * magnitude * (i_dim as f64 + 1.0);
            if l != last {
                sum = match spec.activation {
                    Activation::Relu => sum.max(0.0),
                    Activation::Silu => sum / (1.0 + (-sum).exp()),
                    Activation::Tanh => sum.tanh(),
                };
                // Both are 1.1-Lipschitz at most; plus the f32 exp's error.
                e = 1.1 * e + 1.0e-6 * (1.0 + sum.abs());
            }
            y[o] = sum;
            y_err[o] = e;
        }
        x = y;
        err = y_err;
    }
    let newest = (spec.history_steps - 1) * STEP_FEATURES;
    let (lo, hi) = (f64::from(spec.log_std_min), f64::from(spec.log_std_max));
    let (mut mean, mut std, mut mean_tol, mut log_std_tol) =
        ([0.0; 3], [0.0; 3], [0.0; 3], [0.0; 3]);
    for d in 0..PREDICTED_DIM {
        let (om, os) = (
            f64::from(spec.output_mean[d]),
            f64::from(spec.output_std[d]),
        );
        let newest_v = f64::from(raw_input[newest + d]);
        mean[d] = newest_v + x[d] * os + om;
        mean_tol[d] = err[d] * os + eps * (newest_v.abs() + (x[d] * os).abs() + om.abs());
        std[d] = x[PREDICTED_DIM + d].clamp(lo, hi).exp() * os;
        log_std_tol[d] = err[PREDICTED_DIM + d] + 4.0 * eps;
    }
    (mean, std, mean_tol, log_std_tol)
}

/// A small random model of the documented shapes, and sane inputs for it.
#[derive(Debug, Clone)]
struct Small {
    model: EnsembleModel,
    inputs: Vec<f32>,
    batch: usize,
}

fn small_model() -> impl Strategy<Value = Small> {
    (
        1usize..5,
        1usize..4,
        activation(),
        // Hidden widths: the AVX2 tiles (5, 6 rows), the single-sample tiles (8 to
        // 64 outputs) and their remainders.
        proptest::collection::vec(prop_oneof![4 => 1usize..14, 1 => 14usize..72], 0..4),
        prop_oneof![3 => 1usize..20, 1 => 20usize..140],
        (-6.0f32..-1.0, -0.5f32..2.0),
        any::<u64>(),
    )
        .prop_map(|(e, h, activation, hidden, batch, log_std, seed)| {
            let input_dim = h * STEP_FEATURES;
            let mut dims = vec![input_dim];
            dims.extend(&hidden);
            dims.push(OUTPUT_DIM);
            let layers = dims
                .windows(2)
                .enumerate()
                .map(|(l, w)| {
                    let (in_dim, out_dim) = (w[0], w[1]);
                    let scale = 2.0 / (in_dim as f32).sqrt();
                    let s = seed ^ (l as u64 + 1).wrapping_mul(0x1234_5678_9ABC_DEF1);
                    EnsembleLayer {
                        in_dim,
                        out_dim,
                        weight: fill(s, e * in_dim * out_dim, -scale, scale),
                        bias: fill(!s, e * out_dim, -0.5, 0.5),
                    }
                })
                .collect();
            let spec = EnsembleSpec {
                num_members: e,
                history_steps: h,
                activation,
                input_mean: fill(seed ^ 0xA, input_dim, -1.0, 1.0),
                input_std: fill(seed ^ 0xB, input_dim, 0.5, 2.0),
                output_mean: fill(seed ^ 0xC, PREDICTED_DIM, -1.0, 1.0),
                output_std: fill(seed ^ 0xD, PREDICTED_DIM, 0.1, 2.0),
                log_std_min: log_std.0,
                log_std_max: log_std.1,
                propagation: Propagation::Mean,
            };
            Small {
                model: EnsembleModel::new(spec, layers).expect("a valid small model"),
                inputs: fill(seed ^ 0xE, batch * input_dim, -3.0, 3.0),
                batch,
            }
        })
}

fn run_forward(model: &EnsembleModel, inputs: &[f32], batch: usize) -> (Vec<f32>, Vec<f32>) {
    let out = model.spec().num_members * batch * PREDICTED_DIM;
    let (mut mean, mut std) = (vec![f32::NAN; out], vec![f32::NAN; out]);
    model
        .forward(inputs, batch, &mut mean, &mut std)
        .expect("valid shapes and finite inputs");
    (mean, std)
}

proptest! {
    #![proptest_config(common::config(256, REGRESSIONS))]

    /// Construction succeeds exactly for a valid description (an argument `Error`
    /// otherwise); then `forward` on arbitrary inputs gives a shape error for wrong
    /// lengths, a value error for non-finite inputs, and otherwise an `Error` or
    /// finite means and non-negative finite stds. No request is ever absurd.
    #[test]
    fn construction_and_forward_never_panic(
        raw in raw_model(),
        batch in prop_oneof![8 => 0usize..20, 1 => 60usize..70, 1 => Just(usize::MAX / 4)],
        deltas in (delta(), delta(), delta()),
        input_seed in any::<u64>(),
        input_scale in prop_oneof![4 => Just(3.0f32), 1 => Just(1.0e20f32), 1 => Just(3.0e38f32)],
        input_poisons in proptest::collection::vec((any::<usize>(), common::wild_f32()), 0..3),
    ) {
        let result = EnsembleModel::new(raw.spec.clone(), raw.layers.clone());
        prop_assert_eq!(result.is_ok(), raw.valid, "{:?}", result.as_ref().err());
        let model = match result {
            Ok(model) => model,
            Err(err) => {
                prop_assert!(is_argument_error(&err), "{:?}", err);
                common::no_absurd_allocation()?;
                return Ok(());
            }
        };
        let input_dim = model.input_dim();
        let e = model.spec().num_members;
        let in_len = batch.checked_mul(input_dim);
        let out_len = batch.checked_mul(e).and_then(|v| v.checked_mul(PREDICTED_DIM));
        let mut inputs = fill(input_seed, held_len(in_len, deltas.0), -input_scale, input_scale);
        for &(i, v) in &input_poisons {
            if !inputs.is_empty() {
                let n = inputs.len();
                inputs[i % n] = v;
            }
        }
        let mut mean = vec![f32::NAN; held_len(out_len, deltas.1)];
        let mut std = vec![f32::NAN; held_len(out_len, deltas.2)];
        let shapes_ok = in_len == Some(inputs.len())
            && out_len == Some(mean.len())
            && out_len == Some(std.len());
        let result = model.forward(&inputs, batch, &mut mean, &mut std);
        common::no_absurd_allocation()?;
        match result {
            Err(err) => {
                prop_assert!(is_argument_error(&err), "{:?}", err);
                if !shapes_ok {
                    prop_assert!(matches!(err, Error::Shape { .. }), "{:?}", err);
                } else if inputs.iter().any(|v| !v.is_finite()) {
                    prop_assert!(
                        matches!(&err, Error::Value { name, .. } if name == "inputs"),
                        "{:?}", err
                    );
                }
            }
            Ok(()) => {
                prop_assert!(shapes_ok && inputs.iter().all(|v| v.is_finite()));
                for (k, (&m, &s)) in mean.iter().zip(&std).enumerate() {
                    prop_assert!(m.is_finite(), "mean[{}] = {}", k, m);
                    prop_assert!(s.is_finite() && s >= 0.0, "std[{}] = {}", k, s);
                }
            }
        }
    }

    /// `forward` matches the f64 reference within its rounding bound, gives the same
    /// bits on every CPU path, and the same bits for a sample alone as in a batch.
    #[test]
    fn forward_matches_a_naive_f64_reference(small in small_model()) {
        let Small { model, inputs, batch } = small;
        let input_dim = model.input_dim();
        let (mean, std) = run_forward(&model, &inputs, batch);
        for m in 0..model.spec().num_members {
            for b in 0..batch {
                let sample = &inputs[b * input_dim..][..input_dim];
                let (want_mean, want_std, mean_tol, log_std_tol) = reference(&model, sample, m);
                for d in 0..PREDICTED_DIM {
                    let at = (m * batch + b) * PREDICTED_DIM + d;
                    let (got_m, got_s) = (f64::from(mean[at]), f64::from(std[at]));
                    prop_assert!(
                        (got_m - want_mean[d]).abs() <= mean_tol[d] + 1.0e-6,
                        "member {} sample {} dim {}: mean {} vs {} (tol {})",
                        m, b, d, got_m, want_mean[d], mean_tol[d]
                    );
                    // std = exp(log_std) * output_std: a relative error of the
                    // log-std tolerance (expm1 ~ the tolerance, which is small).
                    let rel = log_std_tol[d].exp_m1() + 4.0 * f64::from(f32::EPSILON);
                    prop_assert!(
                        (got_s - want_std[d]).abs() <= rel * want_std[d],
                        "member {} sample {} dim {}: std {} vs {} (rel tol {})",
                        m, b, d, got_s, want_std[d], rel
                    );
                }
            }
        }
        for path in supported_paths() {
            let (m2, s2) = with_path(path, || run_forward(&model, &inputs, batch)).unwrap();
            prop_assert!(
                m2.iter().zip(&mean).all(|(a, b)| a.to_bits() == b.to_bits())
                    && s2.iter().zip(&std).all(|(a, b)| a.to_bits() == b.to_bits()),
                "{} differs from the default path", path.name()
            );
        }
        // The last sample alone (the single-sample kernel) as in the batch.
        let b = batch - 1;
        let (m1, s1) = run_forward(&model, &inputs[b * input_dim..], 1);
        for m in 0..model.spec().num_members {
            for d in 0..PREDICTED_DIM {
                let at = (m * batch + b) * PREDICTED_DIM + d;
                prop_assert_eq!(m1[m * PREDICTED_DIM + d].to_bits(), mean[at].to_bits());
                prop_assert_eq!(s1[m * PREDICTED_DIM + d].to_bits(), std[at].to_bits());
            }
        }
    }
}
