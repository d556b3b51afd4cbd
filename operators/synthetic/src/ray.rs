//! The ray caster: planes and axis-aligned boxes seen by a pinhole camera at a known pose, hit
//! exactly, so back-projection can be checked against exact hit points and exact footprints.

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
    /// The optical depth (camera z) of the hit, in full precision.
    pub depth: f64,
    /// The outward normal of the face hit: for a box, the entry face; for a plane, its
    /// `normal` as given (the floor's is +z).
    pub normal: [f64; 3],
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

    /// The nearest hit of every pixel centre's ray, row-major, whatever its depth (`None`:
    /// the ray meets nothing). On a tie the shape listed first wins.
    pub fn cast_all(&self) -> Vec<Option<Hit>> {
        let cam = &self.camera;
        let world_from_camera = cam.world_from_camera();
        let origin = world_from_camera.translation;
        let mut hits = Vec::with_capacity((cam.width * cam.height) as usize);
        for v in 0..cam.height {
            for u in 0..cam.width {
                let [rx, ry] = cam.ray_of_pixel(u, v);
                // dir has optical z = 1, so the ray parameter is the depth.
                hits.push(cast_from(&self.shapes, origin, world_from_camera.rotate_vector([rx, ry, 1.0])));
            }
        }
        hits
    }

    /// Ray-casts every pixel centre. Depth is the optical z of the nearest hit; a pixel with
    /// no hit has depth 0 and `None`; a hit beyond the valid range keeps its depth but is `None`
    /// (so `Some` <=> valid depth).
    pub fn render(&self) -> (DepthImage, Vec<Option<Hit>>) {
        let cam = &self.camera;
        let (data, hits) = self
            .cast_all()
            .into_iter()
            .map(|hit| match hit {
                None => (0.0, None),
                Some(hit) => {
                    let d = hit.depth as f32;
                    (d, cam.depth_is_valid(d).then_some(hit))
                }
            })
            .unzip();
        (DepthImage { width: cam.width, height: cam.height, data }, hits)
    }
}
/// The nearest hit of `origin + t dir` (world frame) over `shapes`.
fn cast_from(shapes: &[Shape], origin: [f64; 3], dir: [f64; 3]) -> Option<Hit> {
    let (t, shape, normal) = shapes
        .iter()
        .enumerate()
        .filter_map(|(i, s)| intersect(s, origin, dir).map(|(t, n)| (t, i, n)))
        // min_by keeps the first of equal elements: the shape listed first wins a tie.
        .min_by(|a, b| a.0.total_cmp(&b.0))?;
    let point = [origin[0] + t * dir[0], origin[1] + t * dir[1], origin[2] + t * dir[2]];
    Some(Hit { shape, point, depth: t, normal })
}

/// The smallest positive ray parameter at which `origin + t dir` meets the shape, and the
/// normal of the face it meets there.
fn intersect(shape: &Shape, origin: [f64; 3], dir: [f64; 3]) -> Option<(f64, [f64; 3])> {
    let dot = |a: [f64; 3], b: [f64; 3]| a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
    match *shape {
        Shape::Floor => intersect(&Shape::Plane { normal: [0.0, 0.0, 1.0], offset: 0.0 }, origin, dir),
        Shape::Plane { normal, offset } => {
            let denom = dot(normal, dir);
            if denom.abs() < 1e-12 {
                return None;
            }
            let t = (offset - dot(normal, origin)) / denom;
            (t > 0.0).then_some((t, normal))
        }
        Shape::Box { min, max } => {
            // Slab method; the entry face is on the axis whose near slab is entered last (the
            // first such axis on a tie, an edge or corner).
            let (mut t0, mut t1) = (f64::NEG_INFINITY, f64::INFINITY);
            let mut normal = [0.0; 3];
            for k in 0..3 {
                if dir[k].abs() < 1e-15 {
                    if origin[k] < min[k] || origin[k] > max[k] {
                        return None;
                    }
                    continue;
                }
                let (a, b) = ((min[k] - origin[k]) / dir[k], (max[k] - origin[k]) / dir[k]);
                if a.min(b) > t0 {
                    t0 = a.min(b);
                    normal = [0.0; 3];
                    normal[k] = -dir[k].signum();
                }
                t1 = t1.min(a.max(b));
            }
            (t0 <= t1 && t0 > 0.0).then_some((t0, normal))
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_box_is_hit_on_its_entry_face_and_a_tie_goes_to_the_shape_listed_first() {
        let mut scene = Scene::looking_down(33, 25, 0.6);
        let cube = Shape::Box { min: [1.5, -0.3, 0.0], max: [1.9, 0.3, 0.4] };
        scene.shapes.extend([Shape::Floor, cube, cube]);
        let hits = scene.cast_all();
        let on_box: Vec<Hit> = hits.iter().flatten().copied().filter(|h| h.shape != 0).collect();
        assert!(!on_box.is_empty());
        // The twin box never wins: equal depths go to the first.
        assert!(on_box.iter().all(|h| h.shape == 1));
        // Seen from the origin, only the front (-x) and the top (+z) faces are visible, and each
        // hit lies on the face its normal names.
        for h in &on_box {
            match h.normal {
                [-1.0, 0.0, 0.0] => assert!((h.point[0] - 1.5).abs() < 1e-9, "{h:?}"),
                [0.0, 0.0, 1.0] => assert!((h.point[2] - 0.4).abs() < 1e-9, "{h:?}"),
                other => panic!("unexpected face {other:?} at {:?}", h.point),
            }
        }
        let floor = hits.iter().flatten().find(|h| h.shape == 0).expect("the floor is seen");
        assert_eq!(floor.normal, [0.0, 0.0, 1.0]);
        assert!(floor.point[2].abs() < 1e-9);
    }
}
