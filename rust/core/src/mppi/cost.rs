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
//! costmap gathers, term updates, path tracking) inside one multiversioned kernel
//! per chunk, so every pass vectorises (gathers included) without a call per step.

use super::{
    ChunkBuffers, DISAGREEMENT, NUM_TERMS, PATH, PROGRESS, SPEED, STABLE, TERMINAL, TRACK,
};
use crate::costmap::{self, Costmap, LayerAccumulators, Sampler};
use crate::dynamics::{STATE_DIM, VX, X, Y, YAW};
use crate::fastmath::{fma, sin_cos};
use crate::mppi::config::{ControllerConfig, Mode};
use crate::mppi::path::{ReferencePath, TrackWindow};

/// A vector refinement pass of the path tracker runs while at least one sample in
/// this many is still walking; fewer finish in scalar code.
const REFINE_FRACTION: usize = 16;
/// At most this many refinement passes per step (a walk over many segments at
/// once, e.g. at huge coordinates, finishes in scalar code).
const MAX_REFINE_PASSES: usize = 16;

pub(super) struct CostContext<'a> {
    pub config: &'a ControllerConfig,
    pub costmap: &'a Costmap,
    pub path: Option<&'a ReferencePath>,
    /// The current state's projection on the path: (segment, arc length).
    pub path_start: (usize, f32),
    /// The map layers pre-weighted into one plane, when the running cost reads that.
    pub combined: Option<&'a CombinedMap>,
    /// Whether the model has a disagreement; without one the chunks' rows are all
    /// zero and go unread.
    pub disagreement: bool,
}

/// The map layers the running cost reads, pre-weighted into one plane per cell,
/// `w_stable * (stable + k * stable_std) + w_track * track` (`Costmap::combine_into`):
/// bilinear sampling is linear, so one sample of it is the sum of those terms (up to
/// rounding) for half or a third of the gathers, the costliest part of the cost
/// pass. The per-term breakdown is recovered afterwards from the separate layers,
/// for the samples with positive weight only (`split_map_terms`). Not used with a
/// lethal `track` level (that needs `track` alone) or when one layer is read.
#[derive(Debug, Default)]
pub(super) struct CombinedMap {
    plane: Vec<f32>,
    outside: f32,
    /// Whether the cost reads `plane`, as last decided; None after `invalidate`.
    used: Option<bool>,
}

impl CombinedMap {
    /// Marks the plane stale: the map or the weights changed.
    pub fn invalidate(&mut self) {
        self.used = None;
    }

    /// The plane for `map` under `config` (rebuilt if stale), or None when the
    /// running cost should read the layers themselves.
    pub fn get(&mut self, map: &Costmap, config: &ControllerConfig) -> Option<&Self> {
        if self.used.is_none() {
            self.used = Some(self.rebuild(map, config));
        }
        (self.used == Some(true)).then_some(&*self)
    }

    /// Rebuilds for `map` under `config`; false (and nothing built) when the running
    /// cost should read the layers themselves.
    fn rebuild(&mut self, map: &Costmap, config: &ControllerConfig) -> bool {
        let w = &config.weights;
        let Some(layers) = map_layers(map, config) else {
            return false;
        };
        let used = [layers.stable, layers.stable_std, layers.track];
        if w.track_lethal.is_some() || used.iter().filter(|u| **u).count() < 2 {
            return false;
        }
        let mut coefficients = [0.0; costmap::NUM_LAYERS];
        coefficients[costmap::STABLE] = if layers.stable { w.stable } else { 0.0 };
        coefficients[costmap::STABLE_STD] = if layers.stable_std {
            w.stable * w.stable_std
        } else {
            0.0
        };
        coefficients[costmap::TRACK] = if layers.track { w.track } else { 0.0 };
        self.outside = map.combine_into(coefficients, &mut self.plane);
        true
    }
}

/// Per-chunk scratch of the cost passes, `n` values each.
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
    distance_sq: Vec<f32>,
    unresolved: Vec<bool>,
    arc: Vec<f32>,
    window: TrackWindow,
    /// `split_map_terms`' rows, one value per step of one sample.
    split_rows: [Vec<f32>; 10],
    split_lethal: Vec<bool>,
}

impl CostScratch {
    pub fn new(n: usize, horizon: usize) -> Self {
        Self {
            sin: vec![0.0; n],
            cos: vec![0.0; n],
            point_x: vec![0.0; n],
            point_y: vec![0.0; n],
            stable: vec![0.0; n],
            stable_std: vec![0.0; n],
            track: vec![0.0; n],
            lethal: vec![false; n],
            distance_sq: vec![0.0; n],
            unresolved: vec![false; n],
            arc: vec![0.0; n],
            window: TrackWindow::new(n),
            split_rows: std::array::from_fn(|_| vec![0.0; horizon]),
            split_lethal: vec![false; horizon],
        }
    }
}

/// Which costmap layers the running cost reads. A layer is skipped when its term
/// is exactly zero: an absent layer reads 0 everywhere, and a zero weight times a
/// (finite) sample adds nothing. `track` is kept whenever a lethal level is set.
#[derive(Clone, Copy)]
struct Layers {
    stable: bool,
    stable_std: bool,
    track: bool,
}

/// The layers the running cost reads from `map`, None when it reads none.
fn map_layers(map: &Costmap, config: &ControllerConfig) -> Option<Layers> {
    let w = &config.weights;
    let use_map = !map.is_empty() && (w.track > 0.0 || w.stable > 0.0 || w.track_lethal.is_some());
    use_map.then(|| Layers {
        stable: map.has_layer(costmap::STABLE) && w.stable != 0.0,
        stable_std: map.has_layer(costmap::STABLE_STD) && w.stable != 0.0 && w.stable_std != 0.0,
        track: (map.has_layer(costmap::TRACK) && w.track != 0.0) || w.track_lethal.is_some(),
    })
}

#[derive(Clone, Copy)]
struct Settings {
    layers: Option<Layers>,
    weights: StepWeights,
    lethal_at: f32,
}

pub(super) fn evaluate_chunk(ctx: &CostContext<'_>, chunk: &mut ChunkBuffers) {
    let n = chunk.num_samples;
    let cfg = ctx.config;
    let w = &cfg.weights;
    let disagreement_weight = match cfg.mode {
        Mode::Explore => -w.disagreement,
        Mode::Deploy => w.disagreement,
    };
    let reject = match cfg.mode {
        Mode::Deploy => w.disagreement_reject.unwrap_or(f32::INFINITY),
        Mode::Explore => f32::INFINITY,
    };
    let layers = map_layers(ctx.costmap, cfg);
    let use_map = layers.is_some();
    let inv_points = 1.0 / cfg.footprint_m.len() as f32;
    let combined = ctx.combined.is_some();
    let settings = Settings {
        // The combined plane is read as the `stable` layer, already weighted.
        layers: if combined {
            Some(Layers {
                stable: true,
                stable_std: false,
                track: false,
            })
        } else {
            layers
        },
        weights: StepWeights {
            track: if use_map && !combined {
                w.track * inv_points
            } else {
                0.0
            },
            stable: match (use_map, combined) {
                (true, true) => inv_points,
                (true, false) => w.stable * inv_points,
                (false, _) => 0.0,
            },
            stable_std: if combined { 0.0 } else { w.stable_std },
            speed: w.speed,
            target_speed_mps: w.target_speed_mps,
            disagreement: disagreement_weight,
            reject,
        },
        lethal_at: w.track_lethal.unwrap_or(f32::INFINITY),
    };
    // CONTROL and NOISE were written by the sampling pass.
    for term in [TRACK, STABLE, SPEED, DISAGREEMENT, PATH, PROGRESS, TERMINAL] {
        chunk.terms[term * n..(term + 1) * n].fill(0.0);
    }
    chunk.feasible.fill(true);
    chunk.path_segment.fill(ctx.path_start.0 as u32);
    let scratch = &mut chunk.cost_scratch;
    scratch.lethal.fill(false);
    // Skipped layers read as zeros.
    scratch.stable.fill(0.0);
    scratch.stable_std.fill(0.0);
    scratch.track.fill(0.0);
    cost_kernel(ctx, &settings, chunk);
    let scratch = &chunk.cost_scratch;
    let terms = &chunk.terms;
    for k in 0..n {
        let total: f32 = (0..NUM_TERMS).map(|term| terms[term * n + k]).sum();
        let feasible = chunk.feasible[k] && !scratch.lethal[k] && total.is_finite();
        chunk.feasible[k] = feasible;
        chunk.cost[k] = if feasible { total } else { f32::INFINITY };
    }
}

crate::simd::multiversion! {
/// All steps of one chunk: per step, separate passes over the samples (heading
/// trigonometry, footprint points, costmap gathers, state terms, path tracking),
/// each a straight loop that vectorises; one multiversioned call per chunk.
fn cost_kernel<'a>(ctx: &CostContext<'a>, settings: &Settings, chunk: &mut ChunkBuffers) {
    let n = chunk.num_samples;
    let horizon = chunk.horizon_steps;
    let cfg = ctx.config;
    let w = &cfg.weights;
    let sampler = settings.layers.and_then(|layers| {
        let sampler = match ctx.combined {
            Some(c) => ctx.costmap.sampler_over(&c.plane, c.outside),
            None => ctx.costmap.sampler(),
        };
        sampler.map(|s| (s, layers))
    });
    let scratch = &mut chunk.cost_scratch;
    if let Some(path) = ctx.path {
        path.fill_window(ctx.path_start.0 as u32, &mut scratch.window);
    }
    for t in 1..=horizon {
        let state = &chunk.states[t * STATE_DIM * n..][..STATE_DIM * n];
        let (xs, ys, yaws, vxs) = (
            &state[X * n..][..n],
            &state[Y * n..][..n],
            &state[YAW * n..][..n],
            &state[VX * n..][..n],
        );
        if let Some((map, layers)) = &sampler {
            let mut acc = LayerAccumulators {
                stable: &mut scratch.stable,
                stable_std: &mut scratch.stable_std,
                track: &mut scratch.track,
                lethal: &mut scratch.lethal,
            };
            footprint_samples(
                map,
                *layers,
                &cfg.footprint_m,
                Poses { xs, ys, yaws },
                Rows {
                    sin: &mut scratch.sin,
                    cos: &mut scratch.cos,
                    x: &mut scratch.point_x,
                    y: &mut scratch.point_y,
                },
                &mut acc,
                settings.lethal_at,
            );
        }
        let inputs = StepInputs {
            xs,
            ys,
            vxs,
            disagreement: &chunk.disagreement[(t - 1) * n..][..n],
            stable: &scratch.stable,
            stable_std: &scratch.stable_std,
            track: &scratch.track,
        };
        let terms = &mut chunk.terms;
        let (w_step, feasible) = (settings.weights, &mut chunk.feasible);
        // The combined plane leaves the track and stable_std terms at weight 0.
        let layered = w_step.track != 0.0 || w_step.stable_std != 0.0;
        match (ctx.disagreement, layered) {
            (true, true) => state_terms_pass::<true, true>(inputs, w_step, terms, feasible),
            (true, false) => state_terms_pass::<true, false>(inputs, w_step, terms, feasible),
            (false, true) => state_terms_pass::<false, true>(inputs, w_step, terms, feasible),
            (false, false) => state_terms_pass::<false, false>(inputs, w_step, terms, feasible),
        }
        if let Some(path) = ctx.path {
            let hints = &mut chunk.path_segment[..n];
            let distance_sq = &mut scratch.distance_sq[..n];
            let unresolved = &mut scratch.unresolved[..n];
            let window = &mut scratch.window;
            let mut open = path.track_batch(xs, ys, hints, window, distance_sq, unresolved);
            // Walks across several segments (dense paths) go on in vector passes
            // while enough samples need them, the last few in scalar code.
            let mut passes = 0;
            while open > 0 && open as usize * REFINE_FRACTION >= n && passes < MAX_REFINE_PASSES {
                open = path.refine_batch(xs, ys, hints, window, distance_sq, unresolved);
                passes += 1;
            }
            if open > 0 {
                for k in 0..n {
                    if unresolved[k] {
                        let projection = path.track(hints[k] as usize, xs[k], ys[k]);
                        hints[k] = projection.segment as u32;
                        path.set_window(k, projection.segment, window);
                        distance_sq[k] = projection.distance_sq_m2;
                    }
                }
            }
            let path_row = &mut terms[PATH * n..][..n];
            for k in 0..n {
                path_row[k] += w.path * distance_sq[k];
            }
            if t == horizon {
                let arc = &mut scratch.arc[..n];
                path.arc_batch(xs, ys, hints, arc);
                let goal = path.goal();
                let (head, tail) = terms.split_at_mut(TERMINAL * n);
                let progress_row = &mut head[PROGRESS * n..][..n];
                let terminal_row = &mut tail[..n];
                for k in 0..n {
                    progress_row[k] = -w.progress * (arc[k] - ctx.path_start.1);
                    let dist = ((xs[k] - goal[0]).powi(2) + (ys[k] - goal[1]).powi(2)).sqrt();
                    terminal_row[k] = w.terminal * dist;
                }
            }
        }
    }
}
}

crate::simd::multiversion! {
/// After a cost pass over the combined plane (whose total sits in the `stable`
/// row): writes the exact `track` and `stable` terms of the samples with weight
/// above `min_weight` into their rows, from the separate layers, for the per-term
/// breakdown. A sample below it (the caller passes 2^-40 of the largest weight)
/// keeps its whole map term under `stable`: the breakdown moves at most that
/// fraction of its own weight from `track` to `stable`. Few samples pass, so each is
/// done alone, its steps as the vector lanes; the passes and operations are those
/// of the layered cost kernel, so each term has the bits that kernel gives.
pub(super) fn split_map_terms<'a>(
    ctx: &CostContext<'a>,
    chunk: &mut ChunkBuffers,
    weights: &[f32],
    min_weight: f32,
) {
    let (n, horizon) = (chunk.num_samples, chunk.horizon_steps);
    let cfg = ctx.config;
    let w = &cfg.weights;
    let (Some(layers), Some(map)) = (map_layers(ctx.costmap, cfg), ctx.costmap.sampler()) else {
        return;
    };
    let inv_points = 1.0 / cfg.footprint_m.len() as f32;
    let (track_weight, stable_weight) = (w.track * inv_points, w.stable * inv_points);
    let rows = &mut chunk.cost_scratch.split_rows;
    let [xs, ys, yaws, sin, cos, px, py, stable, stable_std, track] =
        rows.each_mut().map(|row| &mut row[..horizon]);
    let lethal = &mut chunk.cost_scratch.split_lethal[..horizon];
    for k in (0..n).filter(|&k| weights[k] > min_weight) {
        for t in 0..horizon {
            let state = &chunk.states[(t + 1) * STATE_DIM * n..][..STATE_DIM * n];
            (xs[t], ys[t], yaws[t]) = (state[X * n + k], state[Y * n + k], state[YAW * n + k]);
        }
        let mut acc = LayerAccumulators {
            stable,
            stable_std,
            track,
            lethal,
        };
        footprint_samples(
            &map,
            layers,
            &cfg.footprint_m,
            Poses { xs, ys, yaws },
            Rows {
                sin,
                cos,
                x: px,
                y: py,
            },
            &mut acc,
            f32::INFINITY,
        );
        // Summed over the steps in order, as the kernel's rows are.
        let (mut track_term, mut stable_term) = (0.0f32, 0.0f32);
        for t in 0..horizon {
            track_term += track_weight * acc.track[t];
            stable_term += stable_weight * (acc.stable[t] + w.stable_std * acc.stable_std[t]);
        }
        chunk.terms[TRACK * n + k] = track_term;
        chunk.terms[STABLE * n + k] = stable_term;
    }
}
}

/// Poses of a batch at one step: `(xs[k], ys[k])` and heading `yaws[k]`.
struct Poses<'a> {
    xs: &'a [f32],
    ys: &'a [f32],
    yaws: &'a [f32],
}

/// Scratch rows of `footprint_samples`, as long as the batch.
struct Rows<'a> {
    sin: &'a mut [f32],
    cos: &'a mut [f32],
    x: &'a mut [f32],
    y: &'a mut [f32],
}

/// The map samples of one step for a batch, shared by the cost kernel and
/// `split_map_terms` so that both give the same bits: heading trigonometry, then for
/// each footprint point in order its position and the `layers` read there, summed
/// into `acc` (whose used rows start from zero; unused rows are left as they are).
#[inline(always)]
fn footprint_samples(
    map: &Sampler<'_>,
    layers: Layers,
    footprint: &[[f32; 2]],
    poses: Poses<'_>,
    rows: Rows<'_>,
    acc: &mut LayerAccumulators<'_>,
    lethal_at: f32,
) {
    let Poses { xs, ys, yaws } = poses;
    let Rows { sin, cos, x, y } = rows;
    sin_cos_pass(yaws, sin, cos);
    for (row, used) in [
        (&mut *acc.stable, layers.stable),
        (&mut *acc.stable_std, layers.stable_std),
        (&mut *acc.track, layers.track),
    ] {
        if used {
            row.fill(0.0);
        }
    }
    for p in footprint {
        footprint_pass(xs, ys, sin, cos, *p, x, y);
        accumulate_layers(map, layers, x, y, acc, lethal_at);
    }
}

/// The costmap pass of one footprint point, specialised on the layers it reads.
#[inline(always)]
fn accumulate_layers(
    map: &Sampler<'_>,
    layers: Layers,
    xs: &[f32],
    ys: &[f32],
    acc: &mut LayerAccumulators<'_>,
    lethal_at: f32,
) {
    match (layers.stable, layers.stable_std, layers.track) {
        (true, false, true) => map.accumulate::<true, false, true>(xs, ys, acc, lethal_at),
        (true, true, true) => map.accumulate::<true, true, true>(xs, ys, acc, lethal_at),
        (true, false, false) => map.accumulate::<true, false, false>(xs, ys, acc, lethal_at),
        (true, true, false) => map.accumulate::<true, true, false>(xs, ys, acc, lethal_at),
        (false, false, true) => map.accumulate::<false, false, true>(xs, ys, acc, lethal_at),
        (false, true, true) => map.accumulate::<false, true, true>(xs, ys, acc, lethal_at),
        (false, true, false) => map.accumulate::<false, true, false>(xs, ys, acc, lethal_at),
        (false, false, false) => {}
    }
}

#[inline(always)]
fn sin_cos_pass(yaws: &[f32], sin: &mut [f32], cos: &mut [f32]) {
    for ((y, s), c) in yaws.iter().zip(sin.iter_mut()).zip(cos.iter_mut()) {
        (*s, *c) = sin_cos(*y);
    }
}

#[inline(always)]
fn footprint_pass(
    xs: &[f32],
    ys: &[f32],
    sin: &[f32],
    cos: &[f32],
    p: [f32; 2],
    out_x: &mut [f32],
    out_y: &mut [f32],
) {
    let n = xs.len();
    let (ys, sin, cos) = (&ys[..n], &sin[..n], &cos[..n]);
    let (out_x, out_y) = (&mut out_x[..n], &mut out_y[..n]);
    for k in 0..n {
        out_x[k] = fma(cos[k], p[0], fma(-sin[k], p[1], xs[k]));
        out_y[k] = fma(sin[k], p[0], fma(cos[k], p[1], ys[k]));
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

/// The state terms of one step. Each flag says terms can be nonzero: `D` the
/// model has a disagreement (else `d = 0`: its rows are all zero), `L` the track
/// or `stable_std` term has a weight (else the cost reads the combined plane). A
/// term that cannot be nonzero adds `+-0` to a row that starts at `+0` and so
/// never changes it: its row (and the layer it reads) is left alone, with the
/// same bits.
#[inline(always)]
fn state_terms_pass<const D: bool, const L: bool>(
    inputs: StepInputs<'_>,
    w: StepWeights,
    terms: &mut [f32],
    feasible: &mut [bool],
) {
    let n = inputs.xs.len();
    let (xs, ys, vxs) = (inputs.xs, &inputs.ys[..n], &inputs.vxs[..n]);
    let disagreement = &inputs.disagreement[..n];
    let (stable, stable_std) = (&inputs.stable[..n], &inputs.stable_std[..n]);
    let track = &inputs.track[..n];
    let feasible = &mut feasible[..n];
    let (head, tail) = terms.split_at_mut(DISAGREEMENT * n);
    let (track_row, rest) = head[TRACK * n..].split_at_mut(n);
    let (stable_row, rest) = rest.split_at_mut(n);
    let speed_row = &mut rest[(SPEED - STABLE - 1) * n..][..n];
    let disagreement_row = &mut tail[..n];
    for k in 0..n {
        if L {
            track_row[k] += w.track * track[k];
        }
        let risk = if L {
            stable[k] + w.stable_std * stable_std[k]
        } else {
            stable[k]
        };
        stable_row[k] += w.stable * risk;
        let dv = vxs[k] - w.target_speed_mps;
        speed_row[k] += w.speed * dv * dv;
        let d = if D { disagreement[k] } else { 0.0 };
        if D {
            disagreement_row[k] += w.disagreement * d;
        }
        // `d <= reject` is false for NaN too; a non-finite pose is infeasible.
        let ok = d <= w.reject && xs[k].is_finite() && ys[k].is_finite() && vxs[k].is_finite();
        feasible[k] &= ok;
    }
}

#[cfg(test)]
mod tests {
    use std::sync::Arc;

    use crate::costmap::{self, Costmap};
    use crate::dynamics::{KinematicBicycle, STATE_DIM, VX, X, Y, YAW};
    use crate::fastmath::{fma, sin_cos};
    use crate::mppi::config::WHEEL_FOOTPRINT_M;
    use crate::mppi::{Controller, ControllerConfig, ReferencePath, CHUNK_SAMPLES};

    fn test_map() -> Costmap {
        let (rows, cols) = (60, 80);
        let stable: Vec<f32> = (0..rows * cols)
            .map(|c| ((c * 7919) % 101) as f32 / 100.0)
            .collect();
        let std: Vec<f32> = (0..rows * cols)
            .map(|c| ((c * 104_729) % 13) as f32 / 50.0)
            .collect();
        let track: Vec<f32> = (0..rows * cols)
            .map(|c| {
                if (c % cols) > 50 && (c / cols) % 20 < 4 {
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
            0.25,
            [-5.0, -7.5],
            1.0,
        )
        .unwrap()
    }

    fn controller(threads: usize, footprint: &[[f32; 2]]) -> Controller {
        controller_with(threads, footprint, None)
    }

    /// `track_lethal`: Some reads the layers themselves, None the combined plane.
    fn controller_with(
        threads: usize,
        footprint: &[[f32; 2]],
        track_lethal: Option<f32>,
    ) -> Controller {
        let mut config = ControllerConfig {
            num_samples: 3 * CHUNK_SAMPLES + 37,
            horizon_steps: 40,
            num_threads: Some(threads),
            footprint_m: footprint.to_vec(),
            pure_noise_fraction: 0.05,
            ..ControllerConfig::default()
        };
        config.weights.stable_std = 0.5;
        config.weights.control = [0.1, 0.01];
        config.weights.noise = 0.2;
        config.weights.terminal = 0.3;
        config.weights.track_lethal = track_lethal;
        let model = Arc::new(KinematicBicycle::new(2.7, 0.6, 0.5).unwrap());
        let mut ctrl = Controller::new(model, config).unwrap();
        ctrl.set_costmap(test_map());
        let points: Vec<[f32; 2]> = (0..120)
            .map(|i| {
                let a = i as f32 * 0.03;
                [12.0 * a.sin() - 2.0, 6.0 - 6.0 * a.cos()]
            })
            .collect();
        ctrl.set_reference_path(Some(ReferencePath::new(&points).unwrap()));
        ctrl
    }

    /// The combined plane follows the map: after an in-place `assign` the
    /// controller scores exactly as a fresh one given the new map.
    #[test]
    fn combined_plane_is_rebuilt_when_the_map_changes() {
        let state = [0.0f32, 0.0, 0.1, 4.0, 0.0, 0.0];
        let map = test_map();
        let (rows, cols) = (map.rows(), map.cols());
        let stable: Vec<f32> = map.layer(costmap::STABLE).iter().map(|v| 1.0 - v).collect();
        let track = map.layer(costmap::TRACK);
        let layers = [("stable", &stable[..]), ("track", &track[..])];
        let mut reused = controller(1, &[[1.35, 0.0]]);
        reused.command(&state).unwrap();
        reused.reset();
        let origin = map.origin_m();
        reused
            .costmap_mut()
            .assign(&layers, rows, cols, map.resolution_m(), origin, 1.0)
            .unwrap();
        let mut fresh = controller(1, &[[1.35, 0.0]]);
        fresh.set_costmap(
            Costmap::new(&layers, rows, cols, map.resolution_m(), origin, 1.0).unwrap(),
        );
        // Both start from iteration 0 with no history: same noise, same scores.
        let (a, b) = (
            reused.command(&state).unwrap(),
            fresh.command(&state).unwrap(),
        );
        assert_eq!(a.command.map(f32::to_bits), b.command.map(f32::to_bits));
        let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(reused.costs()), bits(fresh.costs()));
    }

    /// Commands, costs and weights are bit-identical for 1 and 2 threads.
    #[test]
    fn commands_do_not_depend_on_the_thread_count() {
        for footprint in [&[[1.35f32, 0.0]][..], &WHEEL_FOOTPRINT_M[..]] {
            let (mut one, mut two) = (controller(1, footprint), controller(2, footprint));
            let mut state = [0.0f32, 0.0, 0.1, 4.0, 0.0, 0.0];
            for _ in 0..4 {
                let (a, b) = (one.command(&state).unwrap(), two.command(&state).unwrap());
                assert_eq!(a.command.map(f32::to_bits), b.command.map(f32::to_bits));
                assert_eq!(
                    a.term_costs.map(f32::to_bits),
                    b.term_costs.map(f32::to_bits)
                );
                let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
                assert_eq!(bits(one.costs()), bits(two.costs()));
                assert_eq!(bits(one.weights()), bits(two.weights()));
                state = a.optimal_trajectory[1];
            }
        }
    }

    /// Every CPU path (`simd`) gives the portable path's commands, costs and
    /// weights bit for bit (sampling, rollout, cost and update kernels all run the
    /// same operations in the same order), on the layers and on the combined plane,
    /// and for 2 threads as for 1.
    #[test]
    fn commands_agree_across_cpu_paths() {
        use crate::simd::{supported_paths, with_path, Path};
        let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        for (footprint, lethal) in [
            (&WHEEL_FOOTPRINT_M[..], None),
            (&[[1.35f32, 0.0]][..], Some(1e9f32)),
        ] {
            let run = |path: Path, threads: usize| {
                with_path(path, || {
                    let mut ctrl = controller_with(threads, footprint, lethal);
                    let mut state = [0.0f32, 0.0, 0.1, 4.0, 0.0, 0.0];
                    let mut out = Vec::new();
                    for _ in 0..3 {
                        let info = ctrl.command(&state).unwrap();
                        out.push((
                            info.command.map(f32::to_bits),
                            info.term_costs.map(f32::to_bits),
                            bits(ctrl.costs()),
                            bits(ctrl.weights()),
                        ));
                        state = info.optimal_trajectory[1];
                    }
                    out
                })
                .expect("supported path")
            };
            let want = run(Path::Portable, 1);
            for path in supported_paths() {
                for threads in [1, 2] {
                    assert!(run(path, threads) == want, "{path}, {threads} threads");
                }
            }
        }
    }

    /// The fused cost kernel against a per-sample scalar reference of the terms
    /// documented at the top of this module (per-point `Costmap::sample`, scalar
    /// `ReferencePath::track`), rebuilt from the sampled rollouts: bit for bit when
    /// the kernel reads the layers (a lethal level set, never reached), to rounding
    /// when it reads the combined plane. Either way the reported `track` and
    /// `stable` terms are the weighted means of the reference's.
    #[test]
    fn cost_kernel_matches_scalar_reference() {
        let cases = [
            (&[[1.35f32, 0.0]][..], Some(1e9f32)),
            (&WHEEL_FOOTPRINT_M[..], Some(1e9)),
            (&[[1.35f32, 0.0]][..], None),
            (&WHEEL_FOOTPRINT_M[..], None),
        ];
        for (footprint, lethal) in cases {
            let mut ctrl = controller_with(1, footprint, lethal);
            let state = [0.5f32, -0.2, 0.05, 5.0, 0.0, 0.0];
            let first = ctrl.command(&state).unwrap();
            // The second command samples around the warm-started first result.
            let mut nominal = first.optimal_controls.clone();
            nominal.rotate_left(1);
            let h = nominal.len();
            nominal[h - 1] = nominal[h - 2];
            let info = ctrl.command(&state).unwrap();
            let (mut track_mean, mut stable_mean) = (0.0f64, 0.0f64);
            let cfg = ctrl.config().clone();
            let w = &cfg.weights;
            let horizon = cfg.horizon_steps;
            let (m, states, controls) = ctrl.sampled_rollouts(cfg.num_samples);
            let map = ctrl.costmap().clone();
            let path = ctrl.reference_path().unwrap().clone();
            let start = path.project(state[0], state[1]);
            let inv_points = 1.0 / footprint.len() as f32;
            let inv_var = cfg.noise_std.map(|s| 1.0 / (s * s));
            let mut feasible = 0;
            for k in 0..m {
                let s = |t: usize, i: usize| states[(k * (horizon + 1) + t) * STATE_DIM + i];
                let v = |t: usize, a: usize| controls[(k * horizon + t) * 2 + a];
                let mut terms = [0.0f32; 9];
                for (t, base) in nominal.iter().enumerate() {
                    let (v0, v1) = (v(t, 0), v(t, 1));
                    terms[3] += 0.5 * (w.control[0] * v0 * v0 + w.control[1] * v1 * v1);
                    let (e0, e1) = (v0 - base[0], v1 - base[1]);
                    terms[4] += w.noise * (base[0] * inv_var[0] * e0 + base[1] * inv_var[1] * e1);
                }
                let mut projection = path.track(start.segment, s(0, X), s(0, Y));
                let mut hint = start.segment;
                let mut ok = true;
                for t in 1..=horizon {
                    let (x, y, yaw, vx) = (s(t, X), s(t, Y), s(t, YAW), s(t, VX));
                    let (sn, cs) = sin_cos(yaw);
                    let (mut stable, mut std, mut track) = (0.0f32, 0.0f32, 0.0f32);
                    for p in footprint {
                        // The footprint point with the kernel's fused multiply-adds.
                        let px = fma(cs, p[0], fma(-sn, p[1], x));
                        let py = fma(sn, p[0], fma(cs, p[1], y));
                        let at = map.sample(px, py);
                        stable += at[costmap::STABLE];
                        std += at[costmap::STABLE_STD];
                        track += at[costmap::TRACK];
                    }
                    terms[0] += w.track * inv_points * track;
                    terms[1] += w.stable * inv_points * (stable + w.stable_std * std);
                    let dv = vx - w.target_speed_mps;
                    terms[2] += w.speed * dv * dv;
                    projection = path.track(hint, x, y);
                    hint = projection.segment;
                    terms[6] += w.path * projection.distance_sq_m2;
                    ok &= x.is_finite() && y.is_finite() && vx.is_finite();
                }
                terms[7] = -w.progress * (projection.arc_m - start.arc_m);
                let goal = path.goal();
                let (xe, ye) = (s(horizon, X), s(horizon, Y));
                terms[8] = w.terminal * ((xe - goal[0]).powi(2) + (ye - goal[1]).powi(2)).sqrt();
                let total: f32 = terms.iter().sum();
                let want = if ok && total.is_finite() {
                    total
                } else {
                    f32::INFINITY
                };
                let got = ctrl.costs()[k];
                if lethal.is_some() {
                    assert_eq!(got.to_bits(), want.to_bits(), "sample {k}: {got} vs {want}");
                } else {
                    let scale: f32 = terms.iter().map(|t| t.abs()).sum();
                    assert!(
                        (got - want).abs() <= 1e-5 * scale,
                        "sample {k}: {got} vs {want}"
                    );
                }
                let weight = ctrl.weights()[k] as f64;
                track_mean += weight * terms[0] as f64;
                stable_mean += weight * terms[1] as f64;
                feasible += usize::from(want.is_finite());
            }
            assert!(feasible > m / 2);
            for (got, want) in [
                (info.term_costs[0], track_mean),
                (info.term_costs[1], stable_mean),
            ] {
                assert!(
                    (got as f64 - want).abs() <= 1e-5 * (1.0 + want.abs()),
                    "{got} vs {want}"
                );
            }
        }
    }
}
