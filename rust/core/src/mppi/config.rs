//! Controller configuration: sampling, bounds, cost weights. Validated once.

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
            track_lethal: None,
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
            // The middle of a 2.7 m wheelbase (the state is the rear axle). One point
            // keeps the cost pass cheap; `WHEEL_FOOTPRINT_M` samples under each wheel.
            footprint_m: vec![[1.35, 0.0]],
            weights: CostWeights::default(),
        }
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
