//! safenav-sim: the off-road simulator of safenav (pure Rust, no Python here).
//!
//! - [`terrain`]: seeded heightfields with bumps, rough patches, banks and hidden
//!   terrain classes (grip, micro-roughness, compliance) per environment family.
//! - [`collider`]: the terrain as a parry heightfield in the z-up world.
//! - [`raycast`]: a block-max heightfield ray caster for the LiDAR.
//! - [`vehicle`]: car parameters, Ackermann steering and the PI speed controller.
//! - [`world`]: rapier3d physics with the ray-cast vehicle, episode events.
//! - [`imu`]: body-frame specific force, angular rate and acceleration with noise.
//! - [`lidar`]: an Ouster OS1-128-like ray-cast LiDAR, parallel over columns.
//! - [`scenario`]: built-in terrains, courses and start poses, and the scenario file
//!   ([`scenario::ScenarioSpec`]: TOML, or the same form as dicts from Python).
//! - [`sim`]: the control-rate loop (physics steps, IMU, LiDAR per control period).
//!
//! Configs and specs derive serde (`#[serde(default, deny_unknown_fields)]`): missing
//! fields keep the defaults, unknown ones are errors; ranges are checked by `validate`
//! (a config's own, or for a part of a spec, its spec's).
//!
//! Frames: world z-up (ENU), body x forward / y left / z up; SI units throughout.

pub mod collider;
pub mod error;
pub mod imu;
pub mod lidar;
pub mod raycast;
pub mod rng;
pub mod scenario;
pub mod sim;
pub mod terrain;
pub mod vehicle;
pub mod world;

pub use error::{Error, Result};
/// The glam-based math types of the rapier version in use (poses of sweeps).
pub use rapier3d::math;
