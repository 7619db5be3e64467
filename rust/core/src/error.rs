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

    /// The same error with `prefix` before its name: where the named value sits
    /// (`terrain.`, `bumps[2]: `, a file's name).
    pub fn prefixed(self, prefix: &str) -> Self {
        match self {
            Error::Shape {
                name,
                expected,
                got,
            } => Error::Shape {
                name: format!("{prefix}{name}"),
                expected,
                got,
            },
            Error::Value { name, message } => Error::Value {
                name: format!("{prefix}{name}"),
                message,
            },
            Error::Config { name, message } => Error::Config {
                name: format!("{prefix}{name}"),
                message,
            },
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

/// Checks that a scalar is finite and >= 0.
pub fn ensure_non_negative(name: &str, value: f32) -> Result<()> {
    if value.is_finite() && value >= 0.0 {
        Ok(())
    } else {
        Err(Error::value(
            name,
            format!("must be finite and >= 0, got {value}"),
        ))
    }
}

/// Checks `lo <= value <= hi` (and finiteness).
pub fn ensure_in_range(name: &str, value: f32, lo: f32, hi: f32) -> Result<()> {
    if value.is_finite() && (lo..=hi).contains(&value) {
        Ok(())
    } else {
        Err(Error::value(
            name,
            format!("must be in [{lo}, {hi}], got {value}"),
        ))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn validators_name_the_argument() {
        assert!(ensure_positive("mass_kg", 1.0).is_ok());
        let err = ensure_positive("mass_kg", -1.0).unwrap_err();
        assert!(matches!(err, Error::Value { ref name, .. } if name == "mass_kg"));
        assert!(ensure_positive("x", f32::NAN).is_err());
        assert!(ensure_non_negative("x", 0.0).is_ok());
        assert!(ensure_non_negative("x", -0.1).is_err());
        assert!(ensure_in_range("p", 1.5, 0.0, 1.0).is_err());
        assert!(ensure_in_range("p", 0.5, 0.0, 1.0).is_ok());
        let err = ensure_finite("v", &[0.0, f32::INFINITY]).unwrap_err();
        assert!(err.to_string().contains("flat index 1"));
    }
}
