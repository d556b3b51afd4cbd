//! Base placement planning (placeholder docs; completed below).

use dataflow_api::Registry;

pub mod error;
pub mod grid;
pub mod math;
pub mod navigation;
pub mod pivot;
pub mod astar;
pub mod rrt_star;
pub mod sampler;
#[cfg(test)]
mod testutil;

/// Registers this crate's built-in operators.
pub fn register(_registry: &mut Registry) {}
