//! Perception operators (being built).

pub mod backproject;
pub mod bench;
pub mod local_map;
pub mod segmentation;
pub mod step;
pub mod synthetic;

use dataflow_api::Registry;

/// Registers this crate's built-in operators.
pub fn register(_registry: &mut Registry) {}
