//! Controller configuration: sampling, bounds, cost weights. Validated once.

use super::CHUNK_SAMPLES;
use crate::dynamics::ACTION_DIM;
use crate::error::{ensure_finite, ensure_positive, Error, Result};

/// Whether the ensemble's disagreement is sought or avoided (paper eq. 2).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Mode {
    /// Training: `- w_D * D` rewards visiting what the model does not know.
    Explore,
    /// Deployment: `+ w_D * D` penalises it, with an optional hard reject.
    Deploy,
}

/// The weights of the running cost terms (see `cost.rs` for each formula).
#[derive(Debug, Clone, PartialEq)]
pub struct CostWeights {
    /// Per-step weight of the `track` layer (unknown / forbidden terrain).
    pub track: f32,
    /// Rollouts touching a `track` value >= this are infeasible (None: never).
    pub track_lethal: Option<f32>,
    /// Per-step weight of the `stable` layer (traversability cost).
    pub stable: f32,
    /// `Stable = stable + stable_std * stable_std_layer` (risk-aware mean + k std).
    pub stable_std: f32,
    /// Per-step weight of `(vx - target_speed)^2`.
    pub speed: f32,
    pub target_speed_mps: f32,
    /// Diagonal of R in `0.5 v^T R v`.
    pub control: [f32; ACTION_DIM],
    /// gamma in `gamma * U^T Sigma^-1 eps` (Williams et al.'s noise term).
    pub noise: f32,
    /// w_D on the closed-form JRD; its sign follows `Mode`.
    pub disagreement: f32,
    /// Deploy mode: rollouts whose max per-step JRD exceeds this are infeasible.
    pub disagreement_reject: Option<f32>,
    /// Per-step weight of the squared distance to the reference path.
    pub path: f32,
    /// Reward per metre of arc length gained along the reference path.
    pub progress: f32,
    /// Weight of the terminal distance to the path's goal (its last point).
    pub terminal: f32,
}

impl Default for CostWeights {
    fn default() -> Self {
        Self {
            track: 1000.0,
            // Walls (`track` = 1) are infeasible, not merely costly: the soft term
            // alone let rollouts trade a wheel on a wall for progress. 0.5 is the
            // bilinear value on a wall's straight edge, so a footprint point is
            // caught on the cell boundary; a map with no feasible rollout brakes to
            // a stop (`CommandInfo::feasible`).
            track_lethal: Some(0.5),
            stable: 5.0,
            stable_std: 0.0,
            speed: 1.0,
            target_speed_mps: 8.33,
            control: [0.0, 0.0],
            noise: 0.0,
            disagreement: 0.0,
            disagreement_reject: None,
            path: 0.2,
            progress: 8.0,
            terminal: 0.0,
        }
    }
}

/// The four wheels of a 2.7 m wheelbase, 1.6 m track car about its rear axle.
pub const WHEEL_FOOTPRINT_M: [[f32; 2]; 4] = [[0.0, 0.8], [0.0, -0.8], [2.7, 0.8], [2.7, -0.8]];

/// The middle of a 2.7 m wheelbase: one costmap lookup per step, blind to the body's
/// width (the default before 0.2; a wall 0.8 m beside it goes unseen).
pub const CENTRE_FOOTPRINT_M: [[f32; 2]; 1] = [[1.35, 0.0]];

/// The default: the outline of the 2.7 m x 1.6 m body (x in [0, 2.7] m from the rear
/// axle, y in [-0.8, 0.8] m), its corners (the wheels) and points between them, no two
/// neighbours more than 0.54 m apart. Sampled rather than inflated: the map stays as
/// given (its layers and the per-term breakdown keep their meaning, and a map
/// replaced every cycle needs no extra pass), and the price is one costmap pass per
/// point. The spacing is what the wall course needed: at 1.35 m (8 points) a wall's
/// corner poked between two points on 1 seed of 20, at 0.675-0.8 m (12) on 3, at
/// 0.54 m on none. An obstacle narrower than the spacing (a post) can still pass
/// between points; such maps want more points or inflating by the caller.
pub const BODY_FOOTPRINT_M: [[f32; 2]; 16] = [
    [0.0, 0.8],
    [0.54, 0.8],
    [1.08, 0.8],
    [1.62, 0.8],
    [2.16, 0.8],
    [2.7, 0.8],
    [2.7, 0.27],
    [2.7, -0.27],
    [2.7, -0.8],
    [2.16, -0.8],
    [1.62, -0.8],
    [1.08, -0.8],
    [0.54, -0.8],
    [0.0, -0.8],
    [0.0, -0.27],
    [0.0, 0.27],
];

#[derive(Debug, Clone, PartialEq)]
pub struct ControllerConfig {
    pub num_samples: usize,
    pub horizon_steps: usize,
    pub dt_secs: f32,
    pub seed: u64,
    /// lambda of the softmin weights.
    pub temperature: f32,
    /// Per-action std of the sampling noise `[steer_rad, speed_mps]`.
    pub noise_std: [f32; ACTION_DIM],
    pub action_min: [f32; ACTION_DIM],
    pub action_max: [f32; ACTION_DIM],
    /// Max rate of change per action, per second `[rad/s, m/s^2]`.
    pub action_rate_max: [f32; ACTION_DIM],
    /// Fraction of samples drawn as zero-mean pure noise (AutoRally; 0 disables).
    pub pure_noise_fraction: f32,
    /// Savitzky-Golay smoothing of the updated sequence with command history.
    pub smoothing: bool,
    /// Worker threads; None: `SAFENAV_NUM_THREADS`, else all cores.
    pub num_threads: Option<usize>,
    pub mode: Mode,
    /// Body-frame points `[x_m, y_m]` at which the costmap is sampled (averaged).
    pub footprint_m: Vec<[f32; 2]>,
    pub weights: CostWeights,
    /// A costmap older than this (controller time: commands x `dt_secs` since it was
    /// set) makes the controller brake (`Fallback::StaleCostmap`). None: a map
    /// never ages (a fixed global map).
    pub max_costmap_age_secs: Option<f32>,
}

impl Default for ControllerConfig {
    fn default() -> Self {
        Self {
            num_samples: 1024,
            horizon_steps: 30,
            dt_secs: 0.1,
            seed: 0,
            temperature: 1.0,
            noise_std: [0.15, 1.5],
            action_min: [-0.5, 0.0],
            action_max: [0.5, 12.0],
            action_rate_max: [1.0, 4.0],
            pure_noise_fraction: 0.0,
            smoothing: false,
            num_threads: None,
            mode: Mode::Deploy,
            // The whole body, so a default car does not scrape walls with its sides;
            // `CENTRE_FOOTPRINT_M` is the cheap one-point choice.
            footprint_m: BODY_FOOTPRINT_M.to_vec(),
            weights: CostWeights::default(),
            max_costmap_age_secs: None,
        }
    }
}

/// Bytes of controller buffers per sample and horizon step: 6 states (with the
/// rollout's extra row), 2 controls, a disagreement, and the reused scratch, in f32.
const BYTES_PER_SAMPLE_STEP: usize = 4 * (6 + 2 + 1 + 1);
/// Bytes per sample once, whatever the horizon: the cost pass's scratch rows
/// (trigonometry, footprint point, layer samples, the path tracker's window: about
/// 40 values), the term costs, costs and weights, with some room. Measured at
/// about 155 (`tests/prop_controller_config.rs` checks the sum holds); at a
/// horizon of 1 it is two thirds of the controller's memory.
const BYTES_PER_SAMPLE: usize = 256;
/// Bytes per chunk of samples and horizon step: the cost pass's per-step rows of
/// one sample (10 f32 and a flag), held by every chunk whatever its size; they
/// dominate at a few samples and a long horizon.
const BYTES_PER_CHUNK_STEP: usize = 48;
/// The most buffer memory one controller may ask for: 4 GiB, about 10^8
/// sample-steps (65536 samples x 1600 steps), 500x the 2048 x 100 of Nav2's
/// reference load. A cap rather than a fallible allocation: Linux overcommits, so
/// an oversized buffer is not refused but killed (OOM) when first touched.
pub const MAX_BUFFER_BYTES: usize = 4 << 30;

/// `1536 -> "1.5 KiB"`, for messages that name a size.
pub fn human_bytes(bytes: u128) -> String {
    let units = ["B", "KiB", "MiB", "GiB", "TiB", "PiB", "EiB"];
    let mut value = bytes as f64;
    let mut unit = 0;
    while value >= 1024.0 && unit + 1 < units.len() {
        value /= 1024.0;
        unit += 1;
    }
    if unit == 0 {
        format!("{bytes} B")
    } else {
        format!("{value:.1} {}", units[unit])
    }
}

fn ensure_non_negative(name: &str, values: &[f32]) -> Result<()> {
    ensure_finite(name, values)?;
    match values.iter().find(|v| **v < 0.0) {
        None => Ok(()),
        Some(v) => Err(Error::value(name, format!("must be >= 0, got {v}"))),
    }
}

impl ControllerConfig {
    pub fn validate(&self) -> Result<()> {
        if self.num_samples == 0 {
            return Err(Error::value("num_samples", "must be >= 1, got 0"));
        }
        if self.num_samples > u32::MAX as usize {
            return Err(Error::value("num_samples", "must fit in 32 bits"));
        }
        if self.horizon_steps == 0 {
            return Err(Error::value("horizon_steps", "must be >= 1, got 0"));
        }
        ensure_positive("dt_secs", self.dt_secs)?;
        ensure_positive("temperature", self.temperature)?;
        ensure_non_negative("noise_std", &self.noise_std)?;
        ensure_finite("action_min", &self.action_min)?;
        ensure_finite("action_max", &self.action_max)?;
        for a in 0..ACTION_DIM {
            if self.action_min[a] > self.action_max[a] {
                return Err(Error::config(
                    "action_min",
                    format!(
                        "action_min {:?} exceeds action_max {:?} at index {a}",
                        self.action_min, self.action_max
                    ),
                ));
            }
            ensure_positive("action_rate_max", self.action_rate_max[a])?;
        }
        if !(0.0..1.0).contains(&self.pure_noise_fraction) {
            return Err(Error::value(
                "pure_noise_fraction",
                format!("must be in [0, 1), got {}", self.pure_noise_fraction),
            ));
        }
        if self.num_threads == Some(0) {
            return Err(Error::value("num_threads", "must be >= 1, got 0"));
        }
        if self.footprint_m.is_empty() {
            return Err(Error::shape(
                "footprint_m",
                "at least one [x_m, y_m] point",
                "none",
            ));
        }
        for p in &self.footprint_m {
            ensure_finite("footprint_m", p)?;
        }
        let w = &self.weights;
        ensure_non_negative(
            "weights",
            &[
                w.track,
                w.stable,
                w.speed,
                w.control[0],
                w.control[1],
                w.noise,
            ]
            .into_iter()
            .chain([w.disagreement, w.path, w.progress, w.terminal])
            .collect::<Vec<_>>(),
        )?;
        ensure_finite("weights.stable_std", &[w.stable_std])?;
        ensure_finite("weights.target_speed_mps", &[w.target_speed_mps])?;
        if let Some(v) = w.track_lethal {
            ensure_finite("weights.track_lethal", &[v])?;
        }
        if let Some(v) = w.disagreement_reject {
            ensure_positive("weights.disagreement_reject", v)?;
        }
        if let Some(v) = self.max_costmap_age_secs {
            ensure_positive("max_costmap_age_secs", v)?;
        }
        self.check_buffer_sizes()
    }

    /// The controller's buffers grow with `num_samples x (horizon_steps + 1)`
    /// (states, controls and scratch, 40 bytes per sample-step), plus 256 bytes per
    /// sample and 48 per chunk and step, counting the one-sample chunk of the
    /// optimal sequence; a request that would not fit is refused with its size
    /// before anything is allocated, where it would otherwise abort the process
    /// ("memory allocation failed").
    fn check_buffer_sizes(&self) -> Result<()> {
        let samples = self.num_samples as u128 + 1;
        let chunks = self.num_samples.div_ceil(CHUNK_SAMPLES) as u128 + 1;
        let steps = self.horizon_steps as u128 + 1;
        let bytes = samples * (steps * BYTES_PER_SAMPLE_STEP as u128 + BYTES_PER_SAMPLE as u128)
            + chunks * steps * BYTES_PER_CHUNK_STEP as u128;
        if bytes > MAX_BUFFER_BYTES as u128 {
            return Err(Error::value(
                "num_samples",
                format!(
                    "num_samples x horizon_steps = {} x {} needs about {} of buffers, \
                     over the {} limit",
                    self.num_samples,
                    self.horizon_steps,
                    human_bytes(bytes),
                    human_bytes(MAX_BUFFER_BYTES as u128),
                ),
            ));
        }
        Ok(())
    }

    /// The number of threads this config asks for, resolving the environment.
    pub fn resolved_num_threads(&self) -> Result<usize> {
        if let Some(n) = self.num_threads {
            return Ok(n);
        }
        match std::env::var("SAFENAV_NUM_THREADS") {
            Ok(text) => match text.trim().parse::<usize>() {
                Ok(n) if n >= 1 => Ok(n),
                _ => Err(Error::config(
                    "SAFENAV_NUM_THREADS",
                    format!("must be a whole number >= 1, got {text:?}"),
                )),
            },
            Err(_) => Ok(std::thread::available_parallelism().map_or(1, |n| n.get())),
        }
    }
}
