//! Perturbed control sequences: Philox noise keyed by (seed, iteration, sample,
//! step), a noise-free nominal at sample 0, optional pure-noise samples, then the
//! rate and box limits. Also the two cost terms that depend on controls only.

use super::{ChunkBuffers, CONTROL, NOISE};
use crate::dynamics::ACTION_DIM;
use crate::mppi::config::ControllerConfig;
use crate::rng::{fill_normal_pairs, key_from_seed};

pub(super) struct SamplingContext<'a> {
    pub config: &'a ControllerConfig,
    pub nominal: &'a [[f32; ACTION_DIM]],
    pub last_command: [f32; ACTION_DIM],
    pub iteration: u64,
    /// Samples with global index >= this are pure noise.
    pub first_pure_noise: usize,
}

pub(super) fn sample_chunk(ctx: &SamplingContext<'_>, chunk: &mut ChunkBuffers) {
    let n = chunk.num_samples;
    let cfg = ctx.config;
    let key = key_from_seed(cfg.seed);
    let first = chunk.first_sample;
    let (z0, z1) = chunk.noise.split_at_mut(n);
    let mut control_cost = std::mem::take(&mut chunk.terms);
    control_cost[CONTROL * n..(CONTROL + 1) * n].fill(0.0);
    control_cost[NOISE * n..(NOISE + 1) * n].fill(0.0);
    for t in 0..chunk.horizon_steps {
        fill_normal_pairs(key, ctx.iteration, t as u32, first as u32, z0, z1);
        if first == 0 {
            // Sample 0 is the noise-free nominal.
            z0[0] = 0.0;
            z1[0] = 0.0;
        }
        let (before, current) = chunk.controls.split_at_mut(t * ACTION_DIM * n);
        let previous = (t > 0).then(|| before[(t - 1) * ACTION_DIM * n..].split_at(n));
        constrain_step(
            ctx,
            t,
            first,
            z0,
            z1,
            previous,
            current,
            &mut control_cost,
            n,
        );
    }
    chunk.terms = control_cost;
}

/// Turns one step's normals into limited controls and accumulates the control and
/// noise cost terms. `previous`: the samples' controls at `t - 1` (None at `t = 0`,
/// where the last applied command is the reference of the rate limit).
#[allow(clippy::too_many_arguments)]
#[multiversion::multiversion(targets(
    "x86_64+avx512f+avx512bw+avx512vl+avx2+fma",
    "x86_64+avx2+fma",
))]
fn constrain_step<'a>(
    ctx: &SamplingContext<'a>,
    t: usize,
    first: usize,
    z0: &[f32],
    z1: &[f32],
    previous: Option<(&[f32], &[f32])>,
    current: &mut [f32],
    terms: &mut [f32],
    n: usize,
) {
    let cfg = ctx.config;
    let base = ctx.nominal[t];
    let inv_var = cfg
        .noise_std
        .map(|s| if s > 0.0 { 1.0 / (s * s) } else { 0.0 });
    let max_step = cfg.action_rate_max.map(|r| r * cfg.dt_secs);
    let gamma = cfg.weights.noise;
    let r_diag = cfg.weights.control;
    let (steer, speed) = current[..ACTION_DIM * n].split_at_mut(n);
    let (head, tail) = terms.split_at_mut(NOISE * n);
    let control_cost = &mut head[CONTROL * n..][..n];
    let noise_cost = &mut tail[..n];
    let pure_from = ctx.first_pure_noise.saturating_sub(first).min(n);
    let last = ctx.last_command;
    for k in 0..n {
        let mean = if k >= pure_from { [0.0, 0.0] } else { base };
        let (prev_steer, prev_speed) = match previous {
            None => (last[0], last[1]),
            Some((ps, pv)) => (ps[k], pv[k]),
        };
        let v0 = (mean[0] + z0[k] * cfg.noise_std[0])
            .clamp(prev_steer - max_step[0], prev_steer + max_step[0])
            .clamp(cfg.action_min[0], cfg.action_max[0]);
        let v1 = (mean[1] + z1[k] * cfg.noise_std[1])
            .clamp(prev_speed - max_step[1], prev_speed + max_step[1])
            .clamp(cfg.action_min[1], cfg.action_max[1]);
        steer[k] = v0;
        speed[k] = v1;
        // Costs see the clamped noise (REFERENCE §2 step 1).
        let (e0, e1) = (v0 - base[0], v1 - base[1]);
        control_cost[k] += 0.5 * (r_diag[0] * v0 * v0 + r_diag[1] * v1 * v1);
        noise_cost[k] += gamma * (base[0] * inv_var[0] * e0 + base[1] * inv_var[1] * e1);
    }
}
