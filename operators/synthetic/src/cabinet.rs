//! The cabinet scene of the projection goldens and benchmarks: a robot's head camera looking at
//! a box-shaped cabinet (with a darker handle bar on its front) standing on a tiled floor in
//! front of a wall. Cast by [`crate::ray`], so depth, colour, mask, occupancy grid and
//! footprint agree exactly.

use crate::ray::{Scene, Shape};
use dataflow_api::geometry::{Cell, GridFrame};
use dataflow_api::messages::sensor::{
    CELL_FREE, CELL_OCCUPIED, CameraInfo, DepthImage, Image, Mask, OccupancyGrid, PixelEncoding, Pose2,
};

/// What the scene contains.
#[derive(Debug, Clone, PartialEq)]
pub struct SceneSpec {
    pub width: u32,
    pub height: u32,
    /// Focal length in pixels (fx = fy).
    pub focal_px: f64,
    /// The robot base in the world.
    pub base: Pose2,
    /// Camera height above the floor and downward pitch, radians.
    pub camera_height_m: f64,
    pub camera_pitch: f64,
    /// Cabinet: axis-aligned box, world `[x_min, y_min, x_max, y_max]`, height.
    pub cabinet: [f64; 4],
    pub cabinet_height_m: f64,
    /// A wall occupying world x in `[wall_x, wall_x + 0.1]`, full width.
    pub wall_x: f64,
}

impl Default for SceneSpec {
    fn default() -> Self {
        SceneSpec {
            width: 320,
            height: 240,
            focal_px: 290.0,
            base: Pose2 { x: 0.0, y: 0.0, yaw: 0.0 },
            camera_height_m: 1.1,
            camera_pitch: 35f64.to_radians(),
            cabinet: [1.5, -0.3, 2.0, 0.3],
            cabinet_height_m: 0.8,
            wall_x: 2.1,
        }
    }
}

/// One rendered frame of a [`SceneSpec`].
#[derive(Debug, Clone)]
pub struct SyntheticFrame {
    pub camera: CameraInfo,
    pub rgb: Image,
    pub depth: DepthImage,
    /// The cabinet's pixels (handle included).
    pub mask: Mask,
    /// Global map 200x200 at 0.05 m, origin (-5, -5): the cabinet and the wall occupied.
    pub occupancy: OccupancyGrid,
    /// R_t: cells of the back-projected masked pixels; c_t: the mean of their centres.
    pub footprint: Vec<Cell>,
    pub centroid: [f64; 2],
    /// The mean of the object points.
    pub points_mean: [f64; 3],
}

/// A head camera on the base: `camera_height_m` up, looking along the base's heading, pitched
/// down by `pitch`.
pub fn head_camera(
    width: u32,
    height: u32,
    focal_px: f64,
    base: Pose2,
    camera_height_m: f64,
    pitch: f64,
) -> CameraInfo {
    CameraInfo::pitched_head(width, height, focal_px, camera_height_m, pitch, 10.0, base.to_pose3())
}

/// The floor, the cabinet and the wall, in this order (a tie goes to the first).
const FLOOR: usize = 0;
const CABINET: usize = 1;

/// Renders the scene.
pub fn render(spec: &SceneSpec) -> SyntheticFrame {
    let camera =
        head_camera(spec.width, spec.height, spec.focal_px, spec.base, spec.camera_height_m, spec.camera_pitch);
    let world_from_camera = camera.world_from_camera();
    let [bx0, by0, bx1, by1] = spec.cabinet;
    let scene = Scene {
        camera: camera.clone(),
        shapes: vec![
            Shape::Floor,
            Shape::Box { min: [bx0, by0, 0.0], max: [bx1, by1, spec.cabinet_height_m] },
            Shape::Box { min: [spec.wall_x, -5.0, 0.0], max: [spec.wall_x + 0.1, 5.0, 2.5] },
        ],
    };
    let n = (spec.width * spec.height) as usize;
    let (mut rgb, mut depth, mut mask) = (Vec::with_capacity(n * 3), Vec::with_capacity(n), vec![0u8; n]);
    for (i, hit) in scene.cast_all().into_iter().enumerate() {
        match hit {
            Some(hit) if hit.depth <= camera.depth_max => {
                let (p, nrm) = (hit.point, hit.normal);
                let colour = match hit.shape {
                    FLOOR => {
                        let tile = ((p[0] / 0.5).floor() as i64 + (p[1] / 0.5).floor() as i64).rem_euclid(2) == 0;
                        if tile { [214, 200, 176] } else { [190, 176, 152] }
                    }
                    CABINET => {
                        // The front face (facing -x, the robot) has a handle bar near its top.
                        let handle = nrm[0] < -0.5
                            && p[2] > spec.cabinet_height_m - 0.15
                            && p[2] < spec.cabinet_height_m - 0.08
                            && (p[1] - (by0 + by1) / 2.0).abs() < 0.2;
                        if handle {
                            [40, 40, 48]
                        } else if nrm[2] > 0.5 {
                            [235, 235, 240]
                        } else if nrm[0].abs() > 0.5 {
                            [200, 200, 210]
                        } else {
                            [170, 170, 185]
                        }
                    }
                    _ => [150, 170, 190],
                };
                rgb.extend(colour);
                depth.push(hit.depth as f32);
                mask[i] = (hit.shape == CABINET) as u8;
            }
            _ => {
                rgb.extend([90, 90, 100]);
                depth.push(f32::INFINITY);
            }
        }
    }
    let mut occupancy = OccupancyGrid {
        width: 200,
        height: 200,
        resolution: 0.05,
        origin_x: -5.0,
        origin_y: -5.0,
        cells: vec![CELL_FREE; 40_000],
        heights: None,
    };
    let grid = GridFrame::of(&occupancy);
    for i in 0..grid.len() {
        let c = grid.cell_center(grid.cell_at(i));
        // A cell is occupied when it touches the solid (closed intervals), so every surface
        // point of the solid falls in an occupied cell.
        let h = grid.resolution / 2.0;
        let overlaps = |lo: f64, hi: f64, v: f64| v + h >= lo && v - h <= hi;
        let in_cabinet = overlaps(bx0, bx1, c[0]) && overlaps(by0, by1, c[1]);
        let in_wall = overlaps(spec.wall_x, spec.wall_x + 0.1, c[0]);
        if in_cabinet || in_wall {
            occupancy.cells[i] = CELL_OCCUPIED;
        }
    }
    // R_t from the masked depth, through the shared conversions.
    let mut cells = std::collections::BTreeSet::new();
    let mut sum = [0.0; 3];
    let mut count = 0usize;
    for (i, &m) in mask.iter().enumerate() {
        if m == 0 {
            continue;
        }
        let (u, v) = (i as u32 % spec.width, i as u32 / spec.width);
        let p = world_from_camera.transform_point(camera.back_project_pixel(u, v, depth[i] as f64));
        if let Some(cell) = grid.cell_of(p[0], p[1]) {
            cells.insert((cell.row, cell.col));
            (0..3).for_each(|j| sum[j] += p[j]);
            count += 1;
        }
    }
    let footprint: Vec<Cell> = cells.into_iter().map(|(row, col)| Cell { col, row }).collect();
    let centroid = if footprint.is_empty() {
        [f64::NAN; 2]
    } else {
        let s = footprint.iter().map(|&c| grid.cell_center(c)).fold([0.0; 2], |a, p| [a[0] + p[0], a[1] + p[1]]);
        [s[0] / footprint.len() as f64, s[1] / footprint.len() as f64]
    };
    let points_mean = if count == 0 { [f64::NAN; 3] } else { sum.map(|s| s / count as f64) };
    SyntheticFrame {
        camera,
        rgb: Image { width: spec.width, height: spec.height, encoding: PixelEncoding::Rgb8, data: rgb },
        depth: DepthImage { width: spec.width, height: spec.height, data: depth },
        mask: Mask { width: spec.width, height: spec.height, data: mask },
        occupancy,
        footprint,
        centroid,
        points_mean,
    }
}

impl SyntheticFrame {
    /// The depth as little-endian bytes, for a `DepthView`.
    pub fn depth_bytes(&self) -> Vec<u8> {
        self.depth.data.iter().flat_map(|v| v.to_le_bytes()).collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_scene_sees_the_cabinet_front_and_the_footprint_lies_on_it() {
        let f = render(&SceneSpec::default());
        assert!(f.mask.pixel_count() > 1000, "{}", f.mask.pixel_count());
        assert!(!f.footprint.is_empty());
        let grid = GridFrame::of(&f.occupancy);
        for &c in &f.footprint {
            assert_eq!(f.occupancy.cells[grid.index(c)], CELL_OCCUPIED, "footprint cell {c:?} is not on the cabinet");
        }
        assert!(f.centroid[0] > 1.4 && f.centroid[0] < 2.0 && f.centroid[1].abs() < 0.3, "{:?}", f.centroid);
    }
}
