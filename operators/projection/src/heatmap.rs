//! Heat maps of the candidate distribution of one round of the coarse-to-fine optimisation (the
//! paper's figures): a square crop of X_free around the affordance point g with the normalised
//! weights p(x_i) = w(x_i) / sum_j w(x_j) of every accepted candidate accumulated into the
//! grid's cells, lightly blurred, and colour-mapped; over it the candidates shown to the VLM,
//! the VLM's top picks with their rank, g and the semantic centre, and a title line.
//!
//! When the record carries the reachability term (`RoundRecord::reach`, Ours + reachability), a
//! second panel of the same crop is drawn to the right: per cell the largest R(x) of the
//! candidates in it, on the fixed scale 0 -> 1 (not normalised: R is a fraction of the grasp set
//! the arm can execute, comparable across rounds and images), with the same markers, so the
//! reader sees where the arm can act and how the distribution on the left follows it.
//!
//! * [`render_round_heatmap`]: the pure core (one [`RoundRecord`] + X_free -> [`Canvas`]).
//! * [`RoundHeatmapOp`]: the `round-heatmap` operator (registered by [`crate::register`]).
//!
//! Drawing conventions:
//! * the crop is world-aligned: +x to the right, +y up; pixel centres at +0.5;
//! * X_free cells (value 0) are light, cells not in X_free (any other value but 255) dark grey,
//!   unknown cells (255) and anything outside the grid mid grey;
//! * the density is normalised to its largest value inside the crop (so the colour scale is
//!   relative per image) and drawn with an opacity that grows with it; zero density is not drawn;
//! * shown candidates: white dots with a black outline; the first [`RANKED_SHOWN`] VLM picks: a
//!   red ring and their rank (1 = best); g: a black cross with a white outline; the semantic
//!   centre (after the round's ranking, else the one used to score it): a magenta diamond;
//! * the title is upper case in the embedded 5x7 font extended by the letters and punctuation a
//!   title needs; characters it has no glyph for are drawn as "?" (visible, never dropped).
//!
//! Everything is deterministic: no randomness, no anti-aliasing.

use std::collections::VecDeque;

use dataflow_api::geometry::GridFrame;
use dataflow_api::messages::planning::RoundRecord;
use dataflow_api::messages::sensor::{EncodedImage, ImageFormat, OccupancyGrid};
use dataflow_api::{BuiltinOperator, ConfigError, Context, Flow, Operator, OperatorError, Ports, Received, Validate};
use serde::{Deserialize, Serialize};

use crate::canvas::{BLACK, Canvas, Rgb, WHITE};
use crate::error::{ProjectionError, finite, positive, within};
use crate::font;

/// How many of the VLM's picks (best first) are ringed and numbered.
pub const RANKED_SHOWN: usize = 3;

/// Colours of the map layer.
pub const FREE: Rgb = [236, 236, 236];
pub const NOT_FREE: Rgb = [80, 80, 80];
pub const UNKNOWN: Rgb = [150, 150, 150];
const TITLE_BAND: Rgb = [255, 255, 255];
const RANK_RING: Rgb = [220, 30, 40];
const CENTRE: Rgb = [230, 40, 200];

/// Largest crop, in grid cells per side (a guard against a tiny resolution with a large radius).
const MAX_CROP_CELLS: i64 = 4096;

/// Style of a heat map; it is also the config of the `round-heatmap` operator.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct HeatmapStyle {
    /// Half the side of the square crop around g, metres (default 2.5: a 5 m x 5 m window,
    /// enough for r_max and the first round's spread).
    pub crop_radius_m: f64,
    /// Side of the map part of the image, pixels (default 400); the title band is added above.
    pub size_px: u32,
    /// Radius of the tent kernel that spreads each cell's probability to its neighbours, cells
    /// (default 1: a 3x3 kernel, so 1000 samples read as a density; 0 = no blur).
    pub blur_cells: u32,
}

impl Default for HeatmapStyle {
    fn default() -> Self {
        HeatmapStyle { crop_radius_m: 2.5, size_px: 400, blur_cells: 1 }
    }
}

impl Validate for HeatmapStyle {
    fn validate(&self) -> Result<(), ConfigError> {
        positive("crop_radius_m", self.crop_radius_m)?;
        within("size_px", self.size_px, 32..=4096)?;
        within("blur_cells", self.blur_cells, 0..=16)
    }
}

impl HeatmapStyle {
    /// Height of the title band above the map, pixels.
    pub fn title_height(&self) -> u32 {
        font::GLYPH_HEIGHT * 2 + 8
    }
}

/// The crop's pixel <-> world mapping (world-aligned, +y up) of the first panel.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CropView {
    /// World x, y of the crop's top-left corner.
    pub top_left: [f64; 2],
    pub pixels_per_m: f64,
    /// Columns left of the panel (0 for the distribution, the panel's start for reachability).
    pub x_offset: f64,
    /// Rows above the map (the title band).
    pub y_offset: f64,
}

impl CropView {
    pub fn new(g: [f64; 2], style: &HeatmapStyle) -> CropView {
        CropView {
            top_left: [g[0] - style.crop_radius_m, g[1] + style.crop_radius_m],
            pixels_per_m: style.size_px as f64 / (2.0 * style.crop_radius_m),
            x_offset: 0.0,
            y_offset: style.title_height() as f64,
        }
    }

    /// The same crop drawn `columns` further right (the second panel).
    pub fn shifted(self, columns: u32) -> CropView {
        CropView { x_offset: self.x_offset + columns as f64, ..self }
    }

    /// Continuous canvas coordinates of a world point.
    pub fn pixel_of_world(&self, p: [f64; 2]) -> [f64; 2] {
        [
            (p[0] - self.top_left[0]) * self.pixels_per_m + self.x_offset,
            (self.top_left[1] - p[1]) * self.pixels_per_m + self.y_offset,
        ]
    }

    /// World point at continuous canvas coordinates.
    pub fn world_of_pixel(&self, uv: [f64; 2]) -> [f64; 2] {
        [
            self.top_left[0] + (uv[0] - self.x_offset) / self.pixels_per_m,
            self.top_left[1] - (uv[1] - self.y_offset) / self.pixels_per_m,
        ]
    }
}

/// The blurred probability mass per grid cell over the crop's cell range (cells may lie outside
/// the grid: a sample is binned by the grid's cell coordinates whether or not the cell exists).
#[derive(Debug, Clone, PartialEq)]
pub struct CellDensity {
    /// Cell coordinates of the first entry.
    pub col0: i64,
    pub row0: i64,
    pub cols: usize,
    pub rows: usize,
    /// Row-major, `rows * cols`.
    pub mass: Vec<f64>,
}

impl CellDensity {
    /// Index of a grid cell in `mass` (and in [`cell_reach`]'s list); `None` outside the crop.
    pub fn index(&self, col: i64, row: i64) -> Option<usize> {
        let (c, r) = (col - self.col0, row - self.row0);
        (c >= 0 && r >= 0 && (c as usize) < self.cols && (r as usize) < self.rows)
            .then(|| r as usize * self.cols + c as usize)
    }

    pub fn at(&self, col: i64, row: i64) -> f64 {
        self.index(col, row).map_or(0.0, |i| self.mass[i])
    }

    pub fn max(&self) -> f64 {
        self.mass.iter().copied().fold(0.0, f64::max)
    }
}

/// Checks every number of a record: finite, weights >= 0 with a positive sum, ranked indices
/// among the shown candidates.
pub fn check_record(record: &RoundRecord) -> Result<(), ProjectionError> {
    finite("affordance_point", &record.affordance_point)?;
    if let Some(a) = record.alpha {
        finite("alpha", &[a])?;
    }
    if let Some(s) = record.sigma_s {
        finite("sigma_s", &[s])?;
    }
    if let Some(c) = record.semantic_centre_before {
        finite("semantic_centre_before", &c)?;
    }
    if let Some(c) = record.semantic_centre_after {
        finite("semantic_centre_after", &c)?;
    }
    finite("sampling_mean", &record.sampling_mean)?;
    finite("sampling_std", &record.sampling_std)?;
    for (i, s) in record.scored.iter().enumerate() {
        if !s.iter().all(|v| v.is_finite()) {
            return Err(ProjectionError::NonFinite { what: "scored", value: format!("entry {i}: {s:?}") });
        }
        if s[2] < 0.0 {
            return Err(ProjectionError::InvalidRoundRecord(format!(
                "scored entry {i} has a negative weight w(x) = {}",
                s[2]
            )));
        }
    }
    if !record.reach.is_empty() {
        if record.reach.len() != record.scored.len() {
            return Err(ProjectionError::InvalidRoundRecord(format!(
                "reach has {} values for {} scored candidates (one per candidate, or none)",
                record.reach.len(),
                record.scored.len()
            )));
        }
        if let Some((i, v)) = record.reach.iter().enumerate().find(|(_, v)| !(0.0..=1.0).contains(*v)) {
            return Err(ProjectionError::InvalidRoundRecord(format!(
                "reach[{i}] = {v} is not a reachability score in [0, 1]"
            )));
        }
    }
    // Weights are finite and >= 0 here, so the sum is 0 exactly when every weight is.
    let total: f64 = record.scored.iter().map(|s| s[2]).sum();
    if !total.is_finite() {
        return Err(ProjectionError::NonFinite {
            what: "scored",
            value: format!("the sum of the {} weights overflows to {total}", record.scored.len()),
        });
    }
    if !record.scored.is_empty() && total <= 0.0 {
        return Err(ProjectionError::InvalidRoundRecord(format!(
            "all {} scored weights are 0, so p(x) = w(x) / sum w is undefined",
            record.scored.len()
        )));
    }
    for c in &record.candidates {
        if ![c.x, c.y, c.weight, c.probability].iter().all(|v| v.is_finite()) {
            return Err(ProjectionError::NonFinite {
                what: "candidates",
                value: format!("candidate {}: {c:?}", c.index),
            });
        }
    }
    for (rank, index) in record.ranked.iter().enumerate() {
        if !record.candidates.iter().any(|c| c.index == *index) {
            return Err(ProjectionError::InvalidRoundRecord(format!(
                "ranked[{rank}] = {index} is not a shown candidate's index"
            )));
        }
    }
    Ok(())
}

/// The normalised, blurred density of `scored` over the cells the crop around g touches.
pub fn cell_density(
    frame: &GridFrame,
    scored: &[[f64; 3]],
    g: [f64; 2],
    style: &HeatmapStyle,
) -> Result<CellDensity, ProjectionError> {
    let r = style.crop_radius_m;
    let (col_lo, row_lo) = frame.cell_coords(g[0] - r, g[1] - r);
    let (col_hi, row_hi) = frame.cell_coords(g[0] + r, g[1] + r);
    let (cols, rows) = (col_hi - col_lo + 1, row_hi - row_lo + 1);
    if !(1..=MAX_CROP_CELLS).contains(&cols) || !(1..=MAX_CROP_CELLS).contains(&rows) {
        return Err(ProjectionError::InvalidConfig(format!(
            "the crop spans {cols}x{rows} cells of {} m (at most {MAX_CROP_CELLS} per side): reduce crop_radius_m",
            frame.resolution
        )));
    }
    let (cols, rows) = (cols as usize, rows as usize);
    let b = style.blur_cells as i64;
    // Raw mass over the crop padded by the kernel radius, so mass just outside still spreads in.
    let (pcols, prows) = (cols + 2 * b as usize, rows + 2 * b as usize);
    let mut raw = vec![0.0f64; pcols * prows];
    let total: f64 = scored.iter().map(|s| s[2]).sum();
    if total > 0.0 {
        for s in scored {
            let (c, r) = frame.cell_coords(s[0], s[1]);
            let (pc, pr) = (c - col_lo + b, r - row_lo + b);
            if pc >= 0 && pr >= 0 && (pc as usize) < pcols && (pr as usize) < prows {
                raw[pr as usize * pcols + pc as usize] += s[2] / total;
            }
        }
    }
    // Tent kernel: weight (b + 1 - |dx|) (b + 1 - |dy|), normalised to sum 1.
    let tent: Vec<f64> = (-b..=b).map(|d| (b + 1 - d.abs()) as f64).collect();
    let tent_sum: f64 = tent.iter().sum();
    let mut mass = vec![0.0f64; cols * rows];
    for row in 0..rows {
        for col in 0..cols {
            let mut acc = 0.0;
            for (ky, wy) in tent.iter().enumerate() {
                let line = &raw[(row + ky) * pcols..];
                for (kx, wx) in tent.iter().enumerate() {
                    acc += line[col + kx] * wx * wy;
                }
            }
            mass[row * cols + col] = acc / (tent_sum * tent_sum);
        }
    }
    Ok(CellDensity { col0: col_lo, row0: row_lo, cols, rows, mass })
}

/// Viridis, 16 evenly spaced stops (values read off matplotlib's table, rounded).
const VIRIDIS: [Rgb; 16] = [
    [68, 1, 84],
    [72, 26, 108],
    [71, 47, 125],
    [65, 68, 135],
    [57, 86, 140],
    [49, 104, 142],
    [42, 120, 142],
    [35, 137, 142],
    [31, 154, 138],
    [34, 168, 132],
    [53, 183, 121],
    [84, 197, 104],
    [122, 209, 81],
    [165, 219, 54],
    [210, 226, 27],
    [253, 231, 37],
];

/// The colour of `t` in [0, 1] (clamped): linear interpolation between the viridis stops.
pub fn viridis(t: f64) -> Rgb {
    let t = if t.is_finite() { t.clamp(0.0, 1.0) } else { 0.0 };
    let x = t * (VIRIDIS.len() - 1) as f64;
    let i = (x as usize).min(VIRIDIS.len() - 2);
    let f = x - i as f64;
    let (a, b) = (VIRIDIS[i], VIRIDIS[i + 1]);
    [0, 1, 2].map(|c| (a[c] as f64 + (b[c] as f64 - a[c] as f64) * f).round() as u8)
}

/// Opacity of the density layer at relative density `t` in (0, 1]: `sqrt(t)`, so the far tail of
/// the distribution (t ~ 1e-4) fades into the map while a tenth of the peak is clearly visible;
/// opaque at the peak.
fn density_alpha(t: f64) -> f32 {
    t.clamp(0.0, 1.0).sqrt() as f32
}

/// Width of the colour bar at the right of the title band, pixels.
const COLOUR_BAR_PX: u32 = 80;

/// White columns between the distribution and the reachability panel.
pub const PANEL_GAP_PX: u32 = 8;

/// Title of the reachability panel.
pub const REACH_TITLE: &str = "REACHABILITY R(X), 0 TO 1";

/// The largest R(x) of the candidates in each cell of the crop, indexed as the density's cells
/// ([`CellDensity::index`]; `None`: no candidate there).
pub fn cell_reach(frame: &GridFrame, scored: &[[f64; 3]], reach: &[f64], density: &CellDensity) -> Vec<Option<f64>> {
    let mut best: Vec<Option<f64>> = vec![None; density.cols * density.rows];
    for (s, &r) in scored.iter().zip(reach) {
        let (col, row) = frame.cell_coords(s[0], s[1]);
        if let Some(i) = density.index(col, row) {
            best[i] = Some(best[i].map_or(r, |b| b.max(r)));
        }
    }
    best
}

/// Renders the heat map of one round on the X_free grid.
pub fn render_round_heatmap(
    x_free: &OccupancyGrid,
    record: &RoundRecord,
    style: &HeatmapStyle,
) -> Result<Canvas, ProjectionError> {
    style.validate()?;
    let frame = GridFrame::of(x_free);
    if frame.is_empty() {
        return Err(ProjectionError::InvalidGrid(format!("X_free is {}x{}: no cells", x_free.width, x_free.height)));
    }
    if x_free.cells.len() != frame.len() {
        return Err(ProjectionError::InvalidGrid(format!(
            "X_free has {} cells for {}x{}",
            x_free.cells.len(),
            x_free.width,
            x_free.height
        )));
    }
    if !frame.is_valid() {
        return Err(ProjectionError::InvalidGrid(format!(
            "resolution {} / origin ({}, {}) must be finite (resolution > 0)",
            frame.resolution, frame.origin_x, frame.origin_y
        )));
    }
    check_record(record)?;
    let g = record.affordance_point;
    if frame.cell_of(g[0], g[1]).is_none() {
        return Err(ProjectionError::AffordancePointOutsideMap { point: g });
    }
    let density = cell_density(&frame, &record.scored, g, style)?;
    let peak = density.max();
    let view = CropView::new(g, style);
    let panel = style.size_px;
    let reach_panel = (!record.reach.is_empty()).then(|| view.shifted(panel + PANEL_GAP_PX));
    let width = if reach_panel.is_some() { 2 * panel + PANEL_GAP_PX } else { panel };
    let height = style.size_px + style.title_height();
    let mut canvas = Canvas::new(width, height, TITLE_BAND);

    // The distribution: relative density over the map, per pixel centre.
    draw_map(&mut canvas, x_free, &frame, &view, style, |c, r| {
        let m = density.at(c, r);
        (peak > 0.0 && m > 0.0).then(|| (viridis(m / peak), density_alpha(m / peak)))
    });
    draw_markers(&mut canvas, record, &view)?;
    let title = title_of(record);
    draw_title_band(&mut canvas, &title, 0, panel, style);

    // The reachability term: the best R(x) per cell, opaque, on the absolute scale.
    if let Some(reach_view) = reach_panel {
        let best = cell_reach(&frame, &record.scored, &record.reach, &density);
        draw_map(&mut canvas, x_free, &frame, &reach_view, style, |c, r| {
            density.index(c, r).and_then(|i| best[i]).map(|v| (viridis(v), 1.0))
        });
        draw_markers(&mut canvas, record, &reach_view)?;
        draw_title_band(&mut canvas, REACH_TITLE, panel + PANEL_GAP_PX, panel, style);
    }
    Ok(canvas)
}

/// One panel's map (X_free, not free, unknown) with `layer(col, row)`'s colour and opacity
/// blended over each pixel centre's cell.
fn draw_map(
    canvas: &mut Canvas,
    x_free: &OccupancyGrid,
    frame: &GridFrame,
    view: &CropView,
    style: &HeatmapStyle,
    layer: impl Fn(i64, i64) -> Option<(Rgb, f32)>,
) {
    let u0 = view.x_offset as u32;
    for v in style.title_height()..style.title_height() + style.size_px {
        for u in u0..u0 + style.size_px {
            let p = view.world_of_pixel([u as f64 + 0.5, v as f64 + 0.5]);
            let base = match frame.cell_of(p[0], p[1]) {
                Some(cell) => match x_free.cells[frame.index(cell)] {
                    0 => FREE,
                    255 => UNKNOWN,
                    _ => NOT_FREE,
                },
                None => UNKNOWN,
            };
            canvas.blend(u as i64, v as i64, base, 1.0);
            let (c, r) = frame.cell_coords(p[0], p[1]);
            if let Some((colour, alpha)) = layer(c, r) {
                canvas.blend(u as i64, v as i64, colour, alpha);
            }
        }
    }
}

/// The semantic centre, the shown candidates, the VLM's top picks and g on one panel.
fn draw_markers(canvas: &mut Canvas, record: &RoundRecord, view: &CropView) -> Result<(), ProjectionError> {
    // The semantic centre (diamond) under the candidates, g (cross) over them.
    if let Some(mu) = record.semantic_centre_after.or(record.semantic_centre_before) {
        let q = view.pixel_of_world(mu);
        let diamond = |r: f64| [[q[0], q[1] - r], [q[0] + r, q[1]], [q[0], q[1] + r], [q[0] - r, q[1]]];
        canvas.fill_polygon(&diamond(9.0), BLACK, 1.0, |_, _| true);
        canvas.fill_polygon(&diamond(6.5), CENTRE, 1.0, |_, _| true);
    }
    // Shown candidates, then the VLM's top picks over them.
    for c in &record.candidates {
        let q = view.pixel_of_world([c.x, c.y]);
        canvas.fill_disc(q[0], q[1], 4.0, BLACK, 1.0);
        canvas.fill_disc(q[0], q[1], 2.5, WHITE, 1.0);
    }
    for (rank, index) in record.ranked.iter().take(RANKED_SHOWN).enumerate().rev() {
        let Some(c) = record.candidates.iter().find(|c| c.index == *index) else { continue };
        let q = view.pixel_of_world([c.x, c.y]);
        ring(canvas, q[0], q[1], 6.0, 9.0, RANK_RING);
        canvas.label(&(rank + 1).to_string(), q[0] + 13.0, q[1] - 13.0, 1, RANK_RING)?;
    }
    let q = view.pixel_of_world(record.affordance_point);
    for (w, colour) in [(5.0, WHITE), (2.0, BLACK)] {
        let arm = 9.0 + (w - 2.0) / 2.0;
        canvas.thick_line([q[0] - arm, q[1] - arm], [q[0] + arm, q[1] + arm], w, colour, false);
        canvas.thick_line([q[0] - arm, q[1] + arm], [q[0] + arm, q[1] - arm], w, colour, false);
    }
    Ok(())
}

/// A panel's title over the band from column `x0`, `panel` wide (drawn after the map so no marker
/// covers it), and the colour bar (0 -> 1 left to right) at its right where the title leaves room.
fn draw_title_band(canvas: &mut Canvas, title: &str, x0: u32, panel: u32, style: &HeatmapStyle) {
    let scale = if title_width(title, 2) + 8 <= panel { 2 } else { 1 };
    let y0 = ((style.title_height() - font::GLYPH_HEIGHT * scale) / 2) as i64;
    draw_title(canvas, title, x0 as i64 + 4, y0, scale);
    let bar_x0 = panel.saturating_sub(COLOUR_BAR_PX + 6);
    if 4 + title_width(title, scale) + 8 <= bar_x0 {
        let (bar_y0, bar_y1) = (6i64, style.title_height() as i64 - 6);
        for i in 0..COLOUR_BAR_PX {
            let colour = viridis(i as f64 / (COLOUR_BAR_PX - 1) as f64);
            for y in bar_y0..bar_y1 {
                canvas.blend((x0 + bar_x0 + i) as i64, y, colour, 1.0);
            }
        }
    }
}

/// `<LABEL> ROUND r/R ALPHA=a SIGMA_S=s` (values with 2 decimals, "-" when absent).
pub fn title_of(record: &RoundRecord) -> String {
    let num = |v: Option<f64>| v.map_or_else(|| "-".to_string(), |v| format!("{v:.2}"));
    format!(
        "{} ROUND {}/{} ALPHA={} SIGMA_S={}",
        record.label.to_uppercase(),
        record.round,
        record.rounds,
        num(record.alpha),
        num(record.sigma_s)
    )
}

/// An annulus `r_in <= d <= r_out` around (cx, cy).
fn ring(canvas: &mut Canvas, cx: f64, cy: f64, r_in: f64, r_out: f64, colour: Rgb) {
    let (x0, x1) = ((cx - r_out - 1.0).floor() as i64, (cx + r_out + 1.0).ceil() as i64);
    let (y0, y1) = ((cy - r_out - 1.0).floor() as i64, (cy + r_out + 1.0).ceil() as i64);
    for y in y0..=y1 {
        for x in x0..=x1 {
            let d2 = (x as f64 + 0.5 - cx).powi(2) + (y as f64 + 0.5 - cy).powi(2);
            if d2 >= r_in * r_in && d2 <= r_out * r_out {
                canvas.blend(x, y, colour, 1.0);
            }
        }
    }
}

// ---------------------------------------------------------------- title font

/// The glyph of `c` for titles: the embedded font's, else the extra upper-case letters and
/// punctuation below, else "?".
fn title_glyph(c: char) -> [u8; 7] {
    if let Some(g) = font::glyph(c) {
        return g;
    }
    let rows: [&str; 7] = match c {
        'B' => ["####.", "#...#", "#...#", "####.", "#...#", "#...#", "####."],
        'D' => ["###..", "#..#.", "#...#", "#...#", "#...#", "#..#.", "###.."],
        'E' => ["#####", "#....", "#....", "####.", "#....", "#....", "#####"],
        'F' => ["#####", "#....", "#....", "####.", "#....", "#....", "#...."],
        'H' => ["#...#", "#...#", "#...#", "#####", "#...#", "#...#", "#...#"],
        'I' => [".###.", "..#..", "..#..", "..#..", "..#..", "..#..", ".###."],
        'J' => ["..###", "...#.", "...#.", "...#.", "...#.", "#..#.", ".##.."],
        'K' => ["#...#", "#..#.", "#.#..", "##...", "#.#..", "#..#.", "#...#"],
        'L' => ["#....", "#....", "#....", "#....", "#....", "#....", "#####"],
        'M' => ["#...#", "##.##", "#.#.#", "#.#.#", "#...#", "#...#", "#...#"],
        'N' => ["#...#", "#...#", "##..#", "#.#.#", "#..##", "#...#", "#...#"],
        'O' => [".###.", "#...#", "#...#", "#...#", "#...#", "#...#", ".###."],
        'P' => ["####.", "#...#", "#...#", "####.", "#....", "#....", "#...."],
        'Q' => [".###.", "#...#", "#...#", "#...#", "#.#.#", "#..#.", ".##.#"],
        'S' => [".####", "#....", "#....", ".###.", "....#", "....#", "####."],
        'T' => ["#####", "..#..", "..#..", "..#..", "..#..", "..#..", "..#.."],
        'U' => ["#...#", "#...#", "#...#", "#...#", "#...#", "#...#", ".###."],
        'V' => ["#...#", "#...#", "#...#", "#...#", "#...#", ".#.#.", "..#.."],
        'W' => ["#...#", "#...#", "#...#", "#.#.#", "#.#.#", "#.#.#", ".#.#."],
        'X' => ["#...#", "#...#", ".#.#.", "..#..", ".#.#.", "#...#", "#...#"],
        'Y' => ["#...#", "#...#", ".#.#.", "..#..", "..#..", "..#..", "..#.."],
        'Z' => ["#####", "....#", "...#.", "..#..", ".#...", "#....", "#####"],
        '/' => ["....#", "....#", "...#.", "..#..", ".#...", "#....", "#...."],
        '=' => [".....", ".....", "#####", ".....", "#####", ".....", "....."],
        '.' => [".....", ".....", ".....", ".....", ".....", ".##..", ".##.."],
        ',' => [".....", ".....", ".....", ".....", ".##..", "..#..", ".#..."],
        ':' => [".....", ".##..", ".##..", ".....", ".##..", ".##..", "....."],
        '(' => ["...#.", "..#..", ".#...", ".#...", ".#...", "..#..", "...#."],
        ')' => [".#...", "..#..", "...#.", "...#.", "...#.", "..#..", ".#..."],
        '_' => [".....", ".....", ".....", ".....", ".....", ".....", "#####"],
        '+' => [".....", "..#..", "..#..", "#####", "..#..", "..#..", "....."],
        _ => return font::glyph('?').unwrap_or([0; 7]),
    };
    let mut out = [0u8; 7];
    for (o, row) in out.iter_mut().zip(rows) {
        *o = row.bytes().fold(0u8, |acc, b| (acc << 1) | (b == b'#') as u8);
    }
    out
}

fn title_width(text: &str, scale: u32) -> u32 {
    font::text_size(text, scale).0
}

/// Draws `text` in black with its top-left corner at (x0, y0); pixels past the canvas are clipped.
fn draw_title(canvas: &mut Canvas, text: &str, x0: i64, y0: i64, scale: u32) {
    let s = scale as i64;
    let advance = (font::GLYPH_WIDTH + font::GLYPH_SPACING) as i64 * s;
    for (i, c) in text.chars().enumerate() {
        let rows = title_glyph(c);
        let gx = x0 + i as i64 * advance;
        for (r, bits) in rows.iter().enumerate() {
            for col in 0..font::GLYPH_WIDTH as i64 {
                if bits & (1 << (font::GLYPH_WIDTH as i64 - 1 - col)) != 0 {
                    for dy in 0..s {
                        for dx in 0..s {
                            canvas.blend(gx + col * s + dx, y0 + r as i64 * s + dy, BLACK, 1.0);
                        }
                    }
                }
            }
        }
    }
}

// ---------------------------------------------------------------- operator

/// Config of `round-heatmap`: its [`HeatmapStyle`] (`crop_radius_m` 2.5, `size_px` 400,
/// `blur_cells` 1).
pub type RoundHeatmapConfig = HeatmapStyle;

/// How many `RoundRecord`s are held while no X_free has arrived yet; one more is an error.
pub const MAX_HELD_RECORDS: usize = 64;

/// The ports of `round-heatmap`.
pub mod round_heatmap_port {
    use dataflow_api::Output;
    use dataflow_api::messages::sensor::EncodedImage;

    /// X_free (OccupancyGrid: 0 = free, 100 = not, 255 = unknown); the latest one is drawn on.
    pub const X_FREE: &str = "x_free";
    /// The sampler's RoundRecords; each one triggers a heat map.
    pub const ROUNDS: &str = "rounds";
    /// One PNG per RoundRecord.
    pub const HEATMAP: Output<EncodedImage> = Output::new("heatmap");
}

/// The `round-heatmap` operator: one PNG on `heatmap` per `RoundRecord` on `rounds`, drawn on
/// the latest `x_free`. Records that arrive before any X_free are held (in order) until it does.
pub struct RoundHeatmapOp {
    style: HeatmapStyle,
    x_free: Option<OccupancyGrid>,
    held: VecDeque<RoundRecord>,
}

impl BuiltinOperator for RoundHeatmapOp {
    const NAME: &'static str = "round-heatmap";
    const SUMMARY: &'static str = "heat map PNG of a round's candidate distribution p(x) on X_free around g, with shown candidates, VLM picks, g and mu";
    type Config = RoundHeatmapConfig;

    fn ports(_config: &RoundHeatmapConfig) -> Ports {
        use round_heatmap_port as port;
        Ports::new().input::<OccupancyGrid>(port::X_FREE).input::<RoundRecord>(port::ROUNDS).output(&port::HEATMAP)
    }

    fn new(style: RoundHeatmapConfig) -> Result<Self, ConfigError> {
        Ok(RoundHeatmapOp { style, x_free: None, held: VecDeque::new() })
    }
}

impl RoundHeatmapOp {
    fn pump(&mut self, ctx: &mut Context<'_>) -> Result<(), OperatorError> {
        let Some(x_free) = &self.x_free else { return Ok(()) };
        while let Some(record) = self.held.pop_front() {
            let canvas = render_round_heatmap(x_free, &record, &self.style).map_err(|e| {
                OperatorError::failed(format!(
                    "round-heatmap: optimisation {} round {}: {e}",
                    record.optimisation, record.round
                ))
            })?;
            let data = canvas.encode_png().map_err(|e| OperatorError::failed(e.to_string()))?;
            ctx.send(&round_heatmap_port::HEATMAP, &EncodedImage { format: ImageFormat::Png, data })?;
        }
        Ok(())
    }
}

impl Operator for RoundHeatmapOp {
    fn on_input(&mut self, msg: Received<'_>, ctx: &mut Context<'_>) -> Result<Flow, OperatorError> {
        use round_heatmap_port as port;
        match msg.input {
            port::X_FREE => self.x_free = Some(msg.decode()?),
            port::ROUNDS => {
                if self.held.len() >= MAX_HELD_RECORDS {
                    return Err(OperatorError::failed(format!(
                        "round-heatmap: {} RoundRecords arrived and no X_free (`x_free`) yet; at most {MAX_HELD_RECORDS} are held",
                        self.held.len() + 1
                    )));
                }
                self.held.push_back(msg.decode()?);
            }
            other => return Err(OperatorError::failed(format!("round-heatmap has no input `{other}`"))),
        }
        self.pump(ctx)?;
        Ok(Flow::Continue)
    }

    fn on_upstream_closed(&mut self, _ctx: &mut Context<'_>) -> Result<Flow, OperatorError> {
        if !self.held.is_empty() {
            return Err(OperatorError::failed(format!(
                "round-heatmap: {} RoundRecord(s) dropped without a heat map: the inputs ended before any X_free (`x_free`) arrived",
                self.held.len()
            )));
        }
        Ok(Flow::Continue)
    }
}

#[cfg(test)]
mod tests {
    use std::path::PathBuf;

    use dataflow_api::message::{Encode, Message};
    use dataflow_api::messages::planning::{Candidate, PlacementMethod};
    use dataflow_api::messages::sensor::OCCUPANCY_GRID;
    use dataflow_api::operator::testing::{Captured, received};

    use super::*;

    /// A 6 m x 6 m X_free at 5 cm: free, a cabinet (not free) at x in [0.5, 1.1], y in
    /// [-0.4, 0.4], unknown for x < -1.7.
    fn x_free() -> OccupancyGrid {
        let (w, h, res, ox, oy) = (120u32, 120u32, 0.05f32, -3.0, -3.0);
        let frame = GridFrame { width: w, height: h, resolution: res as f64, origin_x: ox, origin_y: oy };
        let cells = (0..(w * h) as usize)
            .map(|i| {
                let p = frame.cell_center(frame.cell_at(i));
                if (0.5..1.1).contains(&p[0]) && (-0.4..0.4).contains(&p[1]) {
                    100
                } else if p[0] < -1.7 {
                    255
                } else {
                    0
                }
            })
            .collect();
        OccupancyGrid { width: w, height: h, resolution: res, origin_x: ox, origin_y: oy, cells, heights: None }
    }

    fn candidate(index: u32, x: f64, y: f64) -> Candidate {
        Candidate { index, x, y, weight: 1.0, probability: 0.1 }
    }

    /// A deterministic round: 1000 points of a Gaussian around (-0.5, 0.1) with std 0.5 (from
    /// the R2 low-discrepancy sequence through Box-Muller, no randomness), those in X_free kept
    /// and weighted by a Gaussian around (-0.3, 0.3); eight shown candidates, the VLM's picks
    /// 3, 1, 6, 8, 2.
    fn record() -> RoundRecord {
        let grid = x_free();
        let frame = GridFrame::of(&grid);
        let (a1, a2) = (0.754_877_666_246_692_7, 0.569_840_290_998_053_2);
        let mut scored = Vec::new();
        for n in 1..=1000u32 {
            let (u1, u2) = ((0.5 + a1 * n as f64).fract(), (0.5 + a2 * n as f64).fract());
            let radius = (-2.0 * u1.max(1e-12).ln()).sqrt() * 0.5;
            let angle = std::f64::consts::TAU * u2;
            let (x, y) = (-0.5 + radius * angle.cos(), 0.1 + radius * angle.sin());
            if frame.cell_of(x, y).is_some_and(|c| grid.cells[frame.index(c)] == 0) {
                let d2 = (x + 0.3).powi(2) + (y - 0.3).powi(2);
                scored.push([x, y, (-d2 / (2.0 * 0.35f64.powi(2))).exp()]);
            }
        }
        let candidates = vec![
            candidate(1, -0.1, 0.15),
            candidate(2, -0.9, -0.8),
            candidate(3, -0.35, 0.2),
            candidate(4, 0.1, 1.0),
            candidate(5, -1.2, 0.5),
            candidate(6, -0.1, 0.55),
            candidate(7, 0.2, -1.0),
            candidate(8, -0.6, 0.0),
        ];
        RoundRecord {
            optimisation: 1,
            method: PlacementMethod::CoarseToFine,
            label: "alpha=sigmoid".into(),
            round: 2,
            rounds: 4,
            affordance_point: [0.5, 0.0],
            alpha: Some(0.62),
            sigma_s: Some(0.3),
            semantic_centre_before: Some([-0.4, 0.1]),
            semantic_centre_after: Some([-0.3, 0.3]),
            sampling_mean: [0.0, 0.0],
            sampling_std: [0.5, 0.5],
            drawn: 1200,
            accepted: scored.len() as u32,
            scored,
            reach: Vec::new(),
            candidates,
            ranked: vec![3, 1, 6, 8, 2],
            backend: Some("simulated".into()),
        }
    }

    /// The map pixels (below the title band, which holds the colour bar) of a colour.
    fn pixels_with(canvas: &Canvas, colour: Rgb) -> Vec<(u32, u32)> {
        (HeatmapStyle::default().title_height()..canvas.height)
            .flat_map(|y| (0..canvas.width).map(move |x| (x, y)))
            .filter(|&(x, y)| canvas.get(x, y) == colour)
            .collect()
    }

    #[test]
    fn all_weight_at_one_point_peaks_at_that_points_pixel() {
        let style = HeatmapStyle::default();
        let grid = x_free();
        for (blur, point) in [(0u32, [-0.8, 0.6]), (1, [-0.8, 0.6]), (2, [0.2, -1.3]), (1, [-1.02, -0.47])] {
            let mut r = record();
            r.candidates.clear();
            r.ranked.clear();
            r.semantic_centre_after = None;
            r.semantic_centre_before = None;
            r.scored = vec![[point[0], point[1], 3.0], [point[0] + 1.0, point[1], 0.0]];
            let style = HeatmapStyle { blur_cells: blur, ..style.clone() };
            let canvas = render_round_heatmap(&grid, &r, &style).unwrap();
            let peak = pixels_with(&canvas, viridis(1.0));
            assert!(!peak.is_empty(), "blur {blur}: no pixel at the top colour");
            let view = CropView::new(r.affordance_point, &style);
            let want = view.pixel_of_world(point);
            // The peak is the point's cell (4 px at 80 px/m and 5 cm): every peak pixel is within
            // that cell, and the point's own pixel is a peak pixel (within 1 px).
            let cell_px = view.pixels_per_m * 0.05;
            for &(x, y) in &peak {
                assert!(
                    (x as f64 + 0.5 - want[0]).abs() <= cell_px + 1.0
                        && (y as f64 + 0.5 - want[1]).abs() <= cell_px + 1.0,
                    "blur {blur}: peak pixel ({x}, {y}) far from {want:?}"
                );
            }
            let near = peak
                .iter()
                .any(|&(x, y)| (x as f64 + 0.5 - want[0]).abs() <= 1.0 && (y as f64 + 0.5 - want[1]).abs() <= 1.0);
            assert!(near, "blur {blur}: the point's pixel {want:?} is not at the peak {peak:?}");
        }
    }

    #[test]
    fn weights_are_normalised_doubling_them_changes_nothing() {
        let grid = x_free();
        let a = render_round_heatmap(&grid, &record(), &HeatmapStyle::default()).unwrap();
        let mut doubled = record();
        for s in &mut doubled.scored {
            s[2] *= 2.0;
        }
        let b = render_round_heatmap(&grid, &doubled, &HeatmapStyle::default()).unwrap();
        assert_eq!(a, b);
        // And the weights matter: flattening them changes the image.
        let mut flat = record();
        for s in &mut flat.scored {
            s[2] = 1.0;
        }
        assert_ne!(render_round_heatmap(&grid, &flat, &HeatmapStyle::default()).unwrap(), a);
        // The density itself sums to the mass inside the crop (here all of it).
        let d = cell_density(&GridFrame::of(&grid), &record().scored, [0.5, 0.0], &HeatmapStyle::default()).unwrap();
        assert!((d.mass.iter().sum::<f64>() - 1.0).abs() < 1e-9);
    }

    /// The synthetic round with a reachability term: R(x) = 1 left of x = -0.6, 0 right of it
    /// (a step, so each cell's colour is known exactly).
    fn reach_record() -> RoundRecord {
        let mut r = record();
        r.reach = r.scored.iter().map(|s| if s[0] < -0.6 { 1.0 } else { 0.0 }).collect();
        r
    }

    #[test]
    fn the_reach_panel_shows_each_cells_best_r_on_the_absolute_scale() {
        let grid = x_free();
        let style = HeatmapStyle::default();
        let r = reach_record();
        let canvas = render_round_heatmap(&grid, &r, &style).unwrap();
        assert_eq!((canvas.width, canvas.height), (2 * 400 + PANEL_GAP_PX, 400 + style.title_height()));
        // The left panel is the distribution alone, pixel for pixel.
        let alone = render_round_heatmap(&grid, &record(), &style).unwrap();
        for y in 0..alone.height {
            for x in 0..alone.width {
                assert_eq!(canvas.get(x, y), alone.get(x, y), "left panel pixel ({x}, {y})");
            }
        }
        // The right panel: R = 1 cells are viridis(1), R = 0 cells viridis(0), cells without a
        // candidate the plain map; markers at the same world points.
        let right = CropView::new(r.affordance_point, &style).shifted(400 + PANEL_GAP_PX);
        let frame = GridFrame::of(&grid);
        let at = |p: [f64; 2]| {
            let q = right.pixel_of_world(p);
            canvas.get(q[0] as u32, q[1] as u32)
        };
        let centre_of_cell_with = |pred: &dyn Fn(&[f64; 3]) -> bool| {
            // A scored point alone in its cell's neighbourhood of markers: the cell centre.
            let s =
                r.scored.iter().find(|s| pred(s) && (s[1] - 0.2).abs() > 0.35 && (s[0] + 0.35).abs() > 0.35).unwrap();
            frame.cell_center(frame.cell_of(s[0], s[1]).unwrap())
        };
        assert_eq!(at(centre_of_cell_with(&|s| s[0] < -0.9)), viridis(1.0));
        assert_eq!(at(centre_of_cell_with(&|s| s[0] > -0.3)), viridis(0.0));
        assert_eq!(at([0.9, -0.3]), NOT_FREE, "the cabinet");
        assert_eq!(at([-1.9, 2.0]), UNKNOWN);
        assert_eq!(at([-0.35, 0.2]), WHITE, "candidate 3's dot");
        // The best R of a cell wins: one point at R = 0.2 and one at R = 0.9 in the same cell.
        let mut two = record();
        two.scored = vec![[-1.0, -1.0, 1.0], [-1.01, -1.01, 1.0]];
        two.reach = vec![0.2, 0.9];
        let d = cell_density(&frame, &two.scored, two.affordance_point, &style).unwrap();
        assert_eq!(
            cell_reach(&frame, &two.scored, &two.reach, &d).iter().flatten().copied().collect::<Vec<_>>(),
            [0.9]
        );
        // Bad reach values are typed errors naming the field.
        let mut short = reach_record();
        short.reach.pop();
        let e = render_round_heatmap(&grid, &short, &style).unwrap_err();
        assert!(matches!(e, ProjectionError::InvalidRoundRecord(_)) && e.to_string().contains("reach has"), "{e}");
        for bad in [f64::NAN, -0.1, 1.5] {
            let mut r = reach_record();
            r.reach[3] = bad;
            let e = render_round_heatmap(&grid, &r, &style).unwrap_err();
            assert!(e.to_string().contains("reach[3]"), "{bad}: {e}");
        }
    }

    #[test]
    fn empty_scored_draws_the_map_and_markers_without_density() {
        let grid = x_free();
        let mut r = record();
        r.scored.clear();
        let style = HeatmapStyle::default();
        let canvas = render_round_heatmap(&grid, &r, &style).unwrap();
        assert_eq!((canvas.width, canvas.height), (400, 400 + style.title_height()));
        let view = CropView::new(r.affordance_point, &style);
        // Map colours where nothing is drawn: free, not free (cabinet), unknown (x < -2).
        let at = |p: [f64; 2]| {
            let q = view.pixel_of_world(p);
            canvas.get(q[0] as u32, q[1] as u32)
        };
        assert_eq!(at([-1.5, -1.8]), FREE);
        assert_eq!(at([0.9, -0.3]), NOT_FREE);
        assert_eq!(at([-1.9, 2.0]), UNKNOWN);
        // No density colour anywhere; the markers are there.
        assert!(VIRIDIS.iter().all(|&c| pixels_with(&canvas, c).is_empty()));
        assert!(!pixels_with(&canvas, RANK_RING).is_empty());
        assert!(!pixels_with(&canvas, CENTRE).is_empty());
        assert_eq!(at([-0.35, 0.2]), WHITE, "candidate 3's dot");
    }

    #[test]
    fn bad_records_and_grids_are_typed_errors() {
        let grid = x_free();
        let style = HeatmapStyle::default();
        type Edit = fn(&mut RoundRecord);
        let cases: [(&str, Edit, &str); 9] = [
            ("NaN in scored", |r| r.scored[5][2] = f64::NAN, "scored"),
            ("inf in scored x", |r| r.scored[0][0] = f64::INFINITY, "scored"),
            ("NaN g", |r| r.affordance_point[1] = f64::NAN, "affordance_point"),
            ("NaN alpha", |r| r.alpha = Some(f64::NAN), "alpha"),
            ("inf sigma_s", |r| r.sigma_s = Some(f64::NEG_INFINITY), "sigma_s"),
            ("NaN centre", |r| r.semantic_centre_after = Some([0.0, f64::NAN]), "semantic_centre_after"),
            ("NaN candidate", |r| r.candidates[2].y = f64::NAN, "candidates"),
            ("negative weight", |r| r.scored[1][2] = -1.0, "negative weight"),
            ("unknown ranked", |r| r.ranked[1] = 99, "ranked[1] = 99"),
        ];
        for (name, edit, names) in cases {
            let mut r = record();
            edit(&mut r);
            let e = render_round_heatmap(&grid, &r, &style).expect_err(name);
            assert!(e.to_string().contains(names), "{name}: {e}");
        }
        let mut huge = record();
        huge.scored.iter_mut().for_each(|s| s[2] = f64::MAX);
        assert!(matches!(
            render_round_heatmap(&grid, &huge, &style),
            Err(ProjectionError::NonFinite { what: "scored", .. })
        ));
        let mut zero = record();
        zero.scored.iter_mut().for_each(|s| s[2] = 0.0);
        assert!(matches!(render_round_heatmap(&grid, &zero, &style), Err(ProjectionError::InvalidRoundRecord(_))));
        let mut outside = record();
        outside.affordance_point = [5.0, 0.0];
        assert_eq!(
            render_round_heatmap(&grid, &outside, &style),
            Err(ProjectionError::AffordancePointOutsideMap { point: [5.0, 0.0] })
        );
        let empty = OccupancyGrid { width: 0, height: 0, cells: vec![], ..x_free() };
        assert!(matches!(render_round_heatmap(&empty, &record(), &style), Err(ProjectionError::InvalidGrid(_))));
        let short = OccupancyGrid { cells: vec![0; 10], ..x_free() };
        assert!(matches!(render_round_heatmap(&short, &record(), &style), Err(ProjectionError::InvalidGrid(_))));
        let nan_res = OccupancyGrid { resolution: f32::NAN, ..x_free() };
        assert!(matches!(render_round_heatmap(&nan_res, &record(), &style), Err(ProjectionError::InvalidGrid(_))));
        for bad in [
            HeatmapStyle { crop_radius_m: 0.0, ..style.clone() },
            HeatmapStyle { crop_radius_m: f64::NAN, ..style.clone() },
            HeatmapStyle { size_px: 0, ..style.clone() },
            HeatmapStyle { blur_cells: 1000, ..style.clone() },
            HeatmapStyle { crop_radius_m: 1e6, ..style.clone() },
        ] {
            assert!(
                matches!(render_round_heatmap(&grid, &record(), &bad), Err(ProjectionError::InvalidConfig(_))),
                "{bad:?}"
            );
        }
    }

    #[test]
    fn title_and_colour_map() {
        assert_eq!(title_of(&record()), "ALPHA=SIGMOID ROUND 2/4 ALPHA=0.62 SIGMA_S=0.30");
        let mut r = record();
        r.alpha = None;
        r.sigma_s = None;
        r.label = "pivot(I)".into();
        assert_eq!(title_of(&r), "PIVOT(I) ROUND 2/4 ALPHA=- SIGMA_S=-");
        // Every character of the titles above has its own glyph (not the "?" fallback).
        let unknown = title_glyph('?');
        for c in "ALPHA=SIGMOID ROUND 2/4 0.62 SIGMA_S PIVOT(I) -BCDEFHJKLNQUVWXYZ,:+".chars().filter(|&c| c != '?') {
            assert!(title_glyph(c) != unknown, "{c:?}");
        }
        assert_eq!(title_glyph('é'), unknown);
        assert_eq!(viridis(0.0), VIRIDIS[0]);
        assert_eq!(viridis(1.0), VIRIDIS[15]);
        assert_eq!(viridis(f64::NAN), VIRIDIS[0]);
        // Luminance increases along the map (perceptual order).
        let lum: Vec<f64> = (0..=20).map(|i| crate::canvas::luminance(viridis(i as f64 / 20.0))).collect();
        assert!(lum.windows(2).all(|w| w[1] >= w[0]), "{lum:?}");
    }

    fn body<M: Encode>(m: &M) -> Vec<u8> {
        m.encode_body().unwrap().to_vec()
    }

    fn feed(
        op: &mut dyn Operator,
        out: &mut Captured,
        input: &str,
        kind: &dataflow_api::message::KindInfo,
        body: Vec<u8>,
    ) -> Result<(), String> {
        let mut ctx = Context::new("heatmap", 1, out);
        op.on_input(received(input, kind, &body), &mut ctx).map(|_| ()).map_err(|e| e.to_string())
    }

    fn build(config: serde_json::Value) -> Result<Box<dyn Operator>, String> {
        let d = dataflow_api::OperatorDescriptor::of::<RoundHeatmapOp>();
        let ports = (d.ports)(&config).map_err(|e| e.to_string())?;
        assert_eq!(ports.inputs.iter().map(|p| p.name.as_str()).collect::<Vec<_>>(), ["x_free", "rounds"]);
        assert_eq!(ports.outputs.iter().map(|p| p.name.as_str()).collect::<Vec<_>>(), ["heatmap"]);
        (d.build)(&config).map_err(|e| e.to_string())
    }

    #[test]
    fn operator_holds_records_until_x_free_then_sends_one_png_each() {
        let mut op = build(serde_json::json!({})).unwrap();
        let mut out = Captured::default();
        let kind = <RoundRecord as Message>::KIND;
        let mut second = record();
        second.round = 3;
        second.semantic_centre_after = Some([-0.2, 0.4]);
        feed(op.as_mut(), &mut out, "rounds", &kind, body(&record())).unwrap();
        feed(op.as_mut(), &mut out, "rounds", &kind, body(&second)).unwrap();
        assert!(out.sent.is_empty(), "held until X_free arrives");
        feed(op.as_mut(), &mut out, "x_free", &OCCUPANCY_GRID, body(&x_free())).unwrap();
        let pngs: Vec<EncodedImage> = out.decoded("heatmap");
        assert_eq!(pngs.len(), 2);
        let want: Vec<Canvas> = [record(), second.clone()]
            .iter()
            .map(|r| render_round_heatmap(&x_free(), r, &HeatmapStyle::default()).unwrap())
            .collect();
        for (png, want) in pngs.iter().zip(&want) {
            assert_eq!(png.format, ImageFormat::Png);
            assert_eq!(&Canvas::decode_png(&png.data).unwrap(), want);
        }
        // Later records are drawn at once, one PNG each.
        feed(op.as_mut(), &mut out, "rounds", &kind, body(&second)).unwrap();
        assert_eq!(out.decoded::<EncodedImage>("heatmap").len(), 3);
        let mut ctx = Context::new("heatmap", 1, &mut out);
        assert!(op.on_upstream_closed(&mut ctx).is_ok());
        // A bad record is the operator's error, naming the round. (NaN cannot travel in JSON,
        // which writes it as null; the core's NaN checks guard direct callers.)
        let mut bad = record();
        bad.affordance_point = [5.0, 0.0];
        let e = feed(op.as_mut(), &mut out, "rounds", &kind, body(&bad)).unwrap_err();
        assert!(e.contains("round 2") && e.contains("outside"), "{e}");
    }

    #[test]
    fn operator_reports_records_dropped_when_no_x_free_ever_came() {
        let mut op = build(serde_json::json!({"crop_radius_m": 1.5, "size_px": 200, "blur_cells": 0})).unwrap();
        let mut out = Captured::default();
        for _ in 0..3 {
            feed(op.as_mut(), &mut out, "rounds", &<RoundRecord as Message>::KIND, body(&record())).unwrap();
        }
        let mut ctx = Context::new("heatmap", 1, &mut out);
        let e = op.on_upstream_closed(&mut ctx).unwrap_err().to_string();
        assert!(e.contains("3 RoundRecord(s) dropped") && e.contains("x_free"), "{e}");
        assert!(out.sent.is_empty());
        // Unknown config keys and bad values are refused.
        assert!(build(serde_json::json!({"radius": 2.0})).is_err());
        assert!(build(serde_json::json!({"size_px": 1})).is_err());
    }

    /// The golden heat map of the synthetic round. Regenerate after an intended change with
    /// `UPDATE_GOLDEN=1 cargo test -p dataflow-projection heatmap` and look at the PNG first.
    #[test]
    fn golden_round_heatmap() {
        let canvas = render_round_heatmap(&x_free(), &record(), &HeatmapStyle::default()).unwrap();
        let path = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/golden/round_heatmap.png");
        if std::env::var_os("UPDATE_GOLDEN").is_some() {
            std::fs::write(&path, canvas.encode_png().unwrap()).unwrap();
            return;
        }
        let bytes = std::fs::read(&path)
            .unwrap_or_else(|e| panic!("{}: {e} (regenerate with UPDATE_GOLDEN=1)", path.display()));
        let want = Canvas::decode_png(&bytes).unwrap();
        assert_eq!((canvas.width, canvas.height), (want.width, want.height));
        let differing = canvas.data.chunks_exact(3).zip(want.data.chunks_exact(3)).filter(|(a, b)| a != b).count();
        assert_eq!(
            differing,
            0,
            "{differing} pixels differ from {} (regenerate with UPDATE_GOLDEN=1 if intended)",
            path.display()
        );
    }
}
