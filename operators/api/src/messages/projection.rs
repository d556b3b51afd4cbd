//! Messages of the projection operators (arrow renderer, keypoint clusterer), kind ids 350-399,
//! and the one definition of the 12-arrow numbering that every crate shares.
//!
//! # Arrow numbering (the convention the VLM prompts, the simulated VLM and the sampler use)
//!
//! The 12 directions are numbered like the hours of a clock face **seen from above, with the
//! robot's heading at 12 o'clock**: arrow 12 points along the robot's heading (away from the
//! robot, past the object), arrow 3 to the robot's right, arrow 6 back towards the robot,
//! arrow 9 to its left; the numbers increase clockwise seen from above. Angles are therefore
//! relative to the robot's heading at the time of rendering (`heading_yaw`, the base yaw); in the
//! world frame (z up, counter-clockwise positive) arrow `i` points at
//! `heading_yaw - i * 30 deg` ([`arrow_yaw_in_world`]). Both renderings (the Affordance RGB and
//! the heading-up Obstacle Map+) draw the same arrows from the same world geometry, so they agree.
//!
//! The renderer's other inputs are other modules' messages: the chosen direction is the VLM
//! ranker's [`DirectionDecision`](super::vlm::DirectionDecision), the candidates are the
//! sampler's [`CandidateSet`](super::planning::CandidateSet).

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use crate::json_message;
use crate::message::{KindInfo, Message};

pub(crate) const KINDS: &[KindInfo] = &[<ArrowSet as Message>::KIND, <Keypoints as Message>::KIND];

/// Number of direction arrows.
pub const ARROW_COUNT: u8 = 12;
/// Angle between neighbouring arrows, radians (30 deg).
pub const ARROW_SPACING: f64 = std::f64::consts::PI / 6.0;

/// World yaw (radians, counter-clockwise from world +x, wrapped to `(-pi, pi]`) of arrow
/// `index` (1-12) for a robot whose heading is `heading_yaw`; `None` for an index outside 1-12.
pub fn arrow_yaw_in_world(index: u8, heading_yaw: f64) -> Option<f64> {
    if !(1..=ARROW_COUNT).contains(&index) {
        return None;
    }
    Some(crate::geometry::wrap_angle(heading_yaw - index as f64 * ARROW_SPACING))
}

/// The arrow (1-12) whose direction is nearest to a world yaw, for a robot heading
/// `heading_yaw`; `None` when either angle is not finite. Ties (exactly between two arrows)
/// go to the next arrow clockwise, deterministically.
pub fn nearest_arrow(yaw_in_world: f64, heading_yaw: f64) -> Option<u8> {
    if !yaw_in_world.is_finite() || !heading_yaw.is_finite() {
        return None;
    }
    // Clockwise angle from the heading, in [0, 2pi).
    let clockwise = (heading_yaw - yaw_in_world).rem_euclid(std::f64::consts::TAU);
    let steps = (clockwise / ARROW_SPACING).round() as i64 % ARROW_COUNT as i64;
    Some(if steps == 0 { ARROW_COUNT } else { steps as u8 })
}

/// One rendered direction arrow, in the world frame.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct ArrowInfo {
    /// 1-12, see the module docs.
    pub index: u8,
    /// Direction in the world frame, radians.
    pub yaw_in_world: f64,
    /// Start (the footprint centroid c_t) and clipped end on the floor, world x, y.
    pub start: [f64; 2],
    pub end: [f64; 2],
    /// Drawn length, metres (the configured length unless clipped).
    pub length_m: f64,
    /// Whether the arrow was cut short by an obstacle, unknown space or the map edge.
    pub clipped: bool,
    /// The arrow's fixed colour, RGB.
    pub colour_rgb: [u8; 3],
    /// Where its number is drawn in the RGB image (pixel coordinates): at the farthest visible
    /// part of the arrow, or, when the arrow is hidden all along (behind the object, out of
    /// view), at its last point that projects into the image; `None` when no part projects
    /// into the image.
    pub label_pixel: Option<[f64; 2]>,
    /// Fraction of the arrow's length visible in the RGB image (in view and not occluded).
    pub visible_fraction: f64,
}

/// What the arrow renderer drew: the arrows, the selected direction "A" and the fan F_t.
/// The sampler and the simulated VLM read the arrows' world directions from here.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct ArrowSet {
    /// The ablation variant rendered: "full", "no_arrows", "no_direction", "no_projection".
    pub variant: String,
    /// c_t, world x, y.
    pub centroid: [f64; 2],
    /// The robot's heading (base yaw) the numbering is relative to, radians.
    pub heading_yaw: f64,
    pub arrows: Vec<ArrowInfo>,
    /// The direction labelled "A" (1-12), if one was chosen and the variant draws it.
    pub selected: Option<u8>,
    /// Half-angle of the fan F_t around "A", radians (pi/3 in the paper).
    pub fan_half_angle: f64,
}
json_message!(ArrowSet, 350, "ArrowSet");

impl ArrowSet {
    /// The arrows as the VLM ranker's [`DirectionRequest`](super::vlm::DirectionRequest) lists
    /// them: visible = the arrow's number is drawn in the RGB image.
    pub fn vlm_arrows(&self) -> Vec<super::vlm::Arrow> {
        self.arrows
            .iter()
            .map(|a| super::vlm::Arrow {
                index: a.index as u32,
                world_yaw: a.yaw_in_world,
                visible: a.label_pixel.is_some(),
            })
            .collect()
    }
}

/// One affordance-point candidate proposed by the keypoint clusterer.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Keypoint {
    /// The number drawn on the annotated image (0-based, in reading order: top to bottom,
    /// then left to right).
    pub index: u32,
    /// The representative pixel (u = column, v = row), inside the mask.
    pub pixel: [u32; 2],
    /// Its back-projection, world frame, metres.
    pub point_in_world: [f64; 3],
    /// How many masked pixels its cluster had.
    pub cluster_size: u32,
}

/// The keypoint clusterer's output for one frame.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Keypoints {
    pub keypoints: Vec<Keypoint>,
    /// The feature backend used, e.g. "sensor_features".
    pub feature_backend: String,
    /// Clusters formed (before pruning).
    pub clusters: u32,
    /// Representatives dropped for lying closer than the pruning distance to a kept one.
    pub pruned: u32,
    /// Masked pixels clustered (masked pixels with valid depth, after any subsampling).
    pub pixels_clustered: u32,
    /// Masked pixels skipped for invalid depth.
    pub pixels_invalid_depth: u32,
}
json_message!(Keypoints, 351, "Keypoints");

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::{FRAC_PI_2, PI};

    #[test]
    fn kinds_are_in_range_and_unique() {
        let mut ids: Vec<u16> = KINDS.iter().map(|k| k.id).collect();
        assert!(ids.iter().all(|id| (350..400).contains(id)));
        ids.sort();
        ids.dedup();
        assert_eq!(ids.len(), KINDS.len());
    }

    #[test]
    fn numbering_is_a_clock_face_with_the_heading_at_twelve() {
        let cases = [(12u8, 0.0), (3, -FRAC_PI_2), (6, PI), (9, FRAC_PI_2), (1, -PI / 6.0)];
        for (index, relative) in cases {
            let yaw = arrow_yaw_in_world(index, 0.4).unwrap();
            let want = crate::geometry::wrap_angle(0.4 + relative);
            assert!((yaw - want).abs() < 1e-12, "arrow {index}: {yaw} vs {want}");
            assert_eq!(nearest_arrow(yaw, 0.4), Some(index));
        }
        assert_eq!(arrow_yaw_in_world(0, 0.0), None);
        assert_eq!(arrow_yaw_in_world(13, 0.0), None);
        assert_eq!(nearest_arrow(f64::NAN, 0.0), None);
        // 10 deg clockwise of the heading is still arrow 12; 20 deg is arrow 1.
        assert_eq!(nearest_arrow(-10f64.to_radians(), 0.0), Some(12));
        assert_eq!(nearest_arrow(-20f64.to_radians(), 0.0), Some(1));
    }
}
