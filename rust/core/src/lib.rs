//! safenav-core: the pure-Rust core of safenav (no Python here).
//!
//! - [`mppi`]: the MPPI controller, parallel over samples with rayon.
//! - [`dynamics`]: the models it rolls out (kinematic bicycle, PENN ensemble).
//! - [`jrd`]: closed-form Jensen-Renyi divergence of an ensemble.
//! - [`costmap`]: named BEV cost layers on one regular grid.
//! - [`pool`]: the fork-safe thread pools every parallel section runs on.
//! - [`simd`]: the one runtime choice of CPU path for every hot kernel (`SAFENAV_SIMD`).

pub mod costmap;
pub mod dynamics;
pub mod error;
pub mod fastmath;
pub mod jrd;
pub mod mppi;
pub mod pillars;
pub mod pool;
pub mod rng;
pub mod simd;

pub use error::{Error, Result};
