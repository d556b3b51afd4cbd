//! Affordance guidance projection (paper section "Affordance Guidance Projection", appendix B-C):
//!
//! * [`arrows`]: the 12 direction arrows on the floor around c_t, their fixed colours and their
//!   clipping to free space; the numbering convention is in
//!   [`dataflow_api::messages::projection`] (clock face, robot heading at 12).
//! * [`affordance_rgb`]: the arrows projected into the camera image with depth occlusion (I_aff).
//! * [`obstacle_map`]: the heading-aligned Obstacle Map+ (M_local^+) with R_t, the robot, the
//!   arrows, "A", the fan F_t and numbered candidates.
//! * [`keypoints`]: the keypoint clusterer (per-pixel features, cosine k-means, pruning).
//! * [`heatmap`]: heat maps of a round's candidate distribution p(x) on X_free around g, with
//!   the shown candidates, the VLM's picks, g and the semantic centre (the paper's figures).
//! * [`labels`]: numbered labels placed so that none covers another's number, with leader lines,
//!   and the check that every label of an image is legible.
//! * [`operators`]: the `arrow-renderer`, `keypoint-clusterer` and `round-heatmap` operators.
//!
//! Everything draws with the embedded bitmap [`font`] on a plain RGB [`canvas`] and is
//! encoded to PNG; no system font, no GPU.

pub mod affordance_rgb;
pub mod arrows;
pub mod bench;
pub mod canvas;
pub mod captured;
pub mod error;
pub mod font;
pub mod heatmap;
pub mod keypoints;
pub mod kmeans;
pub mod labels;
pub mod obstacle_map;
pub mod operators;

pub use error::ProjectionError;

use dataflow_api::Registry;

/// Registers this crate's built-in operators: `arrow-renderer`, `keypoint-clusterer` and
/// `round-heatmap`.
pub fn register(registry: &mut Registry) {
    registry.add::<operators::ArrowRendererOp>();
    registry.add::<operators::KeypointClustererOp>();
    registry.add::<heatmap::RoundHeatmapOp>();
}
