//! The episode executor (being built; see issue 8).

use dataflow_api::Registry;

/// Registers this crate's built-in operators.
pub fn register(_registry: &mut Registry) {}
