//! Model Predictive Path Integral control (Williams et al. 2017/2018), parallel over
//! fixed-size chunks of samples with rayon. Per command: sample perturbed controls,
//! roll them out through the dynamics, score them, and average them with softmin
//! weights (REFERENCE §2).
//!
//! Determinism: noise is a pure function of (seed, iteration, sample, step), chunks
//! have a fixed size, and every reduction runs in chunk order, so commands are
//! bit-identical for any number of threads.

pub mod config;
mod cost;
pub mod path;
mod sampling;
pub mod smoothing;

use std::collections::VecDeque;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Instant;

pub use config::{ControllerConfig, CostWeights, Mode};
pub use path::ReferencePath;

use crate::costmap::Costmap;
use crate::dynamics::{
    Dynamics, RolloutChunk, RolloutStart, ACTION_DIM, STATE_DIM, STEER, VX, YAW,
};
use crate::error::{ensure_finite, Error, Result};
use crate::pool::ForkSafePool;

/// Samples per parallel work item. Fixed (not derived from the thread count) so
/// that results do not depend on the thread count.
pub const CHUNK_SAMPLES: usize = 128;

/// `exp(-104) < 2^-150`: a sample this many temperatures above the best has a
/// weight that rounds to exactly 0 in f32.
const UNDERFLOW: f64 = 104.0;

/// The cost terms, in the order of `CommandInfo::term_costs`.
pub const TERM_NAMES: [&str; 9] = [
    "track",
    "stable",
    "speed",
    "control",
    "noise",
    "disagreement",
    "path",
    "progress",
    "terminal",
];
pub const NUM_TERMS: usize = TERM_NAMES.len();
const TRACK: usize = 0;
const STABLE: usize = 1;
const SPEED: usize = 2;
const CONTROL: usize = 3;
const NOISE: usize = 4;
const DISAGREEMENT: usize = 5;
const PATH: usize = 6;
const PROGRESS: usize = 7;
const TERMINAL: usize = 8;

/// Scratch of one chunk of samples, reused across commands (layouts: dynamics docs).
struct ChunkBuffers {
    num_samples: usize,
    horizon_steps: usize,
    first_sample: usize,
    controls: Vec<f32>,
    states: Vec<f32>,
    disagreement: Vec<f32>,
    /// `(2, n)`: the last applied command, the rate limit's reference at t = 0.
    start_controls: Vec<f32>,
    /// `(NUM_TERMS, n)`.
    terms: Vec<f32>,
    cost: Vec<f32>,
    feasible: Vec<bool>,
    /// Each sample's current segment on the reference path.
    path_segment: Vec<u32>,
    cost_scratch: cost::CostScratch,
    /// `weighted_sums` of the last update.
    weighted: (Vec<f64>, [f64; NUM_TERMS]),
    /// Thread-seconds spent sampling, rolling out and scoring this chunk.
    phase_secs: [f64; 3],
}

impl ChunkBuffers {
    fn new(first_sample: usize, num_samples: usize, horizon_steps: usize) -> Self {
        let n = num_samples;
        Self {
            num_samples: n,
            horizon_steps,
            first_sample,
            controls: vec![0.0; horizon_steps * ACTION_DIM * n],
            states: vec![0.0; (horizon_steps + 1) * STATE_DIM * n],
            disagreement: vec![0.0; horizon_steps * n],
            start_controls: vec![0.0; 2 * n],
            terms: vec![0.0; NUM_TERMS * n],
            cost: vec![0.0; n],
            feasible: vec![true; n],
            path_segment: vec![0; n],
            cost_scratch: cost::CostScratch::new(n, horizon_steps),
            weighted: (Vec::new(), [0.0; NUM_TERMS]),
            phase_secs: [0.0; 3],
        }
    }

    /// Rolls the chunk's controls out. Unless `full`, a kinematic model writes
    /// only the state rows the cost pass reads (see
    /// `KinematicBicycle::rollout_for_controller`).
    fn rollout(
        &mut self,
        dynamics: &dyn Dynamics,
        start: &RolloutStart,
        dt_secs: f32,
        seed: u64,
        iteration: u64,
        full: bool,
    ) {
        // Without a disagreement the rows stay zero from construction, unread by
        // the cost pass: the model gets none to clear (half a megabyte a command
        // at 2048 x 100).
        let disagreement = if dynamics.has_disagreement() {
            &mut self.disagreement[..]
        } else {
            &mut []
        };
        let mut view = RolloutChunk {
            num_samples: self.num_samples,
            horizon_steps: self.horizon_steps,
            first_sample: self.first_sample,
            iteration,
            seed,
            controls: &self.controls,
            states: &mut self.states,
            disagreement,
        };
        match (dynamics.as_kinematic(), full) {
            (Some(model), false) => model.rollout_for_controller(start, dt_secs, &mut view),
            _ => dynamics.rollout(start, dt_secs, &mut view),
        }
    }
}

/// Wall-clock and thread-time figures of one command, in seconds. Sampling, rollout
/// and cost run fused per chunk in parallel, so they are summed thread-seconds.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Timings {
    pub sampling_secs: f64,
    pub rollout_secs: f64,
    pub cost_secs: f64,
    pub update_secs: f64,
    pub total_secs: f64,
}

/// Why a command is not the MPPI update itself. Every fallback but `BestSample`
/// brakes: speed command 0, steering held (a speed command is a set-point, so the
/// vehicle slows at its own rate).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Fallback {
    /// The costmap is older than `ControllerConfig::max_costmap_age_secs`.
    StaleCostmap,
    /// No rollout was feasible (every one touched a lethal cell, was rejected for
    /// disagreement or had a non-finite cost); the nominal sequence is not updated.
    NoFeasibleRollout,
    /// The state projects onto the reference path's end (reached, or passed beside
    /// its last point): nothing is left to follow, so the car stops there instead of
    /// circling back. A one-point path is its own end.
    PathEnd,
    /// The weighted mean of feasible rollouts was itself infeasible (the mean of a
    /// detour left and one right can cross the wall between them): the best
    /// feasible sample's sequence is used instead.
    BestSample,
}

impl Fallback {
    /// The name `CommandInfo.fallback` shows in Python.
    pub fn name(self) -> &'static str {
        match self {
            Fallback::StaleCostmap => "stale_costmap",
            Fallback::NoFeasibleRollout => "no_feasible_rollout",
            Fallback::PathEnd => "path_end",
            Fallback::BestSample => "best_sample",
        }
    }
}

/// A state whose projection lies within this of the path's end has reached it.
const PATH_END_TOLERANCE_M: f32 = 0.05;

/// The largest |yaw| a state may have: beyond it an f32 angle keeps under 3 decimal
/// digits of a turn, and the heading's range reduction loses all precision well
/// before 2^22 pi/2 (a yaw of 1e12 gave a "feasible" trajectory reaching 7e35 m).
pub const MAX_ABS_YAW_RAD: f32 = 1.0e4;

/// Everything one `command` call produced.
#[derive(Debug, Clone, PartialEq)]
pub struct CommandInfo {
    pub iteration: u64,
    /// `[steer_rad, speed_cmd_mps]` actually to apply.
    pub command: [f32; ACTION_DIM],
    /// False when no rollout was feasible; `command` is then the safe fallback
    /// (hold steering, speed command 0) and the nominal sequence is not updated.
    pub feasible: bool,
    /// Set when `command` is a fallback rather than the MPPI update.
    pub fallback: Option<Fallback>,
    /// Arc length left along the reference path from the state's projection (None
    /// without a path).
    pub path_remaining_m: Option<f32>,
    pub num_feasible: usize,
    /// `(horizon, 2)`: the updated (smoothed, clamped) control sequence.
    pub optimal_controls: Vec<[f32; ACTION_DIM]>,
    /// `(horizon + 1, 6)`: its predicted trajectory, from the current state.
    pub optimal_trajectory: Vec<[f32; STATE_DIM]>,
    /// `(horizon,)`: the model's disagreement along it (zeros without an ensemble).
    pub optimal_disagreement: Vec<f32>,
    pub effective_sample_size: f32,
    pub min_cost: f32,
    /// Mean over feasible samples.
    pub mean_cost: f32,
    /// `-lambda log(eta / K) + rho`.
    pub free_energy: f32,
    /// Weighted (by the MPPI weights) mean of each term, in `TERM_NAMES` order.
    /// When the cost reads the combined map plane (`cost::CombinedMap`), samples
    /// below 2^-40 of the largest weight count their whole map term as `stable`.
    pub term_costs: [f32; NUM_TERMS],
    pub timings: Timings,
}

pub struct Controller {
    config: ControllerConfig,
    dynamics: Arc<dyn Dynamics>,
    costmap: Costmap,
    path: Option<ReferencePath>,
    /// `(horizon, 2)` nominal sequence U; None before the first command.
    nominal: Option<Vec<[f32; ACTION_DIM]>>,
    iteration: u64,
    last_command: [f32; ACTION_DIM],
    /// Past (state, command) pairs, oldest first, for history models and smoothing.
    history: VecDeque<([f32; STATE_DIM], [f32; ACTION_DIM])>,
    /// What the last command's rollouts started from (`sampled_rollouts`).
    last_start: Option<RolloutStart>,
    chunks: Vec<ChunkBuffers>,
    /// The running cost's layers as one plane, rebuilt when the map changes.
    combined_map: cost::CombinedMap,
    costs: Vec<f32>,
    weights: Vec<f32>,
    optimal: ChunkBuffers,
    /// Rebuilt in a forked child, which inherits no worker threads (`crate::pool`).
    pool: ForkSafePool,
    /// `iteration` when the costmap was last set: its age is counted in commands.
    costmap_iteration: u64,
}

impl Controller {
    pub fn new(dynamics: Arc<dyn Dynamics>, config: ControllerConfig) -> Result<Self> {
        config.validate()?;
        let num_threads = config.resolved_num_threads()?;
        let k = config.num_samples;
        let horizon = config.horizon_steps;
        let chunks = (0..k)
            .step_by(CHUNK_SAMPLES)
            .map(|first| ChunkBuffers::new(first, CHUNK_SAMPLES.min(k - first), horizon))
            .collect();
        Ok(Self {
            dynamics,
            costmap: Costmap::default(),
            path: None,
            nominal: None,
            iteration: 0,
            last_command: [0.0; ACTION_DIM],
            history: VecDeque::new(),
            last_start: None,
            chunks,
            combined_map: cost::CombinedMap::default(),
            costs: vec![0.0; k],
            weights: vec![0.0; k],
            optimal: ChunkBuffers::new(0, 1, horizon),
            pool: ForkSafePool::new("safenav-mppi", num_threads)?,
            costmap_iteration: 0,
            config,
        })
    }

    pub fn config(&self) -> &ControllerConfig {
        &self.config
    }

    pub fn num_threads(&self) -> usize {
        self.pool.num_threads()
    }

    pub fn iteration(&self) -> u64 {
        self.iteration
    }

    pub fn costmap(&self) -> &Costmap {
        &self.costmap
    }

    /// Mutable access so a new map can be assigned in place every cycle (it counts
    /// as a new map for `max_costmap_age_secs`).
    pub fn costmap_mut(&mut self) -> &mut Costmap {
        self.combined_map.invalidate();
        self.costmap_iteration = self.iteration;
        &mut self.costmap
    }

    pub fn set_costmap(&mut self, costmap: Costmap) {
        self.combined_map.invalidate();
        self.costmap_iteration = self.iteration;
        self.costmap = costmap;
    }

    /// Seconds of controller time (commands x `dt_secs`) since the costmap was set.
    /// Controller time rather than wall time, so a simulation run faster or slower
    /// than real time ages its maps the same way.
    pub fn costmap_age_secs(&self) -> f32 {
        (self.iteration - self.costmap_iteration.min(self.iteration)) as f32 * self.config.dt_secs
    }

    pub fn set_reference_path(&mut self, path: Option<ReferencePath>) {
        self.path = path;
    }

    pub fn reference_path(&self) -> Option<&ReferencePath> {
        self.path.as_ref()
    }

    /// Forgets the nominal sequence and the history (e.g. after a teleport).
    pub fn reset(&mut self) {
        self.nominal = None;
        self.history.clear();
        self.iteration = 0;
        self.costmap_iteration = 0;
        self.last_command = [0.0; ACTION_DIM];
    }

    fn clamp_action(&self, mut u: [f32; ACTION_DIM]) -> [f32; ACTION_DIM] {
        for (a, value) in u.iter_mut().enumerate() {
            *value = value.clamp(self.config.action_min[a], self.config.action_max[a]);
        }
        u
    }

    fn rollout_start(&self, state: &[f32; STATE_DIM]) -> RolloutStart {
        let keep = self.dynamics.history_steps().saturating_sub(1);
        let past = self
            .history
            .iter()
            .skip(self.history.len().saturating_sub(keep));
        let (past_states, past_actions) = past.map(|(s, a)| (*s, *a)).unzip();
        RolloutStart {
            state: *state,
            past_states,
            past_actions,
        }
    }

    /// One MPPI iteration from `state`; returns everything it computed.
    pub fn command(&mut self, state: &[f32]) -> Result<CommandInfo> {
        let begin = Instant::now();
        if state.len() != STATE_DIM {
            return Err(Error::shape(
                "state",
                "(6,) [x_m, y_m, yaw_rad, vx_mps, vy_mps, yaw_rate_radps]",
                format!("({},)", state.len()),
            ));
        }
        ensure_finite("state", state)?;
        if state[YAW].abs() > MAX_ABS_YAW_RAD {
            return Err(Error::value(
                "state",
                format!(
                    "yaw_rad must be within +-{MAX_ABS_YAW_RAD} rad (wrap it into [-pi, pi)), got {}",
                    state[YAW]
                ),
            ));
        }
        let state: [f32; STATE_DIM] = state.try_into().expect("length checked");
        // The whole iteration runs on a pool worker, so its parallel sections start
        // there: each `install` from outside the pool costs two cross-thread
        // wake-ups (tens of microseconds in a VM), one install per command does.
        let pool = self.pool.get()?;
        let path = crate::simd::path();
        pool.install(|| crate::simd::in_path(path, || self.iterate(state, begin)))
    }

    /// The body of `command` (on a pool worker) for a validated `state`.
    fn iterate(&mut self, state: [f32; STATE_DIM], begin: Instant) -> Result<CommandInfo> {
        let horizon = self.config.horizon_steps;
        let mut nominal = match self.nominal.take() {
            // Warm start: shift left, repeat the last control at the tail.
            Some(mut u) => {
                u.rotate_left(1);
                if horizon > 1 {
                    u[horizon - 1] = u[horizon - 2];
                }
                u
            }
            None => {
                let start = self.clamp_action([0.0, state[VX]]);
                self.last_command = start;
                vec![start; horizon]
            }
        };
        let start = self.rollout_start(&state);
        let path_start = self.path.as_ref().map_or((0, 0.0), |p| {
            let projection = p.project(state[0], state[1]);
            (projection.segment, projection.arc_m)
        });
        let path_remaining_m = self
            .path
            .as_ref()
            .map(|p| (p.length_m() - path_start.1).max(0.0));
        let k = self.config.num_samples;
        let pure = (self.config.pure_noise_fraction * k as f32).floor() as usize;
        let sampling = sampling::SamplingContext {
            config: &self.config,
            nominal: &nominal,
            last_command: self.last_command,
            iteration: self.iteration,
            first_pure_noise: k - pure.min(k.saturating_sub(1)),
        };
        let combined_map = self.combined_map.get(&self.costmap, &self.config);
        let combined = combined_map.is_some();
        let scoring = cost::CostContext {
            config: &self.config,
            costmap: &self.costmap,
            path: self.path.as_ref(),
            path_start,
            combined: combined_map,
            disagreement: self.dynamics.has_disagreement(),
        };
        let dynamics = self.dynamics.as_ref();
        let (dt, seed, iteration) = (self.config.dt_secs, self.config.seed, self.iteration);
        for_each_parallel(&mut self.chunks, |chunk| {
            let t0 = Instant::now();
            sampling::sample_chunk(&sampling, chunk);
            let t1 = Instant::now();
            chunk.rollout(dynamics, &start, dt, seed, iteration, false);
            let t2 = Instant::now();
            cost::evaluate_chunk(&scoring, chunk);
            let t3 = Instant::now();
            chunk.phase_secs = [
                (t1 - t0).as_secs_f64(),
                (t2 - t1).as_secs_f64(),
                (t3 - t2).as_secs_f64(),
            ];
        });
        let update_begin = Instant::now();
        for chunk in &self.chunks {
            self.costs[chunk.first_sample..][..chunk.num_samples].copy_from_slice(&chunk.cost);
        }
        let num_feasible = self.costs.iter().filter(|c| c.is_finite()).count();
        let lambda = self.config.temperature;
        let mut term_costs = [0.0f32; NUM_TERMS];
        let (feasible, min_cost, mean_cost, free_energy, ess);
        if num_feasible == 0 {
            feasible = false;
            (min_cost, mean_cost, free_energy, ess) =
                (f32::INFINITY, f32::INFINITY, f32::INFINITY, 0.0);
            self.weights.fill(0.0);
        } else {
            feasible = true;
            let rho = self.costs.iter().copied().fold(f32::INFINITY, f32::min);
            let mut eta = 0.0f64;
            let mut sum_feasible = 0.0f64;
            for (w, c) in self.weights.iter_mut().zip(&self.costs) {
                // Past `UNDERFLOW` the weight is exactly 0 in f32 (eta >= 1, the best
                // sample adding 1) and adds under 2^-149 to eta: skip its `exp`, most
                // samples' (a libm call each, half the update's time).
                let x = (c - rho) as f64 / lambda as f64;
                let e = if c.is_finite() && x <= UNDERFLOW {
                    (-x).exp()
                } else {
                    0.0
                };
                *w = e as f32;
                eta += e;
                if c.is_finite() {
                    sum_feasible += *c as f64;
                }
            }
            let mut sum_sq = 0.0f64;
            for w in self.weights.iter_mut() {
                *w = (*w as f64 / eta) as f32;
                sum_sq += (*w as f64) * (*w as f64);
            }
            min_cost = rho;
            mean_cost = (sum_feasible / num_feasible as f64) as f32;
            free_energy = (-(lambda as f64) * (eta / k as f64).ln() + rho as f64) as f32;
            ess = (1.0 / sum_sq) as f32;
            // U <- sum_k w_k v_k (= U + sum_k w_k eps_k since the weights sum to 1).
            let weights = &self.weights;
            let scoring = &scoring;
            // Samples this far below the best add nothing visible to the breakdown.
            let split_above = weights.iter().copied().fold(0.0f32, f32::max) * (-40.0f32).exp2();
            for_each_parallel(&mut self.chunks, |chunk| {
                let weights = &weights[chunk.first_sample..][..chunk.num_samples];
                if combined {
                    cost::split_map_terms(scoring, chunk, weights, split_above);
                }
                chunk.weighted = weighted_sums(chunk, weights);
            });
            let partials = self.chunks.iter().map(|chunk| &chunk.weighted);
            let mut sums = vec![0.0f64; horizon * ACTION_DIM];
            let mut terms = [0.0f64; NUM_TERMS];
            for (part, part_terms) in partials {
                for (s, p) in sums.iter_mut().zip(part) {
                    *s += p;
                }
                for (s, p) in terms.iter_mut().zip(part_terms) {
                    *s += p;
                }
            }
            for (t, u) in nominal.iter_mut().enumerate() {
                *u = [sums[t * ACTION_DIM] as f32, sums[t * ACTION_DIM + 1] as f32];
            }
            term_costs = terms.map(|v| v as f32);
            if self.config.smoothing {
                let past: Vec<[f32; ACTION_DIM]> = self.history.iter().map(|(_, a)| *a).collect();
                smoothing::savitzky_golay(&mut nominal, &past);
            }
            enforce_limits(&self.config, self.last_command, &mut nominal);
        }
        // Predicted trajectory of the optimal sequence.
        write_controls(&mut self.optimal, &nominal);
        self.optimal
            .rollout(self.dynamics.as_ref(), &start, dt, seed, iteration, true);
        let mut best_sample = false;
        if feasible && self.config.weights.track_lethal.is_some() {
            // The mean of feasible rollouts need not be feasible: check the plan
            // that is executed, and fall back to the best sample that is.
            cost::evaluate_chunk(&scoring, &mut self.optimal);
            if !self.optimal.feasible[0] {
                let best = (0..k)
                    .filter(|&s| self.costs[s].is_finite())
                    .min_by(|&a, &b| self.costs[a].total_cmp(&self.costs[b]))
                    .expect("feasible: some sample has a finite cost");
                let chunk = &self.chunks[best / CHUNK_SAMPLES];
                let (n, j) = (chunk.num_samples, best % CHUNK_SAMPLES);
                for (t, u) in nominal.iter_mut().enumerate() {
                    for (a, value) in u.iter_mut().enumerate() {
                        *value = chunk.controls[(t * ACTION_DIM + a) * n + j];
                    }
                }
                write_controls(&mut self.optimal, &nominal);
                self.optimal
                    .rollout(self.dynamics.as_ref(), &start, dt, seed, iteration, true);
                best_sample = true;
            }
        }
        let stale = self
            .config
            .max_costmap_age_secs
            .is_some_and(|max| !self.costmap.is_empty() && self.costmap_age_secs() > max);
        let fallback = if stale {
            Some(Fallback::StaleCostmap)
        } else if !feasible {
            Some(Fallback::NoFeasibleRollout)
        } else if path_remaining_m.is_some_and(|r| r <= PATH_END_TOLERANCE_M) {
            Some(Fallback::PathEnd)
        } else if best_sample {
            Some(Fallback::BestSample)
        } else {
            None
        };
        let command = match fallback {
            None | Some(Fallback::BestSample) => nominal[0],
            // Safe fallback: hold the steering, command standstill.
            Some(_) => self.clamp_action([self.last_command[STEER], 0.0]),
        };
        let optimal_trajectory = (0..=horizon)
            .map(|t| std::array::from_fn(|s| self.optimal.states[t * STATE_DIM + s]))
            .collect();
        let optimal_disagreement = self.optimal.disagreement.clone();
        let update_secs = update_begin.elapsed().as_secs_f64();
        let mut timings = Timings {
            update_secs,
            ..Timings::default()
        };
        for chunk in &self.chunks {
            timings.sampling_secs += chunk.phase_secs[0];
            timings.rollout_secs += chunk.phase_secs[1];
            timings.cost_secs += chunk.phase_secs[2];
        }
        self.history.push_back((state, command));
        let keep = self.dynamics.history_steps().max(smoothing::HISTORY);
        while self.history.len() > keep {
            self.history.pop_front();
        }
        self.last_command = command;
        let info = CommandInfo {
            iteration: self.iteration,
            command,
            feasible,
            fallback,
            path_remaining_m,
            num_feasible,
            optimal_controls: nominal.clone(),
            optimal_trajectory,
            optimal_disagreement,
            effective_sample_size: ess,
            min_cost,
            mean_cost,
            free_energy,
            term_costs,
            timings: Timings {
                total_secs: begin.elapsed().as_secs_f64(),
                ..timings
            },
        };
        self.nominal = Some(nominal);
        self.last_start = Some(start);
        self.iteration += 1;
        Ok(info)
    }

    /// MPPI weights of the last command, `(num_samples,)`, summing to 1 (zeros when
    /// nothing was feasible).
    pub fn weights(&self) -> &[f32] {
        &self.weights
    }

    /// Total costs of the last command, `(num_samples,)`; infeasible samples are +inf.
    pub fn costs(&self) -> &[f32] {
        &self.costs
    }

    /// Up to `max_samples` rollouts of the last command (the first samples, the
    /// nominal first) as `(m, horizon + 1, STATE_DIM)` row-major, and their controls
    /// as `(m, horizon, ACTION_DIM)`. A kinematic model's chunks keep only the
    /// state rows the cost pass reads, so its samples are rolled out again from
    /// their controls (the same bits, about a microsecond per sample).
    pub fn sampled_rollouts(&self, max_samples: usize) -> (usize, Vec<f32>, Vec<f32>) {
        let horizon = self.config.horizon_steps;
        let m = max_samples.min(self.config.num_samples);
        let at = |sample: usize| {
            let chunk = &self.chunks[sample / CHUNK_SAMPLES];
            (chunk, chunk.num_samples, sample % CHUNK_SAMPLES)
        };
        let mut controls = Vec::with_capacity(m * horizon * ACTION_DIM);
        for sample in 0..m {
            let (chunk, n, k) = at(sample);
            for t in 0..horizon {
                for a in 0..ACTION_DIM {
                    controls.push(chunk.controls[(t * ACTION_DIM + a) * n + k]);
                }
            }
        }
        let mut states = vec![0.0; m * (horizon + 1) * STATE_DIM];
        if let (Some(model), Some(start)) = (self.dynamics.as_kinematic(), &self.last_start) {
            let mut soa = vec![0.0; horizon * ACTION_DIM * m];
            for (k, sample_controls) in controls.chunks_exact(horizon * ACTION_DIM).enumerate() {
                for (i, u) in sample_controls.iter().enumerate() {
                    soa[i * m + k] = *u;
                }
            }
            let mut soa_states = vec![0.0; (horizon + 1) * STATE_DIM * m];
            let mut chunk = RolloutChunk {
                num_samples: m,
                horizon_steps: horizon,
                first_sample: 0,
                iteration: self.iteration.saturating_sub(1),
                seed: self.config.seed,
                controls: &soa,
                states: &mut soa_states,
                disagreement: &mut [],
            };
            model.rollout(start, self.config.dt_secs, &mut chunk);
            for (i, value) in soa_states.iter().enumerate() {
                let (row, k) = (i / m, i % m);
                states[k * (horizon + 1) * STATE_DIM + row] = *value;
            }
        } else {
            for sample in 0..m {
                let (chunk, n, k) = at(sample);
                for row in 0..(horizon + 1) * STATE_DIM {
                    states[sample * (horizon + 1) * STATE_DIM + row] = chunk.states[row * n + k];
                }
            }
        }
        (m, states, controls)
    }
}

/// Runs `work` on every item on all of the current pool's threads, each taking
/// the next item off a shared queue, and returns when all are done (on a pool
/// worker, inside `install`). Unlike rayon's `par_iter`, the calling worker spins
/// while the last items finish instead of going to sleep: waking it again costs
/// tens of microseconds in a VM, a few percent of a kinematic command. Which
/// thread runs an item does not change its result.
fn for_each_parallel<T: Send>(items: &mut [T], work: impl Fn(&mut T) + Sync) {
    let total = items.len();
    let queue = Mutex::new(items.iter_mut());
    let done = AtomicUsize::new(0);
    // Every worker runs the kernels on the caller's CPU path (`simd::with_path`).
    let path = crate::simd::path();
    let run = || {
        crate::simd::in_path(path, || loop {
            let next = queue.lock().unwrap_or_else(|e| e.into_inner()).next();
            let Some(item) = next else { break };
            work(item);
            done.fetch_add(1, Ordering::Release);
        })
    };
    rayon::scope(|s| {
        for _ in 1..rayon::current_num_threads() {
            s.spawn(|_| run());
        }
        run();
        while done.load(Ordering::Acquire) < total {
            std::hint::spin_loop();
        }
    });
}

/// Box limits, then the rate limits forward from the last command. The weighted
/// mean of limit-respecting samples already respects them; smoothing may not.
fn enforce_limits(
    config: &ControllerConfig,
    last_command: [f32; ACTION_DIM],
    sequence: &mut [[f32; ACTION_DIM]],
) {
    let mut prev = last_command;
    for u in sequence.iter_mut() {
        for a in 0..ACTION_DIM {
            let step = config.action_rate_max[a] * config.dt_secs;
            u[a] = u[a]
                .clamp(prev[a] - step, prev[a] + step)
                .clamp(config.action_min[a], config.action_max[a]);
        }
        prev = *u;
    }
}

fn write_controls(chunk: &mut ChunkBuffers, sequence: &[[f32; ACTION_DIM]]) {
    for (t, u) in sequence.iter().enumerate() {
        chunk.controls[t * ACTION_DIM] = u[0];
        chunk.controls[t * ACTION_DIM + 1] = u[1];
    }
}

crate::simd::multiversion! {
/// `sum_k w_k v_k[t][a]` and `sum_k w_k term_k` over the samples with `w_k > 0` of
/// one chunk, each row summed as in [`row_sums`], `ROWS` rows at a time so that
/// their additions overlap. Most weights underflow to exactly 0 (in the benches
/// ~95%), so a chunk with few positive weights sums just those samples instead, in
/// the same lanes and order: skipping a sample is the same as adding its `-0.0`.
/// The order of additions is fixed by the code, so every clone agrees.
fn weighted_sums(chunk: &ChunkBuffers, weights: &[f32]) -> (Vec<f64>, [f64; NUM_TERMS]) {
    let n = chunk.num_samples;
    let weights = &weights[..n];
    let num_rows = chunk.horizon_steps * ACTION_DIM;
    let controls = &chunk.controls[..num_rows * n];
    let positive: Vec<usize> = (0..n).filter(|&k| weights[k] > 0.0).collect();
    if positive.len() * SPARSE_BELOW <= n {
        let sums = controls
            .chunks_exact(n)
            .map(|row| sparse_row_sum(row, weights, &positive))
            .collect();
        let terms = std::array::from_fn(|term| {
            sparse_row_sum(&chunk.terms[term * n..][..n], weights, &positive)
        });
        return (sums, terms);
    }
    let mut sums = vec![0.0f64; num_rows];
    let mut blocks = controls.chunks_exact(ROWS * n);
    let mut out = sums.chunks_exact_mut(ROWS);
    for (block, out) in (&mut blocks).zip(&mut out) {
        let rows: [&[f32]; ROWS] = std::array::from_fn(|r| &block[r * n..][..n]);
        out.copy_from_slice(&row_sums(rows, weights));
    }
    for (row, sum) in blocks.remainder().chunks_exact(n).zip(out.into_remainder()) {
        *sum = row_sums([row], weights)[0];
    }
    let rows: [&[f32]; NUM_TERMS] = std::array::from_fn(|term| &chunk.terms[term * n..][..n]);
    (sums, row_sums(rows, weights))
}
}

/// A chunk sums only its positive-weight samples when they are at most one in
/// this many.
const SPARSE_BELOW: usize = 4;

/// [`row_sums`] of one row over the samples `positive` (in increasing order): the
/// same lanes, the same order of additions, the zero-weight ones left out.
#[inline(always)]
fn sparse_row_sum(row: &[f32], weights: &[f32], positive: &[usize]) -> f64 {
    let mut a = [-0.0f64; SUM_LANES];
    for &k in positive {
        a[k % SUM_LANES] += row[k] as f64 * weights[k] as f64;
    }
    ((a[0] + a[1]) + (a[2] + a[3])) + ((a[4] + a[5]) + (a[6] + a[7]))
}

const ROWS: usize = 8;
/// Partial sums per row in [`row_sums`]: sample `k` goes to lane `k % SUM_LANES`.
const SUM_LANES: usize = 8;

/// `sum_k rows[r][k] * weights[k]` in f64 for each row over the samples with
/// `weights[k] > 0` (the others' rows may hold infinities). Lane `j` sums samples
/// `k = j (mod SUM_LANES)` in order from -0, then the lanes are added pairwise,
/// `((l0 + l1) + (l2 + l3)) + ((l4 + l5) + (l6 + l7))`: vector-friendly, and a pure
/// function of the chunk's values, so independent of threads and of the target.
#[inline(always)]
fn row_sums<const R: usize>(rows: [&[f32]; R], weights: &[f32]) -> [f64; R] {
    let n = weights.len();
    let rows = rows.map(|row| &row[..n]);
    let mut acc = [[-0.0f64; SUM_LANES]; R];
    let full = n - n % SUM_LANES;
    for k0 in (0..full).step_by(SUM_LANES) {
        let w32: &[f32; SUM_LANES] = weights[k0..][..SUM_LANES].try_into().expect("lanes");
        let w: [f64; SUM_LANES] = std::array::from_fn(|j| w32[j] as f64);
        // A select, not a skip, so the loop vectorises; it still drops `inf * 0`.
        // Adding -0.0 leaves every value (signed zeros included) as it is.
        let keep: [bool; SUM_LANES] = std::array::from_fn(|j| w32[j] > 0.0);
        for (acc_r, row) in acc.iter_mut().zip(&rows) {
            let x: &[f32; SUM_LANES] = row[k0..][..SUM_LANES].try_into().expect("lanes");
            *acc_r = std::array::from_fn(|j| {
                let term = x[j] as f64 * w[j];
                acc_r[j] + if keep[j] { term } else { -0.0 }
            });
        }
    }
    for k in full..n {
        let (w, j) = (weights[k], k - full);
        for (acc_r, row) in acc.iter_mut().zip(&rows) {
            let term = row[k] as f64 * w as f64;
            acc_r[j] += if w > 0.0 { term } else { -0.0 };
        }
    }
    acc.map(|a| ((a[0] + a[1]) + (a[2] + a[3])) + ((a[4] + a[5]) + (a[6] + a[7])))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dynamics::{KinematicBicycle, X, Y, YAW};

    /// The controller's kinematic rollouts keep only the rows the cost pass reads:
    /// those equal the model's own `rollout` of the same controls into NaN-filled
    /// buffers bit for bit, and so does every row of `sampled_rollouts`, command
    /// after command.
    #[test]
    fn kinematic_chunk_rollouts_match_the_model_rollout() {
        let model = KinematicBicycle::new(2.7, 0.6, 0.5).unwrap();
        let config = ControllerConfig {
            num_samples: CHUNK_SAMPLES + 37,
            horizon_steps: 25,
            num_threads: Some(1),
            ..ControllerConfig::default()
        };
        let (h, dt) = (config.horizon_steps, config.dt_secs);
        let mut ctrl = Controller::new(Arc::new(model), config).unwrap();
        let mut state = [0.5f32, -0.3, 0.1, 4.0, 0.2, 0.0];
        for _ in 0..3 {
            let info = ctrl.command(&state).unwrap();
            let (m, states, controls) = ctrl.sampled_rollouts(CHUNK_SAMPLES + 37);
            let mut soa = vec![0.0; h * ACTION_DIM * m];
            for k in 0..m {
                for t in 0..h {
                    for a in 0..ACTION_DIM {
                        soa[(t * ACTION_DIM + a) * m + k] = controls[(k * h + t) * ACTION_DIM + a];
                    }
                }
            }
            let mut want = vec![f32::NAN; (h + 1) * STATE_DIM * m];
            let mut disagreement = vec![f32::NAN; h * m];
            let mut chunk = RolloutChunk {
                num_samples: m,
                horizon_steps: h,
                first_sample: 0,
                iteration: 0,
                seed: 0,
                controls: &soa,
                states: &mut want,
                disagreement: &mut disagreement,
            };
            let start = RolloutStart {
                state,
                ..RolloutStart::default()
            };
            model.rollout(&start, dt, &mut chunk);
            for k in 0..m {
                let chunk = &ctrl.chunks[k / CHUNK_SAMPLES];
                let (n, j) = (chunk.num_samples, k % CHUNK_SAMPLES);
                for t in 0..=h {
                    for s in 0..STATE_DIM {
                        let expected = want[(t * STATE_DIM + s) * m + k];
                        let got = states[(k * (h + 1) + t) * STATE_DIM + s];
                        assert_eq!(got.to_bits(), expected.to_bits(), "k {k} t {t} s {s}");
                        if [X, Y, YAW, VX].contains(&s) {
                            let kept = chunk.states[(t * STATE_DIM + s) * n + j];
                            assert_eq!(kept.to_bits(), expected.to_bits(), "k {k} t {t} s {s}");
                        }
                    }
                }
            }
            assert!(disagreement.iter().all(|d| *d == 0.0));
            state = info.optimal_trajectory[1];
        }
    }

    /// Scalar reference of the documented lane order: lane `k % 8` adds the
    /// positive-weight samples in order.
    fn lane_reference(row: &[f32], weights: &[f32]) -> f64 {
        let mut lanes = [-0.0f64; SUM_LANES];
        for (k, (&x, &w)) in row.iter().zip(weights).enumerate() {
            if w > 0.0 {
                lanes[k % SUM_LANES] += x as f64 * w as f64;
            }
        }
        let l = lanes;
        ((l[0] + l[1]) + (l[2] + l[3])) + ((l[4] + l[5]) + (l[6] + l[7]))
    }

    #[test]
    fn row_sums_match_lane_reference_and_exact_sum() {
        let mut state = 0x9E37_79B9u64;
        let mut next = || {
            state = crate::rng::mix64(state);
            (state >> 40) as f32 / (1u64 << 24) as f32 * 2.0 - 1.0
        };
        for (n, zero_every) in [
            (0usize, 5usize),
            (1, 5),
            (7, 5),
            (8, 5),
            (9, 5),
            (37, 5),
            (128, 5),
            (128, 1),
            (100, 1),
        ] {
            // `zero_every == 1`: all but every 23rd weight zero (the sparse path).
            let weights: Vec<f32> = (0..n)
                .map(|k| {
                    let zero = if zero_every == 1 {
                        k % 23 != 4
                    } else {
                        k % 5 == 3
                    };
                    if zero {
                        0.0
                    } else {
                        next().abs()
                    }
                })
                .collect();
            let rows: Vec<Vec<f32>> = (0..3)
                .map(|r| {
                    (0..n)
                        .map(|k| {
                            // Infinite costs only where the weight is 0 (infeasible).
                            if r == 2 && weights[k] == 0.0 {
                                f32::INFINITY
                            } else {
                                10.0 * next()
                            }
                        })
                        .collect()
                })
                .collect();
            let refs: [&[f32]; 3] = std::array::from_fn(|r| rows[r].as_slice());
            let got = row_sums(refs, &weights);
            let positive: Vec<usize> = (0..n).filter(|&k| weights[k] > 0.0).collect();
            for r in 0..3 {
                let want = lane_reference(&rows[r], &weights);
                assert_eq!(got[r].to_bits(), want.to_bits(), "n {n} row {r}");
                let sparse = sparse_row_sum(&rows[r], &weights, &positive);
                assert_eq!(sparse.to_bits(), want.to_bits(), "sparse n {n} row {r}");
                let exact: f64 = rows[r]
                    .iter()
                    .zip(&weights)
                    .filter(|(_, &w)| w > 0.0)
                    .map(|(&x, &w)| x as f64 * w as f64)
                    .sum();
                assert!(
                    (got[r] - exact).abs() <= 1e-12 * (1.0 + exact.abs()),
                    "n {n}"
                );
            }
        }
    }
}
