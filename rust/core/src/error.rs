//! The one error type of the core. The Python binding maps each variant to one
//! `SafenavError` subclass; nothing a user passes in may panic instead.

use thiserror::Error;

#[derive(Debug, Error, Clone, PartialEq)]
pub enum Error {
    /// An array or buffer of the wrong length / dimensions.
    #[error("{name}: expected {expected}, got {got}")]
    Shape {
        name: String,
        expected: String,
        got: String,
    },
    /// A value that is NaN, infinite, or outside its valid range.
    #[error("{name}: {message}")]
    Value { name: String, message: String },
    /// An inconsistent configuration (several values that disagree).
    #[error("{name}: {message}")]
    Config { name: String, message: String },
}

impl Error {
    pub fn shape(name: &str, expected: impl Into<String>, got: impl Into<String>) -> Self {
        Error::Shape {
            name: name.to_owned(),
            expected: expected.into(),
            got: got.into(),
        }
    }

    pub fn value(name: &str, message: impl Into<String>) -> Self {
        Error::Value {
            name: name.to_owned(),
            message: message.into(),
        }
    }

    pub fn config(name: &str, message: impl Into<String>) -> Self {
        Error::Config {
            name: name.to_owned(),
            message: message.into(),
        }
    }
}

pub type Result<T> = std::result::Result<T, Error>;

/// Checks that every value is finite; names the argument and the first bad index.
pub fn ensure_finite(name: &str, values: &[f32]) -> Result<()> {
    match values.iter().position(|v| !v.is_finite()) {
        None => Ok(()),
        Some(i) => Err(Error::value(
            name,
            format!("must be finite, found {} at flat index {i}", values[i]),
        )),
    }
}

/// Checks that a scalar is finite and strictly positive.
pub fn ensure_positive(name: &str, value: f32) -> Result<()> {
    if value.is_finite() && value > 0.0 {
        Ok(())
    } else {
        Err(Error::value(
            name,
            format!("must be finite and > 0, got {value}"),
        ))
    }
}
