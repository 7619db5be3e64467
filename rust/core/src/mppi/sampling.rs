//! Perturbed control sequences: Philox noise keyed by (seed, iteration, sample,
//! step pair), a noise-free nominal at sample 0, optional pure-noise samples, then
//! the rate and box limits. Also the two cost terms that depend on controls only.
//!
//! One fused pass per two steps (noise, limits, costs) over the chunk's samples:
//! one Philox block gives the four normals of both steps, the normals never go
//! through memory, and the whole pass vectorises.

use super::{ChunkBuffers, CONTROL, NOISE};
use crate::dynamics::ACTION_DIM;
use crate::fastmath::{clamp, fma};
use crate::mppi::config::ControllerConfig;
use crate::rng::{key_from_seed, normal_quad_at};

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
    // The rate limit's reference at t = 0 is the last applied command.
    let (steer0, speed0) = chunk.start_controls.split_at_mut(n);
    steer0.fill(ctx.last_command[0]);
    speed0.fill(ctx.last_command[1]);
    let (head, tail) = chunk.terms.split_at_mut(NOISE * n);
    let control_cost = &mut head[CONTROL * n..][..n];
    let noise_cost = &mut tail[..n];
    control_cost.fill(0.0);
    noise_cost.fill(0.0);
    sample_kernel(
        ctx,
        chunk.first_sample,
        &chunk.start_controls,
        &mut chunk.controls,
        control_cost,
        noise_cost,
    );
}

crate::simd::multiversion! {
fn sample_kernel<'a>(
    ctx: &SamplingContext<'a>,
    first: usize,
    start_controls: &[f32],
    controls: &mut [f32],
    control_cost: &mut [f32],
    noise_cost: &mut [f32],
) {
    let n = control_cost.len();
    let horizon = ctx.nominal.len();
    let cfg = ctx.config;
    // With zero weights both terms stay exactly +0 (the controls are finite), so
    // their arithmetic is skipped.
    let costs = cfg.weights.control != [0.0; ACTION_DIM] || cfg.weights.noise != 0.0;
    let row = ACTION_DIM * n;
    // Steps two at a time: one Philox block gives both steps' normals.
    for t in (0..horizon).step_by(2) {
        let (before, current) = controls.split_at_mut(t * row);
        let previous = if t == 0 {
            &start_controls[..row]
        } else {
            &before[(t - 1) * row..][..row]
        };
        let two = t + 1 < horizon;
        let current = &mut current[..if two { 2 * row } else { row }];
        match (costs, two) {
            (true, true) => sample_steps::<true, true>(
                ctx,
                t,
                first,
                previous,
                current,
                control_cost,
                noise_cost,
            ),
            (true, false) => sample_steps::<true, false>(
                ctx,
                t,
                first,
                previous,
                current,
                control_cost,
                noise_cost,
            ),
            (false, true) => sample_steps::<false, true>(
                ctx,
                t,
                first,
                previous,
                current,
                control_cost,
                noise_cost,
            ),
            (false, false) => sample_steps::<false, false>(
                ctx,
                t,
                first,
                previous,
                current,
                control_cost,
                noise_cost,
            ),
        }
    }
}
}

/// Per-step constants of the sampling recipe.
#[derive(Clone, Copy)]
struct StepRecipe {
    base: [f32; ACTION_DIM],
    noise_std: [f32; ACTION_DIM],
    max_step: [f32; ACTION_DIM],
    action_min: [f32; ACTION_DIM],
    action_max: [f32; ACTION_DIM],
    inv_var: [f32; ACTION_DIM],
    gamma: f32,
    r_diag: [f32; ACTION_DIM],
}

impl StepRecipe {
    fn new(cfg: &ControllerConfig, base: [f32; ACTION_DIM]) -> Self {
        Self {
            base,
            noise_std: cfg.noise_std,
            max_step: cfg.action_rate_max.map(|r| r * cfg.dt_secs),
            action_min: cfg.action_min,
            action_max: cfg.action_max,
            inv_var: cfg
                .noise_std
                .map(|s| if s > 0.0 { 1.0 / (s * s) } else { 0.0 }),
            gamma: cfg.weights.noise,
            r_diag: cfg.weights.control,
        }
    }

    /// One sample's limited controls at this step from its normals `z`, its
    /// controls `prev` at the step before and whether it is pure noise; if
    /// `COSTS`, adds its control and noise cost terms.
    #[inline(always)]
    fn apply<const COSTS: bool>(
        &self,
        z: [f32; 2],
        prev: [f32; 2],
        pure: bool,
        control_cost: &mut f32,
        noise_cost: &mut f32,
    ) -> [f32; 2] {
        let base = self.base;
        let mean = if pure { [0.0, 0.0] } else { base };
        // Rate limit, then box limit (`clamp` as `f32::clamp`, vectorisable).
        let v: [f32; 2] = std::array::from_fn(|a| {
            let (lo, hi) = (prev[a] - self.max_step[a], prev[a] + self.max_step[a]);
            let v = clamp(fma(z[a], self.noise_std[a], mean[a]), lo, hi);
            clamp(v, self.action_min[a], self.action_max[a])
        });
        if COSTS {
            // Costs see the clamped noise (REFERENCE §2 step 1).
            let (e0, e1) = (v[0] - base[0], v[1] - base[1]);
            let r = self.r_diag;
            *control_cost += 0.5 * (r[0] * v[0] * v[0] + r[1] * v[1] * v[1]);
            *noise_cost +=
                self.gamma * (base[0] * self.inv_var[0] * e0 + base[1] * self.inv_var[1] * e1);
        }
        v
    }
}

/// Draws the normals of steps `t` and, if `TWO`, `t + 1` (one Philox block per
/// sample, `t` even), turns them into limited controls (`previous`: the samples'
/// controls at `t - 1`, `(2, n)`; `current`: `(1 + TWO, 2, n)`) and, if `COSTS`,
/// accumulates the control and noise cost terms.
#[inline(always)]
fn sample_steps<const COSTS: bool, const TWO: bool>(
    ctx: &SamplingContext<'_>,
    t: usize,
    first: usize,
    previous: &[f32],
    current: &mut [f32],
    control_cost: &mut [f32],
    noise_cost: &mut [f32],
) {
    let n = control_cost.len();
    let cfg = ctx.config;
    let key = key_from_seed(cfg.seed);
    let at_t = StepRecipe::new(cfg, ctx.nominal[t]);
    let at_next = StepRecipe::new(cfg, ctx.nominal[(t + 1).min(ctx.nominal.len() - 1)]);
    let (prev_steer, prev_speed) = previous.split_at(n);
    let (prev_steer, prev_speed) = (&prev_steer[..n], &prev_speed[..n]);
    let (row_t, row_next) = current.split_at_mut(ACTION_DIM * n);
    let (steer, speed) = row_t.split_at_mut(n);
    let (steer, speed) = (&mut steer[..n], &mut speed[..n]);
    let (steer_next, speed_next): (&mut [f32], &mut [f32]) = if TWO {
        let (a, b) = row_next.split_at_mut(n);
        (&mut a[..n], &mut b[..n])
    } else {
        (&mut [], &mut [])
    };
    let (control_cost, noise_cost) = (&mut control_cost[..n], &mut noise_cost[..n]);
    let pure_from = ctx.first_pure_noise.saturating_sub(first).min(n);
    let pair = (t / 2) as u32;
    for k in 0..n {
        let sample = first + k;
        let mut z = normal_quad_at(key, ctx.iteration, pair, sample as u32);
        if sample == 0 {
            // Sample 0 is the noise-free nominal.
            z = [0.0; 4];
        }
        let pure = k >= pure_from;
        let (mut cc, mut nc) = (control_cost[k], noise_cost[k]);
        let prev = [prev_steer[k], prev_speed[k]];
        let v = at_t.apply::<COSTS>([z[0], z[1]], prev, pure, &mut cc, &mut nc);
        steer[k] = v[0];
        speed[k] = v[1];
        if TWO {
            let w = at_next.apply::<COSTS>([z[2], z[3]], v, pure, &mut cc, &mut nc);
            steer_next[k] = w[0];
            speed_next[k] = w[1];
        }
        if COSTS {
            control_cost[k] = cc;
            noise_cost[k] = nc;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::{normal_pair, philox4x32_10};

    /// The fused kernel against a per-sample scalar reference of the documented
    /// recipe (Philox + Box-Muller noise, nominal / pure-noise means, rate then box
    /// limits, costs on the clamped noise), bit for bit.
    #[test]
    fn fused_sampling_matches_scalar_reference() {
        let (n, horizon, first) = (37usize, 9usize, 64usize);
        let config = ControllerConfig {
            seed: 0x5EED,
            noise_std: [0.3, 2.0],
            action_rate_max: [0.8, 3.0],
            weights: crate::mppi::config::CostWeights {
                control: [0.2, 0.05],
                noise: 0.7,
                ..Default::default()
            },
            ..ControllerConfig::default()
        };
        let nominal: Vec<[f32; 2]> = (0..horizon)
            .map(|t| [0.05 * t as f32 - 0.2, 3.0 + t as f32])
            .collect();
        for first in [0, first] {
            let ctx = SamplingContext {
                config: &config,
                nominal: &nominal,
                last_command: [0.1, 4.0],
                iteration: 5,
                first_pure_noise: first + 30,
            };
            let mut start = vec![0.0; 2 * n];
            start[..n].fill(0.1);
            start[n..].fill(4.0);
            let mut controls = vec![0.0; horizon * 2 * n];
            let (mut control_cost, mut noise_cost) = (vec![0.0; n], vec![0.0; n]);
            sample_kernel(
                &ctx,
                first,
                &start,
                &mut controls,
                &mut control_cost,
                &mut noise_cost,
            );
            let key = key_from_seed(config.seed);
            for k in 0..n {
                let mut prev = [0.1f32, 4.0];
                let (mut cc, mut nc) = (0.0f32, 0.0f32);
                for (t, base) in nominal.iter().enumerate() {
                    // One block per two steps: words (0, 1) at even t, (2, 3) at odd.
                    let w = philox4x32_10([(t / 2) as u32, (first + k) as u32, 5, 0], key);
                    let (mut z0, mut z1) = normal_pair(w[2 * (t % 2)], w[2 * (t % 2) + 1]);
                    if first + k == 0 {
                        (z0, z1) = (0.0, 0.0);
                    }
                    let mean = if k >= 30 { [0.0; 2] } else { *base };
                    let mut v = [0.0f32; 2];
                    for (a, z) in [z0, z1].into_iter().enumerate() {
                        let step = config.action_rate_max[a] * config.dt_secs;
                        v[a] = fma(z, config.noise_std[a], mean[a])
                            .clamp(prev[a] - step, prev[a] + step)
                            .clamp(config.action_min[a], config.action_max[a]);
                        assert_eq!(
                            controls[(t * 2 + a) * n + k].to_bits(),
                            v[a].to_bits(),
                            "t {t} k {k} a {a}"
                        );
                    }
                    let r = config.weights.control;
                    cc += 0.5 * (r[0] * v[0] * v[0] + r[1] * v[1] * v[1]);
                    let iv = config.noise_std.map(|s| 1.0 / (s * s));
                    let e = [v[0] - base[0], v[1] - base[1]];
                    nc += config.weights.noise * (base[0] * iv[0] * e[0] + base[1] * iv[1] * e[1]);
                    prev = v;
                }
                assert_eq!(control_cost[k].to_bits(), cc.to_bits());
                assert_eq!(noise_cost[k].to_bits(), nc.to_bits());
            }
        }
    }
}
