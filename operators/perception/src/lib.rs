//! Perception operators of the affordance-guided base placement dataflow: they turn the
//! robot's RGB-D frames and the global map into the object footprint and the free space that
//! the projection and the sampler build on (paper, appendix A and B step 1).
//!
//! | operator | core | what |
//! |---|---|---|
//! | `segmentation` | [`segmentation`] | object mask by name: `sim` (simulated: ground-truth instance mask) or `http` (Grounded-SAM-style service) |
//! | `backproject` | [`backproject`] | masked depth -> world points -> footprint R_t (grid cells) and centroid c_t; with `surface: true`, the whole frame -> `surface`, the perceived surface (highest point per map cell) |
//! | `local-map` | [`local_map`] | X_free (>= 0.4 m clearance, exact Euclidean distance transform, unknown = obstacle) and M_local (egocentric, heading up); with `obstacle_heights`, `obstacles`: the map's cells with the perceived heights |
//! | `recorded-sensors` | [`recorded_sensors`] | a recording as the sensor source in place of the simulator bridge: the bridge's ports, each command answered with the recorded outputs that followed it, byte for byte |
//!
//! Obstacle heights (issue 12; `backproject` with `surface: true` and `local-map` with
//! `obstacle_heights: true`, both off by default): `backproject`'s `surface` is an
//! OccupancyGrid on the map's grid with a heights layer: per cell the highest back-projected
//! point of the depth frame (100 above `floor_tolerance_m`, 0 the floor, 255 / NaN unseen; NaN
//! also on an obstacle whose top was not seen: out of view or behind something nearer).
//! `local-map`'s `obstacles` keeps the map's cells (the map decides what is occupied) and takes
//! the heights from the surface: an occupied cell the surface saw above the floor gets that
//! height, any other occupied or unknown cell NaN ("as tall as anything"), a free cell 0. So a
//! reach judged on it is judged on the robot's perception, not on the simulator's ground truth.
//!
//! Ports, triggers and configs: [`operators`]. The current task step (which object) follows
//! one rule in every operator: [`step`]. Frames and conversions come from
//! `dataflow_api::geometry`; message types from `dataflow_api::messages::{sensor, perception}`.
//! Benchmarks: [`bench`](mod@bench) (`cargo run --release -p dataflow-perception --example bench_backproject`,
//! and `--example bench_surface`: perceived heights against the simulator's ground truth).
//!
//! ```
//! use dataflow_api::geometry::GridFrame;
//! use dataflow_api::messages::sensor::{DepthView, MaskView};
//! use dataflow_perception::backproject::Backprojector;
//! use dataflow_synthetic::ray::{Scene, Shape};
//!
//! // A box on the floor, seen from a head camera 1.3 m up, pitched down 0.8 rad.
//! let mut scene = Scene::looking_down(320, 240, 0.8);
//! scene.shapes.extend([Shape::Floor, Shape::Box { min: [1.5, -0.2, 0.0], max: [1.8, 0.2, 0.3] }]);
//! let (depth, hits) = scene.render();
//! let bytes: Vec<u8> = depth.data.iter().flat_map(|d| d.to_le_bytes()).collect();
//! let mask: Vec<u8> = hits.iter().map(|h| matches!(h, Some(h) if h.shape == 1) as u8).collect();
//! let grid = GridFrame { width: 200, height: 200, resolution: 0.05, origin_x: -5.0, origin_y: -5.0 };
//! let out = Backprojector::new()
//!     .object(
//!         "box",
//!         &DepthView::metres(320, 240, &bytes),
//!         &MaskView { width: 320, height: 240, pixel_count: 0, bbox: None, data: &mask },
//!         &scene.camera,
//!         &grid,
//!     )
//!     .unwrap();
//! let [x, y] = out.footprint.centroid;
//! assert!((x - 1.65).abs() < 0.03 && y.abs() < 0.03);
//! ```

pub mod backproject;
pub mod bench;
pub mod local_map;
pub mod operators;
pub mod recorded_sensors;
pub mod segmentation;

use dataflow_api::Registry;

/// Registers this crate's built-in operators: `segmentation`, `backproject`, `local-map` and
/// `recorded-sensors`.
pub fn register(registry: &mut Registry) {
    registry.add::<operators::SegmentationOp>();
    registry.add::<operators::BackprojectOp>();
    registry.add::<operators::LocalMapOp>();
    registry.add::<recorded_sensors::RecordedSensors>();
}
