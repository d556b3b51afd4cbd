//! The typed errors of the projection cores. Each names the cause and the offending value.

use dataflow_api::ConfigError;
use thiserror::Error;

#[derive(Debug, Error, PartialEq)]
pub enum ProjectionError {
    #[error("the object mask is empty: no pixel to cluster or project")]
    EmptyMask,
    #[error("none of the {masked} masked pixels has a valid depth (0, NaN, inf or outside the camera's range)")]
    NoValidDepth { masked: u32 },
    #[error("the object footprint R_t has no cells")]
    EmptyFootprint,
    #[error("{what} is {got_width}x{got_height}, expected {want_width}x{want_height} (the camera's image size)")]
    SizeMismatch { what: &'static str, got_width: u32, got_height: u32, want_width: u32, want_height: u32 },
    #[error("camera info is unusable: {0}")]
    InvalidCamera(String),
    #[error("the target (world {point:?}) is not in the image: it projects to {pixel:?} in a {width}x{height} image")]
    TargetOutsideImage { point: [f64; 3], pixel: Option<[f64; 2]>, width: u32, height: u32 },
    #[error("the object centroid c_t (world {centroid:?}) lies outside the occupancy map")]
    ObjectOutsideMap { centroid: [f64; 2] },
    #[error("the affordance point g (world {point:?}) lies outside the X_free grid")]
    AffordancePointOutsideMap { point: [f64; 2] },
    #[error("the round record is unusable: {0}")]
    InvalidRoundRecord(String),
    #[error("footprint cell [{col}, {row}] lies outside the {width}x{height} occupancy grid")]
    FootprintCellOutsideMap { col: u32, row: u32, width: u32, height: u32 },
    #[error("the footprint's grid {footprint} differs from the occupancy grid {occupancy}")]
    GridMismatch { footprint: String, occupancy: String },
    #[error("the occupancy grid is unusable: {0}")]
    InvalidGrid(String),
    #[error("non-finite {what}: {value}")]
    NonFinite { what: &'static str, value: String },
    #[error("direction index {0} is not an arrow: expected 1-12")]
    BadDirection(u32),
    #[error("invalid configuration: {0}")]
    InvalidConfig(String),
    #[error("feature backend `{backend}` failed: {reason}")]
    Features { backend: String, reason: String },
    #[error("cannot draw label {0:?}: the embedded font has no glyph for it")]
    NoGlyph(String),
    #[error(
        "cannot place {labels} labels in a {width}x{height} image without covering one another: no free spot for label {label:?}"
    )]
    LabelsDoNotFit { label: String, labels: usize, width: u32, height: u32 },
    #[error("label {label:?} of the {image} is not legible: {why} ({illegible} of {shown} labels fail the check)")]
    IllegibleLabel { image: &'static str, label: String, why: String, illegible: usize, shown: usize },
    #[error("PNG encoding failed: {0}")]
    Png(String),
}

/// Checks that every value is finite, naming `what` otherwise.
pub(crate) fn finite(what: &'static str, values: &[f64]) -> Result<(), ProjectionError> {
    if values.iter().all(|v| v.is_finite()) {
        Ok(())
    } else {
        Err(ProjectionError::NonFinite { what, value: format!("{values:?}") })
    }
}

/// A config rule broken by a direct caller of a core; the operators validate their config
/// before they build, so there it is reported by `dataflow check` instead.
impl From<ConfigError> for ProjectionError {
    fn from(e: ConfigError) -> Self {
        ProjectionError::InvalidConfig(e.to_string())
    }
}

/// The config rule "finite and > 0" for the field at `path`.
pub(crate) fn positive(path: &str, value: f64) -> Result<(), ConfigError> {
    if value.is_finite() && value > 0.0 {
        Ok(())
    } else {
        Err(ConfigError::at(path, format!("must be finite and > 0, got {value}")))
    }
}

/// The config rule "finite and >= 0" for the field at `path`.
pub(crate) fn non_negative(path: &str, value: f64) -> Result<(), ConfigError> {
    if value.is_finite() && value >= 0.0 {
        Ok(())
    } else {
        Err(ConfigError::at(path, format!("must be finite and >= 0, got {value}")))
    }
}

/// The config rule "in `range`" (bounds included) for the field at `path`.
pub(crate) fn within<T>(path: &str, value: T, range: std::ops::RangeInclusive<T>) -> Result<(), ConfigError>
where
    T: PartialOrd + std::fmt::Display,
{
    if range.contains(&value) {
        Ok(())
    } else {
        Err(ConfigError::at(path, format!("must be in {}..={}, got {value}", range.start(), range.end())))
    }
}
