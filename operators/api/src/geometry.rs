//! Frame conversions in one place: world <-> grid cell <-> egocentric local map, rigid
//! transforms, and camera projection / back-projection. Every operator uses these rather than
//! re-deriving them.
//!
//! Conventions (DESIGN.md section 8): metres, radians, right-handed, z up in world and base.
//! The camera frame is the optical frame (x right, y down, z forward). Continuous pixel
//! coordinates: pixel (i, j) covers `[i, i+1) x [j, j+1)`, its centre is `(i + 0.5, j + 0.5)`,
//! and a camera point projects to `u = fx x / z + cx`, `v = fy y / z + cy`.

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::messages::sensor::{CameraInfo, OccupancyGrid, Pose2, Pose3};

// ---------------------------------------------------------------- rigid transforms

impl Pose3 {
    /// `a_from_c = a_from_b * b_from_c`.
    pub fn compose(&self, b_from_c: &Pose3) -> Pose3 {
        let t = self.transform_point(b_from_c.translation);
        let q = quat_mul(normalized(self.rotation_xyzw), normalized(b_from_c.rotation_xyzw));
        Pose3 { translation: t, rotation_xyzw: q }
    }

    /// `b_from_a` for `self = a_from_b`.
    pub fn inverse(&self) -> Pose3 {
        let [x, y, z, w] = normalized(self.rotation_xyzw);
        let inv = Pose3 { translation: [0.0; 3], rotation_xyzw: [-x, -y, -z, w] };
        let t = inv.transform_point(self.translation);
        Pose3 { translation: [-t[0], -t[1], -t[2]], rotation_xyzw: inv.rotation_xyzw }
    }

    /// Rotates a direction (no translation).
    pub fn rotate_vector(&self, v: [f64; 3]) -> [f64; 3] {
        let r = self.rotation_matrix();
        [
            r[0][0] * v[0] + r[0][1] * v[1] + r[0][2] * v[2],
            r[1][0] * v[0] + r[1][1] * v[1] + r[1][2] * v[2],
            r[2][0] * v[0] + r[2][1] * v[1] + r[2][2] * v[2],
        ]
    }

    /// A transform from a row-major rotation matrix (assumed orthonormal, det +1) and a
    /// translation. Uses Shepperd's method (the largest of w, x, y, z first) for stability.
    pub fn from_rotation_matrix(r: [[f64; 3]; 3], translation: [f64; 3]) -> Pose3 {
        let trace = r[0][0] + r[1][1] + r[2][2];
        let q = if trace > 0.0 {
            let s = (trace + 1.0).sqrt() * 2.0;
            [(r[2][1] - r[1][2]) / s, (r[0][2] - r[2][0]) / s, (r[1][0] - r[0][1]) / s, 0.25 * s]
        } else if r[0][0] > r[1][1] && r[0][0] > r[2][2] {
            let s = (1.0 + r[0][0] - r[1][1] - r[2][2]).sqrt() * 2.0;
            [0.25 * s, (r[0][1] + r[1][0]) / s, (r[0][2] + r[2][0]) / s, (r[2][1] - r[1][2]) / s]
        } else if r[1][1] > r[2][2] {
            let s = (1.0 + r[1][1] - r[0][0] - r[2][2]).sqrt() * 2.0;
            [(r[0][1] + r[1][0]) / s, 0.25 * s, (r[1][2] + r[2][1]) / s, (r[0][2] - r[2][0]) / s]
        } else {
            let s = (1.0 + r[2][2] - r[0][0] - r[1][1]).sqrt() * 2.0;
            [(r[0][2] + r[2][0]) / s, (r[1][2] + r[2][1]) / s, 0.25 * s, (r[1][0] - r[0][1]) / s]
        };
        Pose3 { translation, rotation_xyzw: normalized(q) }
    }

    /// A rotation about z by `yaw` with a translation.
    pub fn from_translation_yaw(translation: [f64; 3], yaw: f64) -> Pose3 {
        Pose3 { translation, rotation_xyzw: [0.0, 0.0, (yaw / 2.0).sin(), (yaw / 2.0).cos()] }
    }
}

impl Pose2 {
    /// The planar pose as a 3-D `world_from_base` transform (base on the floor, z = 0).
    pub fn to_pose3(&self) -> Pose3 {
        Pose3::from_planar(self.x, self.y, self.yaw)
    }
    pub fn is_finite(&self) -> bool {
        self.x.is_finite() && self.y.is_finite() && self.yaw.is_finite()
    }
}

fn normalized(q: [f64; 4]) -> [f64; 4] {
    let n = q.iter().map(|c| c * c).sum::<f64>().sqrt();
    [q[0] / n, q[1] / n, q[2] / n, q[3] / n]
}

fn quat_mul(a: [f64; 4], b: [f64; 4]) -> [f64; 4] {
    let [ax, ay, az, aw] = a;
    let [bx, by, bz, bw] = b;
    [
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
        aw * bw - ax * bx - ay * by - az * bz,
    ]
}

/// Wraps an angle to `(-pi, pi]`.
pub fn wrap_angle(a: f64) -> f64 {
    let two_pi = std::f64::consts::TAU;
    let mut r = a.rem_euclid(two_pi);
    if r > std::f64::consts::PI {
        r -= two_pi;
    }
    r
}

// ---------------------------------------------------------------- grids

/// The georeference of a world-aligned grid (the global occupancy map, X_free, footprints).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct GridFrame {
    pub width: u32,
    pub height: u32,
    pub resolution: f64,
    /// World coordinates of the outer corner of cell (0, 0).
    pub origin_x: f64,
    pub origin_y: f64,
}

/// A grid cell: column (x index) and row (y index).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct Cell {
    pub col: u32,
    pub row: u32,
}

impl GridFrame {
    pub fn of(grid: &OccupancyGrid) -> GridFrame {
        GridFrame {
            width: grid.width,
            height: grid.height,
            resolution: grid.resolution as f64,
            origin_x: grid.origin_x,
            origin_y: grid.origin_y,
        }
    }

    /// The cell containing a world point, or `None` outside the grid (or for NaN).
    pub fn cell_of(&self, x: f64, y: f64) -> Option<Cell> {
        let (c, r) = self.cell_coords(x, y);
        if c >= 0 && r >= 0 && (c as u64) < self.width as u64 && (r as u64) < self.height as u64 {
            Some(Cell { col: c as u32, row: r as u32 })
        } else {
            None
        }
    }

    /// Integer cell coordinates of a world point, possibly outside the grid. NaN maps to
    /// `i64::MIN` (outside every grid).
    pub fn cell_coords(&self, x: f64, y: f64) -> (i64, i64) {
        (floor_to_i64((x - self.origin_x) / self.resolution), floor_to_i64((y - self.origin_y) / self.resolution))
    }

    /// World coordinates of a cell's centre.
    pub fn cell_center(&self, cell: Cell) -> [f64; 2] {
        [
            self.origin_x + (cell.col as f64 + 0.5) * self.resolution,
            self.origin_y + (cell.row as f64 + 0.5) * self.resolution,
        ]
    }

    /// Row-major index of a cell.
    pub fn index(&self, cell: Cell) -> usize {
        cell.row as usize * self.width as usize + cell.col as usize
    }

    /// The cell of a row-major index.
    pub fn cell_at(&self, index: usize) -> Cell {
        Cell { col: (index % self.width as usize) as u32, row: (index / self.width as usize) as u32 }
    }

    pub fn len(&self) -> usize {
        self.width as usize * self.height as usize
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Whether the georeference is usable: finite origin, finite positive resolution.
    pub fn is_valid(&self) -> bool {
        self.resolution.is_finite() && self.resolution > 0.0 && self.origin_x.is_finite() && self.origin_y.is_finite()
    }
}

/// `floor(v)` as an integer, saturating at the i64 range; NaN and infinities map to `i64::MIN`.
/// Equal to `v.floor() as i64` for finite v, without the `floor` library call that x86-64
/// builds without SSE4.1 make (back-projection grids every object point through this).
#[inline]
pub fn floor_to_i64(v: f64) -> i64 {
    if !v.is_finite() {
        return i64::MIN;
    }
    // `as` truncates towards zero and saturates; step down for negative non-integers.
    let t = v as i64;
    if (t as f64) > v { t.saturating_sub(1) } else { t }
}

// ---------------------------------------------------------------- egocentric local map

/// A point in the robot's egocentric frame: x forward along the base heading, y to the left.
pub fn local_from_world(world_from_base: &Pose2, point_in_world: [f64; 2]) -> [f64; 2] {
    let (dx, dy) = (point_in_world[0] - world_from_base.x, point_in_world[1] - world_from_base.y);
    let (s, c) = world_from_base.yaw.sin_cos();
    [c * dx + s * dy, -s * dx + c * dy]
}

/// Inverse of [`local_from_world`].
pub fn world_from_local(world_from_base: &Pose2, point_in_local: [f64; 2]) -> [f64; 2] {
    let (s, c) = world_from_base.yaw.sin_cos();
    let [lx, ly] = point_in_local;
    [world_from_base.x + c * lx - s * ly, world_from_base.y + s * lx + c * ly]
}

/// The georeference of an egocentric, heading-aligned grid (M_local), centred on the base.
///
/// Layout, chosen so that the grid drawn as an image (row 0 at the top) shows "forward" up
/// and the robot's left on the left: row index increases *backwards* (row 0 is the farthest
/// ahead), column index increases to the robot's *right*. The base sits at the centre of the
/// grid, continuous pixel coordinates `(width / 2, height / 2)` (a cell corner when the size
/// is even). Continuous pixel coordinates follow the camera convention: cell (col, row)
/// covers `[col, col+1) x [row, row+1)`, its centre is `(col + 0.5, row + 0.5)`.
///
/// In the egocentric frame of [`local_from_world`] (x forward, y left):
/// `u = width/2 - y / resolution`, `v = height/2 - x / resolution`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct LocalGridFrame {
    pub width: u32,
    pub height: u32,
    /// Metres per cell.
    pub resolution: f64,
    /// The base pose the grid is centred on and aligned with (world frame).
    pub world_from_base: Pose2,
}

impl LocalGridFrame {
    /// Continuous pixel coordinates `[u, v]` of a point in the egocentric frame.
    pub fn pixel_of_local(&self, point_in_local: [f64; 2]) -> [f64; 2] {
        [
            self.width as f64 / 2.0 - point_in_local[1] / self.resolution,
            self.height as f64 / 2.0 - point_in_local[0] / self.resolution,
        ]
    }

    /// Inverse of [`LocalGridFrame::pixel_of_local`].
    pub fn local_of_pixel(&self, uv: [f64; 2]) -> [f64; 2] {
        [(self.height as f64 / 2.0 - uv[1]) * self.resolution, (self.width as f64 / 2.0 - uv[0]) * self.resolution]
    }

    /// Continuous pixel coordinates of a world point (possibly outside the grid).
    pub fn pixel_of_world(&self, point_in_world: [f64; 2]) -> [f64; 2] {
        self.pixel_of_local(local_from_world(&self.world_from_base, point_in_world))
    }

    /// World point at continuous pixel coordinates.
    pub fn world_of_pixel(&self, uv: [f64; 2]) -> [f64; 2] {
        world_from_local(&self.world_from_base, self.local_of_pixel(uv))
    }

    /// The cell containing a world point, `None` outside the grid or for NaN.
    pub fn cell_of_world(&self, point_in_world: [f64; 2]) -> Option<Cell> {
        let [u, v] = self.pixel_of_world(point_in_world);
        let (c, r) = (u.floor(), v.floor());
        (c >= 0.0 && r >= 0.0 && c < self.width as f64 && r < self.height as f64)
            .then_some(Cell { col: c as u32, row: r as u32 })
    }

    /// World coordinates of a cell's centre.
    pub fn cell_center_world(&self, cell: Cell) -> [f64; 2] {
        self.world_of_pixel([cell.col as f64 + 0.5, cell.row as f64 + 0.5])
    }

    /// Egocentric coordinates of a cell's centre.
    pub fn cell_center_local(&self, cell: Cell) -> [f64; 2] {
        self.local_of_pixel([cell.col as f64 + 0.5, cell.row as f64 + 0.5])
    }

    /// Row-major index of a cell.
    pub fn index(&self, cell: Cell) -> usize {
        cell.row as usize * self.width as usize + cell.col as usize
    }

    pub fn len(&self) -> usize {
        self.width as usize * self.height as usize
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Whether the georeference is usable: finite positive resolution, finite base pose.
    pub fn is_valid(&self) -> bool {
        self.resolution.is_finite() && self.resolution > 0.0 && self.world_from_base.is_finite()
    }
}

// ---------------------------------------------------------------- camera

/// A camera info that cannot be used, naming the field and why.
#[derive(Debug, Clone, PartialEq, Error)]
#[error("camera info field `{field}` = {value}: {why}")]
pub struct InvalidCamera {
    pub field: &'static str,
    pub value: f64,
    pub why: &'static str,
}

impl CameraInfo {
    /// A pinhole camera `camera_height_m` above the base origin, looking along the base's +x
    /// and pitched down by `pitch` radians (the synthetic scenes' head camera): principal point
    /// at the image centre, square pixels of focal length `focal_px`, valid depth from 0.1 m to
    /// `depth_max`.
    pub fn pitched_head(
        width: u32,
        height: u32,
        focal_px: f64,
        camera_height_m: f64,
        pitch: f64,
        depth_max: f64,
        world_from_base: Pose3,
    ) -> CameraInfo {
        let (s, c) = pitch.sin_cos();
        // Optical axes in the base frame: z forward and down, x to the right (-y), y = z cross x;
        // `base_from_camera`'s rotation has them as its columns.
        let z = [c, 0.0, -s];
        let x = [0.0, -1.0, 0.0];
        let y = [-s, 0.0, -c];
        let columns = [[x[0], y[0], z[0]], [x[1], y[1], z[1]], [x[2], y[2], z[2]]];
        CameraInfo {
            width,
            height,
            fx: focal_px,
            fy: focal_px,
            cx: width as f64 / 2.0,
            cy: height as f64 / 2.0,
            depth_min: 0.1,
            depth_max,
            base_from_camera: Pose3::from_rotation_matrix(columns, [0.0, 0.0, camera_height_m]),
            world_from_base,
        }
    }

    /// `world_from_camera = world_from_base * base_from_camera`.
    pub fn world_from_camera(&self) -> Pose3 {
        self.world_from_base.compose(&self.base_from_camera)
    }

    /// The ray of pixel (u, v) through its centre as `[x / z, y / z]` in the optical frame:
    /// `point_in_camera = depth * [ray[0], ray[1], 1]`.
    pub fn ray_of_pixel(&self, u: u32, v: u32) -> [f64; 2] {
        [(u as f64 + 0.5 - self.cx) / self.fx, (v as f64 + 0.5 - self.cy) / self.fy]
    }

    /// Camera-frame point of pixel (u, v) (integer pixel, its centre) at depth `depth`.
    pub fn back_project_pixel(&self, u: u32, v: u32, depth: f64) -> [f64; 3] {
        self.back_project(u as f64 + 0.5, v as f64 + 0.5, depth)
    }

    /// Camera-frame point at continuous pixel coordinates (u, v) and depth (optical z).
    pub fn back_project(&self, u: f64, v: f64, depth: f64) -> [f64; 3] {
        [(u - self.cx) * depth / self.fx, (v - self.cy) * depth / self.fy, depth]
    }

    /// Continuous pixel coordinates of a camera-frame point, `None` behind the camera
    /// (z <= 0) or non-finite. The result may lie outside the image.
    pub fn project(&self, point_in_camera: [f64; 3]) -> Option<[f64; 2]> {
        let [x, y, z] = point_in_camera;
        if !x.is_finite() || !y.is_finite() || !z.is_finite() || z <= 0.0 {
            return None;
        }
        Some([self.fx * x / z + self.cx, self.fy * y / z + self.cy])
    }

    /// Whether continuous pixel coordinates fall inside the image.
    pub fn in_image(&self, uv: [f64; 2]) -> bool {
        uv[0] >= 0.0 && uv[1] >= 0.0 && uv[0] < self.width as f64 && uv[1] < self.height as f64
    }

    /// Whether a depth is a valid measurement for this camera.
    pub fn depth_is_valid(&self, depth: f32) -> bool {
        depth.is_finite() && depth > 0.0 && (depth as f64) >= self.depth_min && (depth as f64) <= self.depth_max
    }

    /// The valid depth range as f32 bounds `[lo, hi]` such that, for every f32 `d`,
    /// `d >= lo && d <= hi` equals [`CameraInfo::depth_is_valid`]`(d)` (NaN fails both
    /// comparisons; 0 and infinities are excluded). Lets hot loops compare in f32.
    pub fn depth_bounds_f32(&self) -> (f32, f32) {
        // Smallest f32 >= depth_min that is also > 0.
        let mut lo = (self.depth_min as f32).max(f32::from_bits(1));
        if (lo as f64) < self.depth_min {
            lo = lo.next_up();
        }
        // Largest finite f32 <= depth_max.
        let mut hi = if self.depth_max >= f32::MAX as f64 { f32::MAX } else { self.depth_max as f32 };
        if (hi as f64) > self.depth_max {
            hi = hi.next_down();
        }
        (lo, hi)
    }

    /// Checks that the camera info is usable: non-empty image, finite positive focal lengths,
    /// finite principal point, depth range `0 <= depth_min < depth_max` (depth_max may be
    /// +inf), finite poses with usable quaternions. Names the first bad field.
    pub fn check(&self) -> Result<(), InvalidCamera> {
        let bad = |field, value: f64, why| Err(InvalidCamera { field, value, why });
        if self.width == 0 {
            return bad("width", 0.0, "image is empty");
        }
        if self.height == 0 {
            return bad("height", 0.0, "image is empty");
        }
        for (field, value) in [("fx", self.fx), ("fy", self.fy)] {
            if !(value.is_finite() && value > 0.0) {
                return bad(field, value, "focal length must be finite and > 0");
            }
        }
        for (field, value) in [("cx", self.cx), ("cy", self.cy)] {
            if !value.is_finite() {
                return bad(field, value, "principal point must be finite");
            }
        }
        if !(self.depth_min.is_finite() && self.depth_min >= 0.0) {
            return bad("depth_min", self.depth_min, "must be finite and >= 0");
        }
        if self.depth_max.is_nan() || self.depth_max <= self.depth_min {
            return bad("depth_max", self.depth_max, "must be > depth_min");
        }
        for (field, pose) in [("base_from_camera", &self.base_from_camera), ("world_from_base", &self.world_from_base)]
        {
            if !pose.is_valid() {
                let value =
                    pose.translation.iter().chain(&pose.rotation_xyzw).copied().find(|c| !c.is_finite()).unwrap_or(0.0);
                return bad(field, value, "pose must be finite with a non-zero quaternion");
            }
        }
        Ok(())
    }

    /// Whether the camera info is usable; see [`CameraInfo::check`].
    pub fn is_valid(&self) -> bool {
        self.check().is_ok()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: &[f64], b: &[f64]) -> bool {
        a.iter().zip(b).all(|(x, y)| (x - y).abs() < 1e-9)
    }

    #[test]
    fn compose_and_inverse_agree_with_points() {
        let a_from_b = Pose3 { translation: [1.0, 2.0, 3.0], rotation_xyzw: [0.1, -0.3, 0.2, 0.9] };
        let b_from_c = Pose3::from_translation_yaw([0.5, 0.0, -1.0], 0.7);
        let p = [0.3, -0.2, 1.5];
        let via = a_from_b.transform_point(b_from_c.transform_point(p));
        assert!(close(&a_from_b.compose(&b_from_c).transform_point(p), &via));
        let back = a_from_b.inverse().transform_point(a_from_b.transform_point(p));
        assert!(close(&back, &p));
        // Rotation matrix -> quaternion -> rotation matrix, for each branch of Shepperd's method.
        for q in [[0.1, -0.3, 0.2, 0.9], [0.9, 0.1, -0.2, 0.05], [0.1, 0.95, 0.2, -0.05], [0.0, 0.1, 0.99, 0.02]] {
            let pose = Pose3 { translation: [1.0, 2.0, 3.0], rotation_xyzw: q };
            let again = Pose3::from_rotation_matrix(pose.rotation_matrix(), pose.translation);
            assert!(close(&again.transform_point(p), &pose.transform_point(p)), "{q:?}");
        }
    }

    #[test]
    fn floor_to_i64_is_floor() {
        for v in [
            0.0,
            -0.0,
            0.5,
            -0.5,
            1.0,
            -1.0,
            2.999_999,
            -2.000_001,
            1e17,
            -1e17,
            1e300,
            -1e300,
            f64::MIN_POSITIVE,
            -f64::MIN_POSITIVE,
        ] {
            let expect = v.floor().clamp(i64::MIN as f64, i64::MAX as f64) as i64;
            assert_eq!(floor_to_i64(v), expect, "{v:e}");
        }
        assert_eq!(floor_to_i64(f64::NAN), i64::MIN);
        assert_eq!(floor_to_i64(f64::INFINITY), i64::MIN);
    }

    #[test]
    fn grid_cells_and_local_frame() {
        let g = GridFrame { width: 200, height: 200, resolution: 0.05, origin_x: -5.0, origin_y: -5.0 };
        assert_eq!(g.cell_of(-5.0, -5.0), Some(Cell { col: 0, row: 0 }));
        assert_eq!(g.cell_of(4.999, 0.0), Some(Cell { col: 199, row: 100 }));
        assert_eq!(g.cell_of(5.0, 0.0), None);
        assert_eq!(g.cell_of(f64::NAN, 0.0), None);
        assert!(close(&g.cell_center(Cell { col: 0, row: 0 }), &[-4.975, -4.975]));
        let base = Pose2 { x: 1.0, y: 2.0, yaw: std::f64::consts::FRAC_PI_2 };
        let l = local_from_world(&base, [1.0, 3.0]);
        assert!(close(&l, &[1.0, 0.0]), "a point 1 m along the heading is straight ahead: {l:?}");
        assert!(close(&world_from_local(&base, l), &[1.0, 3.0]));
    }

    #[test]
    fn projection_inverts_back_projection() {
        let cam = CameraInfo {
            width: 640,
            height: 480,
            fx: 500.0,
            fy: 500.0,
            cx: 320.0,
            cy: 240.0,
            depth_min: 0.1,
            depth_max: 10.0,
            base_from_camera: Pose3::IDENTITY,
            world_from_base: Pose3::IDENTITY,
        };
        let p = cam.back_project_pixel(100, 50, 2.0);
        let uv = cam.project(p).unwrap();
        assert!(close(&uv, &[100.5, 50.5]));
        assert!(cam.project([0.0, 0.0, -1.0]).is_none());
        assert!(!cam.depth_is_valid(f32::NAN) && !cam.depth_is_valid(0.0) && !cam.depth_is_valid(11.0));
        assert_eq!(wrap_angle(3.0 * std::f64::consts::PI), std::f64::consts::PI);
        let ray = cam.ray_of_pixel(100, 50);
        assert!(close(&[ray[0] * 2.0, ray[1] * 2.0, 2.0], &p));
    }

    fn camera(depth_min: f64, depth_max: f64) -> CameraInfo {
        CameraInfo {
            width: 4,
            height: 3,
            fx: 2.0,
            fy: 2.0,
            cx: 2.0,
            cy: 1.5,
            depth_min,
            depth_max,
            base_from_camera: Pose3::IDENTITY,
            world_from_base: Pose3::IDENTITY,
        }
    }

    #[test]
    fn f32_depth_bounds_agree_with_depth_is_valid() {
        let probes = [
            0.0f32,
            -0.0,
            1e-30,
            0.1,
            0.099_999_99,
            0.100_000_01,
            0.3,
            0.5,
            1.0,
            9.999_999,
            10.0,
            10.000_001,
            f32::MAX,
            f32::INFINITY,
            f32::NEG_INFINITY,
            f32::NAN,
            -1.0,
        ];
        for (lo_f64, hi_f64) in [(0.1, 10.0), (0.0, f64::INFINITY), (0.3, 0.5), (1e-40, 1e40)] {
            let cam = camera(lo_f64, hi_f64);
            let (lo, hi) = cam.depth_bounds_f32();
            for d in probes.iter().copied().chain([lo, hi, lo.next_down(), hi.next_up()]) {
                assert_eq!(d >= lo && d <= hi, cam.depth_is_valid(d), "range [{lo_f64}, {hi_f64}], depth {d:e}");
            }
        }
    }

    #[test]
    fn camera_check_names_the_bad_field() {
        type Spoil = fn(&mut CameraInfo);
        let table: [(&str, Spoil); 7] = [
            ("width", |c| c.width = 0),
            ("fx", |c| c.fx = f64::NAN),
            ("fy", |c| c.fy = -1.0),
            ("cy", |c| c.cy = f64::INFINITY),
            ("depth_min", |c| c.depth_min = f64::NAN),
            ("depth_max", |c| c.depth_max = 0.0),
            ("world_from_base", |c| c.world_from_base.translation[1] = f64::NAN),
        ];
        assert_eq!(camera(0.1, 10.0).check(), Ok(()));
        for (field, spoil) in table {
            let mut cam = camera(0.1, 10.0);
            spoil(&mut cam);
            assert_eq!(cam.check().unwrap_err().field, field);
            assert!(!cam.is_valid());
        }
    }

    #[test]
    fn local_grid_is_heading_up_and_centred_on_the_base() {
        let frame = LocalGridFrame {
            width: 100,
            height: 80,
            resolution: 0.05,
            world_from_base: Pose2 { x: 1.0, y: 2.0, yaw: std::f64::consts::FRAC_PI_2 },
        };
        // The base is the grid centre.
        assert!(close(&frame.pixel_of_world([1.0, 2.0]), &[50.0, 40.0]));
        // 1 m ahead (world +y for yaw 90 deg) is 20 cells up.
        assert!(close(&frame.pixel_of_world([1.0, 3.0]), &[50.0, 20.0]));
        // 1 m to the robot's left (world -x) is 20 cells left.
        assert!(close(&frame.pixel_of_world([0.0, 2.0]), &[30.0, 40.0]));
        let cell = frame.cell_of_world([1.0 + 0.01, 3.0 + 0.01]).unwrap();
        assert_eq!(cell, Cell { col: 50, row: 19 });
        let c = frame.cell_center_world(cell);
        assert!(close(&c, &[1.025, 3.025]), "{c:?}");
        assert_eq!(frame.cell_of_world([f64::NAN, 0.0]), None);
        assert_eq!(frame.cell_of_world([1.0, 5.1]), None);
        for uv in [[0.0, 0.0], [12.25, 70.5], [99.9, 1.0]] {
            assert!(close(&frame.pixel_of_world(frame.world_of_pixel(uv)), &uv));
        }
    }
}
