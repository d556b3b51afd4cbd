//! Synthetic depth images for tests and benchmarks: an analytic ray caster over planes and
//! axis-aligned boxes, seen by a pinhole camera at a known pose. Not a simulator: it exists so
//! back-projection can be checked against exact hit points and exact footprints.

use dataflow_api::messages::sensor::{CameraInfo, DepthImage, Pose3};

/// A surface of the synthetic scene (world frame).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Shape {
    /// The floor, z = 0.
    Floor,
    /// The plane `normal . p = offset` (normal of unit length).
    Plane { normal: [f64; 3], offset: f64 },
    /// An axis-aligned box.
    Box { min: [f64; 3], max: [f64; 3] },
}

/// Where a pixel's ray hit, in the world frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Hit {
    /// Index of the shape in [`Scene::shapes`].
    pub shape: usize,
    pub point: [f64; 3],
}

/// A camera and shapes.
#[derive(Debug, Clone)]
pub struct Scene {
    pub camera: CameraInfo,
    pub shapes: Vec<Shape>,
}

impl Scene {
    /// A `width x height` camera (horizontal field of view about 58 deg) 1.3 m above the base
    /// origin, looking along the base's +x and pitched down by `pitch` radians; base at the
    /// world origin; valid depth 0.1-20 m; no shapes yet.
    pub fn looking_down(width: u32, height: u32, pitch: f64) -> Scene {
        let camera = CameraInfo::pitched_head(width, height, width as f64 * 0.9, 1.3, pitch, 20.0, Pose3::IDENTITY);
        Scene { camera, shapes: Vec::new() }
    }

    /// Ray-casts every pixel centre. Depth is the optical z of the nearest hit; a pixel with
    /// no hit has depth 0 and `None`; a hit beyond the valid range keeps its depth but is `None`
    /// (so `Some` <=> valid depth).
    pub fn render(&self) -> (DepthImage, Vec<Option<Hit>>) {
        let cam = &self.camera;
        let world_from_camera = cam.world_from_camera();
        let origin = world_from_camera.translation;
        let mut data = Vec::with_capacity((cam.width * cam.height) as usize);
        let mut hits = Vec::with_capacity(data.capacity());
        for v in 0..cam.height {
            for u in 0..cam.width {
                let [rx, ry] = cam.ray_of_pixel(u, v);
                // dir has optical z = 1, so the ray parameter is the depth.
                let dir = world_from_camera.rotate_vector([rx, ry, 1.0]);
                let nearest = self
                    .shapes
                    .iter()
                    .enumerate()
                    .filter_map(|(i, s)| intersect(s, origin, dir).map(|t| (t, i)))
                    .min_by(|a, b| a.0.total_cmp(&b.0));
                match nearest {
                    None => {
                        data.push(0.0);
                        hits.push(None);
                    }
                    Some((t, shape)) => {
                        let d = t as f32;
                        data.push(d);
                        let point = [origin[0] + t * dir[0], origin[1] + t * dir[1], origin[2] + t * dir[2]];
                        hits.push(cam.depth_is_valid(d).then_some(Hit { shape, point }));
                    }
                }
            }
        }
        (DepthImage { width: cam.width, height: cam.height, data }, hits)
    }
}

/// The smallest positive ray parameter at which `origin + t dir` meets the shape.
fn intersect(shape: &Shape, origin: [f64; 3], dir: [f64; 3]) -> Option<f64> {
    let dot = |a: [f64; 3], b: [f64; 3]| a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
    match *shape {
        Shape::Floor => intersect(&Shape::Plane { normal: [0.0, 0.0, 1.0], offset: 0.0 }, origin, dir),
        Shape::Plane { normal, offset } => {
            let denom = dot(normal, dir);
            if denom.abs() < 1e-12 {
                return None;
            }
            let t = (offset - dot(normal, origin)) / denom;
            (t > 0.0).then_some(t)
        }
        Shape::Box { min, max } => {
            // Slab method.
            let (mut t0, mut t1) = (f64::NEG_INFINITY, f64::INFINITY);
            for k in 0..3 {
                if dir[k].abs() < 1e-15 {
                    if origin[k] < min[k] || origin[k] > max[k] {
                        return None;
                    }
                    continue;
                }
                let (a, b) = ((min[k] - origin[k]) / dir[k], (max[k] - origin[k]) / dir[k]);
                t0 = t0.max(a.min(b));
                t1 = t1.min(a.max(b));
            }
            (t0 <= t1 && t0 > 0.0).then_some(t0)
        }
    }
}
