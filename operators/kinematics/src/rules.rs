//! The range rules the crate's configs share; each error names the offending field.

use dataflow_api::ConfigError;

/// Finite and > 0.
pub(crate) fn positive(path: &str, value: f64) -> Result<(), ConfigError> {
    if value.is_finite() && value > 0.0 {
        Ok(())
    } else {
        Err(ConfigError::at(path, format!("must be > 0, got {value}")))
    }
}

/// Finite and >= 0.
pub(crate) fn non_negative(path: &str, value: f64) -> Result<(), ConfigError> {
    if value.is_finite() && value >= 0.0 {
        Ok(())
    } else {
        Err(ConfigError::at(path, format!("must be >= 0, got {value}")))
    }
}

/// Finite and > 0, at most `max`.
pub(crate) fn positive_at_most(path: &str, value: f64, max: f64) -> Result<(), ConfigError> {
    if value.is_finite() && value > 0.0 && value <= max {
        Ok(())
    } else {
        Err(ConfigError::at(path, format!("must be in (0, {max}], got {value}")))
    }
}

/// A count of at least one.
pub(crate) fn at_least_one(path: &str, value: u32) -> Result<(), ConfigError> {
    if value >= 1 { Ok(()) } else { Err(ConfigError::at(path, "must be >= 1, got 0")) }
}
