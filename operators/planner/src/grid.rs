//! Grids as the planners see them: X_free as a membership mask, and the global map inflated by
//! the robot radius as a traversability mask. World <-> cell conversions come from
//! `dataflow_api::geometry::GridFrame`.

use dataflow_api::geometry::{Cell, GridFrame};
use dataflow_api::messages::sensor::{CELL_FREE, OccupancyGrid};

use crate::error::PlannerError;

/// Checks a grid's shape and georeference.
fn frame_of(grid: &OccupancyGrid, what: &'static str) -> Result<GridFrame, PlannerError> {
    let frame = GridFrame::of(grid);
    if frame.is_empty() || grid.cells.len() != frame.len() {
        return Err(PlannerError::EmptyMap {
            what,
            detail: format!("{}x{} grid with {} cells", grid.width, grid.height, grid.cells.len()),
        });
    }
    if !(frame.resolution.is_finite()
        && frame.resolution > 0.0
        && frame.origin_x.is_finite()
        && frame.origin_y.is_finite())
    {
        return Err(PlannerError::EmptyMap {
            what,
            detail: format!(
                "resolution {} / origin ({}, {}) not finite and positive",
                frame.resolution, frame.origin_x, frame.origin_y
            ),
        });
    }
    Ok(frame)
}

/// X_free as a mask: a world point is in X_free when the cell containing it holds 0.
#[derive(Debug, Clone)]
pub struct FreeSpace {
    pub frame: GridFrame,
    free: Vec<bool>,
}

impl FreeSpace {
    /// X_free from its grid (0 = in X_free; any other value = not).
    pub fn from_grid(grid: &OccupancyGrid) -> Result<FreeSpace, PlannerError> {
        let frame = frame_of(grid, "X_free")?;
        Ok(FreeSpace { frame, free: grid.cells.iter().map(|&c| c == CELL_FREE).collect() })
    }

    /// Whether a world point lies in X_free (false outside the grid and for NaN).
    #[inline]
    pub fn contains(&self, x: f64, y: f64) -> bool {
        self.frame.cell_of(x, y).is_some_and(|c| self.free[self.frame.index(c)])
    }

    pub fn cell_is_free(&self, cell: Cell) -> bool {
        self.free[self.frame.index(cell)]
    }

    /// Whether some free cell intersects the disk of radius `r` around `centre`, i.e. whether a
    /// point within `r` of `centre` can be in X_free.
    pub fn any_free_within(&self, centre: [f64; 2], r: f64) -> bool {
        self.free_cells_within(centre, r).next().is_some()
    }

    /// Free cells whose square intersects the disk of radius `r` around `centre`.
    pub fn free_cells_within(&self, centre: [f64; 2], r: f64) -> impl Iterator<Item = Cell> + '_ {
        let f = self.frame;
        let res = f.resolution;
        let (c0, r0) = f.cell_coords(centre[0] - r, centre[1] - r);
        let (c1, r1) = f.cell_coords(centre[0] + r, centre[1] + r);
        let clamp = |v: i64, n: u32| v.clamp(0, n as i64 - 1) as u32;
        let empty = c1 < 0 || r1 < 0 || c0 >= f.width as i64 || r0 >= f.height as i64 || c0 == i64::MIN;
        let (c0, c1, r0, r1) = (clamp(c0, f.width), clamp(c1, f.width), clamp(r0, f.height), clamp(r1, f.height));
        (r0..=r1).filter(move |_| !empty).flat_map(move |row| (c0..=c1).map(move |col| Cell { col, row })).filter(
            move |&cell| {
                if !self.cell_is_free(cell) {
                    return false;
                }
                // Distance from the centre to the cell's square.
                let x0 = f.origin_x + cell.col as f64 * res;
                let y0 = f.origin_y + cell.row as f64 * res;
                let dx = (x0 - centre[0]).max(0.0).max(centre[0] - (x0 + res));
                let dy = (y0 - centre[1]).max(0.0).max(centre[1] - (y0 + res));
                dx * dx + dy * dy <= r * r
            },
        )
    }
}

/// How the navigation planners treat cells.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct InflationConfig {
    /// Cells whose centre is within this distance of a blocking cell's centre are blocked.
    pub robot_radius: f64,
    /// Whether unknown cells (255) are traversable (false: they block, like obstacles).
    pub unknown_is_free: bool,
}

/// The global map inflated by the robot radius: `blocked[i]` when the robot's centre cannot be
/// at cell i.
#[derive(Debug, Clone)]
pub struct NavGrid {
    pub frame: GridFrame,
    pub blocked: Vec<bool>,
}

impl NavGrid {
    /// Inflates the global map (0 free, 100 occupied, 255 unknown) by the robot radius.
    pub fn inflate(grid: &OccupancyGrid, config: InflationConfig) -> Result<NavGrid, PlannerError> {
        let frame = frame_of(grid, "global map")?;
        if !(config.robot_radius.is_finite() && config.robot_radius >= 0.0) {
            return Err(PlannerError::InvalidConfig(format!(
                "robot_radius {} must be finite and >= 0",
                config.robot_radius
            )));
        }
        let (w, h) = (frame.width as i64, frame.height as i64);
        let reach = (config.robot_radius / frame.resolution).ceil() as i64;
        // Grid resolutions arrive as f32: compare with a tolerance well below a cell.
        let tolerance = 1e-6 * frame.resolution;
        // Offsets of the cells whose centres are within the radius.
        let offsets: Vec<(i64, i64)> = (-reach..=reach)
            .flat_map(|dr| (-reach..=reach).map(move |dc| (dc, dr)))
            .filter(|&(dc, dr)| {
                ((dc * dc + dr * dr) as f64).sqrt() * frame.resolution <= config.robot_radius + tolerance
            })
            .collect();
        let is_blocking =
            |v: u8| v != CELL_FREE && !(config.unknown_is_free && v == dataflow_api::messages::sensor::CELL_UNKNOWN);
        let mut blocked = vec![false; frame.len()];
        for row in 0..h {
            for col in 0..w {
                if !is_blocking(grid.cells[(row * w + col) as usize]) {
                    continue;
                }
                for &(dc, dr) in &offsets {
                    let (c, r) = (col + dc, row + dr);
                    if c >= 0 && r >= 0 && c < w && r < h {
                        blocked[(r * w + c) as usize] = true;
                    }
                }
            }
        }
        Ok(NavGrid { frame, blocked })
    }

    /// A grid with nothing inflated (`blocked` given directly), for tests and benchmarks.
    pub fn from_blocked(frame: GridFrame, blocked: Vec<bool>) -> NavGrid {
        assert_eq!(blocked.len(), frame.len(), "one flag per cell");
        NavGrid { frame, blocked }
    }

    #[inline]
    pub fn is_free(&self, cell: Cell) -> bool {
        !self.blocked[self.frame.index(cell)]
    }

    /// Whether a world point is in a traversable cell (false outside the grid).
    pub fn point_is_free(&self, x: f64, y: f64) -> bool {
        self.frame.cell_of(x, y).is_some_and(|c| self.is_free(c))
    }

    /// Whether the straight segment between two world points stays in traversable cells,
    /// checked at steps of half a cell.
    pub fn segment_is_free(&self, a: [f64; 2], b: [f64; 2]) -> bool {
        let len = ((b[0] - a[0]).powi(2) + (b[1] - a[1]).powi(2)).sqrt();
        let steps = (len / (0.5 * self.frame.resolution)).ceil().max(1.0) as usize;
        (0..=steps).all(|i| {
            let s = i as f64 / steps as f64;
            self.point_is_free(a[0] + s * (b[0] - a[0]), a[1] + s * (b[1] - a[1]))
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn grid(width: u32, height: u32, cells: Vec<u8>) -> OccupancyGrid {
        OccupancyGrid { width, height, resolution: 0.1, origin_x: 0.0, origin_y: 0.0, cells, heights: None }
    }

    #[test]
    fn free_space_membership_and_disk_query() {
        let mut cells = vec![100; 100];
        cells[5 * 10 + 5] = 0; // cell (5, 5): x, y in [0.5, 0.6)
        let fs = FreeSpace::from_grid(&grid(10, 10, cells)).unwrap();
        assert!(fs.contains(0.55, 0.55));
        assert!(!fs.contains(0.45, 0.55));
        assert!(!fs.contains(f64::NAN, 0.5));
        assert!(!fs.contains(-3.0, 0.5));
        assert!(fs.any_free_within([0.2, 0.55], 0.31), "disk reaches the cell's left edge at 0.5");
        assert!(!fs.any_free_within([0.2, 0.55], 0.29));
        assert!(!fs.any_free_within([50.0, 50.0], 1.0), "a disk far outside the grid");
        assert!(!fs.any_free_within([f64::NAN, 0.0], 1.0));
    }

    #[test]
    fn malformed_grids_are_typed_errors() {
        assert!(matches!(FreeSpace::from_grid(&grid(0, 0, vec![])), Err(PlannerError::EmptyMap { .. })));
        assert!(matches!(FreeSpace::from_grid(&grid(3, 3, vec![0; 4])), Err(PlannerError::EmptyMap { .. })));
        let mut g = grid(2, 2, vec![0; 4]);
        g.resolution = f32::NAN;
        assert!(matches!(
            NavGrid::inflate(&g, InflationConfig { robot_radius: 0.3, unknown_is_free: false }),
            Err(PlannerError::EmptyMap { .. })
        ));
    }

    #[test]
    fn inflation_blocks_cells_within_the_radius() {
        let mut cells = vec![0; 11 * 11];
        cells[5 * 11 + 5] = 100;
        cells[0] = 255;
        let nav = NavGrid::inflate(&grid(11, 11, cells), InflationConfig { robot_radius: 0.2, unknown_is_free: true })
            .unwrap();
        let blocked = |c, r| !nav.is_free(Cell { col: c, row: r });
        assert!(blocked(5, 5) && blocked(7, 5) && blocked(5, 3) && blocked(6, 6));
        assert!(!blocked(8, 5) && !blocked(7, 7), "(2,2) cells away is 0.28 m > 0.2 m");
        assert!(!blocked(0, 0), "unknown is free when configured so");
        assert!(nav.segment_is_free([0.05, 0.05], [1.05, 0.05]));
        assert!(!nav.segment_is_free([0.05, 0.55], [1.05, 0.55]));
    }
}
