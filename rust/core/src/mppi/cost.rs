//! State-dependent running and terminal costs ("critics"), each written into its
//! own per-sample row of `ChunkBuffers::terms` so the breakdown can be reported:
//!
//! - track:        `w_track * mean_footprint(track)` per step; `>= track_lethal` is infeasible
//! - stable:       `w_stable * mean_footprint(stable + k * stable_std)` per step
//! - speed:        `w_speed * (vx - target)^2` per step
//! - disagreement: `-/+ w_D * D(x_t, u_t)` (explore / deploy); deploy rejects `max D > reject`
//! - path:         `w_path * dist(x_t, path)^2` per step
//! - progress:     `-w_progress * (arc(x_T) - arc(x_0))` once
//! - terminal:     `w_terminal * |x_T - goal|` once
//!
//! Each step runs as separate passes over the chunk's samples (footprint points,
//! costmap gathers, term updates) so the arithmetic passes vectorise.

use super::{
    ChunkBuffers, DISAGREEMENT, NUM_TERMS, PATH, PROGRESS, SPEED, STABLE, TERMINAL, TRACK,
};
use crate::costmap::Costmap;
use crate::dynamics::{STATE_DIM, VX, X, Y, YAW};
use crate::fastmath::sin_cos;
use crate::mppi::config::{ControllerConfig, Mode};
use crate::mppi::path::ReferencePath;

pub(super) struct CostContext<'a> {
    pub config: &'a ControllerConfig,
    pub costmap: &'a Costmap,
    pub path: Option<&'a ReferencePath>,
    /// The current state's projection on the path: (segment, arc length).
    pub path_start: (usize, f32),
}

/// Per-chunk scratch of the cost passes, `n` floats each.
#[derive(Debug, Default)]
pub(super) struct CostScratch {
    sin: Vec<f32>,
    cos: Vec<f32>,
    point_x: Vec<f32>,
    point_y: Vec<f32>,
    stable: Vec<f32>,
    stable_std: Vec<f32>,
    track: Vec<f32>,
    lethal: Vec<bool>,
}

impl CostScratch {
    pub fn new(n: usize) -> Self {
        Self {
            sin: vec![0.0; n],
            cos: vec![0.0; n],
            point_x: vec![0.0; n],
            point_y: vec![0.0; n],
            stable: vec![0.0; n],
            stable_std: vec![0.0; n],
            track: vec![0.0; n],
            lethal: vec![false; n],
        }
    }
}

pub(super) fn evaluate_chunk(ctx: &CostContext<'_>, chunk: &mut ChunkBuffers) {
    let n = chunk.num_samples;
    let cfg = ctx.config;
    let w = &cfg.weights;
    let horizon = chunk.horizon_steps;
    let disagreement_weight = match cfg.mode {
        Mode::Explore => -w.disagreement,
        Mode::Deploy => w.disagreement,
    };
    let reject = match cfg.mode {
        Mode::Deploy => w.disagreement_reject.unwrap_or(f32::INFINITY),
        Mode::Explore => f32::INFINITY,
    };
    let use_map =
        !ctx.costmap.is_empty() && (w.track > 0.0 || w.stable > 0.0 || w.track_lethal.is_some());
    let lethal_at = w.track_lethal.unwrap_or(f32::INFINITY);
    let inv_points = 1.0 / cfg.footprint_m.len() as f32;
    // CONTROL and NOISE were written by the sampling pass.
    for term in [TRACK, STABLE, SPEED, DISAGREEMENT, PATH, PROGRESS, TERMINAL] {
        chunk.terms[term * n..(term + 1) * n].fill(0.0);
    }
    chunk.feasible.fill(true);
    chunk.path_segment.fill(ctx.path_start.0);
    let scratch = &mut chunk.cost_scratch;
    scratch.lethal.fill(false);
    for t in 1..=horizon {
        let state = &chunk.states[t * STATE_DIM * n..][..STATE_DIM * n];
        let (xs, ys, yaws, vxs) = (
            &state[X * n..][..n],
            &state[Y * n..][..n],
            &state[YAW * n..][..n],
            &state[VX * n..][..n],
        );
        if use_map {
            sin_cos_pass(yaws, &mut scratch.sin, &mut scratch.cos);
            scratch.stable.fill(0.0);
            scratch.stable_std.fill(0.0);
            scratch.track.fill(0.0);
            for p in &cfg.footprint_m {
                footprint_pass(
                    xs,
                    ys,
                    &scratch.sin,
                    &scratch.cos,
                    *p,
                    &mut scratch.point_x,
                    &mut scratch.point_y,
                );
                ctx.costmap.accumulate(
                    &scratch.point_x,
                    &scratch.point_y,
                    &mut scratch.stable,
                    &mut scratch.stable_std,
                    &mut scratch.track,
                    lethal_at,
                    &mut scratch.lethal,
                );
            }
        }
        let d_row = &chunk.disagreement[(t - 1) * n..][..n];
        let terms = &mut chunk.terms;
        state_terms_pass(
            StepInputs {
                xs,
                ys,
                vxs,
                disagreement: d_row,
                stable: &scratch.stable,
                stable_std: &scratch.stable_std,
                track: &scratch.track,
            },
            StepWeights {
                track: if use_map { w.track * inv_points } else { 0.0 },
                stable: if use_map { w.stable * inv_points } else { 0.0 },
                stable_std: w.stable_std,
                speed: w.speed,
                target_speed_mps: w.target_speed_mps,
                disagreement: disagreement_weight,
                reject,
            },
            terms,
            &mut chunk.feasible,
        );
        if let Some(path) = ctx.path {
            for k in 0..n {
                let projection = path.track(chunk.path_segment[k], xs[k], ys[k]);
                chunk.path_segment[k] = projection.segment;
                terms[PATH * n + k] += w.path * projection.distance_sq_m2;
                if t == horizon {
                    terms[PROGRESS * n + k] = -w.progress * (projection.arc_m - ctx.path_start.1);
                    let goal = path.goal();
                    let dist = ((xs[k] - goal[0]).powi(2) + (ys[k] - goal[1]).powi(2)).sqrt();
                    terms[TERMINAL * n + k] = w.terminal * dist;
                }
            }
        }
    }
    let terms = &chunk.terms;
    for k in 0..n {
        let total: f32 = (0..NUM_TERMS).map(|term| terms[term * n + k]).sum();
        let feasible = chunk.feasible[k] && !scratch.lethal[k] && total.is_finite();
        chunk.feasible[k] = feasible;
        chunk.cost[k] = if feasible { total } else { f32::INFINITY };
    }
}

#[multiversion::multiversion(targets(
    "x86_64+avx512f+avx512bw+avx512vl+avx2+fma",
    "x86_64+avx2+fma"
))]
fn sin_cos_pass(yaws: &[f32], sin: &mut [f32], cos: &mut [f32]) {
    for ((y, s), c) in yaws.iter().zip(sin.iter_mut()).zip(cos.iter_mut()) {
        (*s, *c) = sin_cos(*y);
    }
}

#[multiversion::multiversion(targets(
    "x86_64+avx512f+avx512bw+avx512vl+avx2+fma",
    "x86_64+avx2+fma"
))]
fn footprint_pass(
    xs: &[f32],
    ys: &[f32],
    sin: &[f32],
    cos: &[f32],
    p: [f32; 2],
    out_x: &mut [f32],
    out_y: &mut [f32],
) {
    for k in 0..xs.len() {
        out_x[k] = xs[k] + cos[k] * p[0] - sin[k] * p[1];
        out_y[k] = ys[k] + sin[k] * p[0] + cos[k] * p[1];
    }
}

struct StepInputs<'a> {
    xs: &'a [f32],
    ys: &'a [f32],
    vxs: &'a [f32],
    disagreement: &'a [f32],
    stable: &'a [f32],
    stable_std: &'a [f32],
    track: &'a [f32],
}

#[derive(Clone, Copy)]
struct StepWeights {
    track: f32,
    stable: f32,
    stable_std: f32,
    speed: f32,
    target_speed_mps: f32,
    disagreement: f32,
    reject: f32,
}

#[multiversion::multiversion(targets(
    "x86_64+avx512f+avx512bw+avx512vl+avx2+fma",
    "x86_64+avx2+fma"
))]
fn state_terms_pass<'a>(
    inputs: StepInputs<'a>,
    w: StepWeights,
    terms: &mut [f32],
    feasible: &mut [bool],
) {
    let n = inputs.xs.len();
    let (head, tail) = terms.split_at_mut(DISAGREEMENT * n);
    let (track_row, rest) = head[TRACK * n..].split_at_mut(n);
    let (stable_row, rest) = rest.split_at_mut(n);
    let speed_row = &mut rest[(SPEED - STABLE - 1) * n..][..n];
    let disagreement_row = &mut tail[..n];
    for k in 0..n {
        track_row[k] += w.track * inputs.track[k];
        stable_row[k] += w.stable * (inputs.stable[k] + w.stable_std * inputs.stable_std[k]);
        let dv = inputs.vxs[k] - w.target_speed_mps;
        speed_row[k] += w.speed * dv * dv;
        let d = inputs.disagreement[k];
        disagreement_row[k] += w.disagreement * d;
        // `d <= reject` is false for NaN too; a non-finite pose is infeasible.
        let ok = d <= w.reject
            && inputs.xs[k].is_finite()
            && inputs.ys[k].is_finite()
            && inputs.vxs[k].is_finite();
        feasible[k] &= ok;
    }
}
