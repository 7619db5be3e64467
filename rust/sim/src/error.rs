//! The simulator's error: the core's (a bad shape, value or configuration, which the
//! simulator's own checks raise too) or a physics blow-up, which only the simulator
//! has. The binding maps both onto the same `SafenavError` tree.

use thiserror::Error;

pub use safenav_core::Error as CoreError;

#[derive(Debug, Error, Clone, PartialEq)]
pub enum Error {
    /// A bad shape, value or configuration (`safenav_core::Error`).
    #[error(transparent)]
    Core(#[from] CoreError),
    /// The physics produced a non-finite state; the episode cannot go on.
    #[error("simulation: {message}")]
    Simulation { message: String },
}

pub type Result<T> = std::result::Result<T, Error>;

impl Error {
    pub fn shape(name: &str, expected: impl Into<String>, got: impl Into<String>) -> Self {
        CoreError::shape(name, expected, got).into()
    }

    pub fn value(name: &str, message: impl Into<String>) -> Self {
        CoreError::value(name, message).into()
    }

    pub fn config(name: &str, message: impl Into<String>) -> Self {
        CoreError::config(name, message).into()
    }

    pub fn simulation(message: impl Into<String>) -> Self {
        Error::Simulation {
            message: message.into(),
        }
    }

    /// The same error with `prefix` before the name of the value it is about.
    pub fn prefixed(self, prefix: &str) -> Self {
        match self {
            Error::Core(error) => Error::Core(error.prefixed(prefix)),
            simulation => simulation,
        }
    }

    /// The core error it holds (None for a blow-up).
    pub fn core(&self) -> Option<&CoreError> {
        match self {
            Error::Core(error) => Some(error),
            Error::Simulation { .. } => None,
        }
    }
}

// The core's checks, returning the simulator's error.

pub fn ensure_finite(name: &str, values: &[f32]) -> Result<()> {
    Ok(safenav_core::error::ensure_finite(name, values)?)
}

pub fn ensure_positive(name: &str, value: f32) -> Result<()> {
    Ok(safenav_core::error::ensure_positive(name, value)?)
}

pub fn ensure_non_negative(name: &str, value: f32) -> Result<()> {
    Ok(safenav_core::error::ensure_non_negative(name, value)?)
}

pub fn ensure_in_range(name: &str, value: f32, low: f32, high: f32) -> Result<()> {
    Ok(safenav_core::error::ensure_in_range(
        name, value, low, high,
    )?)
}
