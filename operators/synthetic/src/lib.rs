//! The one synthetic scene kit of the workspace, for tests, golden images and benchmarks.
//!
//! - [`ray`]: an exact ray caster over planes and axis-aligned boxes seen by a pinhole camera
//!   (depth, and per pixel the shape, point and face normal hit). Perception's tests and its
//!   back-projection benchmark build their scenes from it.
//! - [`cabinet`]: the coloured cabinet scene (RGB, depth, mask, occupancy, footprint) of the
//!   projection goldens and benchmarks, built on [`ray`].
//!
//! Not a simulator: the pybullet bridge (`sim_bridge/`) produces the real frames, and nothing
//! here is used by a graph.
//!
//! ```
//! use dataflow_synthetic::ray::{Scene, Shape};
//!
//! // A box on the floor, seen from a head camera 1.3 m up, pitched down 0.8 rad.
//! let mut scene = Scene::looking_down(64, 48, 0.8);
//! scene.shapes.extend([Shape::Floor, Shape::Box { min: [1.5, -0.2, 0.0], max: [1.8, 0.2, 0.3] }]);
//! let (depth, hits) = scene.render();
//! assert_eq!(depth.data.len(), 64 * 48);
//! assert!(hits.iter().flatten().any(|h| h.shape == 1 && h.normal == [-1.0, 0.0, 0.0]));
//! ```

pub mod cabinet;
pub mod ray;
