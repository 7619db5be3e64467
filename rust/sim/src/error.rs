//! The simulator uses the workspace's one error type, `safenav_core::Error` (its
//! `Simulation` variant is the simulator's own), so the binding maps every crate onto
//! the same `SafenavError` tree.

pub use safenav_core::error::{
    ensure_finite, ensure_in_range, ensure_non_negative, ensure_positive, Error, Result,
};
