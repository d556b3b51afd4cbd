//! The 12 direction arrows on the floor: their directions (the clock-face numbering of
//! [`dataflow_api::messages::projection`]), fixed colours, and clipping to free space.
//!
//! # Clipping rule
//! An arrow starts at c_t, which lies inside the object, and runs outwards for up to
//! `length_m` (3.0 m). It is clipped against the **global occupancy grid's free cells**
//! (value 0), not X_free: X_free's 0.4 m clearance ring around the object itself would cut every
//! arrow at its root, and the arrows are a direction cue, not a placement. Inside the *exempt
//! disc* around c_t (radius: the farthest footprint cell plus `object_margin_m`) the arrow may
//! cross non-free cells: that is the object itself, including its far side that the camera does
//! not see and the map has as occupied. Past the disc, an arrow that has not reached free space
//! yet may go on crossing non-free cells for up to `support_crossing_m` (the table or counter
//! the object stands on: the paper draws the arrows "from c_t outward into the free space");
//! once it has been in free space it ends just before the next cell that is occupied or unknown
//! and not in R_t. An arrow that finds no free space within the crossing ends just before the
//! first non-free cell past the disc (a wall behind the object), and anywhere an arrow ends at
//! the map edge. An arrow blocked right at the object is kept, short (at most the exempt radius).
//!
//! Known limit: an obstacle closer to c_t than the exempt radius (a thin wall right behind a
//! small object) is crossed by the arrow if free space lies behind it within the disc's rim.

use std::collections::HashSet;
use std::f64::consts::FRAC_PI_3;

use dataflow_api::geometry::{Cell, GridFrame};
use dataflow_api::messages::projection::{ARROW_COUNT, arrow_yaw_in_world};
use dataflow_api::messages::sensor::{CELL_FREE, OccupancyGrid};
use dataflow_api::{ConfigError, Validate};
use serde::{Deserialize, Serialize};

use crate::canvas::Rgb;
use crate::error::{ProjectionError, finite, non_negative, positive};

/// The fixed colour of each arrow, index 1-12 at position 0-11. Direction 1 is red and 2 blue
/// as in the paper; no arrow is orange (the fan F_t), grey or black (the map).
pub const ARROW_COLOURS: [Rgb; 12] = [
    [230, 25, 75],   // 1 red
    [0, 92, 230],    // 2 blue
    [255, 205, 0],   // 3 yellow
    [220, 0, 220],   // 4 magenta
    [0, 200, 220],   // 5 cyan
    [140, 80, 20],   // 6 brown
    [140, 215, 0],   // 7 lime
    [120, 40, 200],  // 8 purple
    [255, 140, 190], // 9 pink
    [0, 0, 128],     // 10 navy
    [0, 128, 128],   // 11 teal
    [128, 0, 0],     // 12 maroon
];

/// Colour of the fan F_t (the paper's "orange reference region").
pub const FAN_COLOUR: Rgb = [255, 140, 0];

/// The colour of arrow `index` (1-12).
pub fn arrow_colour(index: u8) -> Rgb {
    ARROW_COLOURS[(index.clamp(1, ARROW_COUNT) - 1) as usize]
}

/// The paper's ablation variants of the affordance guidance projection.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Variant {
    /// All components: 12 numbered arrows, "A" and the fan F_t.
    #[default]
    Full,
    /// "No 12 Arrows": keeps "A" and F_t, drops the 12 numbered arrows.
    NoArrows,
    /// "No Direction A": the 12 arrows, without "A" and without F_t.
    NoDirection,
    /// "No Projection": the plain RGB image and the raw obstacle map.
    NoProjection,
}

impl Variant {
    pub fn name(self) -> &'static str {
        match self {
            Variant::Full => "full",
            Variant::NoArrows => "no_arrows",
            Variant::NoDirection => "no_direction",
            Variant::NoProjection => "no_projection",
        }
    }
    /// Whether the 12 numbered arrows are drawn in the variant's final images.
    pub fn draws_arrows(self) -> bool {
        matches!(self, Variant::Full | Variant::NoDirection)
    }
    /// Whether "A" (and the fan) are drawn.
    pub fn draws_direction(self) -> bool {
        matches!(self, Variant::Full | Variant::NoArrows)
    }
    /// Whether anything of the projection is drawn (R_t, the robot, arrows).
    pub fn projects(self) -> bool {
        self != Variant::NoProjection
    }
}

/// Geometry of the arrows on the floor.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ArrowLayoutConfig {
    /// Arrow length on the floor, metres (the paper: 3.0 m).
    pub length_m: f64,
    /// How far past the farthest footprint cell an arrow may cross non-free cells while it
    /// leaves the object (its unseen far side), metres.
    pub object_margin_m: f64,
    /// How far past that disc an arrow may still cross non-free cells before it first reaches
    /// free space, metres: the table or counter the object stands on, which the paper's arrows
    /// cross ("from c_t outward into the free space"). An arrow that finds no free cell within
    /// it ends at the first non-free cell past the disc, as before. Default 1.2.
    pub support_crossing_m: f64,
    /// Half-angle of the fan F_t around "A", degrees (the paper: 60).
    pub fan_half_angle_deg: f64,
}

impl Default for ArrowLayoutConfig {
    fn default() -> Self {
        ArrowLayoutConfig {
            length_m: 3.0,
            object_margin_m: 0.3,
            support_crossing_m: 1.2,
            fan_half_angle_deg: FRAC_PI_3.to_degrees(),
        }
    }
}

impl Validate for ArrowLayoutConfig {
    fn validate(&self) -> Result<(), ConfigError> {
        positive("length_m", self.length_m)?;
        non_negative("object_margin_m", self.object_margin_m)?;
        non_negative("support_crossing_m", self.support_crossing_m)?;
        let fan = self.fan_half_angle_deg;
        if !(fan.is_finite() && fan > 0.0 && fan <= 180.0) {
            return Err(ConfigError::at("fan_half_angle_deg", format!("must be in (0, 180] degrees, got {fan}")));
        }
        Ok(())
    }
}

/// One arrow on the floor (world x, y), after clipping.
#[derive(Debug, Clone, PartialEq)]
pub struct FloorArrow {
    pub index: u8,
    pub yaw_in_world: f64,
    pub start: [f64; 2],
    pub end: [f64; 2],
    pub length_m: f64,
    /// Distance from c_t at which the arrow first reaches a free cell outside R_t (where it
    /// leaves the object); `length_m` if it never does.
    pub exit_m: f64,
    pub clipped: bool,
    pub colour: Rgb,
}

impl FloorArrow {
    /// Unit direction in the world.
    pub fn direction(&self) -> [f64; 2] {
        [self.yaw_in_world.cos(), self.yaw_in_world.sin()]
    }
    /// The point `s` metres along the arrow from its start.
    pub fn at(&self, s: f64) -> [f64; 2] {
        let d = self.direction();
        [self.start[0] + s * d[0], self.start[1] + s * d[1]]
    }
}

/// The scene the arrows are laid out in: the target footprint and the robot.
#[derive(Debug, Clone, Copy)]
pub struct ArrowScene<'a> {
    /// c_t, world x, y.
    pub centroid: [f64; 2],
    /// R_t: cells of `occupancy`'s grid.
    pub footprint: &'a [Cell],
    /// The global occupancy grid (world-aligned).
    pub occupancy: &'a OccupancyGrid,
    /// The robot's heading (base yaw), radians: the numbering is relative to it.
    pub heading_yaw: f64,
}

/// Checks the grid and the footprint against each other; shared by every renderer.
pub(crate) fn check_scene(scene: &ArrowScene<'_>) -> Result<GridFrame, ProjectionError> {
    finite("centroid c_t", &scene.centroid)?;
    finite("heading yaw", &[scene.heading_yaw])?;
    let g = scene.occupancy;
    if g.width == 0 || g.height == 0 || g.cells.len() != g.width as usize * g.height as usize {
        return Err(ProjectionError::InvalidGrid(format!("{} cells for {}x{}", g.cells.len(), g.width, g.height)));
    }
    if !(g.resolution.is_finite() && g.resolution > 0.0 && g.origin_x.is_finite() && g.origin_y.is_finite()) {
        return Err(ProjectionError::InvalidGrid(format!(
            "resolution {} / origin ({}, {})",
            g.resolution, g.origin_x, g.origin_y
        )));
    }
    let frame = GridFrame::of(g);
    if scene.footprint.is_empty() {
        return Err(ProjectionError::EmptyFootprint);
    }
    if let Some(c) = scene.footprint.iter().find(|c| c.col >= g.width || c.row >= g.height) {
        return Err(ProjectionError::FootprintCellOutsideMap {
            col: c.col,
            row: c.row,
            width: g.width,
            height: g.height,
        });
    }
    if frame.cell_of(scene.centroid[0], scene.centroid[1]).is_none() {
        return Err(ProjectionError::ObjectOutsideMap { centroid: scene.centroid });
    }
    Ok(frame)
}

/// Lays out the 12 arrows around c_t and clips them (see the module docs).
pub fn layout_arrows(scene: &ArrowScene<'_>, config: &ArrowLayoutConfig) -> Result<Vec<FloorArrow>, ProjectionError> {
    config.validate()?;
    let frame = check_scene(scene)?;
    let grid = scene.occupancy;
    let footprint: HashSet<Cell> = scene.footprint.iter().copied().collect();
    let c = scene.centroid;
    let half_diagonal = frame.resolution * std::f64::consts::SQRT_2 / 2.0;
    let farthest = scene
        .footprint
        .iter()
        .map(|&cell| {
            let p = frame.cell_center(cell);
            ((p[0] - c[0]).powi(2) + (p[1] - c[1]).powi(2)).sqrt()
        })
        .fold(0.0, f64::max);
    let exempt_radius = farthest + half_diagonal + config.object_margin_m;
    // A quarter cell: no cell can be stepped over.
    let step = frame.resolution / 4.0;
    let steps = (config.length_m / step).ceil() as usize;

    let mut arrows = Vec::with_capacity(ARROW_COUNT as usize);
    for index in 1..=ARROW_COUNT {
        let yaw = arrow_yaw_in_world(index, scene.heading_yaw).expect("index is 1-12");
        let (dx, dy) = (yaw.cos(), yaw.sin());
        let mut length = config.length_m;
        let mut exit: Option<f64> = None;
        // The first non-free cell past the exempt disc, while the arrow has not reached free
        // space yet: it may be the support the object stands on (crossed) or a wall (the end).
        let mut first_block: Option<f64> = None;
        let mut clipped = false;
        for i in 0..=steps {
            let s = (i as f64 * step).min(config.length_m);
            let p = [c[0] + s * dx, c[1] + s * dy];
            let end_at = match frame.cell_of(p[0], p[1]) {
                None => Some(first_block.filter(|_| exit.is_none()).unwrap_or(s)),
                Some(cell) if footprint.contains(&cell) => None,
                Some(cell) => {
                    let free = grid.cells[frame.index(cell)] == CELL_FREE;
                    if free && exit.is_none() {
                        exit = Some(s);
                    }
                    if free || s <= exempt_radius {
                        None
                    } else if exit.is_some() {
                        // Out in free space (past the object or its support), then an obstacle.
                        Some(s)
                    } else {
                        let b = *first_block.get_or_insert(s);
                        // Still no free space this far past the disc: not a support; end at it.
                        (s > exempt_radius + config.support_crossing_m).then_some(b)
                    }
                }
            };
            if let Some(e) = end_at {
                length = (e - step).max(0.0);
                clipped = true;
                break;
            }
        }
        arrows.push(FloorArrow {
            index,
            yaw_in_world: yaw,
            start: c,
            end: [c[0] + length * dx, c[1] + length * dy],
            length_m: length,
            exit_m: exit.unwrap_or(length).min(length),
            clipped,
            colour: arrow_colour(index),
        });
    }
    Ok(arrows)
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use dataflow_api::messages::sensor::CELL_OCCUPIED;

    /// A 100x100 grid at 0.05 m (5 m square, origin at 0, 0), all free, with a 0.4 m square
    /// object centred at (2.5, 2.5) and a wall along x = 4.0.
    pub(crate) fn test_grid() -> (OccupancyGrid, Vec<Cell>) {
        let mut g = OccupancyGrid {
            width: 100,
            height: 100,
            resolution: 0.05,
            origin_x: 0.0,
            origin_y: 0.0,
            cells: vec![CELL_FREE; 10_000],
            heights: None,
        };
        let mut footprint = Vec::new();
        for row in 46..54 {
            for col in 46..54 {
                g.cells[row * 100 + col] = CELL_OCCUPIED;
                // The camera sees the near half only (the robot looks along +x from the left).
                if col < 50 {
                    footprint.push(Cell { col: col as u32, row: row as u32 });
                }
            }
        }
        for row in 0..100 {
            g.cells[row * 100 + 80] = CELL_OCCUPIED;
        }
        (g, footprint)
    }

    #[test]
    fn arrows_are_numbered_clockwise_from_the_heading_and_clipped_at_obstacles() {
        let (grid, footprint) = test_grid();
        let centroid = [2.3, 2.5];
        let scene = ArrowScene { centroid, footprint: &footprint, occupancy: &grid, heading_yaw: 0.0 };
        let arrows = layout_arrows(&scene, &ArrowLayoutConfig::default()).unwrap();
        assert_eq!(arrows.len(), 12);
        // Arrow 12 points along the heading (+x): through the object's unseen far half (exempt),
        // then clipped just before the wall at x = 4.0.
        let a12 = &arrows[11];
        assert!(a12.clipped);
        assert!(a12.end[0] > 3.98 && a12.end[0] <= 4.0 + 1e-6, "{:?}", a12.end);
        // Arrow 6 points back (-x): clipped at the map edge x = 0.
        let a6 = &arrows[5];
        assert!(a6.clipped && a6.end[0] > -1e-9 && a6.end[0] < 0.02, "{:?}", a6.end);
        // Arrow 3 points to the right (-y) and arrow 9 to the left (+y): 2.5 m to the edge, clipped.
        assert!((arrows[2].end[1] - 0.0).abs() < 0.02 && (arrows[8].end[1] - 5.0).abs() < 0.02);
        // Arrow 1 is 30 deg clockwise from the heading; colours are fixed.
        assert!((arrows[0].yaw_in_world + 30f64.to_radians()).abs() < 1e-12);
        assert_eq!(arrows[0].colour, [230, 25, 75]);
        assert_eq!(arrows[1].colour, [0, 92, 230]);
        let distinct: HashSet<Rgb> = arrows.iter().map(|a| a.colour).collect();
        assert_eq!(distinct.len(), 12);
    }

    #[test]
    fn an_unclipped_arrow_is_three_metres() {
        let grid = OccupancyGrid {
            width: 200,
            height: 200,
            resolution: 0.05,
            origin_x: -5.0,
            origin_y: -5.0,
            cells: vec![CELL_FREE; 40_000],
            heights: None,
        };
        let footprint = [Cell { col: 100, row: 100 }];
        let scene = ArrowScene { centroid: [0.025, 0.025], footprint: &footprint, occupancy: &grid, heading_yaw: 1.0 };
        for a in layout_arrows(&scene, &ArrowLayoutConfig::default()).unwrap() {
            assert!(!a.clipped && (a.length_m - 3.0).abs() < 1e-12, "arrow {}", a.index);
        }
    }

    /// A mug (one cell) in the middle of a 1.2 m x 0.8 m table (occupied cells) with a wall
    /// 0.3 m behind the table: arrows cross the table into free space and run on; the arrow into
    /// the wall finds no free space within the crossing and ends at the table, short.
    #[test]
    fn arrows_cross_the_support_into_free_space_but_not_a_wall() {
        let res = 0.05;
        let mut cells = vec![CELL_FREE; 200 * 200];
        let at = |x: f64, y: f64| ((y / res) as usize) * 200 + (x / res) as usize;
        for row in 0..200 {
            for col in 0..200 {
                let (x, y) = (col as f64 * res + 0.025, row as f64 * res + 0.025);
                let table = (x - 5.0).abs() < 0.6 && (y - 5.0).abs() < 0.4;
                let wall = (5.7..6.9).contains(&x);
                if table || wall {
                    cells[at(x, y)] = 100;
                }
            }
        }
        let grid = OccupancyGrid {
            width: 200,
            height: 200,
            resolution: res as f32,
            origin_x: 0.0,
            origin_y: 0.0,
            cells,
            heights: None,
        };
        let footprint = [Cell { col: 100, row: 100 }];
        let scene = ArrowScene { centroid: [5.025, 5.025], footprint: &footprint, occupancy: &grid, heading_yaw: 0.0 };
        let arrows = layout_arrows(&scene, &ArrowLayoutConfig::default()).unwrap();
        // Arrow 6 points back (-x): across 0.6 m of table, then 3 m in all over free floor.
        let a6 = &arrows[5];
        assert!(!a6.clipped && (a6.length_m - 3.0).abs() < 1e-9, "{a6:?}");
        assert!((a6.exit_m - 0.6).abs() < 0.06, "leaves the table at its edge: {}", a6.exit_m);
        // Arrow 3 (-y, clockwise from +x) crosses 0.4 m of table, unclipped as well.
        assert!(!arrows[2].clipped, "{:?}", arrows[2]);
        // Arrow 12 (+x): table to x = 5.6, then 0.1 m of free floor, then the wall: it ends there.
        let a12 = &arrows[11];
        assert!(a12.clipped && a12.end[0] > 5.6 && a12.end[0] <= 5.7 + 1e-6, "{a12:?}");
        // Without a crossing allowance the arrows end at the table edge past the exempt disc.
        let strict =
            layout_arrows(&scene, &ArrowLayoutConfig { support_crossing_m: 0.0, ..ArrowLayoutConfig::default() })
                .unwrap();
        assert!(strict[5].clipped && strict[5].length_m < 0.6, "{:?}", strict[5]);
    }

    #[test]
    fn bad_scenes_are_typed_errors() {
        let (grid, footprint) = test_grid();
        let cfg = ArrowLayoutConfig::default();
        let base = ArrowScene { centroid: [2.3, 2.5], footprint: &footprint, occupancy: &grid, heading_yaw: 0.0 };
        let outside = ArrowScene { centroid: [7.0, 2.5], ..base };
        assert_eq!(layout_arrows(&outside, &cfg), Err(ProjectionError::ObjectOutsideMap { centroid: [7.0, 2.5] }));
        let nan = ArrowScene { centroid: [f64::NAN, 2.5], ..base };
        assert!(matches!(layout_arrows(&nan, &cfg), Err(ProjectionError::NonFinite { .. })));
        let empty = ArrowScene { footprint: &[], ..base };
        assert_eq!(layout_arrows(&empty, &cfg), Err(ProjectionError::EmptyFootprint));
        let far_cell = [Cell { col: 500, row: 1 }];
        let bad_cell = ArrowScene { footprint: &far_cell, ..base };
        assert!(matches!(layout_arrows(&bad_cell, &cfg), Err(ProjectionError::FootprintCellOutsideMap { .. })));
        let short = OccupancyGrid { cells: vec![0; 3], ..grid.clone() };
        assert!(matches!(
            layout_arrows(&ArrowScene { occupancy: &short, ..base }, &cfg),
            Err(ProjectionError::InvalidGrid(_))
        ));
        let bad_cfg = ArrowLayoutConfig { length_m: f64::NAN, ..cfg };
        assert!(matches!(layout_arrows(&base, &bad_cfg), Err(ProjectionError::InvalidConfig(_))));
    }
}
