//! The free space X_free and the egocentric local map M_local.
//!
//! **X_free** (paper, problem formulation): the base positions with clearance >= 0.4 m from
//! every obstacle. On the global grid: a cell is in X_free when it is free (value 0) and the
//! Euclidean distance from its centre to the centre of the nearest obstacle cell is at least
//! `clearance_m`. Obstacle cells are occupied (100) **and unknown (255) cells**: a robot must
//! not plan to stand where the map knows nothing. Cells outside the grid count as unknown, so
//! X_free keeps `clearance_m` from the map's edge too. Optionally the object footprint R_t is
//! added to the obstacles (the object's own cells may be missing from a stale map).
//!
//! The distance is an exact Euclidean distance transform (Felzenszwalb and Huttenlocher,
//! "Distance Transforms of Sampled Functions", 2012: two passes of the 1-D lower envelope of
//! parabolas), not a square dilation, in O(cells).
//!
//! **M_local** (paper, appendix A): the global map resampled into a grid centred on the base
//! and rotated to its heading; see [`LocalGridFrame`] for the layout (forward is up).
//!
//! **Obstacles** (issue 12, with `obstacle_heights`): the global map's cells with a heights
//! layer from the robot's own sensing, the `surface` of `backproject` (per cell the highest
//! back-projected point). The map decides what is occupied; the surface only says how tall:
//! an occupied cell gets the surface's height where the surface saw it above the floor (its
//! value 100 there), else NaN (not measured: as tall as anything, e.g. a wall whose top left
//! the view, a cell the camera never saw, or one it saw only as floor); a free cell 0; an
//! unknown cell NaN. See [`obstacles`].

use dataflow_api::geometry::{Cell, GridFrame, LocalGridFrame};
use dataflow_api::messages::perception::{Footprint, LocalMap};
use dataflow_api::messages::sensor::{
    CELL_FREE, CELL_OCCUPIED, CELL_UNKNOWN, Image, OccupancyGrid, PixelEncoding, Pose2,
};
use dataflow_api::operator::{ConfigError, Validate};
use serde::{Deserialize, Serialize};
use thiserror::Error;

/// X_free cell values (as in the X_free [`OccupancyGrid`]).
pub const IN_X_FREE: u8 = 0;
pub const NOT_IN_X_FREE: u8 = 100;

/// Why the local map could not be built.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum LocalMapError {
    #[error("occupancy grid has {cells} cells for {width}x{height}")]
    GridSize { width: u32, height: u32, cells: usize },
    #[error("occupancy grid is empty (0 cells)")]
    EmptyGrid,
    #[error("occupancy grid georeference is unusable: resolution {resolution}, origin ({origin_x}, {origin_y})")]
    InvalidGrid { resolution: f64, origin_x: f64, origin_y: f64 },
    #[error("occupancy cell {index} has value {value}; expected 0 (free), 100 (occupied) or 255 (unknown)")]
    BadCell { index: usize, value: u8 },
    #[error("base pose ({x}, {y}, {yaw}) is not finite")]
    BadPose { x: f64, y: f64, yaw: f64 },
    #[error("footprint of `{object}` is on a different grid ({footprint:?}) than the occupancy map ({map:?})")]
    FootprintGrid { object: String, footprint: GridFrame, map: GridFrame },
    #[error("footprint of `{object}` has cell ({col}, {row}) outside the {width}x{height} map")]
    FootprintCell { object: String, col: u32, row: u32, width: u32, height: u32 },
    #[error(
        "the surface is on grid {} but the map is on grid {}: the surface must be back-projected on the map's grid",
        show_frame(surface),
        show_frame(map)
    )]
    SurfaceGrid { surface: GridFrame, map: GridFrame },
    #[error("the surface has no heights layer (it must come from `backproject`'s `surface` output)")]
    SurfaceWithoutHeights,
    #[error("surface cell {index} has height {value}: heights must be >= 0 or NaN (unknown)")]
    SurfaceHeight { index: usize, value: f32 },
    #[error("surface: {0}")]
    Surface(Box<LocalMapError>),
    #[error("config: {0}")]
    Config(ConfigError),
}

fn show_frame(f: &GridFrame) -> String {
    format!("{}x{} cells of {} m from ({}, {})", f.width, f.height, f.resolution, f.origin_x, f.origin_y)
}

/// Settings of the free space and the local map. Defaults are the paper's values where it
/// states them (0.4 m clearance, 0.05 m cells) and ours otherwise (stated).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LocalMapConfig {
    /// Minimum clearance of a base position from obstacles, metres (paper: 0.4).
    pub clearance_m: f64,
    /// Mark the object footprint R_t as obstacles before computing X_free.
    pub footprint_is_obstacle: bool,
    /// M_local size in cells (ours: 200 x 200, i.e. 10 m x 10 m, enough for 3 m arrows from
    /// an object up to 2 m away in any direction).
    pub local_width: u32,
    pub local_height: u32,
    /// M_local resolution, metres per cell (paper's map: 0.05).
    pub local_resolution: f64,
    /// Input `surface` (backproject's perceived surface) and output `obstacles` (the map's
    /// cells with perceived heights). Off by default, so graphs without a `surface` stay valid.
    pub obstacle_heights: bool,
}

impl Default for LocalMapConfig {
    fn default() -> Self {
        LocalMapConfig {
            clearance_m: 0.4,
            footprint_is_obstacle: true,
            local_width: 200,
            local_height: 200,
            local_resolution: 0.05,
            obstacle_heights: false,
        }
    }
}

impl Validate for LocalMapConfig {
    fn validate(&self) -> Result<(), ConfigError> {
        if !(self.clearance_m.is_finite() && self.clearance_m >= 0.0) {
            return Err(ConfigError::at("clearance_m", format!("must be finite and >= 0, got {}", self.clearance_m)));
        }
        if !(self.local_resolution.is_finite() && self.local_resolution > 0.0) {
            return Err(ConfigError::at(
                "local_resolution",
                format!("must be finite and > 0, got {}", self.local_resolution),
            ));
        }
        for (field, cells) in [("local_width", self.local_width), ("local_height", self.local_height)] {
            if !(1..=4096).contains(&cells) {
                return Err(ConfigError::at(field, format!("must be 1..=4096 cells, got {cells}")));
            }
        }
        Ok(())
    }
}

/// 1-D squared distance transform of `f` (Felzenszwalb-Huttenlocher): `d[q] = min_p (q - p)^2 + f[p]`.
/// `v`, `z` are scratch (len n and n + 1).
fn edt_1d(f: &[f64], d: &mut [f64], v: &mut [usize], z: &mut [f64]) {
    let n = f.len();
    if n == 0 {
        return;
    }
    let mut k = 0usize;
    v[0] = 0;
    z[0] = f64::NEG_INFINITY;
    z[1] = f64::INFINITY;
    for q in 1..n {
        loop {
            let p = v[k];
            // Intersection of the parabolas rooted at q and p.
            let s = ((f[q] + (q * q) as f64) - (f[p] + (p * p) as f64)) / (2.0 * (q as f64 - p as f64));
            if s <= z[k] && k > 0 {
                k -= 1;
                continue;
            }
            if s <= z[k] {
                // k == 0: q's parabola is below p's everywhere left of z[0] = -inf; replace.
                v[0] = q;
                z[0] = f64::NEG_INFINITY;
                z[1] = f64::INFINITY;
                break;
            }
            k += 1;
            v[k] = q;
            z[k] = s;
            z[k + 1] = f64::INFINITY;
            break;
        }
    }
    k = 0;
    for (q, out) in d.iter_mut().enumerate() {
        while z[k + 1] < q as f64 {
            k += 1;
        }
        let p = v[k];
        let dq = q as f64 - p as f64;
        *out = dq * dq + f[p];
    }
}

/// Exact squared Euclidean distance (in cells, between cell centres) from every cell to the
/// nearest obstacle cell of a `width x height` row-major grid. Cells are exact integers in
/// f64; with no obstacle at all every value exceeds `(width - 1)^2 + (height - 1)^2`.
///
/// # Panics
/// If `is_obstacle.len() != width * height` (a caller bug).
pub fn squared_distance_transform(width: usize, height: usize, is_obstacle: &[bool]) -> Vec<f64> {
    assert_eq!(is_obstacle.len(), width * height, "obstacle mask size");
    let n = width.max(height);
    let (mut f, mut d, mut v, mut z) = (vec![0.0; n], vec![0.0; n], vec![0usize; n], vec![0.0; n + 1]);
    // "No obstacle" as a finite value larger than any real squared distance, small enough that
    // every sum stays an exact integer in f64 (so the result is exact, not just close).
    let far = (2 * (width + height) * (width + height) + 1) as f64;
    let mut out: Vec<f64> = is_obstacle.iter().map(|&o| if o { 0.0 } else { far }).collect();
    // Columns first (along y), then rows (along x).
    for x in 0..width {
        for y in 0..height {
            f[y] = out[y * width + x];
        }
        edt_1d(&f[..height], &mut d[..height], &mut v, &mut z);
        for y in 0..height {
            out[y * width + x] = d[y];
        }
    }
    for y in 0..height {
        let row = &mut out[y * width..(y + 1) * width];
        f[..width].copy_from_slice(row);
        edt_1d(&f[..width], &mut d[..width], &mut v, &mut z);
        row.copy_from_slice(&d[..width]);
    }
    out
}

/// Checks an occupancy grid's shape, georeference and cell values.
pub fn check_grid(grid: &OccupancyGrid) -> Result<GridFrame, LocalMapError> {
    let frame = GridFrame::of(grid);
    if grid.cells.len() != frame.len() {
        return Err(LocalMapError::GridSize { width: grid.width, height: grid.height, cells: grid.cells.len() });
    }
    if frame.is_empty() {
        return Err(LocalMapError::EmptyGrid);
    }
    if !frame.is_valid() {
        return Err(LocalMapError::InvalidGrid {
            resolution: frame.resolution,
            origin_x: frame.origin_x,
            origin_y: frame.origin_y,
        });
    }
    if let Some((index, &value)) =
        grid.cells.iter().enumerate().find(|(_, c)| !matches!(**c, CELL_FREE | CELL_OCCUPIED | CELL_UNKNOWN))
    {
        return Err(LocalMapError::BadCell { index, value });
    }
    Ok(frame)
}

/// X_free on the global grid, with its clearance field.
#[derive(Debug, Clone, PartialEq)]
pub struct FreeSpace {
    /// X_free as an occupancy grid on the global map's georeference: 0 = in X_free, 100 = not.
    pub grid: OccupancyGrid,
    /// Clearance of each cell centre from the nearest obstacle cell centre (or from the nearest
    /// cell just outside the map), metres; 0 on obstacles.
    pub clearance_m: Vec<f64>,
}

/// Computes X_free from the global map (and optionally the object footprint).
pub fn free_space(
    map: &OccupancyGrid,
    footprint: Option<&Footprint>,
    config: &LocalMapConfig,
) -> Result<FreeSpace, LocalMapError> {
    config.validate().map_err(LocalMapError::Config)?;
    let frame = check_grid(map)?;
    let (w, h) = (map.width as usize, map.height as usize);
    // Pad by one ring of unknown cells: outside the map counts as an obstacle. The nearest
    // outside cell of any inside cell lies in that ring, so one ring is enough.
    let (pw, ph) = (w + 2, h + 2);
    let mut obstacle = vec![true; pw * ph];
    for r in 0..h {
        for c in 0..w {
            obstacle[(r + 1) * pw + c + 1] = map.cells[r * w + c] != CELL_FREE;
        }
    }
    if let Some(fp) = footprint.filter(|_| config.footprint_is_obstacle) {
        if fp.grid != frame {
            return Err(LocalMapError::FootprintGrid { object: fp.object.clone(), footprint: fp.grid, map: frame });
        }
        for Cell { col, row } in fp.cells() {
            if col >= map.width || row >= map.height {
                return Err(LocalMapError::FootprintCell {
                    object: fp.object.clone(),
                    col,
                    row,
                    width: map.width,
                    height: map.height,
                });
            }
            obstacle[(row as usize + 1) * pw + col as usize + 1] = true;
        }
    }
    let d2 = squared_distance_transform(pw, ph, &obstacle);
    let res = frame.resolution;
    let mut clearance_m = Vec::with_capacity(w * h);
    let mut cells = Vec::with_capacity(w * h);
    // Compare in cell units squared (exact integers) so the 0.4 m threshold is not blurred by
    // rounding: in X_free <=> d2 * res^2 >= clearance^2.
    let need = (config.clearance_m / res).powi(2);
    for r in 0..h {
        for c in 0..w {
            let d2 = d2[(r + 1) * pw + c + 1];
            let free = !obstacle[(r + 1) * pw + c + 1];
            clearance_m.push(d2.sqrt() * res);
            cells.push(if free && d2 >= need - 1e-9 { IN_X_FREE } else { NOT_IN_X_FREE });
        }
    }
    Ok(FreeSpace {
        grid: OccupancyGrid {
            width: map.width,
            height: map.height,
            resolution: map.resolution,
            origin_x: map.origin_x,
            origin_y: map.origin_y,
            cells,
            heights: None,
        },
        clearance_m,
    })
}

/// The obstacle map: `map`'s cells with a heights layer from `surface` (the perceived surface
/// on the same grid; see the module docs for the rule). The map's own heights layer, if any
/// (the simulator's ground truth), is not used: the heights are the robot's perception.
pub fn obstacles(map: &OccupancyGrid, surface: &OccupancyGrid) -> Result<OccupancyGrid, LocalMapError> {
    let frame = check_grid(map)?;
    let surface_frame = GridFrame::of(surface);
    if surface_frame != frame {
        return Err(LocalMapError::SurfaceGrid { surface: surface_frame, map: frame });
    }
    check_grid(surface).map_err(|e| LocalMapError::Surface(Box::new(e)))?;
    let surface_heights = surface.heights.as_ref().ok_or(LocalMapError::SurfaceWithoutHeights)?;
    if surface_heights.len() != surface.cells.len() {
        let e = LocalMapError::GridSize { width: surface.width, height: surface.height, cells: surface_heights.len() };
        return Err(LocalMapError::Surface(Box::new(e)));
    }
    if let Some((index, &value)) =
        surface_heights.iter().enumerate().find(|(_, h)| !(h.is_nan() || (h.is_finite() && **h >= 0.0)))
    {
        return Err(LocalMapError::SurfaceHeight { index, value });
    }
    let heights = map
        .cells
        .iter()
        .zip(&surface.cells)
        .zip(surface_heights)
        .map(|((&cell, &seen), &top)| match (cell, seen) {
            (CELL_FREE, _) => 0.0,
            (CELL_OCCUPIED, CELL_OCCUPIED) => top,
            // Occupied but not seen above the floor, or unknown: not measured.
            _ => f32::NAN,
        })
        .collect();
    Ok(OccupancyGrid {
        width: map.width,
        height: map.height,
        resolution: map.resolution,
        origin_x: map.origin_x,
        origin_y: map.origin_y,
        cells: map.cells.clone(),
        heights: Some(heights),
    })
}

/// M_local: the occupancy map and X_free resampled (nearest cell) into the egocentric,
/// heading-aligned grid centred on `world_from_base`. Local cells whose centre is outside the
/// global map are unknown (255) and not in X_free (100).
pub fn local_map(
    map: &OccupancyGrid,
    x_free: &OccupancyGrid,
    world_from_base: &Pose2,
    config: &LocalMapConfig,
) -> Result<LocalMap, LocalMapError> {
    config.validate().map_err(LocalMapError::Config)?;
    let frame = check_grid(map)?;
    if !world_from_base.is_finite() {
        return Err(LocalMapError::BadPose { x: world_from_base.x, y: world_from_base.y, yaw: world_from_base.yaw });
    }
    if GridFrame::of(x_free) != frame || x_free.cells.len() != map.cells.len() {
        return Err(LocalMapError::GridSize { width: x_free.width, height: x_free.height, cells: x_free.cells.len() });
    }
    let local = LocalGridFrame {
        width: config.local_width,
        height: config.local_height,
        resolution: config.local_resolution,
        world_from_base: *world_from_base,
    };
    let mut occupancy = Vec::with_capacity(local.len());
    let mut free = Vec::with_capacity(local.len());
    for row in 0..local.height {
        for col in 0..local.width {
            let [x, y] = local.cell_center_world(Cell { col, row });
            match frame.cell_of(x, y) {
                Some(cell) => {
                    let i = frame.index(cell);
                    occupancy.push(map.cells[i]);
                    free.push(x_free.cells[i]);
                }
                None => {
                    occupancy.push(CELL_UNKNOWN);
                    free.push(NOT_IN_X_FREE);
                }
            }
        }
    }
    Ok(LocalMap { frame: local, occupancy, x_free: free })
}

/// M_local drawn for viewing (Foxglove, logs): an RGB8 image of the local map, row 0 at the
/// top (forward up). Colours: in X_free white (255), free but too close to an obstacle light
/// grey (200), unknown mid grey (128), occupied black (0); the base's cell red.
pub fn local_map_image(local: &LocalMap) -> Image {
    let f = &local.frame;
    let mut data = Vec::with_capacity(f.len() * 3);
    for (&occ, &free) in local.occupancy.iter().zip(&local.x_free) {
        let g = match (occ, free) {
            (_, IN_X_FREE) => 255,
            (CELL_FREE, _) => 200,
            (CELL_OCCUPIED, _) => 0,
            _ => 128,
        };
        data.extend([g, g, g]);
    }
    let base = f.pixel_of_local([0.0, 0.0]);
    let (u, v) = (base[0].floor(), base[1].floor());
    if u >= 0.0 && v >= 0.0 && u < f.width as f64 && v < f.height as f64 {
        let i = (v as usize * f.width as usize + u as usize) * 3;
        data[i..i + 3].copy_from_slice(&[255, 0, 0]);
    }
    Image { width: f.width, height: f.height, encoding: PixelEncoding::Rgb8, data }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn brute_force(w: usize, h: usize, obstacle: &[bool]) -> Vec<f64> {
        let obstacles: Vec<(i64, i64)> =
            (0..w * h).filter(|&i| obstacle[i]).map(|i| ((i % w) as i64, (i / w) as i64)).collect();
        (0..w * h)
            .map(|i| {
                let (x, y) = ((i % w) as i64, (i / w) as i64);
                obstacles
                    .iter()
                    .map(|&(ox, oy)| ((x - ox).pow(2) + (y - oy).pow(2)) as f64)
                    .fold(f64::INFINITY, f64::min)
            })
            .collect()
    }

    #[test]
    fn distance_transform_equals_brute_force_on_random_maps() {
        let mut rng = dataflow_api::rng::SplitMix64::new(7);
        for trial in 0..60 {
            let w = 1 + (rng.next_u64() % 40) as usize;
            let h = 1 + (rng.next_u64() % 40) as usize;
            let density = [0.002, 0.02, 0.1, 0.5, 0.95][trial % 5];
            let mut obstacle: Vec<bool> = (0..w * h).map(|_| rng.uniform() < density).collect();
            if !obstacle.iter().any(|&o| o) {
                obstacle[(rng.next_u64() as usize) % (w * h)] = true;
            }
            let fast = squared_distance_transform(w, h, &obstacle);
            let slow = brute_force(w, h, &obstacle);
            assert_eq!(fast, slow, "trial {trial}: {w}x{h} density {density}");
        }
        // No obstacle at all: everything is far.
        assert!(squared_distance_transform(5, 3, &[false; 15]).iter().all(|&d| d > (4 * 4 + 2 * 2) as f64));
    }

    fn grid(w: u32, h: u32, cells: Vec<u8>) -> OccupancyGrid {
        OccupancyGrid { width: w, height: h, resolution: 0.05, origin_x: -1.0, origin_y: -2.0, cells, heights: None }
    }

    #[test]
    fn x_free_respects_the_clearance_on_random_maps() {
        let mut rng = dataflow_api::rng::SplitMix64::new(11);
        let config = LocalMapConfig::default();
        for _ in 0..10 {
            let (w, h) = (60u32, 50u32);
            let cells: Vec<u8> = (0..w * h)
                .map(|_| match rng.uniform() {
                    u if u < 0.01 => CELL_OCCUPIED,
                    u if u < 0.015 => CELL_UNKNOWN,
                    _ => CELL_FREE,
                })
                .collect();
            let map = grid(w, h, cells);
            let fs = free_space(&map, None, &config).unwrap();
            let frame = GridFrame::of(&map);
            let obstacles: Vec<[f64; 2]> = (0..map.cells.len())
                .filter(|&i| map.cells[i] != CELL_FREE)
                .map(|i| frame.cell_center(frame.cell_at(i)))
                .collect();
            for i in 0..map.cells.len() {
                let p = frame.cell_center(frame.cell_at(i));
                // Nearest obstacle: map obstacles and the ring of cells just outside the map.
                let cell = frame.cell_at(i);
                let res = frame.resolution;
                let to_edge =
                    [cell.col + 1, w - cell.col, cell.row + 1, h - cell.row].into_iter().min().unwrap() as f64 * res;
                let nearest = obstacles
                    .iter()
                    .map(|o| ((p[0] - o[0]).powi(2) + (p[1] - o[1]).powi(2)).sqrt())
                    .fold(to_edge, f64::min);
                let expect = map.cells[i] == CELL_FREE && nearest >= 0.4 - 1e-9;
                assert_eq!(fs.grid.cells[i] == IN_X_FREE, expect, "cell {cell:?}: nearest obstacle {nearest} m");
                assert!((fs.clearance_m[i] - nearest).abs() < 1e-9);
            }
            assert!(fs.grid.cells.contains(&IN_X_FREE) && fs.grid.cells.contains(&NOT_IN_X_FREE));
        }
    }

    #[test]
    fn clearance_is_euclidean_not_a_square_dilation() {
        // One obstacle in the middle of a large free map: X_free's boundary is a circle of
        // radius 0.4 m = 8 cells. (8, 0) is exactly at 0.4 m (in X_free); the diagonal (6, 6)
        // is 8.49 cells away (in X_free), which a square dilation of 8 would exclude; (5, 6) is
        // 7.81 cells away (not in X_free).
        let (w, h) = (41u32, 41u32);
        let mut cells = vec![CELL_FREE; (w * h) as usize];
        cells[(20 * w + 20) as usize] = CELL_OCCUPIED;
        let fs = free_space(&grid(w, h, cells), None, &LocalMapConfig::default()).unwrap();
        let at = |dc: i32, dr: i32| fs.grid.cells[((20 + dr) as u32 * w + (20 + dc) as u32) as usize];
        assert_eq!(at(8, 0), IN_X_FREE);
        assert_eq!(at(7, 0), NOT_IN_X_FREE);
        assert_eq!(at(6, 6), IN_X_FREE);
        assert_eq!(at(5, 6), NOT_IN_X_FREE);
        assert_eq!(at(0, 0), NOT_IN_X_FREE);
        // The map edge is 20 cells away from the centre: far enough; 7 cells from the edge is not.
        assert_eq!(fs.grid.cells[(20 * w + 7) as usize], IN_X_FREE);
        assert_eq!(fs.grid.cells[(20 * w + 6) as usize], NOT_IN_X_FREE);
    }

    #[test]
    fn unknown_cells_and_the_footprint_are_obstacles() {
        let (w, h) = (41u32, 41u32);
        let mut cells = vec![CELL_FREE; (w * h) as usize];
        cells[(20 * w + 20) as usize] = CELL_UNKNOWN;
        let map = grid(w, h, cells);
        let fs = free_space(&map, None, &LocalMapConfig::default()).unwrap();
        assert_eq!(fs.grid.cells[(20 * w + 25) as usize], NOT_IN_X_FREE, "5 cells from an unknown cell");
        let fp = Footprint {
            object: "box".into(),
            grid: GridFrame::of(&map),
            cells: vec![[10, 10]],
            centroid: [0.0, 0.0],
            points_mean: [0.0; 3],
            masked_pixel_count: 1,
            point_count: 1,
            invalid_count: 0,
            outside_map_count: 0,
        };
        let with = free_space(&map, Some(&fp), &LocalMapConfig::default()).unwrap();
        assert_eq!(fs.grid.cells[(10 * w + 14) as usize], IN_X_FREE);
        assert_eq!(with.grid.cells[(10 * w + 14) as usize], NOT_IN_X_FREE, "4 cells from the footprint");
        let off = LocalMapConfig { footprint_is_obstacle: false, ..Default::default() };
        assert_eq!(free_space(&map, Some(&fp), &off).unwrap(), fs);
    }

    #[test]
    fn bad_maps_and_poses_are_typed_errors() {
        let ok = grid(3, 2, vec![0; 6]);
        let c = LocalMapConfig::default();
        assert!(matches!(free_space(&grid(3, 2, vec![0; 5]), None, &c), Err(LocalMapError::GridSize { .. })));
        assert!(matches!(free_space(&grid(0, 0, vec![]), None, &c), Err(LocalMapError::EmptyGrid)));
        assert!(matches!(
            free_space(&grid(3, 2, vec![0, 0, 7, 0, 0, 0]), None, &c),
            Err(LocalMapError::BadCell { index: 2, value: 7 })
        ));
        let nan = OccupancyGrid { resolution: f32::NAN, ..ok.clone() };
        assert!(matches!(free_space(&nan, None, &c), Err(LocalMapError::InvalidGrid { .. })));
        let bad = LocalMapConfig { clearance_m: f64::NAN, ..Default::default() };
        assert!(matches!(free_space(&ok, None, &bad), Err(LocalMapError::Config(e)) if e.path == "clearance_m"));
        let fp = Footprint {
            object: "box".into(),
            grid: GridFrame::of(&ok),
            cells: vec![[3, 0]],
            centroid: [0.0; 2],
            points_mean: [0.0; 3],
            masked_pixel_count: 1,
            point_count: 1,
            invalid_count: 0,
            outside_map_count: 0,
        };
        assert!(matches!(free_space(&ok, Some(&fp), &c), Err(LocalMapError::FootprintCell { col: 3, .. })));
        let other = Footprint { grid: GridFrame { origin_x: 9.0, ..fp.grid }, cells: vec![], ..fp };
        assert!(matches!(free_space(&ok, Some(&other), &c), Err(LocalMapError::FootprintGrid { .. })));
        let fs = free_space(&ok, None, &c).unwrap();
        let err = local_map(&ok, &fs.grid, &Pose2 { x: f64::NAN, y: 0.0, yaw: 0.0 }, &c).unwrap_err();
        assert!(matches!(err, LocalMapError::BadPose { .. }) && err.to_string().contains("not finite"));
    }

    #[test]
    fn local_map_is_the_global_map_rotated_to_the_heading() {
        // A map with one occupied cell; the robot faces it from 1 m away, at a 90 deg heading.
        let (w, h) = (100u32, 100u32);
        let mut cells = vec![CELL_FREE; (w * h) as usize];
        let map0 = grid(w, h, cells.clone());
        let frame = GridFrame::of(&map0);
        let target = frame.cell_of(1.0, 1.0).unwrap();
        cells[frame.index(target)] = CELL_OCCUPIED;
        let map = grid(w, h, cells);
        let fs = free_space(&map, None, &LocalMapConfig::default()).unwrap();
        let base = Pose2 { x: 1.0, y: 0.0, yaw: std::f64::consts::FRAC_PI_2 };
        let config = LocalMapConfig { local_width: 60, local_height: 60, ..Default::default() };
        let lm = local_map(&map, &fs.grid, &base, &config).unwrap();
        let occupied: Vec<Cell> = (0..lm.frame.len())
            .filter(|&i| lm.occupancy[i] == CELL_OCCUPIED)
            .map(|i| Cell { col: (i % 60) as u32, row: (i / 60) as u32 })
            .collect();
        // Straight ahead, 1 m = 20 cells up from the centre (row 30 - 20 = 10), centred (col 29 or 30).
        assert_eq!(occupied.len(), 1, "{occupied:?}");
        let cell = occupied[0];
        assert!(cell.row == 9 || cell.row == 10, "{cell:?}");
        assert!(cell.col == 29 || cell.col == 30, "{cell:?}");
        let [x, y] = lm.frame.cell_center_world(cell);
        assert_eq!(frame.cell_of(x, y), Some(target));
        // X_free travels along: the obstacle's surroundings are not in X_free.
        assert_eq!(lm.x_free[lm.frame.index(cell)], NOT_IN_X_FREE);
        let img = local_map_image(&lm);
        assert_eq!((img.width, img.height, img.data.len()), (60, 60, 60 * 60 * 3));
        assert_eq!(&img.data[(30 * 60 + 30) * 3..][..3], &[255, 0, 0], "the base is red at the centre");
        let i = lm.frame.index(cell) * 3;
        assert_eq!(&img.data[i..i + 3], &[0, 0, 0], "the obstacle is black");
        // Local cells off the global map (the map spans x in [-1, 4), y in [-2, 3)) are unknown.
        let far = LocalMapConfig { local_width: 200, local_height: 200, ..Default::default() };
        let lm = local_map(&map, &fs.grid, &base, &far).unwrap();
        assert_eq!(lm.occupancy[0], CELL_UNKNOWN);
        assert_eq!(lm.x_free[0], NOT_IN_X_FREE);
    }

    // ------------------------------------------------------------ obstacles

    const MAP_FRAME: GridFrame =
        GridFrame { width: 120, height: 100, resolution: 0.05f32 as f64, origin_x: -2.0, origin_y: -2.5 };
    /// The table: a 0.04 m top at 0.72 m on legs too thin to matter, 1.5-2.0 m ahead.
    const TABLE_MIN: [f64; 3] = [1.512, -0.388, 0.68];
    const TABLE_MAX: [f64; 3] = [1.988, 0.412, 0.72];

    fn cells_overlapping(min: [f64; 2], max: [f64; 2]) -> Vec<usize> {
        let (c0, r0) = MAP_FRAME.cell_coords(min[0], min[1]);
        let (c1, r1) = MAP_FRAME.cell_coords(max[0], max[1]);
        (r0..=r1).flat_map(|r| (c0..=c1).map(move |c| MAP_FRAME.index(Cell { col: c as u32, row: r as u32 }))).collect()
    }

    /// The perceived surface of a table seen by the head camera (pitched down 0.5 rad: it sees
    /// the table top, not the floor under it), on the map's grid.
    fn table_surface() -> OccupancyGrid {
        use crate::backproject::{Backprojector, SurfaceSettings};
        use dataflow_api::messages::sensor::DepthView;
        use dataflow_synthetic::ray::{Scene, Shape};
        let mut scene = Scene::looking_down(320, 240, 0.5);
        scene.shapes.extend([Shape::Floor, Shape::Box { min: TABLE_MIN, max: TABLE_MAX }]);
        let (depth, _) = scene.render();
        let bytes: Vec<u8> = depth.data.iter().flat_map(|d| d.to_le_bytes()).collect();
        let view = DepthView::metres(depth.width, depth.height, &bytes);
        let mut bp = Backprojector::new();
        let surface = bp.surface(&view, &scene.camera, &MAP_FRAME, &SurfaceSettings::default()).unwrap();
        assert_eq!(surface.unmeasured_top_count, 0, "the whole table is in view");
        surface.grid.clone()
    }

    #[test]
    fn obstacles_carry_the_perceived_table_top_and_nan_where_unseen() {
        let surface = table_surface();
        let frame = MAP_FRAME;
        let n = frame.len();
        // The map (as the simulator draws it): the table, a cabinet behind the robot, a post
        // beside it on seen floor, an unknown strip; its ground-truth heights must not leak.
        let mut cells = vec![CELL_FREE; n];
        let table = cells_overlapping([TABLE_MIN[0], TABLE_MIN[1]], [TABLE_MAX[0], TABLE_MAX[1]]);
        let cabinet = cells_overlapping([-1.5, -0.3], [-1.2, 0.3]);
        let post = frame.index(frame.cell_of(1.2, 0.6).unwrap());
        let unknown = cells_overlapping([3.0, -2.5], [3.95, 2.45]);
        for &i in table.iter().chain(&cabinet).chain([&post]) {
            cells[i] = CELL_OCCUPIED;
        }
        for &i in &unknown {
            cells[i] = CELL_UNKNOWN;
        }
        let map = OccupancyGrid {
            width: frame.width,
            height: frame.height,
            resolution: frame.resolution as f32,
            origin_x: frame.origin_x,
            origin_y: frame.origin_y,
            cells: cells.clone(),
            heights: Some(vec![9.0; n]),
        };
        assert_eq!(surface.cells[post], CELL_FREE, "the camera sees the floor at the post (the map is stale there)");

        let out = obstacles(&map, &surface).unwrap();
        assert_eq!(GridFrame::of(&out), frame);
        assert_eq!(out.cells, cells, "the map decides what is occupied");
        let h = out.heights.as_ref().unwrap();
        // The map's table cells get the table top (within 3 mm).
        for &i in &table {
            assert!((h[i] as f64 - TABLE_MAX[2]).abs() < 3e-3, "table cell {:?}: {}", frame.cell_at(i), h[i]);
        }
        // Never seen (the cabinet behind the camera), or seen only as floor (the post): NaN.
        assert!(cabinet.iter().all(|&i| h[i].is_nan()));
        assert!(h[post].is_nan());
        assert!(unknown.iter().all(|&i| h[i].is_nan()));
        // Free cells are 0, seen or not.
        assert!((0..n).filter(|&i| cells[i] == CELL_FREE).all(|i| h[i] == 0.0));
        assert!(surface.cells.contains(&CELL_UNKNOWN), "some free map cells were never seen");
        // The output travels (no infinite height).
        use dataflow_api::message::{Decode, Encode};
        let back = OccupancyGrid::decode_body(&out.encode_body().unwrap().to_vec()).unwrap();
        assert_eq!(back.cells, out.cells);
    }

    #[test]
    fn bad_surfaces_are_typed_errors_naming_the_cause() {
        let frame = GridFrame { width: 4, height: 3, resolution: 0.1f32 as f64, origin_x: 1.0, origin_y: 2.0 };
        let plain = |cells: Vec<u8>, heights: Option<Vec<f32>>| OccupancyGrid {
            width: 4,
            height: 3,
            resolution: 0.1,
            origin_x: frame.origin_x,
            origin_y: frame.origin_y,
            cells,
            heights,
        };
        let map = plain(vec![CELL_OCCUPIED; 12], None);
        let good = plain(vec![CELL_OCCUPIED; 12], Some(vec![0.5; 12]));
        let with = |i: usize, v: f32| {
            let mut s = good.clone();
            s.heights.as_mut().unwrap()[i] = v;
            s
        };
        let (negative, infinite, nan) = (with(3, -0.2), with(5, f32::INFINITY), with(1, f32::NAN));
        let shifted = OccupancyGrid { origin_x: 1.05, ..good.clone() };
        let wider = OccupancyGrid { width: 6, cells: vec![0; 18], heights: Some(vec![0.0; 18]), ..good.clone() };
        let bad_cell = OccupancyGrid {
            cells: {
                let mut c = good.cells.clone();
                c[7] = 42;
                c
            },
            ..good.clone()
        };
        let short_heights = OccupancyGrid { heights: Some(vec![0.0; 11]), ..good.clone() };
        let bad_map = plain(vec![CELL_OCCUPIED; 11], None);

        type Case<'a> = (&'a str, &'a OccupancyGrid, &'a OccupancyGrid, fn(&LocalMapError) -> bool, &'a str);
        let cases: [Case; 8] = [
            ("shifted origin", &map, &shifted, |e| matches!(e, LocalMapError::SurfaceGrid { .. }), "(1.05, 2)"),
            (
                "other size",
                &map,
                &wider,
                |e| matches!(e, LocalMapError::SurfaceGrid { surface, .. } if surface.width == 6),
                "6x3",
            ),
            ("no heights", &map, &map, |e| matches!(e, LocalMapError::SurfaceWithoutHeights), "heights layer"),
            (
                "negative height",
                &map,
                &negative,
                |e| matches!(e, LocalMapError::SurfaceHeight { index: 3, .. }),
                "-0.2",
            ),
            ("infinite height", &map, &infinite, |e| matches!(e, LocalMapError::SurfaceHeight { index: 5, .. }), "inf"),
            (
                "bad surface cell",
                &map,
                &bad_cell,
                |e| matches!(e, LocalMapError::Surface(b) if matches!(**b, LocalMapError::BadCell { index: 7, value: 42 })),
                "surface: ",
            ),
            ("short heights", &map, &short_heights, |e| matches!(e, LocalMapError::Surface(_)), "11"),
            ("bad map", &bad_map, &good, |e| matches!(e, LocalMapError::GridSize { cells: 11, .. }), "11 cells"),
        ];
        for (name, map, surface, expect, says) in cases {
            let err = obstacles(map, surface).unwrap_err();
            assert!(expect(&err), "{name}: {err:?}");
            assert!(err.to_string().contains(says), "{name}: {err}");
        }
        // Both frames are named.
        let err = obstacles(&map, &shifted).unwrap_err().to_string();
        assert!(err.contains("from (1.05, 2)") && err.contains("from (1, 2)"), "{err}");
        // A NaN height (occupied, not measured) is fine and stays NaN.
        let out = obstacles(&map, &nan).unwrap();
        let h = out.heights.unwrap();
        assert!(h[1].is_nan() && h[0] == 0.5);
    }
}
