//! planner operators (being built; see the issue tracker).

use dataflow_api::Registry;

/// Registers this crate's built-in operators.
pub fn register(_registry: &mut Registry) {}
