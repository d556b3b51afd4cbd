//! Depth back-projection: depth pixels -> camera -> base -> world, the object footprint
//! R_t with its centroid c_t on the global map grid, and the perceived surface of the whole
//! frame (the highest point per map cell, [`Backprojector::surface`]).
//!
//! A pixel (u, v) with a valid depth d becomes `point_in_world = world_from_camera *
//! (d * [ray_x(u), ray_y(v), 1])` with the pixel-centre rays of
//! [`CameraInfo::ray_of_pixel`] and `world_from_camera = world_from_base * base_from_camera`
//! (both from the [`CameraInfo`]). Depths that are 0, NaN, infinite or outside
//! `[depth_min, depth_max]` are skipped and counted ([`CameraInfo::depth_is_valid`]).
//!
//! Speed: the rays are separable (x depends only on u, y only on v), so the ray table is two
//! short arrays, rebuilt only when the intrinsics change. Per frame the rotation is folded
//! into them (`R * [rx, ry, 1] = rx * R_col0 + (ry * R_col1 + R_col2)`), so a pixel costs
//! one load, two compares and three multiply-adds in f32 (plain `a * b + c`: `mul_add`
//! without a hardware FMA target feature is a slow library call). Output buffers are kept and reused,
//! so steady-state calls do not allocate. Depth is read in place from the [`DepthView`].
//!
//! **Surface** (issue 12: obstacle heights from the robot's own sensing). Every valid pixel of
//! the frame is back-projected (the full-frame arithmetic, point for point the same as
//! [`Backprojector::full_frame`]) and binned onto the map grid in the same pass: a cell keeps
//! its highest point. A cell with a point is seen: value 100 (occupied) if that height exceeds
//! `floor_tolerance_m` (the floor's own points, within the depth noise, are not obstacles),
//! else 0 (free) with the height clamped at 0 (the floor). A cell with no point is unknown:
//! value 255, height NaN. Points off the grid are dropped and counted; points below the floor
//! (`z < -floor_tolerance_m`: noise, or a hole the map does not model) are dropped and counted
//! too, so they neither raise nor reveal a cell.
//!
//! **Checked tops.** The highest point seen in a cell is a lower bound of what stands there:
//! its top only when the space above it was seen. A wall whose face leaves the image (through
//! the top row; near the sides of a pitched-down view, whose side planes lean outwards, through
//! the side columns) or disappears behind something nearer (a cabinet above, a hanging shelf)
//! would otherwise look as tall as the view lets it look, and a reach over it would be judged
//! possible. So, with [`SurfaceSettings::check_tops`] (the default), five columns of each
//! occupied cell (over its highest point, and over four points spread over the cell, since
//! something taller may stand in another part of it) are walked up from the cell's highest
//! point to the view's edge in steps of about twice the tolerance below (at least
//! [`COLUMN_STEP_M`]), each sample projected into the image (through `dataflow_api::geometry`)
//! and judged by where the rays of the 2 x 2 pixels nearest its projection end:
//!
//! - in the cell (grown by the tolerance: one pixel's footprint plus [`COLUMN_DEPTH_MARGIN_M`])
//!   at the sample's height or above: something is there (a face going on up, a shelf's board
//!   above a gap): the height rises to the sample;
//! - in the cell but lower, or outside it and farther than the column: empty there;
//! - outside the cell and nearer than the column (an occluder), or no valid depth at any of
//!   the four: the top is not measured (a pixel without depth, a dropout, is no evidence).
//!
//! At the view's edge (the image's border, or the camera's own plane) the height stands if
//! the last judged sample was empty, and is not measured if something was still there (a
//! wall leaving the view). A cell whose top is not measured stays occupied with height NaN.
//! So a measured height is, up to one step, never below the top of what the camera could
//! see in that cell (the tests check it on random scenes). What floats wholly above the view
//! is out of any single frame's reach: a shelf seen from 3 m, whose boards are above the view,
//! keeps the height of the bottom seen through the gap.

use dataflow_api::geometry::{Cell, GridFrame, InvalidCamera};
use dataflow_api::messages::perception::Footprint;
use dataflow_api::messages::sensor::{
    CELL_FREE, CELL_OCCUPIED, CELL_UNKNOWN, CameraInfo, DepthEncoding, DepthSample, DepthView, F32Metres, MaskView,
    OccupancyGrid, Pose3, U16Millimetres,
};
use thiserror::Error;

/// Why a back-projection could not be done. Every variant names the cause.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum BackprojectError {
    #[error("invalid camera info: {0}")]
    Camera(#[from] InvalidCamera),
    #[error("depth image is {depth_width}x{depth_height} but the camera info says {camera_width}x{camera_height}")]
    DepthSizeMismatch { depth_width: u32, depth_height: u32, camera_width: u32, camera_height: u32 },
    #[error("depth image is {width}x{height} but carries {bytes} bytes (expected {expected}: 4 per pixel)")]
    DepthBytes { width: u32, height: u32, bytes: usize, expected: usize },
    #[error("mask is {mask_width}x{mask_height} but the depth image is {depth_width}x{depth_height}")]
    MaskSizeMismatch { mask_width: u32, mask_height: u32, depth_width: u32, depth_height: u32 },
    #[error("mask is {width}x{height} but carries {bytes} bytes (expected one per pixel)")]
    MaskBytes { width: u32, height: u32, bytes: usize },
    #[error("the mask of `{object}` is empty: no pixel to back-project")]
    EmptyMask { object: String },
    #[error(
        "all {masked} masked pixels of `{object}` have invalid depth (0, NaN, inf or outside [{depth_min}, {depth_max}] m)"
    )]
    AllDepthInvalid { object: String, masked: u32, depth_min: f64, depth_max: f64 },
    #[error("all {pixels} depth pixels are invalid (0, NaN, inf or outside [{depth_min}, {depth_max}] m)")]
    FrameDepthInvalid { pixels: u32, depth_min: f64, depth_max: f64 },
    #[error(
        "all {points} points of `{object}` fall outside the map ({width}x{height} cells of {resolution} m from ({origin_x}, {origin_y})); nearest point ({x:.3}, {y:.3})"
    )]
    ObjectOutsideMap {
        object: String,
        points: u32,
        width: u32,
        height: u32,
        resolution: f64,
        origin_x: f64,
        origin_y: f64,
        x: f64,
        y: f64,
    },
    #[error("map georeference is unusable: resolution {resolution}, origin ({origin_x}, {origin_y})")]
    InvalidGrid { resolution: f64, origin_x: f64, origin_y: f64 },
    #[error("the map is empty (0 cells)")]
    EmptyGrid,
    #[error(
        "all {points} valid points of the frame fall outside the map ({width}x{height} cells of {resolution} m from ({origin_x}, {origin_y})): the camera pose or the map is wrong"
    )]
    FrameOutsideMap { points: u32, width: u32, height: u32, resolution: f64, origin_x: f64, origin_y: f64 },
    #[error("floor_tolerance_m = {value}: must be finite and >= 0")]
    FloorTolerance { value: f64 },
}

/// Tolerance of "a ray ends at the column, at the sample's height", on top of one pixel's
/// footprint at the sample (metres; ours: 0.005, above the simulated depth's rounding).
pub const COLUMN_DEPTH_MARGIN_M: f64 = 0.005;
/// Smallest step of the walk up a cell's column (metres; ours: 0.01). The step is twice the
/// tolerance at the sample, so a top surface one step under a sample is not taken for a face
/// at it; a measured height may be one step under the true top.
pub const COLUMN_STEP_M: f64 = 0.01;
/// The walk gives up (height NaN) after this many steps (at least 4 m of column).
const COLUMN_MAX_STEPS: u32 = 400;

/// How [`Backprojector::surface`] reads the frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SurfaceSettings {
    /// Points up to this height (metres) are the floor, not obstacles; points below its
    /// negative are noise and dropped.
    pub floor_tolerance_m: f64,
    /// Follow each occupied cell's column up (module docs, "Checked tops"): a height stands
    /// only where the space above was seen; elsewhere NaN. Off: the raw highest point.
    pub check_tops: bool,
}

impl Default for SurfaceSettings {
    fn default() -> Self {
        SurfaceSettings { floor_tolerance_m: 0.03, check_tops: true }
    }
}

/// The perceived surface of one frame: the grid (borrowed from the [`Backprojector`]'s
/// reused buffer) and what happened to the frame's pixels and cells.
#[derive(Debug)]
pub struct Surface<'a> {
    /// On the requested grid frame; cells 0 / 100 / 255 and a heights layer (see the module docs).
    pub grid: &'a OccupancyGrid,
    /// Points that landed on the map at or above `-floor_tolerance_m` (the binned points).
    pub point_count: u32,
    /// Pixels skipped for invalid depth.
    pub invalid_count: u32,
    /// Valid points whose (x, y) fell outside the map.
    pub outside_map_count: u32,
    /// Points on the map below `-floor_tolerance_m`.
    pub below_floor_count: u32,
    /// Occupied cells whose top was not seen (height NaN), by the column check.
    pub unmeasured_top_count: u32,
    /// Occupied cells whose height the column check raised (a face going on up).
    pub raised_count: u32,
}

/// World points of a full frame, borrowed from the [`Backprojector`]'s reused buffer.
#[derive(Debug)]
pub struct FullFrame<'a> {
    /// Valid pixels' world points, in row-major pixel order.
    pub points: &'a [[f32; 3]],
    /// Pixels skipped for invalid depth.
    pub invalid_count: u32,
}

/// The object: its world points and its footprint on the map.
#[derive(Debug, Clone, PartialEq)]
pub struct ObjectProjection {
    /// World points of the masked pixels with valid depth that fall inside the map, in
    /// row-major pixel order.
    pub points: Vec<[f32; 3]>,
    pub footprint: Footprint,
}

/// One column of a cell to walk up ([`Backprojector::column_top`]).
struct Column<'a> {
    grid: &'a GridFrame,
    cell: Cell,
    /// World (x, y) of the column.
    xy: [f64; 2],
    /// Where the walk starts: the cell's highest point's z.
    z0: f64,
    /// The pixel of that point when the column is over it (its own pixel is not judged).
    start: Option<(usize, usize)>,
}

/// Cached separable pixel rays for one set of intrinsics.
#[derive(Debug, Default)]
struct Rays {
    /// `(width, height, fx, fy, cx, cy)` bits the table was built for.
    key: Option<(u32, u32, u64, u64, u64, u64)>,
    /// `(u + 0.5 - cx) / fx` per column.
    x: Vec<f32>,
    /// `(v + 0.5 - cy) / fy` per row.
    y: Vec<f32>,
}

/// The rigid part folded into the rays for one frame (f32).
#[derive(Debug, Clone, Copy)]
struct FrameTransform {
    /// Columns of world_from_camera's rotation.
    col: [[f32; 3]; 3],
    t: [f32; 3],
}

/// Back-projects depth images. Keeps its ray table and buffers between calls.
#[derive(Debug, Default)]
pub struct Backprojector {
    rays: Rays,
    /// Per column: `ray_x(u) * R_col0`, rebuilt per frame.
    column_dirs: Vec<[f32; 3]>,
    /// Full-frame output, `width * height` long once used; the valid prefix is returned.
    frame_points: Vec<[f32; 3]>,
    /// Per map cell: the call generation that last marked it (so no clearing per call).
    cell_marks: Vec<u32>,
    generation: u32,
    /// The surface output, refilled in place (its cells and heights keep their capacity).
    surface: Option<OccupancyGrid>,
    /// Per map cell: the pixel index of its highest point (valid where the cell is seen).
    top_pixels: Vec<u32>,
}

impl Backprojector {
    pub fn new() -> Self {
        Self::default()
    }

    fn prepare(&mut self, depth: &DepthView<'_>, camera: &CameraInfo) -> Result<FrameTransform, BackprojectError> {
        camera.check()?;
        if depth.width != camera.width || depth.height != camera.height {
            return Err(BackprojectError::DepthSizeMismatch {
                depth_width: depth.width,
                depth_height: depth.height,
                camera_width: camera.width,
                camera_height: camera.height,
            });
        }
        let expected = depth.expected_bytes();
        if depth.bytes.len() != expected {
            return Err(BackprojectError::DepthBytes {
                width: depth.width,
                height: depth.height,
                bytes: depth.bytes.len(),
                expected,
            });
        }
        let key = (
            camera.width,
            camera.height,
            camera.fx.to_bits(),
            camera.fy.to_bits(),
            camera.cx.to_bits(),
            camera.cy.to_bits(),
        );
        if self.rays.key != Some(key) {
            self.rays.x = (0..camera.width).map(|u| camera.ray_of_pixel(u, 0)[0] as f32).collect();
            self.rays.y = (0..camera.height).map(|v| camera.ray_of_pixel(0, v)[1] as f32).collect();
            self.rays.key = Some(key);
        }
        let world_from_camera = camera.world_from_camera();
        let r = world_from_camera.rotation_matrix();
        let col = [0, 1, 2].map(|j| [r[0][j] as f32, r[1][j] as f32, r[2][j] as f32]);
        let t = world_from_camera.translation.map(|c| c as f32);
        let c0 = col[0];
        self.column_dirs.clear();
        self.column_dirs.extend(self.rays.x.iter().map(|&rx| [rx * c0[0], rx * c0[1], rx * c0[2]]));
        Ok(FrameTransform { col, t })
    }

    /// `R * [0, ry, 1]` for row v: the part of the world ray shared by the whole row.
    #[inline]
    fn row_dir(&self, tf: &FrameTransform, v: usize) -> [f32; 3] {
        let ry = self.rays.y[v];
        let [_, c1, c2] = tf.col;
        [ry * c1[0] + c2[0], ry * c1[1] + c2[1], ry * c1[2] + c2[2]]
    }

    /// World point of pixel (u, v) at depth `d`: the same arithmetic, in the same order, as
    /// the full-frame loop, so a pixel re-projected here lands exactly where that loop put it.
    #[inline]
    fn point_of_pixel(&self, tf: &FrameTransform, u: usize, v: usize, d: f32) -> [f32; 3] {
        let (c, r, t) = (self.column_dirs[u], self.row_dir(tf, v), tf.t);
        [d * (c[0] + r[0]) + t[0], d * (c[1] + r[1]) + t[1], d * (c[2] + r[2]) + t[2]]
    }

    /// Back-projects every pixel of a frame to the world frame (the full-frame path).
    pub fn full_frame(
        &mut self,
        depth: &DepthView<'_>,
        camera: &CameraInfo,
    ) -> Result<FullFrame<'_>, BackprojectError> {
        let (_, n, invalid_count) = self.fill_frame(depth, camera)?;
        Ok(FullFrame { points: &self.frame_points[..n], invalid_count })
    }

    /// [`Self::fill_frame`]'s loop for one depth encoding (compiled for each): the frame's
    /// points into `frame_points[..n]`, returning `n`.
    fn fill_rows<S: DepthSample>(&mut self, depth: &DepthView<'_>, tf: &FrameTransform, lo: f32, hi: f32) -> usize {
        debug_assert_eq!(depth.encoding, S::ENCODING);
        let t = tf.t;
        let mut n = 0usize;
        for v in 0..depth.height as usize {
            let r = self.row_dir(tf, v);
            // Branch-free compaction: every pixel's point is written at `n`, and `n` moves on
            // only for a valid depth, so an invalid point is overwritten by the next one.
            // (NaN arithmetic is harmless here.) `n <= v * w + u < w * h` keeps the index in range.
            let out = &mut self.frame_points[..];
            for (b, c) in depth.row(v).chunks_exact(S::ENCODING.bytes_per_pixel()).zip(&self.column_dirs) {
                let d = S::metres(b);
                let valid = d >= lo && d <= hi;
                out[n] = [d * (c[0] + r[0]) + t[0], d * (c[1] + r[1]) + t[1], d * (c[2] + r[2]) + t[2]];
                n += valid as usize;
            }
        }
        n
    }

    /// The full-frame loop: fills `frame_points[..n]`; returns the frame's transform, `n` and
    /// the invalid count.
    fn fill_frame(
        &mut self,
        depth: &DepthView<'_>,
        camera: &CameraInfo,
    ) -> Result<(FrameTransform, usize, u32), BackprojectError> {
        let tf = self.prepare(depth, camera)?;
        let (w, h) = (depth.width as usize, depth.height as usize);
        let (lo, hi) = camera.depth_bounds_f32();
        if self.frame_points.len() < w * h {
            self.frame_points.resize(w * h, [0.0; 3]);
        }
        let n = match depth.encoding {
            DepthEncoding::F32Metres => self.fill_rows::<F32Metres>(depth, &tf, lo, hi),
            DepthEncoding::U16Millimetres => self.fill_rows::<U16Millimetres>(depth, &tf, lo, hi),
        };
        let invalid_count = (w * h - n) as u32;
        if n == 0 {
            return Err(BackprojectError::FrameDepthInvalid {
                pixels: (w * h) as u32,
                depth_min: camera.depth_min,
                depth_max: camera.depth_max,
            });
        }
        Ok((tf, n, invalid_count))
    }

    /// [`Self::surface`]'s pass for one depth encoding (compiled for each): every valid pixel's
    /// point binned into `heights` (the running maximum per cell, its pixel in `top_pixels`);
    /// returns (valid, binned, outside the map, below the floor).
    fn bin_rows<S: DepthSample>(
        &mut self,
        depth: &DepthView<'_>,
        tf: &FrameTransform,
        grid: &GridFrame,
        heights: &mut [f32],
        (lo, hi): (f32, f32),
        floor: f32,
    ) -> (u32, u32, u32, u32) {
        debug_assert_eq!(depth.encoding, S::ENCODING);
        let (w, h) = (depth.width as usize, depth.height as usize);
        let t = tf.t;
        let (mut valid, mut binned, mut outside, mut below) = (0u32, 0u32, 0u32, 0u32);
        for v in 0..h {
            let r = self.row_dir(tf, v);
            let row = depth.row(v).chunks_exact(S::ENCODING.bytes_per_pixel());
            for (u, (b, c)) in row.zip(&self.column_dirs).enumerate() {
                let d = S::metres(b);
                if !(d >= lo && d <= hi) {
                    continue;
                }
                valid += 1;
                let p = [d * (c[0] + r[0]) + t[0], d * (c[1] + r[1]) + t[1], d * (c[2] + r[2]) + t[2]];
                let Some(cell) = grid.cell_of(p[0] as f64, p[1] as f64) else {
                    outside += 1;
                    continue;
                };
                if p[2] < -floor {
                    below += 1;
                    continue;
                }
                binned += 1;
                let i = grid.index(cell);
                if p[2] > heights[i] {
                    heights[i] = p[2];
                    self.top_pixels[i] = (v * w + u) as u32;
                }
            }
        }
        (valid, binned, outside, below)
    }

    /// The perceived surface of a frame on `grid` (the map's frame: same size, resolution and
    /// origin): per cell the highest back-projected point, with its top checked (see the
    /// module docs for the values, the floor tolerance and the check). Steady-state calls on
    /// the same frame and grid sizes do not allocate: the returned grid is this
    /// back-projector's buffer.
    ///
    /// Errors: the full frame's (camera, sizes, every depth invalid), an unusable or empty
    /// grid, a bad tolerance, and every valid point off the map.
    pub fn surface(
        &mut self,
        depth: &DepthView<'_>,
        camera: &CameraInfo,
        grid: &GridFrame,
        settings: &SurfaceSettings,
    ) -> Result<Surface<'_>, BackprojectError> {
        if !grid.is_valid() {
            return Err(BackprojectError::InvalidGrid {
                resolution: grid.resolution,
                origin_x: grid.origin_x,
                origin_y: grid.origin_y,
            });
        }
        if grid.is_empty() {
            return Err(BackprojectError::EmptyGrid);
        }
        let tolerance = settings.floor_tolerance_m;
        if !(tolerance.is_finite() && tolerance >= 0.0) {
            return Err(BackprojectError::FloorTolerance { value: tolerance });
        }
        let tf = self.prepare(depth, camera)?;
        let (w, h) = (depth.width as usize, depth.height as usize);
        let (lo, hi) = camera.depth_bounds_f32();

        // Taken out while it is filled (a move, not an allocation) and put back before returning.
        let mut out = self.surface.take().unwrap_or_else(|| OccupancyGrid::new(0, 0, 1.0, 0.0, 0.0, Vec::new()));
        (out.width, out.height, out.resolution, out.origin_x, out.origin_y) =
            (grid.width, grid.height, grid.resolution as f32, grid.origin_x, grid.origin_y);
        out.cells.clear();
        out.cells.resize(grid.len(), CELL_UNKNOWN);
        let heights = out.heights.get_or_insert_with(Vec::new);
        heights.clear();
        // The running maximum; -inf = no point yet (never a point's z: points are finite).
        heights.resize(grid.len(), f32::NEG_INFINITY);
        self.top_pixels.clear();
        self.top_pixels.resize(grid.len(), 0);

        // One pass over the pixels: the full-frame point (same arithmetic as `fill_frame`),
        // binned at once, so the cell's top pixel is known for the check.
        let floor = tolerance as f32;
        let (valid, binned, outside, below) = match depth.encoding {
            DepthEncoding::F32Metres => self.bin_rows::<F32Metres>(depth, &tf, grid, heights, (lo, hi), floor),
            DepthEncoding::U16Millimetres => {
                self.bin_rows::<U16Millimetres>(depth, &tf, grid, heights, (lo, hi), floor)
            }
        };
        if valid == 0 {
            self.surface = Some(out);
            return Err(BackprojectError::FrameDepthInvalid {
                pixels: (w * h) as u32,
                depth_min: camera.depth_min,
                depth_max: camera.depth_max,
            });
        }
        if outside == valid {
            self.surface = Some(out);
            return Err(BackprojectError::FrameOutsideMap {
                points: outside,
                width: grid.width,
                height: grid.height,
                resolution: grid.resolution,
                origin_x: grid.origin_x,
                origin_y: grid.origin_y,
            });
        }

        let camera_from_world = camera.world_from_camera().inverse();
        let (mut unmeasured, mut raised) = (0u32, 0u32);
        for (i, (top, value)) in heights.iter_mut().zip(out.cells.iter_mut()).enumerate() {
            if *top == f32::NEG_INFINITY {
                *top = f32::NAN;
            } else if *top > floor {
                *value = CELL_OCCUPIED;
                if settings.check_tops {
                    let pixel = self.top_pixels[i] as usize;
                    let (u, v) = (pixel % w, pixel / w);
                    let p = self.point_of_pixel(&tf, u, v, depth.at(pixel));
                    // The column over the top point, and over four points spread over the cell
                    // (something taller may stand in another part of the cell).
                    let cell = grid.cell_at(i);
                    let [cx, cy] = grid.cell_center(cell);
                    let inset = 0.35 * grid.resolution;
                    let columns = [
                        ([p[0] as f64, p[1] as f64], Some((u, v))),
                        ([cx - inset, cy - inset], None),
                        ([cx + inset, cy - inset], None),
                        ([cx - inset, cy + inset], None),
                        ([cx + inset, cy + inset], None),
                    ];
                    let mut checked = Some(*top);
                    for (xy, start) in columns {
                        let walk = Column { grid, cell, xy, z0: *top as f64, start };
                        checked = match (checked, self.column_top(&tf, depth, camera, &camera_from_world, &walk)) {
                            (Some(a), Some(b)) => Some(a.max(b)),
                            _ => None,
                        };
                        if checked.is_none() {
                            break;
                        }
                    }
                    match checked {
                        Some(z) if z > *top => {
                            *top = z;
                            raised += 1;
                        }
                        Some(_) => {}
                        None => {
                            *top = f32::NAN;
                            unmeasured += 1;
                        }
                    }
                }
            } else {
                // The floor (within the tolerance): nothing stands above it.
                *value = CELL_FREE;
                *top = top.max(0.0);
            }
        }
        let grid = &*self.surface.insert(out);
        Ok(Surface {
            grid,
            point_count: binned,
            invalid_count: (w * h) as u32 - valid,
            outside_map_count: outside,
            below_floor_count: below,
            unmeasured_top_count: unmeasured,
            raised_count: raised,
        })
    }

    /// The walk up a column of a cell from its highest point's height to where the column
    /// leaves the view: the height of the highest thing seen in the cell along the column if
    /// the rest of the column, up to the view's edge, was seen empty; `None` if not (module
    /// docs).
    ///
    /// Each sample is judged on the 2 x 2 pixels whose centres are nearest its projection (a
    /// sample on an object's silhouette is half a pixel from rays that miss the object; one of
    /// those alone would call the column empty), by where their rays end: in the cell (grown
    /// by the tolerance) at the sample's height or above (something there: the height rises
    /// to the sample); in the cell but lower, or outside it and farther than the column (the
    /// column is empty at the sample); outside it and nearer (an occluder: `None`). The
    /// tolerance is one pixel's footprint at the sample plus [`COLUMN_DEPTH_MARGIN_M`]. The
    /// walk goes on above an empty stretch: a shelf's board above the gap the camera saw its
    /// bottom through still counts.
    fn column_top(
        &self,
        tf: &FrameTransform,
        depth: &DepthView<'_>,
        camera: &CameraInfo,
        camera_from_world: &Pose3,
        walk: &Column<'_>,
    ) -> Option<f32> {
        let (lo, hi) = camera.depth_bounds_f32();
        let (w, h) = (depth.width as i64, depth.height as i64);
        let [x, y] = walk.xy;
        let eye = tf.t.map(|c| c as f64);
        let range_of = |px: f64, py: f64| ((px - eye[0]).powi(2) + (py - eye[1]).powi(2)).sqrt();
        let column_range = range_of(x, y);
        let [cell_x, cell_y] = walk.grid.cell_center(walk.cell);
        let half_cell = walk.grid.resolution / 2.0;
        let per_metre = 1.0 / camera.fx.min(camera.fy);
        let mut height = walk.z0;
        // Whether the last judged sample saw something in the cell (the top itself counts).
        let mut last_was_surface = true;
        let mut sample_z = walk.z0;
        let mut last_block = walk.start.map_or((i64::MIN, i64::MIN), |(u, v)| (u as i64, v as i64));
        let mut at = camera_from_world.transform_point([x, y, sample_z]);
        for _ in 0..COLUMN_MAX_STEPS {
            // The step: twice the tolerance at the sample (so a top surface one step under it
            // is told from a face at it), at least [`COLUMN_STEP_M`].
            let tolerance = COLUMN_DEPTH_MARGIN_M + at[2].abs() * per_metre;
            sample_z += (2.0 * tolerance).max(COLUMN_STEP_M);
            let in_camera = camera_from_world.transform_point([x, y, sample_z]);
            at = in_camera;
            let Some(uv) = camera.project(in_camera) else {
                // Above the camera's plane: the view's edge.
                return (!last_was_surface).then_some(height as f32);
            };
            let block = ((uv[0] - 0.5).floor() as i64, (uv[1] - 0.5).floor() as i64);
            if block.0 < 0 || block.1 < 0 || block.0 + 1 >= w || block.1 + 1 >= h {
                // The view's edge: what is beyond it is not seen. The height stands if the
                // column was seen empty up to here; an object going on out of view does not.
                return (!last_was_surface).then_some(height as f32);
            }
            if block == last_block {
                // The same pixels as the last sample: nothing new to judge.
                continue;
            }
            last_block = block;
            let tolerance = COLUMN_DEPTH_MARGIN_M + in_camera[2] * per_metre;
            let reach = half_cell + tolerance;
            let (mut surface, mut judged) = (false, false);
            for (qu, qv) in [block, (block.0 + 1, block.1), (block.0, block.1 + 1), (block.0 + 1, block.1 + 1)] {
                let d = depth.at((qv * w + qu) as usize);
                if !(d >= lo && d <= hi) {
                    // No depth here (a dropout): no evidence either way.
                    continue;
                }
                judged = true;
                let hit = self.point_of_pixel(tf, qu as usize, qv as usize, d).map(|c| c as f64);
                let in_cell = (hit[0] - cell_x).abs() <= reach && (hit[1] - cell_y).abs() <= reach;
                if in_cell {
                    surface |= hit[2] >= sample_z - tolerance;
                } else if range_of(hit[0], hit[1]) < column_range - tolerance {
                    // Something nearer hides the column here.
                    return None;
                }
            }
            if !judged {
                // No depth at any of the four: nothing tells what is there.
                return None;
            }
            if surface {
                height = sample_z;
            }
            last_was_surface = surface;
        }
        None
    }

    /// Back-projects the masked pixels (the masked path) and discretises the points onto the
    /// map grid: the footprint R_t (cells with at least one point) and its centroid c_t (mean
    /// of the footprint cells' centres, see [`Footprint`]).
    ///
    /// Points whose (x, y) falls outside the grid are dropped and counted in
    /// `outside_map_count`; it is an error only when every valid point does.
    pub fn object(
        &mut self,
        object: &str,
        depth: &DepthView<'_>,
        mask: &MaskView<'_>,
        camera: &CameraInfo,
        grid: &GridFrame,
    ) -> Result<ObjectProjection, BackprojectError> {
        if !grid.is_valid() {
            return Err(BackprojectError::InvalidGrid {
                resolution: grid.resolution,
                origin_x: grid.origin_x,
                origin_y: grid.origin_y,
            });
        }
        if grid.is_empty() {
            return Err(BackprojectError::EmptyGrid);
        }
        let tf = self.prepare(depth, camera)?;
        if mask.width != depth.width || mask.height != depth.height {
            return Err(BackprojectError::MaskSizeMismatch {
                mask_width: mask.width,
                mask_height: mask.height,
                depth_width: depth.width,
                depth_height: depth.height,
            });
        }
        if mask.data.len() != mask.width as usize * mask.height as usize {
            return Err(BackprojectError::MaskBytes { width: mask.width, height: mask.height, bytes: mask.data.len() });
        }
        let (w, h) = (depth.width as usize, depth.height as usize);
        let (lo, hi) = camera.depth_bounds_f32();
        if self.cell_marks.len() != grid.len() {
            self.cell_marks = vec![0; grid.len()];
            self.generation = 0;
        }
        self.generation = self.generation.wrapping_add(1);
        if self.generation == 0 {
            // Wrapped: stale marks could collide with the new generation.
            self.cell_marks.fill(0);
            self.generation = 1;
        }
        let generation = self.generation;

        // One cheap pass to size the output, so the point buffer is allocated once.
        let masked_total = mask.data.iter().filter(|&&m| m != 0).count();
        let mut points = Vec::with_capacity(masked_total);
        let mut cells: Vec<u32> = Vec::new();
        let (mut masked, mut invalid, mut outside) = (0u32, 0u32, 0u32);
        let mut sum = [0.0f64; 3];
        let mut nearest_outside: Option<(f64, [f64; 2])> = None;
        let centre = grid_centre(grid);
        let t = tf.t;
        for v in 0..h {
            let mask_row = &mask.data[v * w..(v + 1) * w];
            if mask_row.iter().all(|&m| m == 0) {
                continue;
            }
            let r = self.row_dir(&tf, v);
            for (u, _) in mask_row.iter().enumerate().filter(|(_, m)| **m != 0) {
                masked += 1;
                let d = depth.at(v * w + u);
                if !(d >= lo && d <= hi) {
                    invalid += 1;
                    continue;
                }
                let c = self.column_dirs[u];
                let p = [d * (c[0] + r[0]) + t[0], d * (c[1] + r[1]) + t[1], d * (c[2] + r[2]) + t[2]];
                // Discretise the published (f32) point, so re-gridding the points gives R_t.
                let (x, y) = (p[0] as f64, p[1] as f64);
                match grid.cell_of(x, y) {
                    Some(cell) => {
                        let i = grid.index(cell);
                        if self.cell_marks[i] != generation {
                            self.cell_marks[i] = generation;
                            cells.push(i as u32);
                        }
                        for k in 0..3 {
                            sum[k] += p[k] as f64;
                        }
                        points.push(p);
                    }
                    None => {
                        outside += 1;
                        let d2 = (x - centre[0]).powi(2) + (y - centre[1]).powi(2);
                        if nearest_outside.is_none_or(|(best, _)| d2 < best) {
                            nearest_outside = Some((d2, [x, y]));
                        }
                    }
                }
            }
        }
        if masked == 0 {
            return Err(BackprojectError::EmptyMask { object: object.to_string() });
        }
        if points.is_empty() && invalid == masked {
            return Err(BackprojectError::AllDepthInvalid {
                object: object.to_string(),
                masked,
                depth_min: camera.depth_min,
                depth_max: camera.depth_max,
            });
        }
        if points.is_empty() {
            let [x, y] = nearest_outside.map(|(_, p)| p).unwrap_or([f64::NAN; 2]);
            return Err(BackprojectError::ObjectOutsideMap {
                object: object.to_string(),
                points: outside,
                width: grid.width,
                height: grid.height,
                resolution: grid.resolution,
                origin_x: grid.origin_x,
                origin_y: grid.origin_y,
                x,
                y,
            });
        }
        cells.sort_unstable();
        let footprint_cells: Vec<Cell> = cells.iter().map(|&i| grid.cell_at(i as usize)).collect();
        let centroid = footprint_centroid(grid, &footprint_cells);
        let n = points.len() as f64;
        let footprint = Footprint {
            object: object.to_string(),
            grid: *grid,
            cells: footprint_cells.iter().map(|c| [c.col, c.row]).collect(),
            centroid,
            points_mean: [sum[0] / n, sum[1] / n, sum[2] / n],
            masked_pixel_count: masked,
            point_count: points.len() as u32,
            invalid_count: invalid,
            outside_map_count: outside,
        };
        Ok(ObjectProjection { points, footprint })
    }
}

/// c_t: the mean of the cells' centres (world metres), summed in the given order.
/// `[NaN, NaN]` for no cells.
pub fn footprint_centroid(grid: &GridFrame, cells: &[Cell]) -> [f64; 2] {
    let mut s = [0.0; 2];
    for &c in cells {
        let [x, y] = grid.cell_center(c);
        s[0] += x;
        s[1] += y;
    }
    let n = cells.len() as f64;
    [s[0] / n, s[1] / n]
}

fn grid_centre(grid: &GridFrame) -> [f64; 2] {
    [
        grid.origin_x + grid.width as f64 * grid.resolution / 2.0,
        grid.origin_y + grid.height as f64 * grid.resolution / 2.0,
    ]
}

#[cfg(test)]
mod tests {
    use super::*;
    use dataflow_api::messages::sensor::{DepthImage, Mask, Pose3};
    use dataflow_synthetic::ray::{Scene, Shape};

    const GRID: GridFrame = GridFrame { width: 200, height: 200, resolution: 0.05, origin_x: -5.0, origin_y: -5.0 };
    const BOX_MIN: [f64; 3] = [1.512, -0.188, 0.0];
    const BOX_MAX: [f64; 3] = [1.838, 0.237, 0.27];

    fn depth_view(d: &DepthImage) -> (Vec<u8>, u32, u32) {
        (d.data.iter().flat_map(|v| v.to_le_bytes()).collect(), d.width, d.height)
    }

    fn view<'a>(bytes: &'a [u8], w: u32, h: u32) -> DepthView<'a> {
        DepthView::metres(w, h, bytes)
    }

    fn mask_view(m: &Mask) -> MaskView<'_> {
        MaskView { width: m.width, height: m.height, pixel_count: m.pixel_count(), bbox: m.bbox(), data: &m.data }
    }

    fn dist(a: [f32; 3], b: [f64; 3]) -> f64 {
        (0..3).map(|k| (a[k] as f64 - b[k]).powi(2)).sum::<f64>().sqrt()
    }

    fn scene_with_box() -> Scene {
        let mut scene = Scene::looking_down(640, 480, 0.8);
        scene.shapes.push(Shape::Floor);
        scene.shapes.push(Shape::Box { min: BOX_MIN, max: BOX_MAX });
        scene
    }

    #[test]
    fn plane_points_are_within_a_millimetre_of_the_analytic_hits() {
        // A tilted plane at a known pose (normal n, offset c: n . p = c) filling the view.
        let n = {
            let v = [-0.8f64, 0.1, 0.3];
            let l = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
            [v[0] / l, v[1] / l, v[2] / l]
        };
        let mut scene = Scene::looking_down(320, 240, 0.5);
        scene.shapes.push(Shape::Plane { normal: n, offset: n[0] * 2.5 + n[2] * 0.2 });
        let (depth, truth) = scene.render();
        let (bytes, w, h) = depth_view(&depth);
        let mut bp = Backprojector::new();
        let frame = bp.full_frame(&view(&bytes, w, h), &scene.camera).unwrap();
        let hits: Vec<[f64; 3]> = truth.iter().filter_map(|t| t.map(|t| t.point)).collect();
        assert!(hits.len() > 50_000, "the plane fills most of the view: {}", hits.len());
        assert_eq!(frame.points.len(), hits.len());
        assert_eq!(frame.invalid_count as usize, (w * h) as usize - hits.len());
        let worst = frame.points.iter().zip(&hits).map(|(p, q)| dist(*p, *q)).fold(0.0, f64::max);
        assert!(worst < 1e-3, "worst point error {worst} m");
        let off_plane = frame
            .points
            .iter()
            .map(|p| (n[0] * p[0] as f64 + n[1] * p[1] as f64 + n[2] * p[2] as f64 - (n[0] * 2.5 + n[2] * 0.2)).abs())
            .fold(0.0, f64::max);
        assert!(off_plane < 1e-3, "{off_plane}");
    }

    #[test]
    fn box_footprint_is_exactly_the_box_cells_with_an_exact_centroid() {
        let scene = scene_with_box();
        let (depth, truth) = scene.render();
        let (bytes, w, h) = depth_view(&depth);
        let mask = Mask {
            width: w,
            height: h,
            data: truth.iter().map(|t| matches!(t, Some(t) if t.shape == 1) as u8).collect(),
        };
        let mut bp = Backprojector::new();
        let out = bp.object("box", &view(&bytes, w, h), &mask_view(&mask), &scene.camera, &GRID).unwrap();

        // Points: every masked pixel, within 1 mm of its analytic hit on the box.
        let hits: Vec<[f64; 3]> = truth.iter().filter_map(|t| t.filter(|t| t.shape == 1).map(|t| t.point)).collect();
        assert_eq!(out.points.len(), hits.len());
        assert!(hits.len() > 5_000, "the box is well sampled: {}", hits.len());
        let worst = out.points.iter().zip(&hits).map(|(p, q)| dist(*p, *q)).fold(0.0, f64::max);
        assert!(worst < 1e-3, "worst point error {worst} m");

        // Footprint: exactly the cells the box's (x, y) extent overlaps.
        let (c0, r0) = GRID.cell_coords(BOX_MIN[0], BOX_MIN[1]);
        let (c1, r1) = GRID.cell_coords(BOX_MAX[0], BOX_MAX[1]);
        let expected: Vec<Cell> =
            (r0..=r1).flat_map(|r| (c0..=c1).map(move |c| Cell { col: c as u32, row: r as u32 })).collect();
        assert_eq!(out.footprint.cells().collect::<Vec<_>>(), expected);
        assert_eq!(expected.len(), 7 * 9);

        // Centroid: the mean of those cells' centres, exactly (same cells, same order).
        assert_eq!(out.footprint.centroid, footprint_centroid(&GRID, &expected));
        // And, computed independently, the centre of the covered cell block.
        let mid = [
            GRID.origin_x + (c0 + c1 + 1) as f64 / 2.0 * GRID.resolution,
            GRID.origin_y + (r0 + r1 + 1) as f64 / 2.0 * GRID.resolution,
        ];
        assert!(
            (out.footprint.centroid[0] - mid[0]).abs() < 1e-12 && (out.footprint.centroid[1] - mid[1]).abs() < 1e-12
        );
        assert_eq!(out.footprint.point_count as usize, hits.len());
        assert_eq!(out.footprint.masked_pixel_count as usize, hits.len());
        assert_eq!((out.footprint.invalid_count, out.footprint.outside_map_count), (0, 0));
    }

    #[test]
    fn invalid_depths_in_the_mask_are_skipped_and_counted() {
        let scene = scene_with_box();
        let (mut depth, truth) = scene.render();
        let box_pixels: Vec<usize> =
            truth.iter().enumerate().filter(|(_, t)| matches!(t, Some(t) if t.shape == 1)).map(|(i, _)| i).collect();
        let spoilers = [0.0f32, f32::NAN, f32::INFINITY, f32::NEG_INFINITY, -1.0, 0.05, 50.0];
        for (k, &i) in box_pixels.iter().step_by(97).enumerate() {
            depth.data[i] = spoilers[k % spoilers.len()];
        }
        let spoiled = box_pixels.iter().step_by(97).count() as u32;
        let (bytes, w, h) = depth_view(&depth);
        let mask = Mask {
            width: w,
            height: h,
            data: truth.iter().map(|t| matches!(t, Some(t) if t.shape == 1) as u8).collect(),
        };
        let mut cam = scene.camera.clone();
        cam.depth_min = 0.1;
        cam.depth_max = 10.0;
        let out = Backprojector::new().object("box", &view(&bytes, w, h), &mask_view(&mask), &cam, &GRID).unwrap();
        assert_eq!(out.footprint.invalid_count, spoiled);
        assert_eq!(out.footprint.point_count as usize, box_pixels.len() - spoiled as usize);
        assert!(out.points.iter().all(|p| p.iter().all(|c| c.is_finite())));
    }

    #[test]
    fn full_frame_agrees_with_the_per_pixel_reference() {
        let mut scene = scene_with_box();
        scene.camera.world_from_base = Pose3::from_translation_yaw([0.4, -0.3, 0.0], 0.35);
        let (depth, _) = scene.render();
        let (bytes, w, h) = depth_view(&depth);
        let cam = &scene.camera;
        let mut bp = Backprojector::new();
        let frame = bp.full_frame(&view(&bytes, w, h), cam).unwrap();
        let wfc = cam.world_from_camera();
        let reference: Vec<[f64; 3]> = (0..h)
            .flat_map(|v| (0..w).map(move |u| (u, v)))
            .filter(|&(u, v)| cam.depth_is_valid(depth.get(u, v)))
            .map(|(u, v)| wfc.transform_point(cam.back_project_pixel(u, v, depth.get(u, v) as f64)))
            .collect();
        assert_eq!(frame.points.len(), reference.len());
        let worst = frame.points.iter().zip(&reference).map(|(p, q)| dist(*p, *q)).fold(0.0, f64::max);
        assert!(worst < 1e-5, "{worst}");
        // The ray table is rebuilt when the intrinsics change.
        let mut wide = cam.clone();
        wide.fx *= 2.0;
        wide.cx += 3.0;
        let again = bp.full_frame(&view(&bytes, w, h), &wide).unwrap();
        let wfc = wide.world_from_camera();
        let (u, v) = (0..h)
            .flat_map(|v| (0..w).map(move |u| (u, v)))
            .find(|&(u, v)| wide.depth_is_valid(depth.get(u, v)))
            .unwrap();
        let first = wfc.transform_point(wide.back_project_pixel(u, v, depth.get(u, v) as f64));
        assert!(dist(again.points[0], first) < 1e-5);
    }

    #[test]
    fn bad_inputs_are_typed_errors_naming_the_cause() {
        let scene = scene_with_box();
        let (depth, truth) = scene.render();
        let (bytes, w, h) = depth_view(&depth);
        let box_mask = Mask {
            width: w,
            height: h,
            data: truth.iter().map(|t| matches!(t, Some(t) if t.shape == 1) as u8).collect(),
        };
        let empty = Mask { width: w, height: h, data: vec![0; (w * h) as usize] };
        let small_mask = Mask { width: w - 1, height: h, data: vec![1; ((w - 1) * h) as usize] };
        let invalid_depth: Vec<u8> =
            (0..w * h).flat_map(|i| [0.0f32, f32::NAN, f32::INFINITY][i as usize % 3].to_le_bytes()).collect();
        let far_grid = GridFrame { origin_x: 100.0, ..GRID };
        let nan_grid = GridFrame { resolution: f64::NAN, ..GRID };
        let mut nan_cam = scene.camera.clone();
        nan_cam.fx = f64::NAN;
        let mut small_cam = scene.camera.clone();
        small_cam.width = w + 1;

        type Case<'a> = (&'a str, &'a [u8], &'a Mask, &'a CameraInfo, &'a GridFrame, fn(&BackprojectError) -> bool);
        let cases: [Case; 7] = [
            ("empty mask", &bytes, &empty, &scene.camera, &GRID, |e| matches!(e, BackprojectError::EmptyMask { .. })),
            (
                "all invalid depth",
                &invalid_depth,
                &box_mask,
                &scene.camera,
                &GRID,
                |e| matches!(e, BackprojectError::AllDepthInvalid { masked, .. } if *masked > 0),
            ),
            (
                "object outside the map",
                &bytes,
                &box_mask,
                &scene.camera,
                &far_grid,
                |e| matches!(e, BackprojectError::ObjectOutsideMap { points, .. } if *points > 0),
            ),
            ("mask size", &bytes, &small_mask, &scene.camera, &GRID, |e| {
                matches!(e, BackprojectError::MaskSizeMismatch { .. })
            }),
            ("depth size", &bytes, &box_mask, &small_cam, &GRID, |e| {
                matches!(e, BackprojectError::DepthSizeMismatch { .. })
            }),
            (
                "NaN camera info",
                &bytes,
                &box_mask,
                &nan_cam,
                &GRID,
                |e| matches!(e, BackprojectError::Camera(c) if c.field == "fx"),
            ),
            ("NaN grid", &bytes, &box_mask, &scene.camera, &nan_grid, |e| {
                matches!(e, BackprojectError::InvalidGrid { .. })
            }),
        ];
        let mut bp = Backprojector::new();
        for (name, depth_bytes, mask, cam, grid, expect) in cases {
            let err = bp.object("box", &view(depth_bytes, w, h), &mask_view(mask), cam, grid).unwrap_err();
            assert!(expect(&err), "{name}: got {err:?}");
            assert!(!err.to_string().is_empty());
        }
        let err = bp.full_frame(&view(&invalid_depth, w, h), &scene.camera).unwrap_err();
        assert!(matches!(err, BackprojectError::FrameDepthInvalid { .. }), "{err:?}");
        assert!(err.to_string().contains("invalid"));
        // The error names the object and the map.
        let err =
            bp.object("dishwasher", &view(&bytes, w, h), &mask_view(&box_mask), &scene.camera, &far_grid).unwrap_err();
        assert!(err.to_string().contains("dishwasher") && err.to_string().contains("outside the map"), "{err}");
    }

    #[test]
    fn points_partly_outside_the_map_are_dropped_and_counted() {
        let scene = scene_with_box();
        let (depth, truth) = scene.render();
        let (bytes, w, h) = depth_view(&depth);
        let mask = Mask {
            width: w,
            height: h,
            data: truth.iter().map(|t| matches!(t, Some(t) if t.shape == 1) as u8).collect(),
        };
        // The map ends at x = 1.70: the box's far part is off the map.
        let grid = GridFrame { width: 134, ..GRID };
        let out =
            Backprojector::new().object("box", &view(&bytes, w, h), &mask_view(&mask), &scene.camera, &grid).unwrap();
        assert!(out.footprint.outside_map_count > 0);
        assert_eq!(out.footprint.point_count + out.footprint.outside_map_count, out.footprint.masked_pixel_count);
        assert!(out.footprint.cells().all(|c| c.col < 134));
        assert!(out.points.iter().all(|p| (p[0] as f64) < 1.70));
    }

    // ------------------------------------------------------------ surface

    const SETTINGS: SurfaceSettings = SurfaceSettings { floor_tolerance_m: 0.03, check_tops: true };
    /// The raw highest point per cell, no column check.
    const RAW: SurfaceSettings = SurfaceSettings { check_tops: false, ..SETTINGS };

    /// The surface computed independently from the full frame's points: per cell the highest z
    /// of the points at or above the floor tolerance, then the value rule. No column check.
    fn reference_surface(points: &[[f32; 3]], grid: &GridFrame, tolerance: f32) -> (Vec<u8>, Vec<f32>) {
        let mut top: Vec<Option<f32>> = vec![None; grid.len()];
        for p in points.iter().filter(|p| p[2] >= -tolerance) {
            if let Some(c) = grid.cell_of(p[0] as f64, p[1] as f64) {
                let t = &mut top[grid.index(c)];
                *t = Some(t.map_or(p[2], |t| t.max(p[2])));
            }
        }
        top.iter()
            .map(|t| match *t {
                None => (CELL_UNKNOWN, f32::NAN),
                Some(z) if z > tolerance => (CELL_OCCUPIED, z),
                Some(z) => (CELL_FREE, z.max(0.0)),
            })
            .unzip()
    }

    fn same_heights(a: &[f32], b: &[f32]) -> bool {
        a.len() == b.len() && a.iter().zip(b).all(|(x, y)| x.to_bits() == y.to_bits() || (x.is_nan() && y.is_nan()))
    }

    /// A ROS 2 camera's millimetres, read in place, back-project exactly as the same depths
    /// converted to f32 metres first: the full frame, the surface and the object.
    #[test]
    fn millimetre_depth_back_projects_exactly_as_its_metres() {
        let scene = scene_with_box();
        let (depth, truth) = scene.render();
        let (w, h) = (depth.width, depth.height);
        let mm: Vec<u16> = depth
            .data
            .iter()
            .map(|&d| if d.is_finite() && d > 0.0 { (d * 1000.0).round() as u16 } else { 0 })
            .collect();
        let mm_bytes: Vec<u8> = mm.iter().flat_map(|v| v.to_le_bytes()).collect();
        let metres_bytes: Vec<u8> = mm.iter().flat_map(|&v| (v as f32 * 0.001).to_le_bytes()).collect();
        let (in_mm, in_metres) = (DepthView::millimetres(w, h, &mm_bytes), view(&metres_bytes, w, h));
        let mask = Mask {
            width: w,
            height: h,
            data: truth.iter().map(|t| matches!(t, Some(t) if t.shape == 1) as u8).collect(),
        };
        let mut bp = Backprojector::new();
        let frame_mm = bp.full_frame(&in_mm, &scene.camera).unwrap().points.to_vec();
        let frame_m = bp.full_frame(&in_metres, &scene.camera).unwrap().points.to_vec();
        assert!(frame_mm.len() > 100_000 && frame_mm == frame_m);
        let surface_mm = bp.surface(&in_mm, &scene.camera, &GRID, &SETTINGS).unwrap().grid.clone();
        let surface_m = bp.surface(&in_metres, &scene.camera, &GRID, &SETTINGS).unwrap().grid.clone();
        assert_eq!(surface_mm.cells, surface_m.cells);
        assert!(same_heights(surface_mm.heights.as_ref().unwrap(), surface_m.heights.as_ref().unwrap()));
        let object_mm = bp.object("box", &in_mm, &mask_view(&mask), &scene.camera, &GRID).unwrap();
        let object_m = bp.object("box", &in_metres, &mask_view(&mask), &scene.camera, &GRID).unwrap();
        assert_eq!(object_mm, object_m);
        // A body of the wrong length for its encoding is refused, naming the sizes.
        let err = bp.full_frame(&DepthView::millimetres(w, h, &metres_bytes), &scene.camera).unwrap_err();
        assert!(err.to_string().contains(&format!("{}", w as usize * h as usize * 2)), "{err}");
    }

    #[test]
    fn surface_of_a_box_on_the_floor_is_the_box_top_the_floor_and_unknown_elsewhere() {
        let scene = scene_with_box();
        let (depth, _) = scene.render();
        let (bytes, w, h) = depth_view(&depth);
        let mut bp = Backprojector::new();
        let frame_points = bp.full_frame(&view(&bytes, w, h), &scene.camera).unwrap().points.to_vec();
        let s = bp.surface(&view(&bytes, w, h), &scene.camera, &GRID, &SETTINGS).unwrap();
        let g = s.grid;
        assert_eq!((g.width, g.height, g.resolution, g.origin_x, g.origin_y), (200, 200, 0.05f32, -5.0, -5.0));
        let heights = g.heights.as_ref().expect("a heights layer");
        assert_eq!((g.cells.len(), heights.len()), (GRID.len(), GRID.len()));
        // Every top is seen (the box is wholly in view): the check changes nothing.
        assert_eq!((s.below_floor_count, s.unmeasured_top_count, s.raised_count, s.outside_map_count), (0, 0, 0, 0));
        assert_eq!(s.point_count as usize, frame_points.len());

        // Every cell as the independent per-cell maximum says.
        let (cells, expected) = reference_surface(&frame_points, &GRID, 0.03);
        assert_eq!(g.cells, cells);
        assert!(same_heights(heights, &expected));

        // Analytic: every cell the box overlaps is occupied at the box top, within 3 mm.
        let (c0, r0) = GRID.cell_coords(BOX_MIN[0], BOX_MIN[1]);
        let (c1, r1) = GRID.cell_coords(BOX_MAX[0], BOX_MAX[1]);
        let box_cells: Vec<usize> =
            (r0..=r1).flat_map(|r| (c0..=c1).map(move |c| GRID.index(Cell { col: c as u32, row: r as u32 }))).collect();
        for &i in &box_cells {
            assert_eq!(g.cells[i], CELL_OCCUPIED, "box cell {:?}", GRID.cell_at(i));
            assert!((heights[i] as f64 - BOX_MAX[2]).abs() < 3e-3, "box cell {:?}: {}", GRID.cell_at(i), heights[i]);
        }
        // Nothing else is above the floor; the seen floor is at 0 (within a millimetre).
        let occupied = g.cells.iter().filter(|&&c| c == CELL_OCCUPIED).count();
        assert_eq!(occupied, box_cells.len());
        let floor: Vec<f32> = (0..GRID.len()).filter(|&i| g.cells[i] == CELL_FREE).map(|i| heights[i]).collect();
        assert!(floor.len() > 1_000, "the floor is seen: {} cells", floor.len());
        assert!(floor.iter().all(|&z| (0.0..1e-3).contains(&z)), "{:?}", floor.iter().fold(0.0f32, |a, &b| a.max(b)));
        // Unseen: the box's shadow (the ray over its far top edge reaches the floor at x = 2.32),
        // and behind the camera. Unknown, height NaN.
        for (x, y) in [(2.0, 0.0), (2.2, 0.02), (-1.0, 0.0), (4.9, 4.9)] {
            let i = GRID.index(GRID.cell_of(x, y).unwrap());
            assert_eq!(g.cells[i], CELL_UNKNOWN, "({x}, {y})");
            assert!(heights[i].is_nan(), "({x}, {y})");
        }
        // The grid travels: it encodes (no infinite height) and decodes to itself.
        use dataflow_api::message::{Decode, Encode};
        let body = g.encode_body().unwrap().to_vec();
        let back = OccupancyGrid::decode_body(&body).unwrap();
        assert_eq!(back.cells, g.cells);
        assert!(same_heights(back.heights.as_ref().unwrap(), heights));
    }

    /// A 2 m wall 2 m ahead and a 0.2 m box 1 m ahead; the head camera (pitched down 0.8 rad)
    /// sees the wall only up to about 0.44 m, where it leaves the image's top row.
    fn scene_with_wall() -> Scene {
        let mut scene = Scene::looking_down(320, 240, 0.8);
        scene.shapes.push(Shape::Floor);
        scene.shapes.push(Shape::Box { min: [2.012, -3.0, 0.0], max: [2.112, 3.0, 2.0] });
        scene.shapes.push(Shape::Box { min: [1.012, -0.113, 0.0], max: [1.188, 0.113, 0.2] });
        scene
    }

    #[test]
    fn a_wall_leaving_the_view_is_occupied_with_an_unmeasured_height() {
        let scene = scene_with_wall();
        let (depth, _) = scene.render();
        let (bytes, w, h) = depth_view(&depth);
        let wall = GRID.index(GRID.cell_of(2.03, 0.0).unwrap());
        let low_box = GRID.index(GRID.cell_of(1.1, 0.0).unwrap());
        let mut bp = Backprojector::new();

        // The raw highest point: the wall looks 0.44 m tall (the hazard the check removes).
        let s = bp.surface(&view(&bytes, w, h), &scene.camera, &GRID, &RAW).unwrap();
        let seen = s.grid.heights.as_ref().unwrap()[wall];
        assert_eq!((s.unmeasured_top_count, s.raised_count), (0, 0));
        assert_eq!(s.grid.cells[wall], CELL_OCCUPIED);
        assert!(seen > 0.3 && seen < 0.6, "{seen}");

        let s = bp.surface(&view(&bytes, w, h), &scene.camera, &GRID, &SETTINGS).unwrap();
        let heights = s.grid.heights.as_ref().unwrap();
        assert_eq!(s.grid.cells[wall], CELL_OCCUPIED);
        assert!(heights[wall].is_nan(), "{}", heights[wall]);
        // Every seen cell of the wall: not measured.
        let wall_cells: Vec<usize> = (0..GRID.len())
            .filter(|&i| s.grid.cells[i] == CELL_OCCUPIED && GRID.cell_center(GRID.cell_at(i))[0] > 2.0)
            .collect();
        assert!(wall_cells.len() >= 20, "{}", wall_cells.len());
        assert!(wall_cells.iter().all(|&i| heights[i].is_nan()));
        assert_eq!(s.unmeasured_top_count as usize, wall_cells.len());
        // The low box is wholly in view: its top is measured.
        assert_eq!(s.grid.cells[low_box], CELL_OCCUPIED);
        assert!((heights[low_box] - 0.2).abs() < 3e-3, "{}", heights[low_box]);
    }

    #[test]
    fn a_top_hidden_behind_a_nearer_object_is_unmeasured() {
        // A hanging cabinet (0.9-1.3 m, 1.2 m ahead) hides the upper part of a 1.1 m box 2.5 m
        // ahead: the camera sees the box's front face up to about 0.47 m only.
        let mut scene = Scene::looking_down(320, 240, 0.5);
        scene.shapes.push(Shape::Floor);
        scene.shapes.push(Shape::Box { min: [1.212, -1.5, 0.9], max: [1.312, 1.5, 1.3] });
        scene.shapes.push(Shape::Box { min: [2.512, -0.388, 0.0], max: [2.812, 0.388, 1.1] });
        let (depth, _) = scene.render();
        let (bytes, w, h) = depth_view(&depth);
        let face = GRID.index(GRID.cell_of(2.52, 0.0).unwrap());
        let mut bp = Backprojector::new();
        let raw = bp.surface(&view(&bytes, w, h), &scene.camera, &GRID, &RAW).unwrap().grid.clone();
        let seen = raw.heights.as_ref().unwrap()[face];
        assert!(seen > 0.3 && seen < 0.6, "the raw height underestimates: {seen}");
        let s = bp.surface(&view(&bytes, w, h), &scene.camera, &GRID, &SETTINGS).unwrap();
        assert_eq!(s.grid.cells[face], CELL_OCCUPIED);
        assert!(s.grid.heights.as_ref().unwrap()[face].is_nan());
        // Nothing occupied keeps a height below 1.1 m behind the cabinet's shadow line.
        let hs = s.grid.heights.as_ref().unwrap();
        for i in (0..GRID.len()).filter(|&i| s.grid.cells[i] == CELL_OCCUPIED) {
            let [x, _] = GRID.cell_center(GRID.cell_at(i));
            if x > 2.4 {
                assert!(hs[i].is_nan() || hs[i] >= 1.1 - 0.03, "cell {:?}: {}", GRID.cell_at(i), hs[i]);
            }
        }
    }

    #[test]
    fn checked_heights_are_never_below_the_true_top_on_random_scenes() {
        // Random boxes (0.1-2 m tall, some floating like shelves and cabinets) in front of a
        // randomly pitched and turned head camera. True top of a cell: the highest box whose
        // footprint (grown by 1 mm for rounding) meets it. Checked heights: at least the true
        // top minus one step, at most a step above it; the raw highest point falls short often.
        let mut rng = dataflow_api::rng::SplitMix64::new(12);
        let (mut measured, mut raw_short, mut unmeasured, mut raised) = (0, 0, 0u32, 0u32);
        let mut worst_step = 0.0f64;
        for scene_index in 0..24 {
            let mut scene = Scene::looking_down(240, 180, rng.range(0.2, 0.9));
            scene.camera.world_from_base =
                Pose3::from_translation_yaw([rng.range(-0.5, 0.5), rng.range(-0.5, 0.5), 0.0], rng.range(-0.4, 0.4));
            scene.shapes.push(Shape::Floor);
            let mut boxes: Vec<([f64; 3], [f64; 3])> = Vec::new();
            while boxes.len() < 5 {
                // Faces at least 5 mm from any cell boundary: a face on a boundary would put
                // a sliver of a box into a cell that its points, rounded, may miss.
                let away = |v: f64| {
                    let cells = ((v - GRID.origin_x) / GRID.resolution).floor();
                    GRID.origin_x
                        + cells * GRID.resolution
                        + (v - GRID.origin_x - cells * GRID.resolution).clamp(0.005, GRID.resolution - 0.005)
                };
                let (x, y) = (away(rng.range(1.0, 4.0)), away(rng.range(-2.0, 2.0)));
                let (sx, sy) = (away(x + rng.range(0.05, 0.8)) - x, away(y + rng.range(0.05, 0.8)) - y);
                let top = rng.range(0.1, 2.0);
                let floating = top > 0.5 && rng.uniform() < 0.3;
                let bottom = if floating { rng.range(0.3, top - 0.15) } else { 0.0 };
                let (min, max) = ([x, y, bottom], [x + sx, y + sy, top]);
                // Apart from each other (no cell shared by two boxes).
                if boxes.iter().all(|(a, b)| {
                    min[0] > b[0] + 0.15 || max[0] < a[0] - 0.15 || min[1] > b[1] + 0.15 || max[1] < a[1] - 0.15
                }) {
                    boxes.push((min, max));
                }
            }
            scene.shapes.extend(boxes.iter().map(|&(min, max)| Shape::Box { min, max }));
            let truth = |cell: Cell| -> f64 {
                let [cx, cy] = GRID.cell_center(cell);
                let half = GRID.resolution / 2.0 + 1e-3;
                boxes
                    .iter()
                    .filter(|(a, b)| cx + half >= a[0] && cx - half <= b[0] && cy + half >= a[1] && cy - half <= b[1])
                    .map(|(_, b)| b[2])
                    .fold(0.0, f64::max)
            };
            let (depth, _) = scene.render();
            let (bytes, w, h) = depth_view(&depth);
            let mut bp = Backprojector::new();
            let raw = bp.surface(&view(&bytes, w, h), &scene.camera, &GRID, &RAW).unwrap().grid.clone();
            let s = bp.surface(&view(&bytes, w, h), &scene.camera, &GRID, &SETTINGS).unwrap();
            (unmeasured, raised) = (unmeasured + s.unmeasured_top_count, raised + s.raised_count);
            let (hs, raw_hs) = (s.grid.heights.as_ref().unwrap(), raw.heights.as_ref().unwrap());
            for i in (0..GRID.len()).filter(|&i| s.grid.cells[i] == CELL_OCCUPIED) {
                let top = truth(GRID.cell_at(i));
                if raw_hs[i] < (top - 0.05) as f32 {
                    raw_short += 1;
                }
                if hs[i].is_nan() {
                    continue;
                }
                measured += 1;
                let z = hs[i] as f64;
                // One step: twice the tolerance at the column's top (its distance from the camera).
                let [cx, cy] = GRID.cell_center(GRID.cell_at(i));
                let eye = scene.camera.world_from_camera().translation;
                let distance = ((cx - eye[0]).powi(2) + (cy - eye[1]).powi(2) + (top - eye[2]).powi(2)).sqrt();
                let step = (2.0 * (COLUMN_DEPTH_MARGIN_M + (distance + 0.1) / scene.camera.fx)).max(COLUMN_STEP_M);
                assert!(
                    z >= top - step - 5e-3 && z <= top + step + 5e-3,
                    "scene {scene_index}, cell {:?}: checked {z}, true top {top}, step {step}",
                    GRID.cell_at(i)
                );
                worst_step = worst_step.max(step);
            }
        }
        // The step stays a few centimetres at these ranges and this small camera.
        assert!(worst_step < 0.07, "{worst_step}");
        assert!(measured > 300, "the check leaves many tops measured: {measured} (unmeasured {unmeasured})");
        assert!(raw_short > 50, "the raw highest point is often short of the top: {raw_short}");
        assert!(unmeasured > 0, "unmeasured {unmeasured} (raised {raised})");
    }

    #[test]
    fn surface_drops_noise_below_the_floor_and_invalid_depth() {
        let scene = scene_with_box();
        let (mut depth, truth) = scene.render();
        // Floor pixels pushed 20 % deeper are below the floor (noise); every 13th pixel is NaN.
        let mut pushed = 0u32;
        for (i, t) in truth.iter().enumerate() {
            if matches!(t, Some(t) if t.shape == 0) && i % 7 == 0 {
                depth.data[i] *= 1.2;
                pushed += 1;
            }
            if i % 13 == 0 {
                depth.data[i] = f32::NAN;
            }
        }
        let (bytes, w, h) = depth_view(&depth);
        let mut bp = Backprojector::new();
        let points = bp.full_frame(&view(&bytes, w, h), &scene.camera).unwrap().points.to_vec();
        let s = bp.surface(&view(&bytes, w, h), &scene.camera, &GRID, &RAW).unwrap();
        let nans = (0..w * h).filter(|i| i % 13 == 0).count() as u32;
        assert!(s.invalid_count >= nans, "{} < {nans}", s.invalid_count);
        assert!(s.below_floor_count > 0 && s.below_floor_count <= pushed, "{} of {pushed}", s.below_floor_count);
        assert_eq!(s.point_count + s.below_floor_count + s.outside_map_count, points.len() as u32);
        let (cells, expected) = reference_surface(&points, &GRID, 0.03);
        assert_eq!(s.grid.cells, cells);
        assert!(same_heights(s.grid.heights.as_ref().unwrap(), &expected));
        assert!(s.grid.heights.as_ref().unwrap().iter().all(|z| z.is_nan() || (0.0..0.3).contains(z)));

        // Checked: the dropouts are no evidence; the box's tops stay measured, at the box top.
        let s = bp.surface(&view(&bytes, w, h), &scene.camera, &GRID, &SETTINGS).unwrap();
        let hs = s.grid.heights.as_ref().unwrap();
        let occupied: Vec<usize> = (0..GRID.len()).filter(|&i| s.grid.cells[i] == CELL_OCCUPIED).collect();
        let measured = occupied.iter().filter(|&&i| hs[i].is_finite()).count();
        assert!(measured * 10 >= occupied.len() * 9, "{measured} of {} measured", occupied.len());
        assert!(occupied.iter().all(|&i| hs[i].is_nan() || (hs[i] as f64 - BOX_MAX[2]).abs() < 3e-3));

        // A floor seen only below the tolerance (a pit 0.2 m down) reveals nothing.
        let mut pit = Scene::looking_down(160, 120, 0.8);
        pit.shapes.push(Shape::Plane { normal: [0.0, 0.0, 1.0], offset: -0.2 });
        let (depth, _) = pit.render();
        let (bytes, w, h) = depth_view(&depth);
        let s = bp.surface(&view(&bytes, w, h), &pit.camera, &GRID, &SETTINGS).unwrap();
        assert_eq!(s.point_count, 0);
        assert!(s.below_floor_count > 10_000);
        assert!(s.grid.cells.iter().all(|&c| c == CELL_UNKNOWN));
        assert!(s.grid.heights.as_ref().unwrap().iter().all(|z| z.is_nan()));
    }

    #[test]
    fn surface_points_off_the_map_are_dropped_and_counted() {
        let scene = scene_with_box();
        let (depth, _) = scene.render();
        let (bytes, w, h) = depth_view(&depth);
        // The map ends at x = 1.70.
        let grid = GridFrame { width: 134, ..GRID };
        let mut bp = Backprojector::new();
        let points = bp.full_frame(&view(&bytes, w, h), &scene.camera).unwrap().points.to_vec();
        let s = bp.surface(&view(&bytes, w, h), &scene.camera, &grid, &SETTINGS).unwrap();
        let off = points.iter().filter(|p| grid.cell_of(p[0] as f64, p[1] as f64).is_none()).count() as u32;
        assert!(off > 10_000);
        assert_eq!(s.outside_map_count, off);
        assert_eq!(s.point_count + off, points.len() as u32);
        assert_eq!((s.grid.width, s.grid.cells.len()), (134, 134 * 200));
    }

    #[test]
    fn surface_buffers_are_reused_without_stale_cells() {
        let boxed = scene_with_box();
        let mut floor_only = Scene::looking_down(640, 480, 0.8);
        floor_only.shapes.push(Shape::Floor);
        let small = GridFrame { width: 60, height: 50, resolution: 0.1, origin_x: -1.0, origin_y: -2.5 };
        let mut reused = Backprojector::new();
        for (scene, grid) in [(&boxed, &GRID), (&floor_only, &GRID), (&boxed, &small), (&boxed, &GRID)] {
            let (depth, _) = scene.render();
            let (bytes, w, h) = depth_view(&depth);
            let got = reused.surface(&view(&bytes, w, h), &scene.camera, grid, &SETTINGS).unwrap().grid.clone();
            let mut fresh = Backprojector::new();
            let want = fresh.surface(&view(&bytes, w, h), &scene.camera, grid, &SETTINGS).unwrap().grid.clone();
            assert_eq!(
                (got.width, got.height, got.resolution, got.cells),
                (want.width, want.height, want.resolution, want.cells)
            );
            assert!(same_heights(got.heights.as_ref().unwrap(), want.heights.as_ref().unwrap()));
        }
    }

    #[test]
    fn bad_surface_inputs_are_typed_errors_naming_the_cause() {
        let scene = scene_with_box();
        let (depth, _) = scene.render();
        let (bytes, w, h) = depth_view(&depth);
        let nothing = vec![0u8; (w * h * 4) as usize];
        let all_nan: Vec<u8> = (0..w * h).flat_map(|_| f32::NAN.to_le_bytes()).collect();
        let mut small_cam = scene.camera.clone();
        small_cam.height = h - 1;
        let mut empty_cam = scene.camera.clone();
        (empty_cam.width, empty_cam.height) = (0, 0);
        let far = GridFrame { origin_x: 100.0, ..GRID };
        let nan_grid = GridFrame { origin_y: f64::NAN, ..GRID };
        let empty_grid = GridFrame { width: 0, ..GRID };
        let negative = SurfaceSettings { floor_tolerance_m: -0.01, ..SETTINGS };
        let nan_tol = SurfaceSettings { floor_tolerance_m: f64::NAN, ..SETTINGS };

        type Case<'a> = (
            &'a str,
            &'a [u8],
            u32,
            u32,
            &'a CameraInfo,
            &'a GridFrame,
            &'a SurfaceSettings,
            fn(&BackprojectError) -> bool,
            &'a str,
        );
        let cases: [Case; 10] = [
            (
                "nothing in range",
                &nothing,
                w,
                h,
                &scene.camera,
                &GRID,
                &SETTINGS,
                |e| matches!(e, BackprojectError::FrameDepthInvalid { .. }),
                "invalid",
            ),
            (
                "all NaN",
                &all_nan,
                w,
                h,
                &scene.camera,
                &GRID,
                &SETTINGS,
                |e| matches!(e, BackprojectError::FrameDepthInvalid { pixels, .. } if *pixels > 0),
                "invalid",
            ),
            (
                "empty frame",
                &[],
                0,
                0,
                &empty_cam,
                &GRID,
                &SETTINGS,
                |e| matches!(e, BackprojectError::Camera(c) if c.field == "width"),
                "width",
            ),
            (
                "depth vs camera size",
                &bytes,
                w,
                h,
                &small_cam,
                &GRID,
                &SETTINGS,
                |e| matches!(e, BackprojectError::DepthSizeMismatch { .. }),
                "camera info says",
            ),
            (
                "bytes vs size",
                &bytes[..bytes.len() - 4],
                w,
                h,
                &scene.camera,
                &GRID,
                &SETTINGS,
                |e| matches!(e, BackprojectError::DepthBytes { .. }),
                "bytes",
            ),
            (
                "frame off the map",
                &bytes,
                w,
                h,
                &scene.camera,
                &far,
                &SETTINGS,
                |e| matches!(e, BackprojectError::FrameOutsideMap { points, .. } if *points > 0),
                "outside the map",
            ),
            (
                "NaN grid",
                &bytes,
                w,
                h,
                &scene.camera,
                &nan_grid,
                &SETTINGS,
                |e| matches!(e, BackprojectError::InvalidGrid { .. }),
                "georeference",
            ),
            (
                "empty grid",
                &bytes,
                w,
                h,
                &scene.camera,
                &empty_grid,
                &SETTINGS,
                |e| matches!(e, BackprojectError::EmptyGrid),
                "empty",
            ),
            (
                "negative tolerance",
                &bytes,
                w,
                h,
                &scene.camera,
                &GRID,
                &negative,
                |e| matches!(e, BackprojectError::FloorTolerance { .. }),
                "floor_tolerance_m",
            ),
            (
                "NaN tolerance",
                &bytes,
                w,
                h,
                &scene.camera,
                &GRID,
                &nan_tol,
                |e| matches!(e, BackprojectError::FloorTolerance { .. }),
                "floor_tolerance_m",
            ),
        ];
        let mut bp = Backprojector::new();
        for (name, bytes, w, h, cam, grid, settings, expect, says) in cases {
            let err = bp.surface(&view(bytes, w, h), cam, grid, settings).unwrap_err();
            assert!(expect(&err), "{name}: got {err:?}");
            assert!(err.to_string().contains(says), "{name}: {err}");
        }
        // After the errors the same back-projector still gives the right surface.
        let good = bp.surface(&view(&bytes, w, h), &scene.camera, &GRID, &SETTINGS).unwrap().grid.clone();
        assert_eq!(
            good.cells,
            Backprojector::new().surface(&view(&bytes, w, h), &scene.camera, &GRID, &SETTINGS).unwrap().grid.cells
        );
        // A mask whose bytes do not match its size is named too.
        let mask = MaskView { width: w, height: h, pixel_count: 0, bbox: None, data: &[1, 1, 1] };
        let err = bp.object("box", &view(&bytes, w, h), &mask, &scene.camera, &GRID).unwrap_err();
        assert!(matches!(err, BackprojectError::MaskBytes { bytes: 3, .. }), "{err:?}");
    }
}
