//! The PENN itself: its spec and layers, validation and construction, and the
//! batched forward pass of every member (`forward`, and the network part of a
//! rollout step) over a per-call scratch `Workspace`.

use super::kernels::{dense_block, dense_single, pad_samples, Act, Layer, BLOCK};
use crate::error::{ensure_finite, Error, Result};

/// Hidden-layer nonlinearity (the output layer is linear).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Activation {
    Relu,
    Silu,
    Tanh,
}

/// Which prediction becomes the propagated state at each rollout step.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Propagation {
    /// The mean of the members' means.
    Mean,
    /// A member drawn per sample per step (PETS TS1).
    RandomMemberPerStep,
    /// A member drawn per sample, fixed over the horizon (PETS TS-inf).
    FixedMemberPerSample,
}

/// One ensemble-linear layer: `weight` is `(num_members, in_dim, out_dim)` row-major,
/// `bias` is `(num_members, out_dim)`. `y_e = x_e @ W_e + b_e`.
#[derive(Debug, Clone)]
pub struct EnsembleLayer {
    pub in_dim: usize,
    pub out_dim: usize,
    pub weight: Vec<f32>,
    pub bias: Vec<f32>,
}

/// The features of one history step, in this order: body velocities then action.
/// `[vx_mps, vy_mps, yaw_rate_radps, steer_rad, speed_cmd_mps]`.
pub const STEP_FEATURES: usize = 5;
/// The predicted quantities: next body velocities `[vx, vy, yaw_rate]`.
pub const PREDICTED_DIM: usize = 3;
/// Network output width: `[mu(PREDICTED_DIM), log_std(PREDICTED_DIM)]`.
pub const OUTPUT_DIM: usize = 2 * PREDICTED_DIM;

/// Everything that defines a PENN besides its layers.
#[derive(Debug, Clone)]
pub struct EnsembleSpec {
    pub num_members: usize,
    /// Steps of (velocities, action) history the network sees, oldest first.
    pub history_steps: usize,
    pub activation: Activation,
    /// `(history_steps * STEP_FEATURES,)`: network input = `(raw - input_mean) / input_std`.
    pub input_mean: Vec<f32>,
    pub input_std: Vec<f32>,
    /// `(PREDICTED_DIM,)`: velocity delta = `mu_net * output_std + output_mean`, added
    /// to the newest velocities (residual); `sigma = exp(log_std_net) * output_std`.
    pub output_mean: Vec<f32>,
    pub output_std: Vec<f32>,
    /// Hard clamp of the network's log-std output (Kim et al.: [-20, 1]).
    pub log_std_min: f32,
    pub log_std_max: f32,
    pub propagation: Propagation,
}

/// A validated PENN ready for batched rollouts.
#[derive(Debug, Clone)]
pub struct EnsembleModel {
    pub(super) spec: EnsembleSpec,
    layers: Vec<EnsembleLayer>,
    /// Widest hidden layer (sizes the ping-pong activation buffers).
    max_hidden: usize,
}

impl EnsembleModel {
    /// Validates shapes (layer chaining, input = `history_steps * STEP_FEATURES`,
    /// output = `2 * PREDICTED_DIM`), finiteness and positive stds.
    pub fn new(spec: EnsembleSpec, layers: Vec<EnsembleLayer>) -> Result<Self> {
        let e = spec.num_members;
        if e == 0 {
            return Err(Error::value("num_members", "must be >= 1, got 0"));
        }
        if spec.history_steps == 0 {
            return Err(Error::value("history_steps", "must be >= 1, got 0"));
        }
        let input_dim = spec
            .history_steps
            .checked_mul(STEP_FEATURES)
            .ok_or_else(|| Error::value("history_steps", "too large"))?;
        check_vector(
            "input_mean",
            &spec.input_mean,
            input_dim,
            "history_steps * 5",
        )?;
        check_vector("input_std", &spec.input_std, input_dim, "history_steps * 5")?;
        check_vector("output_mean", &spec.output_mean, PREDICTED_DIM, "3")?;
        check_vector("output_std", &spec.output_std, PREDICTED_DIM, "3")?;
        for (name, values) in [
            ("input_std", &spec.input_std),
            ("output_std", &spec.output_std),
        ] {
            if let Some(i) = values.iter().position(|&v| v <= 0.0) {
                return Err(Error::value(
                    name,
                    format!("must be > 0, found {} at index {i}", values[i]),
                ));
            }
        }
        if !spec.log_std_min.is_finite() {
            return Err(Error::value(
                "log_std_min",
                format!("must be finite, got {}", spec.log_std_min),
            ));
        }
        if !spec.log_std_max.is_finite() {
            return Err(Error::value(
                "log_std_max",
                format!("must be finite, got {}", spec.log_std_max),
            ));
        }
        if spec.log_std_min >= spec.log_std_max {
            return Err(Error::config(
                "log_std_min",
                format!(
                    "must be < log_std_max, got {} >= {}",
                    spec.log_std_min, spec.log_std_max
                ),
            ));
        }
        if layers.is_empty() {
            return Err(Error::shape("layers", "at least 1 layer", "0 layers"));
        }
        let last = layers.len() - 1;
        for (i, layer) in layers.iter().enumerate() {
            let expected_in = if i == 0 {
                input_dim
            } else {
                layers[i - 1].out_dim
            };
            if layer.in_dim != expected_in {
                let why = if i == 0 {
                    format!("{expected_in} (history_steps * 5)")
                } else {
                    format!("{expected_in} (layers[{}].out_dim)", i - 1)
                };
                return Err(Error::shape(
                    &format!("layers[{i}].in_dim"),
                    why,
                    layer.in_dim.to_string(),
                ));
            }
            if i == last && layer.out_dim != OUTPUT_DIM {
                return Err(Error::shape(
                    &format!("layers[{i}].out_dim"),
                    format!("{OUTPUT_DIM} (mu and log_std of 3 velocities)"),
                    layer.out_dim.to_string(),
                ));
            }
            if layer.out_dim == 0 {
                return Err(Error::shape(&format!("layers[{i}].out_dim"), ">= 1", "0"));
            }
            let weight_name = format!("layers[{i}].weight");
            let bias_name = format!("layers[{i}].bias");
            let weight_len = e
                .checked_mul(layer.in_dim)
                .and_then(|v| v.checked_mul(layer.out_dim))
                .ok_or_else(|| {
                    Error::shape(&weight_name, "a length that fits in memory", "overflow")
                })?;
            if layer.weight.len() != weight_len {
                return Err(Error::shape(
                    &weight_name,
                    format!(
                        "({e}, {}, {}) = {weight_len} values",
                        layer.in_dim, layer.out_dim
                    ),
                    format!("{} values", layer.weight.len()),
                ));
            }
            if layer.bias.len() != e * layer.out_dim {
                return Err(Error::shape(
                    &bias_name,
                    format!("({e}, {}) = {} values", layer.out_dim, e * layer.out_dim),
                    format!("{} values", layer.bias.len()),
                ));
            }
            ensure_finite(&weight_name, &layer.weight)?;
            ensure_finite(&bias_name, &layer.bias)?;
        }
        let max_hidden = layers[..last].iter().map(|l| l.out_dim).max().unwrap_or(0);
        Ok(Self {
            spec,
            layers,
            max_hidden,
        })
    }

    pub fn spec(&self) -> &EnsembleSpec {
        &self.spec
    }

    pub fn layers(&self) -> &[EnsembleLayer] {
        &self.layers
    }

    /// Network input width, `history_steps * STEP_FEATURES`.
    pub fn input_dim(&self) -> usize {
        self.spec.history_steps * STEP_FEATURES
    }

    /// Multiply-adds times two of one forward pass of all members for one sample
    /// (for GFLOP/s figures).
    pub fn flops_per_sample(&self) -> usize {
        2 * self.spec.num_members
            * self
                .layers
                .iter()
                .map(|l| l.in_dim * l.out_dim)
                .sum::<usize>()
    }

    /// One forward pass of every member on a batch of raw (unnormalised) inputs.
    /// `inputs`: `(batch, history_steps * STEP_FEATURES)` row-major.
    /// Writes `mean` and `std`, each `(num_members, batch, PREDICTED_DIM)`, in raw
    /// units: next velocities (residual applied) and their std. A prediction that
    /// overflows float32 is an `Error::Value` naming `inputs` (the buffers then
    /// hold unspecified values): every `Ok` output is finite.
    pub fn forward(
        &self,
        inputs: &[f32],
        batch: usize,
        mean: &mut [f32],
        std: &mut [f32],
    ) -> Result<()> {
        let e = self.spec.num_members;
        let input_dim = self.input_dim();
        let expected_in = batch
            .checked_mul(input_dim)
            .ok_or_else(|| Error::shape("inputs", "a length that fits in memory", "overflow"))?;
        if inputs.len() != expected_in {
            return Err(Error::shape(
                "inputs",
                format!("({batch}, {input_dim}) = {expected_in} values"),
                format!("{} values", inputs.len()),
            ));
        }
        let expected_out = e
            .checked_mul(batch)
            .and_then(|v| v.checked_mul(PREDICTED_DIM))
            .ok_or_else(|| Error::shape("mean", "a length that fits in memory", "overflow"))?;
        for (name, buf) in [("mean", &*mean), ("std", &*std)] {
            if buf.len() != expected_out {
                return Err(Error::shape(
                    name,
                    format!("({e}, {batch}, {PREDICTED_DIM}) = {expected_out} values"),
                    format!("{} values", buf.len()),
                ));
            }
        }
        ensure_finite("inputs", inputs)?;
        if batch == 0 {
            return Ok(());
        }

        let stride = pad_samples(batch);
        let mut ws = Workspace::new(self, stride);
        // Transpose to feature-major and normalise.
        for f in 0..input_dim {
            let (m, s) = (self.spec.input_mean[f], self.spec.input_std[f]);
            let row = &mut ws.plain_input[f * stride..(f + 1) * stride];
            for (b, v) in row[..batch].iter_mut().enumerate() {
                *v = (inputs[b * input_dim + f] - m) / s;
            }
        }
        ws.block_input(input_dim);
        self.forward_members(&mut ws, batch);
        let newest = (self.spec.history_steps - 1) * STEP_FEATURES;
        let mut overflow = None;
        for m in 0..e {
            let out = &ws.out[m * OUTPUT_DIM * stride..(m + 1) * OUTPUT_DIM * stride];
            for d in 0..PREDICTED_DIM {
                let (om, os) = (self.spec.output_mean[d], self.spec.output_std[d]);
                for b in 0..batch {
                    let delta = out[d * stride + b] * os + om;
                    let at = (m * batch + b) * PREDICTED_DIM + d;
                    mean[at] = inputs[b * input_dim + newest + d] + delta;
                    std[at] = out[(PREDICTED_DIM + d) * stride + b].exp() * os;
                    if overflow.is_none() && !(mean[at].is_finite() && std[at].is_finite()) {
                        overflow = Some((m, b, mean[at], std[at]));
                    }
                }
            }
        }
        match overflow {
            None => Ok(()),
            // Finite weights and inputs can still overflow f32 on the way (an input
            // near f32::MAX, a tiny input_std, large weights): an error rather than
            // a NaN or inf prediction handed on as if it were one.
            Some((m, b, mu, sigma)) => Err(Error::value(
                "inputs",
                format!(
                    "the prediction for sample {b} overflows float32 (member {m}: mean {mu}, \
                     std {sigma}); the inputs, once normalised by input_mean/input_std, or the \
                     weights are too large"
                ),
            )),
        }
    }

    /// Runs every member on the blocked, normalised `ws.input` of `samples` samples
    /// into `ws.out` (`(num_members, OUTPUT_DIM, stride)`, network units, log-std
    /// clamped). Columns past `samples` are unspecified.
    pub(super) fn forward_members(&self, ws: &mut Workspace, samples: usize) {
        let hidden_act = match self.spec.activation {
            Activation::Relu => Act::Relu,
            Activation::Silu => Act::Silu,
            Activation::Tanh => Act::Tanh,
        };
        let stride = ws.stride;
        let input_dim = self.input_dim();
        let last = self.layers.len() - 1;
        for m in 0..self.spec.num_members {
            let out = &mut ws.out[m * OUTPUT_DIM * stride..(m + 1) * OUTPUT_DIM * stride];
            for s0 in (0..stride).step_by(BLOCK) {
                let width = BLOCK.min(stride - s0);
                let block_input = &ws.input[s0 * input_dim..][..input_dim * width];
                for (l, layer) in self.layers.iter().enumerate() {
                    let (i, o) = (layer.in_dim, layer.out_dim);
                    let view = Layer {
                        weight: &layer.weight[m * i * o..(m + 1) * i * o],
                        bias: &layer.bias[m * o..(m + 1) * o],
                        in_dim: i,
                        out_dim: o,
                        act: if l == last { Act::Identity } else { hidden_act },
                    };
                    let x: &[f32] = if l == 0 { block_input } else { &ws.cur };
                    let (y, y_row): (&mut [f32], usize) = if l == last {
                        (&mut out[s0..], stride)
                    } else {
                        (&mut ws.next, width)
                    };
                    if samples == 1 {
                        dense_single(view, x, width, y, y_row);
                    } else {
                        dense_block(view, x, width, y, y_row, width);
                    }
                    if l != last {
                        std::mem::swap(&mut ws.cur, &mut ws.next);
                    }
                }
            }
            let (lo, hi) = (self.spec.log_std_min, self.spec.log_std_max);
            for v in &mut out[PREDICTED_DIM * stride..] {
                *v = v.clamp(lo, hi);
            }
        }
    }
}

fn check_vector(name: &str, values: &[f32], len: usize, what: &str) -> Result<()> {
    if values.len() != len {
        return Err(Error::shape(
            name,
            format!("({len},) = ({what},)"),
            format!("({},)", values.len()),
        ));
    }
    ensure_finite(name, values)
}

/// Per-call scratch. `input` is blocked: column block `b` (samples `b * BLOCK ..`,
/// width `w_b`) holds its `(input_dim, w_b)` features contiguously from
/// `b * input_dim * BLOCK`. `cur` / `next` hold one block's hidden activations.
/// `out` is `(num_members, OUTPUT_DIM, stride)`.
pub(super) struct Workspace {
    pub(super) stride: usize,
    pub(super) plain_input: Vec<f32>,
    input: Vec<f32>,
    cur: Vec<f32>,
    next: Vec<f32>,
    pub(super) out: Vec<f32>,
}

impl Workspace {
    pub(super) fn new(model: &EnsembleModel, stride: usize) -> Self {
        Self {
            stride,
            plain_input: vec![0.0; model.input_dim() * stride],
            input: vec![0.0; model.input_dim() * stride],
            cur: vec![0.0; model.max_hidden * BLOCK],
            next: vec![0.0; model.max_hidden * BLOCK],
            out: vec![0.0; model.spec.num_members * OUTPUT_DIM * stride],
        }
    }

    /// Copies `plain_input` (`(input_dim, stride)`) into the blocked `input`.
    pub(super) fn block_input(&mut self, input_dim: usize) {
        let stride = self.stride;
        for s0 in (0..stride).step_by(BLOCK) {
            let w = BLOCK.min(stride - s0);
            let dst = &mut self.input[s0 * input_dim..][..input_dim * w];
            for f in 0..input_dim {
                dst[f * w..(f + 1) * w].copy_from_slice(&self.plain_input[f * stride + s0..][..w]);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dynamics::ensemble::fixtures::{random_layers, random_model, spec, values};

    fn err_name(err: Error) -> String {
        match err {
            Error::Shape { name, .. } | Error::Value { name, .. } | Error::Config { name, .. } => {
                name
            }
        }
    }

    #[test]
    fn construction_errors_name_the_argument() {
        let good_spec = spec(3, 2, Activation::Relu, Propagation::Mean);
        let good_layers = random_layers(3, &[10, 7, 6], 5);
        assert!(EnsembleModel::new(good_spec.clone(), good_layers.clone()).is_ok());
        let check = |f: &dyn Fn(&mut EnsembleSpec, &mut Vec<EnsembleLayer>), want: &str| {
            let (mut s, mut l) = (good_spec.clone(), good_layers.clone());
            f(&mut s, &mut l);
            let err = EnsembleModel::new(s, l).expect_err(want);
            assert_eq!(err_name(err), want);
        };
        check(&|s, _| s.num_members = 0, "num_members");
        check(&|s, _| s.history_steps = 0, "history_steps");
        check(&|s, _| s.history_steps = 3, "input_mean");
        check(&|s, _| s.input_std.pop().map(|_| ()).unwrap(), "input_std");
        check(&|s, _| s.input_std[4] = 0.0, "input_std");
        check(&|s, _| s.input_mean[1] = f32::NAN, "input_mean");
        check(&|s, _| s.output_mean.push(0.0), "output_mean");
        check(&|s, _| s.output_std = vec![1.0, -1.0, 1.0], "output_std");
        check(&|s, _| s.output_std[2] = f32::INFINITY, "output_std");
        check(&|s, _| s.log_std_min = 2.0, "log_std_min");
        check(&|s, _| s.log_std_max = f32::NAN, "log_std_max");
        check(&|_, l| l.clear(), "layers");
        check(&|_, l| l[0].in_dim = 11, "layers[0].in_dim");
        check(&|_, l| l[1].in_dim = 8, "layers[1].in_dim");
        check(&|_, l| l[1].out_dim = 5, "layers[1].out_dim");
        check(&|_, l| l[1].weight.push(0.0), "layers[1].weight");
        check(
            &|_, l| l[0].bias.pop().map(|_| ()).unwrap(),
            "layers[0].bias",
        );
        check(&|_, l| l[1].weight[3] = f32::NAN, "layers[1].weight");
        check(&|_, l| l[0].bias[0] = f32::NEG_INFINITY, "layers[0].bias");
        check(
            &|_, l| {
                l.insert(
                    1,
                    EnsembleLayer {
                        in_dim: 7,
                        out_dim: 0,
                        weight: vec![],
                        bias: vec![],
                    },
                );
            },
            "layers[1].out_dim",
        );
    }

    #[test]
    fn forward_validates_lengths() {
        let model = random_model(2, 2, Activation::Relu, Propagation::Mean, &[8], 3);
        let (mut mean, mut std) = (vec![0.0; 2 * 4 * 3], vec![0.0; 2 * 4 * 3]);
        let inputs = vec![0.0; 4 * 10];
        assert_eq!(
            err_name(
                model
                    .forward(&inputs[1..], 4, &mut mean, &mut std)
                    .unwrap_err()
            ),
            "inputs"
        );
        assert_eq!(
            err_name(
                model
                    .forward(&inputs, 4, &mut mean[1..], &mut std)
                    .unwrap_err()
            ),
            "mean"
        );
        assert_eq!(
            err_name(
                model
                    .forward(&inputs, 4, &mut mean, &mut std[1..])
                    .unwrap_err()
            ),
            "std"
        );
        let mut bad = inputs.clone();
        bad[7] = f32::NAN;
        assert_eq!(
            err_name(model.forward(&bad, 4, &mut mean, &mut std).unwrap_err()),
            "inputs"
        );
        assert!(model.forward(&[], 0, &mut [], &mut []).is_ok());
    }

    /// Straightforward reference: per member, per sample, triple loop in f64.
    fn naive_forward(model: &EnsembleModel, inputs: &[f32], batch: usize) -> (Vec<f32>, Vec<f32>) {
        let s = model.spec();
        let e = s.num_members;
        let d = model.input_dim();
        let (mut mean, mut std) = (vec![0.0; e * batch * 3], vec![0.0; e * batch * 3]);
        for m in 0..e {
            for b in 0..batch {
                let mut x: Vec<f64> = (0..d)
                    .map(|f| {
                        (f64::from(inputs[b * d + f]) - f64::from(s.input_mean[f]))
                            / f64::from(s.input_std[f])
                    })
                    .collect();
                for (l, layer) in model.layers().iter().enumerate() {
                    let (i_dim, o_dim) = (layer.in_dim, layer.out_dim);
                    let mut y = vec![0.0f64; o_dim];
                    for (o, yo) in y.iter_mut().enumerate() {
                        let mut acc = f64::from(layer.bias[m * o_dim + o]);
                        for (i, xi) in x.iter().enumerate() {
                            acc += f64::from(layer.weight[(m * i_dim + i) * o_dim + o]) * xi;
                        }
                        *yo = if l + 1 == model.layers().len() {
                            acc
                        } else {
                            match s.activation {
                                Activation::Relu => acc.max(0.0),
                                Activation::Silu => acc / (1.0 + (-acc).exp()),
                                Activation::Tanh => acc.tanh(),
                            }
                        };
                    }
                    x = y;
                }
                for k in 0..3 {
                    let newest =
                        f64::from(inputs[b * d + (s.history_steps - 1) * STEP_FEATURES + k]);
                    let at = (m * batch + b) * 3 + k;
                    let os = f64::from(s.output_std[k]);
                    mean[at] = (newest + x[k] * os + f64::from(s.output_mean[k])) as f32;
                    let ls = x[3 + k].clamp(f64::from(s.log_std_min), f64::from(s.log_std_max));
                    std[at] = (ls.exp() * os) as f32;
                }
            }
        }
        (mean, std)
    }

    #[test]
    fn forward_matches_naive_reference() {
        for (act, batch, hidden) in [
            (Activation::Relu, 1, vec![40, 80, 120, 40]),
            (Activation::Relu, 100, vec![40, 80, 120, 40]),
            (Activation::Silu, 37, vec![13, 7]),
            (Activation::Tanh, 130, vec![64, 5]),
        ] {
            let model = random_model(5, 4, act, Propagation::Mean, &hidden, 11);
            let inputs = values(77, batch * 20, 3.0);
            let (mut mean, mut std) =
                (vec![f32::NAN; 5 * batch * 3], vec![f32::NAN; 5 * batch * 3]);
            model.forward(&inputs, batch, &mut mean, &mut std).unwrap();
            let (want_mean, want_std) = naive_forward(&model, &inputs, batch);
            for (got, want) in mean.iter().zip(&want_mean).chain(std.iter().zip(&want_std)) {
                assert!(
                    (got - want).abs() <= 1e-5 * want.abs().max(1.0),
                    "{act:?} {batch}: {got} vs {want}"
                );
            }
        }
    }
}
