//! PENN: a probabilistic ensemble of Gaussian MLPs (Chua et al. 2018; Kim et al. 2023),
//! evaluated from weights exported by `safenav.dynamics.PENN` (torch).
//!
//! # Semantics
//!
//! - **Input.** One history step is `[vx, vy, yaw_rate, steer, speed_cmd]`
//!   ([`STEP_FEATURES`] = 5); the network sees `history_steps` of them, oldest first,
//!   flattened to `history_steps * 5` values and normalised as
//!   `(raw - input_mean) / input_std`.
//! - **History in a rollout.** The step with time index `t` uses the states
//!   `t - H + 1 ..= t` and the actions applied at them (`H = history_steps`). States and
//!   actions with a negative index come from [`RolloutStart`]: `past_states` /
//!   `past_actions`, oldest first, aligned at their newest ends (if the two lengths
//!   differ only the newest `min(len)` entries are used). With fewer past entries than
//!   needed, the oldest available `(state, action)` is repeated; with no past at all,
//!   the current state is paired with the sample's first control `u_0`.
//! - **Network.** Per member, hidden ensemble-linear layers with the activation, then a
//!   linear output of 6 = `[mu(3), log_std(3)]`; `log_std` is clamped to
//!   `[log_std_min, log_std_max]`. In raw units the velocity delta is
//!   `mu * output_std + output_mean`, the next velocities are the newest input
//!   velocities plus that delta, and the std is `exp(log_std) * output_std`.
//! - **Disagreement.** `D(x_t, u_t)` is the closed-form Jensen-Renyi divergence of the
//!   members' Gaussians in *normalised* output units, `N(mu_net, exp(2 log_std_net))`,
//!   so thresholds are unit-free (as in MAX); written to `disagreement[t * n + k]`.
//! - **Propagation.** [`Propagation::Mean`]: the mean over members of the next
//!   velocities. [`Propagation::RandomMemberPerStep`]: the member is a pure hash of
//!   `(seed, iteration, first_sample + k, t)`; [`Propagation::FixedMemberPerSample`]:
//!   of `(seed, iteration, first_sample + k)` (splitmix64 finaliser, so results do not
//!   depend on how samples are split into chunks).
//! - **Pose.** Semi-implicit Euler from the *new* body velocities `(vx', vy', r')`:
//!   `yaw' = yaw + r' dt`, then with the *new* yaw
//!   `x' = x + (vx' cos yaw' - vy' sin yaw') dt`, `y' = y + (vx' sin yaw' + vy' cos yaw') dt`.
//!   `states[t = 0]` is the start state.
//!
//! # Performance
//!
//! Activations are feature-major, `(features, samples)`, with the chunk padded to a
//! multiple of 16 samples. The network runs per member over column blocks of 64
//! samples (all layers of a block while its activations sit in L1, read with unit
//! stride); each layer of a block is one register-blocked `Y = W^T X + b` (5 x 64
//! accumulator tile) with bias and activation fused into the store. On x86_64 with
//! AVX-512F the kernel is explicit intrinsics (runtime-detected); elsewhere a portable
//! version (`multiversion` AVX2+FMA clone or baseline) computes the same fused
//! multiply-add chain, so every output is bit-identical whatever the chunk size or
//! path. A one-sample rollout (the controller's optimal sequence) runs the layers
//! vectorised over outputs instead (`dense_single`, the same FMA chains, so the same
//! bits), not on 15 wasted lanes. The per-step JRD is the vectorised SoA kernel in
//! [`crate::jrd`]. Scratch
//! buffers are allocated once per rollout call; the per-step loop does not allocate.
//! Single thread, 1024 samples x 30 steps x 5 members of 20-40-80-120-40-6: ~43 ms
//! (~130 GFLOP/s) on one Sapphire Rapids core (`benches/ensemble.rs`).

use super::{Dynamics, RolloutChunk, RolloutStart, ACTION_DIM, STATE_DIM, VX, X, Y, YAW};
use crate::error::{ensure_finite, Error, Result};
use crate::jrd::{exp_f32, jrd_soa_from_log_std, jrd_soa_scratch_len, SoaGaussians};
use crate::rng::mix64;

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
    spec: EnsembleSpec,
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
    fn forward_members(&self, ws: &mut Workspace, samples: usize) {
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

/// Samples per SIMD vector; chunks are padded to a multiple of this.
const LANES: usize = 16;
/// Register tile: `ROWS` output features x `COLS * LANES` samples of accumulators.
const ROWS: usize = 5;
const COLS: usize = 4;
/// Samples per column block: the network runs block by block so that a block's
/// activations stay in L1 and are read with unit stride (a long row stride such as
/// 4 KiB makes every feature row of a block fall in the same L1 sets).
const BLOCK: usize = COLS * LANES;

fn pad_samples(n: usize) -> usize {
    n.div_ceil(LANES) * LANES
}

/// Per-call scratch. `input` is blocked: column block `b` (samples `b * BLOCK ..`,
/// width `w_b`) holds its `(input_dim, w_b)` features contiguously from
/// `b * input_dim * BLOCK`. `cur` / `next` hold one block's hidden activations.
/// `out` is `(num_members, OUTPUT_DIM, stride)`.
struct Workspace {
    stride: usize,
    plain_input: Vec<f32>,
    input: Vec<f32>,
    cur: Vec<f32>,
    next: Vec<f32>,
    out: Vec<f32>,
}

impl Workspace {
    fn new(model: &EnsembleModel, stride: usize) -> Self {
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
    fn block_input(&mut self, input_dim: usize) {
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

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Act {
    Identity,
    Relu,
    Silu,
    Tanh,
}

#[inline(always)]
fn activate(act: Act, v: f32) -> f32 {
    match act {
        Act::Identity => v,
        Act::Relu => v.max(0.0),
        Act::Silu => v / (1.0 + exp_f32(-v)),
        Act::Tanh => {
            // 1 - 2 / (e^{2|v|} + 1): no overflow, absolute error ~1e-7.
            let t = 1.0 - 2.0 / (exp_f32(2.0 * v.abs()) + 1.0);
            t.copysign(v)
        }
    }
}

/// One layer on one column block of `width` samples (a multiple of [`LANES`], at most
/// [`BLOCK`]): `y[o * y_row + s] = act(bias[o] + sum_i weight[i, o] x[i * x_row + s])`,
/// `weight` `(in_dim, out_dim)` row-major.
#[derive(Clone, Copy)]
struct Layer<'a> {
    weight: &'a [f32],
    bias: &'a [f32],
    in_dim: usize,
    out_dim: usize,
    act: Act,
}

/// Runs `layer` on one block. Both paths compute each output as the same chain
/// `fma(w_i, x_i, ...)` over `i` in order, seeded with the bias, so they agree bit for
/// bit and no result depends on which tile a sample falls in.
fn dense_block(
    layer: Layer<'_>,
    x: &[f32],
    x_row: usize,
    y: &mut [f32],
    y_row: usize,
    width: usize,
) {
    assert!(width.is_multiple_of(LANES) && width <= BLOCK && width <= x_row && width <= y_row);
    assert!(
        layer.weight.len() == layer.in_dim * layer.out_dim && layer.bias.len() == layer.out_dim
    );
    assert!(layer.in_dim >= 1 && layer.out_dim >= 1);
    assert!(x.len() >= (layer.in_dim - 1) * x_row + width);
    assert!(y.len() >= (layer.out_dim - 1) * y_row + width);
    match crate::simd::path() {
        #[cfg(target_arch = "x86_64")]
        crate::simd::Path::Avx512 => {
            // SAFETY: `simd::path()` returns only paths the CPU supports (AVX-512F
            // included), and the asserts above are exactly the bounds the kernel
            // relies on.
            unsafe { avx512::dense_block(layer, x, x_row, y, y_row, width) }
        }
        #[cfg(target_arch = "x86_64")]
        crate::simd::Path::Avx2 => {
            // SAFETY: as above, with AVX2 and FMA.
            unsafe { avx2::dense_block(layer, x, x_row, y, y_row, width) }
        }
        _ => dense_block_portable(layer, x, x_row, y, y_row, width),
    }
}

/// Explicit AVX-512 kernel: LLVM's auto-vectoriser picks gathers for some tile shapes
/// of the portable version, so the hot path does not depend on its heuristics.
///
/// AVX-512 intrinsics (and `target_feature(enable = "avx512f")`, which `multiversion`
/// emits too) are stable since Rust 1.89, above the workspace's declared 1.80.
#[cfg(target_arch = "x86_64")]
#[clippy::msrv = "1.89"]
mod avx512 {
    use std::arch::x86_64::{
        __m512, _mm512_fmadd_ps, _mm512_loadu_ps, _mm512_max_ps, _mm512_set1_ps, _mm512_setzero_ps,
        _mm512_storeu_ps,
    };

    use super::{activate, Act, Layer, LANES, ROWS};

    /// # Safety
    /// The CPU supports AVX-512F and the bounds asserted in `super::dense_block` hold.
    #[target_feature(enable = "avx512f")]
    pub(super) unsafe fn dense_block(
        layer: Layer<'_>,
        x: &[f32],
        x_row: usize,
        y: &mut [f32],
        y_row: usize,
        width: usize,
    ) {
        let p = Ptrs {
            w: layer.weight.as_ptr(),
            b: layer.bias.as_ptr(),
            x: x.as_ptr(),
            y: y.as_mut_ptr(),
            in_dim: layer.in_dim,
            out_dim: layer.out_dim,
            x_row,
            y_row,
            act: layer.act,
        };
        match width / LANES {
            1 => rows::<1>(&p),
            2 => rows::<2>(&p),
            3 => rows::<3>(&p),
            4 => rows::<4>(&p),
            _ => unreachable!("width <= BLOCK"),
        }
    }

    struct Ptrs {
        w: *const f32,
        b: *const f32,
        x: *const f32,
        y: *mut f32,
        in_dim: usize,
        out_dim: usize,
        x_row: usize,
        y_row: usize,
        act: Act,
    }

    #[inline]
    #[target_feature(enable = "avx512f")]
    unsafe fn rows<const C: usize>(p: &Ptrs) {
        let mut o0 = 0;
        while o0 + ROWS <= p.out_dim {
            tile::<ROWS, C>(p, o0);
            o0 += ROWS;
        }
        match p.out_dim - o0 {
            0 => {}
            1 => tile::<1, C>(p, o0),
            2 => tile::<2, C>(p, o0),
            3 => tile::<3, C>(p, o0),
            4 => tile::<4, C>(p, o0),
            _ => unreachable!("ROWS = 5"),
        }
    }

    /// Output rows `o0..o0 + R` (`<= out_dim`) for all `C * LANES` samples.
    #[inline]
    #[target_feature(enable = "avx512f")]
    unsafe fn tile<const R: usize, const C: usize>(p: &Ptrs, o0: usize) {
        let mut acc: [[__m512; C]; R] = [[_mm512_setzero_ps(); C]; R];
        for (r, acc_r) in acc.iter_mut().enumerate() {
            let b = _mm512_set1_ps(*p.b.add(o0 + r));
            for a in acc_r.iter_mut() {
                *a = b;
            }
        }
        let mut xp = p.x;
        let mut wp = p.w.add(o0);
        for _ in 0..p.in_dim {
            let mut xv: [__m512; C] = [_mm512_setzero_ps(); C];
            for (c, v) in xv.iter_mut().enumerate() {
                *v = _mm512_loadu_ps(xp.add(c * LANES));
            }
            for (r, acc_r) in acc.iter_mut().enumerate() {
                let w = _mm512_set1_ps(*wp.add(r));
                for (a, &xc) in acc_r.iter_mut().zip(&xv) {
                    *a = _mm512_fmadd_ps(w, xc, *a);
                }
            }
            xp = xp.add(p.x_row);
            wp = wp.add(p.out_dim);
        }
        let zero = _mm512_setzero_ps();
        for (r, acc_r) in acc.iter().enumerate() {
            let yr = p.y.add((o0 + r) * p.y_row);
            for (c, &a) in acc_r.iter().enumerate() {
                let v = if p.act == Act::Relu {
                    _mm512_max_ps(a, zero)
                } else {
                    a
                };
                _mm512_storeu_ps(yr.add(c * LANES), v);
            }
            if matches!(p.act, Act::Silu | Act::Tanh) {
                for l in 0..C * LANES {
                    *yr.add(l) = activate(p.act, *yr.add(l));
                }
            }
        }
    }
}

/// Explicit AVX2+FMA kernel. Sixteen 256-bit registers leave room for a 5 or 6 x 16
/// accumulator tile (10-12 registers, enough independent FMA chains to cover the FMA
/// latency at two per cycle) plus the two input vectors and one broadcast weight;
/// the auto-vectorised portable tile, compiled for AVX2, reloads and spills. Row
/// tiles are the outer loop so a tile's weights stay in L1 across the block's
/// column tiles.
#[cfg(target_arch = "x86_64")]
mod avx2 {
    use std::arch::x86_64::{
        __m256, _mm256_broadcast_ss, _mm256_fmadd_ps, _mm256_loadu_ps, _mm256_max_ps,
        _mm256_setzero_ps, _mm256_storeu_ps,
    };

    use super::{activate, Act, Layer, LANES};

    /// f32 lanes of one register.
    const V: usize = 8;

    struct Ptrs {
        w: *const f32,
        b: *const f32,
        x: *const f32,
        y: *mut f32,
        in_dim: usize,
        out_dim: usize,
        x_row: usize,
        y_row: usize,
        act: Act,
        width: usize,
    }

    /// # Safety
    /// The CPU supports AVX2 and FMA and the bounds asserted in `super::dense_block`
    /// hold.
    #[target_feature(enable = "avx2,fma")]
    pub(super) unsafe fn dense_block(
        layer: Layer<'_>,
        x: &[f32],
        x_row: usize,
        y: &mut [f32],
        y_row: usize,
        width: usize,
    ) {
        let p = Ptrs {
            w: layer.weight.as_ptr(),
            b: layer.bias.as_ptr(),
            x: x.as_ptr(),
            y: y.as_mut_ptr(),
            in_dim: layer.in_dim,
            out_dim: layer.out_dim,
            x_row,
            y_row,
            act: layer.act,
            width,
        };
        let mut o0 = 0;
        // Six rows where they divide the outputs (120, 6 in Kim et al.'s net), else
        // five (40, 80); the rest in narrower tiles.
        if p.out_dim.is_multiple_of(6) {
            while o0 + 6 <= p.out_dim {
                columns::<6, 2>(&p, o0);
                o0 += 6;
            }
        } else {
            while o0 + 5 <= p.out_dim {
                columns::<5, 2>(&p, o0);
                o0 += 5;
            }
        }
        let wide = p.width.is_multiple_of(4 * V);
        match (p.out_dim - o0, wide) {
            (0, _) => {}
            (1, true) => columns::<1, 4>(&p, o0),
            (2, true) => columns::<2, 4>(&p, o0),
            (1, false) => columns::<1, 2>(&p, o0),
            (2, false) => columns::<2, 2>(&p, o0),
            (3, _) => columns::<3, 2>(&p, o0),
            (4, _) => columns::<4, 2>(&p, o0),
            (5, _) => columns::<5, 2>(&p, o0),
            _ => unreachable!("at most 5 rows remain"),
        }
    }

    /// Rows `o0..o0 + R` for every column tile of `C * V` samples; `width` is a
    /// multiple of `C * V` (`LANES` = 2 V, and 4 V when `C = 4` is chosen).
    #[inline]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn columns<const R: usize, const C: usize>(p: &Ptrs, o0: usize) {
        debug_assert!(p.width.is_multiple_of(C * V) && LANES.is_multiple_of(V));
        let mut s0 = 0;
        while s0 < p.width {
            tile::<R, C>(p, o0, s0);
            s0 += C * V;
        }
    }

    /// Output rows `o0..o0 + R` for samples `s0..s0 + C * V`: for each, the FMA chain
    /// over the inputs in order from the bias, as every path computes it.
    #[inline]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn tile<const R: usize, const C: usize>(p: &Ptrs, o0: usize, s0: usize) {
        let mut acc: [[__m256; C]; R] = [[_mm256_setzero_ps(); C]; R];
        for (r, acc_r) in acc.iter_mut().enumerate() {
            let b = _mm256_broadcast_ss(&*p.b.add(o0 + r));
            for a in acc_r.iter_mut() {
                *a = b;
            }
        }
        let mut xp = p.x.add(s0);
        let mut wp = p.w.add(o0);
        for _ in 0..p.in_dim {
            let mut xv: [__m256; C] = [_mm256_setzero_ps(); C];
            for (c, v) in xv.iter_mut().enumerate() {
                *v = _mm256_loadu_ps(xp.add(c * V));
            }
            for (r, acc_r) in acc.iter_mut().enumerate() {
                let w = _mm256_broadcast_ss(&*wp.add(r));
                for (a, &xc) in acc_r.iter_mut().zip(&xv) {
                    *a = _mm256_fmadd_ps(w, xc, *a);
                }
            }
            xp = xp.add(p.x_row);
            wp = wp.add(p.out_dim);
        }
        let zero = _mm256_setzero_ps();
        for (r, acc_r) in acc.iter().enumerate() {
            let yr = p.y.add((o0 + r) * p.y_row + s0);
            for (c, &a) in acc_r.iter().enumerate() {
                let v = if p.act == Act::Relu {
                    _mm256_max_ps(a, zero)
                } else {
                    a
                };
                _mm256_storeu_ps(yr.add(c * V), v);
            }
            if matches!(p.act, Act::Silu | Act::Tanh) {
                for l in 0..C * V {
                    *yr.add(l) = activate(p.act, *yr.add(l));
                }
            }
        }
    }
}

crate::simd::multiversion! {
/// Portable version of [`dense_block`] (an AVX2+FMA clone or the baseline).
fn dense_block_portable<'a>(
    layer: Layer<'a>,
    x: &[f32],
    x_row: usize,
    y: &mut [f32],
    y_row: usize,
    width: usize,
) {
    for s0 in (0..width).step_by(LANES) {
        let mut o0 = 0;
        while o0 + ROWS <= layer.out_dim {
            tile_portable::<ROWS>(&layer, x, x_row, y, y_row, o0, s0);
            o0 += ROWS;
        }
        for o in o0..layer.out_dim {
            tile_portable::<1>(&layer, x, x_row, y, y_row, o, s0);
        }
    }
}
}

/// `R` output rows x [`LANES`] samples from sample `s0`, by value so LLVM keeps the
/// accumulators in registers.
#[inline(always)]
fn tile_portable<const R: usize>(
    l: &Layer<'_>,
    x: &[f32],
    x_row: usize,
    y: &mut [f32],
    y_row: usize,
    o0: usize,
    s0: usize,
) {
    let mut acc = [[0.0f32; LANES]; R];
    for (r, acc_r) in acc.iter_mut().enumerate() {
        *acc_r = [l.bias[o0 + r]; LANES];
    }
    for i in 0..l.in_dim {
        let xv: &[f32; LANES] = x[i * x_row + s0..][..LANES]
            .try_into()
            .expect("LANES values");
        let wr = &l.weight[i * l.out_dim + o0..][..R];
        for (acc_r, &w) in acc.iter_mut().zip(wr) {
            *acc_r = std::array::from_fn(|k| w.mul_add(xv[k], acc_r[k]));
        }
    }
    for (r, acc_r) in acc.iter().enumerate() {
        let yr = &mut y[(o0 + r) * y_row + s0..][..LANES];
        for (dst, &a) in yr.iter_mut().zip(acc_r) {
            *dst = activate(l.act, a);
        }
    }
}

crate::simd::multiversion! {
/// One layer for a single sample, column 0 of `x` / `y` (row strides `x_row`, `y_row`):
/// vectorised over outputs instead of samples, where a [`LANES`]-wide block would
/// waste all but one lane (the controller's serial rollout of its optimal sequence).
/// Each output is the same chain `fma(w_i, x_i, ...)` over `i` in order from the bias
/// as in [`dense_block`], so it is bit-identical to that sample's column there.
fn dense_single<'a>(layer: Layer<'a>, x: &[f32], x_row: usize, y: &mut [f32], y_row: usize) {
    // Wide tiles first: each tile's accumulators form independent FMA chains.
    let mut o0 = 0;
    while o0 + 64 <= layer.out_dim {
        single_tile::<64>(&layer, x, x_row, y, y_row, o0);
        o0 += 64;
    }
    if o0 + 32 <= layer.out_dim {
        single_tile::<32>(&layer, x, x_row, y, y_row, o0);
        o0 += 32;
    }
    if o0 + 16 <= layer.out_dim {
        single_tile::<16>(&layer, x, x_row, y, y_row, o0);
        o0 += 16;
    }
    if o0 + 8 <= layer.out_dim {
        single_tile::<8>(&layer, x, x_row, y, y_row, o0);
        o0 += 8;
    }
    for o in o0..layer.out_dim {
        single_tile::<1>(&layer, x, x_row, y, y_row, o);
    }
}
}

/// Outputs `o0..o0 + W` of [`dense_single`], accumulators by value (in registers).
#[inline(always)]
fn single_tile<const W: usize>(
    l: &Layer<'_>,
    x: &[f32],
    x_row: usize,
    y: &mut [f32],
    y_row: usize,
    o0: usize,
) {
    let mut acc: [f32; W] = l.bias[o0..][..W].try_into().expect("W values");
    for i in 0..l.in_dim {
        let xi = x[i * x_row];
        let w: &[f32; W] = l.weight[i * l.out_dim + o0..][..W]
            .try_into()
            .expect("W values");
        acc = std::array::from_fn(|k| w[k].mul_add(xi, acc[k]));
    }
    for (k, &a) in acc.iter().enumerate() {
        y[(o0 + k) * y_row] = activate(l.act, a);
    }
}

/// Pure hash of `(seed, iteration, sample[, step])` to a member index in `0..num_members`.
fn member_index(
    seed: u64,
    iteration: u64,
    sample: u64,
    step: Option<u64>,
    num_members: usize,
) -> usize {
    // A fixed domain tag keeps these draws distinct from other users of the same seed.
    let mut h = mix64(seed ^ 0x50454E4E_454E5331); // "PENNENS1"
    h = mix64(h ^ iteration);
    h = mix64(h ^ sample);
    if let Some(t) = step {
        h = mix64(h ^ t);
    }
    // Multiply-shift maps the top 32 bits to 0..num_members without a division.
    (((h >> 32) * num_members as u64) >> 32) as usize
}

impl Dynamics for EnsembleModel {
    fn history_steps(&self) -> usize {
        self.spec.history_steps
    }

    fn has_disagreement(&self) -> bool {
        true
    }

    fn rollout(&self, start: &RolloutStart, dt_secs: f32, chunk: &mut RolloutChunk<'_>) {
        let n = chunk.num_samples;
        let horizon = chunk.horizon_steps;
        assert_eq!(
            chunk.controls.len(),
            horizon * ACTION_DIM * n,
            "controls: (horizon, 2, n)"
        );
        assert_eq!(
            chunk.states.len(),
            (horizon + 1) * STATE_DIM * n,
            "states: (horizon + 1, 6, n)"
        );
        assert_eq!(
            chunk.disagreement.len(),
            horizon * n,
            "disagreement: (horizon, n)"
        );
        for (c, &v) in start.state.iter().enumerate() {
            chunk.states[c * n..(c + 1) * n].fill(v);
        }
        if n == 0 || horizon == 0 {
            return;
        }

        let spec = &self.spec;
        let e = spec.num_members;
        let hist = spec.history_steps;
        let stride = pad_samples(n);
        let mut ws = Workspace::new(self, stride);
        let mut jrd_scratch = vec![0.0f32; jrd_soa_scratch_len(e, n)];
        let fixed_member: Vec<usize> = match spec.propagation {
            Propagation::FixedMemberPerSample => (0..n)
                .map(|k| {
                    member_index(
                        chunk.seed,
                        chunk.iteration,
                        (chunk.first_sample + k) as u64,
                        None,
                        e,
                    )
                })
                .collect(),
            _ => Vec::new(),
        };
        // Past (state, action) pairs aligned at their newest ends.
        let past_len = start.past_states.len().min(start.past_actions.len());
        let past_states = &start.past_states[start.past_states.len() - past_len..];
        let past_actions = &start.past_actions[start.past_actions.len() - past_len..];
        let controls = chunk.controls;
        let (om, os) = (&spec.output_mean, &spec.output_std);
        let inv_e = 1.0 / e as f32;

        for t in 0..horizon {
            // Normalised, feature-major network input for step t (pad columns stay 0).
            for h in 0..hist {
                let tau = t as isize - (hist - 1 - h) as isize;
                for f in 0..STEP_FEATURES {
                    let col = h * STEP_FEATURES + f;
                    let (m, s) = (spec.input_mean[col], spec.input_std[col]);
                    let row = &mut ws.plain_input[col * stride..col * stride + n];
                    if tau >= 0 {
                        let tau = tau as usize;
                        let src = if f < PREDICTED_DIM {
                            &chunk.states[(tau * STATE_DIM + VX + f) * n..][..n]
                        } else {
                            &controls[(tau * ACTION_DIM + f - PREDICTED_DIM) * n..][..n]
                        };
                        for (dst, &v) in row.iter_mut().zip(src) {
                            *dst = (v - m) / s;
                        }
                    } else if past_len == 0 {
                        if f < PREDICTED_DIM {
                            row.fill((start.state[VX + f] - m) / s);
                        } else {
                            let src = &controls[(f - PREDICTED_DIM) * n..][..n];
                            for (dst, &v) in row.iter_mut().zip(src) {
                                *dst = (v - m) / s;
                            }
                        }
                    } else {
                        let p = (past_len as isize + tau).max(0) as usize;
                        let v = if f < PREDICTED_DIM {
                            past_states[p][VX + f]
                        } else {
                            past_actions[p][f - PREDICTED_DIM]
                        };
                        row.fill((v - m) / s);
                    }
                }
            }

            ws.block_input(hist * STEP_FEATURES);
            self.forward_members(&mut ws, n);

            let gaussians = SoaGaussians {
                mean: &ws.out,
                log_std: &ws.out[PREDICTED_DIM * stride..],
                member_stride: OUTPUT_DIM * stride,
                dim_stride: stride,
                num_members: e,
                dim: PREDICTED_DIM,
            };
            jrd_soa_from_log_std(
                &gaussians,
                &mut jrd_scratch,
                &mut chunk.disagreement[t * n..(t + 1) * n],
            );

            let (done, next) = chunk.states.split_at_mut((t + 1) * STATE_DIM * n);
            let cur = &done[t * STATE_DIM * n..];
            for k in 0..n {
                let mut new_vel = [0.0f32; PREDICTED_DIM];
                let mu = |m: usize, d: usize| ws.out[(m * OUTPUT_DIM + d) * stride + k];
                match spec.propagation {
                    Propagation::Mean => {
                        for (d, v) in new_vel.iter_mut().enumerate() {
                            let mut sum = 0.0;
                            for m in 0..e {
                                sum += mu(m, d) * os[d] + om[d];
                            }
                            *v = cur[(VX + d) * n + k] + sum * inv_e;
                        }
                    }
                    Propagation::RandomMemberPerStep | Propagation::FixedMemberPerSample => {
                        let m = if spec.propagation == Propagation::FixedMemberPerSample {
                            fixed_member[k]
                        } else {
                            let sample = (chunk.first_sample + k) as u64;
                            member_index(chunk.seed, chunk.iteration, sample, Some(t as u64), e)
                        };
                        for (d, v) in new_vel.iter_mut().enumerate() {
                            *v = cur[(VX + d) * n + k] + (mu(m, d) * os[d] + om[d]);
                        }
                    }
                }
                let [vx, vy, yaw_rate] = new_vel;
                let yaw = cur[YAW * n + k] + yaw_rate * dt_secs;
                let (sin, cos) = yaw.sin_cos();
                next[X * n + k] = cur[X * n + k] + (vx * cos - vy * sin) * dt_secs;
                next[Y * n + k] = cur[Y * n + k] + (vx * sin + vy * cos) * dt_secs;
                next[YAW * n + k] = yaw;
                for (d, &v) in new_vel.iter().enumerate() {
                    next[(VX + d) * n + k] = v;
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dynamics::{SPEED_CMD, STEER, VY, YAW_RATE};

    /// Deterministic values in `[-scale, scale)`.
    fn values(seed: u64, len: usize, scale: f32) -> Vec<f32> {
        (0..len as u64)
            .map(|i| {
                ((mix64(seed ^ mix64(i)) >> 40) as f32 / (1u64 << 24) as f32 * 2.0 - 1.0) * scale
            })
            .collect()
    }

    fn spec(
        num_members: usize,
        history_steps: usize,
        activation: Activation,
        propagation: Propagation,
    ) -> EnsembleSpec {
        let d = history_steps * STEP_FEATURES;
        EnsembleSpec {
            num_members,
            history_steps,
            activation,
            input_mean: values(1, d, 0.5),
            input_std: values(2, d, 0.5).iter().map(|v| 1.0 + v).collect(),
            output_mean: vec![0.01, -0.02, 0.005],
            output_std: vec![0.2, 0.1, 0.05],
            log_std_min: -20.0,
            log_std_max: 1.0,
            propagation,
        }
    }

    fn random_layers(num_members: usize, widths: &[usize], seed: u64) -> Vec<EnsembleLayer> {
        widths
            .windows(2)
            .enumerate()
            .map(|(i, w)| EnsembleLayer {
                in_dim: w[0],
                out_dim: w[1],
                weight: values(
                    seed + 10 * i as u64,
                    num_members * w[0] * w[1],
                    1.5 / (w[0] as f32).sqrt(),
                ),
                bias: values(seed + 10 * i as u64 + 1, num_members * w[1], 0.3),
            })
            .collect()
    }

    fn random_model(
        e: usize,
        h: usize,
        act: Activation,
        prop: Propagation,
        hidden: &[usize],
        seed: u64,
    ) -> EnsembleModel {
        let mut widths = vec![h * STEP_FEATURES];
        widths.extend_from_slice(hidden);
        widths.push(OUTPUT_DIM);
        EnsembleModel::new(spec(e, h, act, prop), random_layers(e, &widths, seed)).unwrap()
    }

    fn err_name(err: Error) -> String {
        match err {
            Error::Shape { name, .. } | Error::Value { name, .. } | Error::Config { name, .. } => {
                name
            }
            other => panic!("expected an argument error, got {other:?}"),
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

    /// Every CPU path (`simd`) of the dense kernels against the portable one, bit
    /// for bit: each output is the same FMA chain whatever the tile shape. The
    /// shapes cover 5- and 6-row tiles, every remainder of rows and the widths.
    #[test]
    fn kernels_agree_bit_for_bit() {
        for (act, i, o, width) in [
            (Act::Relu, 20, 40, 64),
            (Act::Identity, 40, 6, 48),
            (Act::Identity, 40, 6, 64),
            (Act::Silu, 7, 13, 16),
            (Act::Tanh, 33, 17, 32),
            (Act::Relu, 40, 120, 16),
            (Act::Relu, 80, 120, 64),
            (Act::Identity, 80, 25, 16),
            (Act::Relu, 20, 127, 16),
            (Act::Relu, 20, 41, 64),
            (Act::Silu, 20, 42, 32),
            (Act::Relu, 9, 44, 64),
            (Act::Tanh, 9, 7, 32),
            (Act::Relu, 3, 3, 48),
            (Act::Relu, 1, 1, 16),
        ] {
            let weight = values(1, i * o, 1.0);
            let bias = values(2, o, 1.0);
            let x = values(3, i * width, 2.0);
            let layer = Layer {
                weight: &weight,
                bias: &bias,
                in_dim: i,
                out_dim: o,
                act,
            };
            let mut portable = vec![0.0; o * width];
            dense_block_portable(layer, &x, width, &mut portable, width, width);
            let mut reference = vec![0.0; o * width];
            crate::simd::with_path(crate::simd::Path::Portable, || {
                dense_block(layer, &x, width, &mut reference, width, width)
            });
            assert_eq!(reference, portable, "{act:?}");
            for path in crate::simd::supported_paths() {
                let mut fast = vec![f32::NAN; o * width];
                crate::simd::with_path(path, || {
                    dense_block(layer, &x, width, &mut fast, width, width)
                });
                let bits = |v: &[f32]| v.iter().map(|f| f.to_bits()).collect::<Vec<_>>();
                assert_eq!(
                    bits(&fast),
                    bits(&portable),
                    "{path} {act:?} {i}x{o} w{width}"
                );
                let mut single = vec![f32::NAN; o * width];
                crate::simd::with_path(path, || dense_single(layer, &x, width, &mut single, width));
                for r in 0..o {
                    assert_eq!(
                        single[r * width].to_bits(),
                        portable[r * width].to_bits(),
                        "{path} {act:?} row {r}"
                    );
                }
            }
        }
    }

    /// A whole rollout (input normalisation, network, JRD, integration) gives the
    /// same bits on every CPU path.
    #[test]
    fn rollouts_agree_across_cpu_paths() {
        for (act, prop) in [
            (Activation::Relu, Propagation::Mean),
            (Activation::Silu, Propagation::RandomMemberPerStep),
            (Activation::Tanh, Propagation::FixedMemberPerSample),
        ] {
            let model = random_model(5, 3, act, prop, &[40, 80, 120, 40], 17);
            let (n, horizon) = (100, 6);
            let controls = controls_for(0, n, horizon);
            let run = |path| {
                crate::simd::with_path(path, || {
                    run_rollout(&model, &start(), &controls, n, horizon, 0)
                })
                .expect("supported path")
            };
            let (want_states, want_d) = run(crate::simd::Path::Portable);
            let bits = |v: &[f32]| v.iter().map(|f| f.to_bits()).collect::<Vec<_>>();
            for path in crate::simd::supported_paths() {
                let (states, d) = run(path);
                assert_eq!(bits(&states), bits(&want_states), "{path} {act:?}");
                assert_eq!(bits(&d), bits(&want_d), "{path} {act:?}");
            }
        }
    }

    fn run_rollout(
        model: &EnsembleModel,
        start: &RolloutStart,
        controls: &[f32],
        n: usize,
        horizon: usize,
        first_sample: usize,
    ) -> (Vec<f32>, Vec<f32>) {
        let mut states = vec![f32::NAN; (horizon + 1) * STATE_DIM * n];
        let mut disagreement = vec![f32::NAN; horizon * n];
        let mut chunk = RolloutChunk {
            num_samples: n,
            horizon_steps: horizon,
            first_sample,
            iteration: 3,
            seed: 1234,
            controls,
            states: &mut states,
            disagreement: &mut disagreement,
        };
        model.rollout(start, 0.1, &mut chunk);
        (states, disagreement)
    }

    /// Controls `(horizon, 2, n)` for samples `first..first + n` of a global set.
    fn controls_for(first: usize, n: usize, horizon: usize) -> Vec<f32> {
        let mut c = vec![0.0; horizon * ACTION_DIM * n];
        for t in 0..horizon {
            for k in 0..n {
                let g = ((first + k) * horizon + t) as u64;
                c[(t * ACTION_DIM + STEER) * n + k] = values(g, 1, 0.4)[0];
                c[(t * ACTION_DIM + SPEED_CMD) * n + k] = 5.0 + values(g + 99_999, 1, 1.0)[0];
            }
        }
        c
    }

    fn start() -> RolloutStart {
        RolloutStart {
            state: [1.0, -2.0, 0.3, 5.0, 0.2, 0.1],
            past_states: vec![
                [0.0, 0.0, 0.2, 4.8, 0.1, 0.05],
                [0.5, -1.0, 0.25, 4.9, 0.15, 0.08],
            ],
            past_actions: vec![[0.05, 5.0], [0.1, 5.2]],
        }
    }

    #[test]
    fn zero_network_drives_straight() {
        // One member, zero weights and biases: mu = 0, so velocity delta = output_mean = 0.
        let mut s = spec(1, 1, Activation::Relu, Propagation::Mean);
        s.output_mean = vec![0.0; 3];
        let layers = vec![
            EnsembleLayer {
                in_dim: 5,
                out_dim: 8,
                weight: vec![0.0; 40],
                bias: vec![0.0; 8],
            },
            EnsembleLayer {
                in_dim: 8,
                out_dim: 6,
                weight: vec![0.0; 48],
                bias: vec![0.0; 6],
            },
        ];
        let model = EnsembleModel::new(s, layers).unwrap();
        let (n, horizon) = (19, 7);
        let mut st = start();
        st.state[YAW_RATE] = 0.0;
        let (states, disagreement) =
            run_rollout(&model, &st, &controls_for(0, n, horizon), n, horizon, 0);
        assert!(disagreement.iter().all(|&d| d == 0.0));
        let [x0, y0, yaw, vx, vy, _] = st.state;
        let dt = 0.1f64;
        for t in 0..=horizon {
            let tf = t as f64;
            let want_x = f64::from(x0)
                + tf * dt
                    * (f64::from(vx) * f64::from(yaw).cos() - f64::from(vy) * f64::from(yaw).sin());
            let want_y = f64::from(y0)
                + tf * dt
                    * (f64::from(vx) * f64::from(yaw).sin() + f64::from(vy) * f64::from(yaw).cos());
            for k in 0..n {
                let at = |c: usize| states[(t * STATE_DIM + c) * n + k];
                assert!((f64::from(at(X)) - want_x).abs() < 1e-5, "x at {t}");
                assert!((f64::from(at(Y)) - want_y).abs() < 1e-5, "y at {t}");
                assert_eq!(at(YAW), yaw);
                assert_eq!([at(VX), at(VY), at(YAW_RATE)], [vx, vy, 0.0]);
            }
        }
    }

    #[test]
    fn constant_delta_integrates_semi_implicitly() {
        // Zero weights, output bias b: delta = b * output_std + output_mean every step.
        let s = spec(1, 2, Activation::Tanh, Propagation::RandomMemberPerStep);
        let bias = vec![0.5, -1.0, 2.0, 0.0, 0.0, 0.0];
        let delta: Vec<f32> = (0..3)
            .map(|k| bias[k] * s.output_std[k] + s.output_mean[k])
            .collect();
        let layers = vec![EnsembleLayer {
            in_dim: 10,
            out_dim: 6,
            weight: vec![0.0; 60],
            bias,
        }];
        let model = EnsembleModel::new(s, layers).unwrap();
        let (n, horizon) = (3, 5);
        let st = start();
        let (states, _) = run_rollout(&model, &st, &controls_for(0, n, horizon), n, horizon, 0);
        let dt = 0.1f32;
        let mut want = st.state;
        for t in 1..=horizon {
            for k in 0..3 {
                want[VX + k] += delta[k];
            }
            want[YAW] += want[YAW_RATE] * dt;
            let (sin, cos) = want[YAW].sin_cos();
            want[X] += (want[VX] * cos - want[VY] * sin) * dt;
            want[Y] += (want[VX] * sin + want[VY] * cos) * dt;
            for k in 0..n {
                for c in 0..STATE_DIM {
                    let got = states[(t * STATE_DIM + c) * n + k];
                    assert!(
                        (got - want[c]).abs() < 1e-5,
                        "t {t} c {c}: {got} vs {}",
                        want[c]
                    );
                }
            }
        }
    }

    /// The documented history rule, built by hand and checked through `forward`.
    #[test]
    fn rollout_history_matches_forward() {
        for past in [0usize, 1, 2] {
            let model = random_model(1, 4, Activation::Silu, Propagation::Mean, &[9], 21);
            let (n, horizon) = (5, 6);
            let mut st = start();
            st.past_states.truncate(past);
            st.past_actions.truncate(past);
            let controls = controls_for(0, n, horizon);
            let (states, _) = run_rollout(&model, &st, &controls, n, horizon, 0);
            for t in 0..horizon {
                for k in 0..n {
                    let mut input = Vec::new();
                    for tau in t as isize - 3..=t as isize {
                        let (vel, act): ([f32; 3], [f32; 2]) = if tau >= 0 {
                            let tau = tau as usize;
                            let s = |c: usize| states[(tau * STATE_DIM + c) * n + k];
                            let a = |c: usize| controls[(tau * ACTION_DIM + c) * n + k];
                            ([s(VX), s(VY), s(YAW_RATE)], [a(STEER), a(SPEED_CMD)])
                        } else if past == 0 {
                            let a = |c: usize| controls[c * n + k];
                            (
                                [st.state[VX], st.state[VY], st.state[YAW_RATE]],
                                [a(STEER), a(SPEED_CMD)],
                            )
                        } else {
                            let p = (past as isize + tau).max(0) as usize;
                            let ps = st.past_states[p];
                            ([ps[VX], ps[VY], ps[YAW_RATE]], st.past_actions[p])
                        };
                        input.extend_from_slice(&vel);
                        input.extend_from_slice(&act);
                    }
                    let (mut mean, mut std) = ([0.0f32; 3], [0.0f32; 3]);
                    model.forward(&input, 1, &mut mean, &mut std).unwrap();
                    for d in 0..3 {
                        let got = states[((t + 1) * STATE_DIM + VX + d) * n + k];
                        assert!(
                            (got - mean[d]).abs() <= 1e-5 * mean[d].abs().max(1.0),
                            "past {past} t {t}"
                        );
                    }
                }
            }
        }
    }

    #[test]
    fn chunking_does_not_change_results() {
        for prop in [
            Propagation::Mean,
            Propagation::RandomMemberPerStep,
            Propagation::FixedMemberPerSample,
        ] {
            let model = random_model(5, 4, Activation::Relu, prop, &[40, 80, 120, 40], 8);
            let horizon = 9;
            let st = start();
            let (whole_states, whole_d) =
                run_rollout(&model, &st, &controls_for(0, 128, horizon), 128, horizon, 0);
            // n = 1 takes the single-sample kernel.
            for (first, n) in [(0, 64), (64, 64), (0, 1), (77, 1)] {
                let (states, d) = run_rollout(
                    &model,
                    &st,
                    &controls_for(first, n, horizon),
                    n,
                    horizon,
                    first,
                );
                for t in 0..=horizon {
                    for c in 0..STATE_DIM {
                        let part = &states[(t * STATE_DIM + c) * n..][..n];
                        let whole = &whole_states[(t * STATE_DIM + c) * 128 + first..][..n];
                        assert_eq!(part, whole, "{prop:?} t {t} c {c}");
                    }
                }
                for t in 0..horizon {
                    assert_eq!(&d[t * n..(t + 1) * n], &whole_d[t * 128 + first..][..n]);
                }
            }
            assert!(whole_d.iter().all(|&v| v.is_finite() && v >= 0.0));
            assert!(whole_d.iter().any(|&v| v > 0.0));
        }
    }

    #[test]
    fn disagreement_matches_exact_jrd() {
        let model = random_model(4, 2, Activation::Tanh, Propagation::Mean, &[16], 31);
        let (n, horizon) = (21, 1);
        let st = start();
        let controls = controls_for(0, n, horizon);
        let (_, d) = run_rollout(&model, &st, &controls, n, horizon, 0);
        // Rebuild the step-0 inputs (past = 2 entries, history 2) and the network outputs.
        let mut stride_ws = Workspace::new(&model, pad_samples(n));
        let input_dim = model.input_dim();
        for k in 0..n {
            let ps = st.past_states[1];
            let raw = [
                ps[VX],
                ps[VY],
                ps[YAW_RATE],
                st.past_actions[1][0],
                st.past_actions[1][1],
                st.state[VX],
                st.state[VY],
                st.state[YAW_RATE],
                controls[k],
                controls[n + k],
            ];
            for (f, &v) in raw.iter().enumerate() {
                stride_ws.plain_input[f * stride_ws.stride + k] =
                    (v - model.spec.input_mean[f]) / model.spec.input_std[f];
            }
        }
        stride_ws.block_input(input_dim);
        model.forward_members(&mut stride_ws, n);
        let stride = stride_ws.stride;
        let (mut means, mut vars) = (vec![0.0; 4 * n * 3], vec![0.0; 4 * n * 3]);
        for m in 0..4 {
            for k in 0..n {
                for j in 0..3 {
                    means[(m * n + k) * 3 + j] = stride_ws.out[(m * OUTPUT_DIM + j) * stride + k];
                    let ls = stride_ws.out[(m * OUTPUT_DIM + 3 + j) * stride + k];
                    vars[(m * n + k) * 3 + j] = (2.0 * f64::from(ls)).exp() as f32;
                }
            }
        }
        let mut want = vec![0.0; n];
        crate::jrd::jensen_renyi_divergence(&means, &vars, 4, n, 3, &mut want).unwrap();
        for (got, want) in d.iter().zip(&want) {
            assert!(
                (got - want).abs() <= 2e-5 * want.max(1.0),
                "{got} vs {want}"
            );
        }
    }

    #[test]
    fn shared_weights_give_zero_disagreement() {
        let one = random_layers(1, &[20, 24, 6], 4);
        let layers = one
            .iter()
            .map(|l| EnsembleLayer {
                in_dim: l.in_dim,
                out_dim: l.out_dim,
                weight: l.weight.repeat(5),
                bias: l.bias.repeat(5),
            })
            .collect();
        let model = EnsembleModel::new(
            spec(5, 4, Activation::Relu, Propagation::RandomMemberPerStep),
            layers,
        )
        .unwrap();
        let (n, horizon) = (33, 4);
        let (_, d) = run_rollout(
            &model,
            &start(),
            &controls_for(0, n, horizon),
            n,
            horizon,
            0,
        );
        assert!(d.iter().all(|&v| v == 0.0));
    }

    #[test]
    fn member_hash_is_pure_and_covers_members() {
        let mut counts = [0usize; 5];
        for k in 0..5000u64 {
            let m = member_index(7, 2, k, Some(3), 5);
            assert_eq!(m, member_index(7, 2, k, Some(3), 5));
            counts[m] += 1;
        }
        assert!(
            counts.iter().all(|&c| (800..1200).contains(&c)),
            "{counts:?}"
        );
        assert_ne!(
            (0..64)
                .map(|k| member_index(7, 2, k, None, 5))
                .collect::<Vec<_>>(),
            (0..64)
                .map(|k| member_index(7, 3, k, None, 5))
                .collect::<Vec<_>>()
        );
    }

    #[test]
    fn empty_chunk_and_zero_horizon() {
        let model = random_model(2, 1, Activation::Relu, Propagation::Mean, &[4], 1);
        let (states, d) = run_rollout(&model, &start(), &[], 0, 5, 0);
        assert!(states.is_empty() && d.is_empty());
        let (states, _) = run_rollout(&model, &start(), &[], 3, 0, 0);
        assert_eq!(&states[..3], &[1.0; 3]);
    }
}
