//! The Obstacle Map+ M_local^+: a top-down, heading-aligned rendering of the occupancy map
//! with the footprint R_t, the robot's base, the 12 arrows in the same colours as in the RGB
//! image, the chosen direction "A" with its fan F_t, and numbered candidate base positions.
//!
//! Layout: the image is a [`LocalGridFrame`] of `image_px` square pixels covering
//! `view_size_m`, **centred on c_t and rotated to the robot's heading** (heading = up, the
//! robot's left = image left), so all 12 arrows fit whatever the robot's distance; the robot is
//! drawn where it stands (below the object after navigation). Each pixel shows the global cell
//! containing its centre (nearest neighbour, as M_local does): free white, occupied dark grey,
//! unknown or off the map light grey.

use std::f64::consts::PI;

use dataflow_api::geometry::{GridFrame, LocalGridFrame, wrap_angle};
use dataflow_api::messages::sensor::{CELL_FREE, CELL_OCCUPIED, Pose2};
use dataflow_api::{ConfigError, Validate};
use serde::{Deserialize, Serialize};

use crate::affordance_rgb::ArrowDrawing;
use crate::arrows::{ArrowScene, FAN_COLOUR, FloorArrow, check_scene};
use crate::canvas::{BLACK, Canvas, LabelSpec, Rgb, WHITE};
use crate::error::{ProjectionError, finite, non_negative, positive, within};
use crate::labels::{
    DOT_RADIUS_PX, Label, LabelLayout, LabelReport, Legibility, Referent, check as check_labels, draw as draw_labels,
    place as place_labels,
};

pub const FREE_COLOUR: Rgb = WHITE;
pub const OCCUPIED_COLOUR: Rgb = [60, 60, 60];
pub const UNKNOWN_COLOUR: Rgb = [175, 175, 175];
pub const FOOTPRINT_COLOUR: Rgb = [0, 165, 80];
pub const ROBOT_COLOUR: Rgb = [90, 90, 90];

/// How the Obstacle Map+ looks.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MapStyle {
    /// Side of the square view, metres.
    pub view_size_m: f64,
    /// Side of the image, pixels.
    pub image_px: u32,
    /// Radius of the robot's base disc, metres (TIAGo++: 0.27 m).
    pub robot_radius_m: f64,
    pub shaft_px: f64,
    pub head_length_px: f64,
    pub head_width_px: f64,
    /// Font scale of the arrow numbers ("A" is drawn one step larger).
    pub label_scale: u32,
    /// Font scale of the candidate numbers.
    pub candidate_scale: u32,
    /// Opacity of the fan F_t over free cells.
    pub fan_alpha: f32,
    /// How the arrow numbers and candidates are laid out (`placed`: none covers another).
    pub labels: LabelLayout,
}

impl Default for MapStyle {
    fn default() -> Self {
        MapStyle {
            view_size_m: 7.0,
            image_px: 448,
            robot_radius_m: dataflow_api::messages::planning::TIAGO_BASE_RADIUS_M,
            shaft_px: 4.0,
            head_length_px: 16.0,
            head_width_px: 14.0,
            label_scale: 2,
            candidate_scale: 1,
            fan_alpha: 0.35,
            labels: LabelLayout::Placed,
        }
    }
}

impl Validate for MapStyle {
    fn validate(&self) -> Result<(), ConfigError> {
        positive("view_size_m", self.view_size_m)?;
        within("image_px", self.image_px, 16..=4096)?;
        non_negative("robot_radius_m", self.robot_radius_m)?;
        positive("shaft_px", self.shaft_px)?;
        positive("head_length_px", self.head_length_px)?;
        positive("head_width_px", self.head_width_px)?;
        within("label_scale", self.label_scale, 1..=8)?;
        within("candidate_scale", self.candidate_scale, 1..=8)?;
        within("fan_alpha", self.fan_alpha, 0.0..=1.0)
    }
}

impl MapStyle {
    /// The view frame for a scene: centred on c_t, aligned with the robot's heading.
    pub fn view(&self, centroid: [f64; 2], heading_yaw: f64) -> LocalGridFrame {
        LocalGridFrame {
            width: self.image_px,
            height: self.image_px,
            resolution: self.view_size_m / self.image_px as f64,
            world_from_base: Pose2 { x: centroid[0], y: centroid[1], yaw: heading_yaw },
        }
    }
}

/// What to draw on the map besides the occupancy.
#[derive(Debug, Clone, Copy)]
pub struct MapOverlay<'a> {
    /// Draw R_t and the robot (false for the "no projection" variant: the raw map).
    pub projection: bool,
    pub drawing: ArrowDrawing,
    /// Half-angle of F_t, radians.
    pub fan_half_angle: f64,
    /// Numbered candidates: (label, world x, y).
    pub candidates: &'a [(u32, [f64; 2])],
}

/// Renders the Obstacle Map+.
pub fn render_obstacle_map(
    scene: &ArrowScene<'_>,
    base: &Pose2,
    arrows: &[FloorArrow],
    overlay: &MapOverlay<'_>,
    style: &MapStyle,
) -> Result<MapRendering, ProjectionError> {
    style.validate()?;
    let grid_frame = check_scene(scene)?;
    finite("base pose", &[base.x, base.y, base.yaw])?;
    finite("fan half-angle", &[overlay.fan_half_angle])?;
    if let Some(&(i, p)) = overlay.candidates.iter().find(|(_, p)| !(p[0].is_finite() && p[1].is_finite())) {
        return Err(ProjectionError::NonFinite { what: "candidate position", value: format!("{i}: {p:?}") });
    }
    let selected = match overlay.drawing.selected {
        Some(s) if !(1..=12).contains(&s) => return Err(ProjectionError::BadDirection(s as u32)),
        Some(s) => arrows.iter().find(|a| a.index == s),
        None => None,
    };
    let view = style.view(scene.centroid, scene.heading_yaw);
    let mut canvas = Canvas::new(view.width, view.height, UNKNOWN_COLOUR);
    // Every label of the image, in priority order: "A", the arrow numbers, the candidates.
    let mut labels: Vec<Label> = Vec::new();
    paint_background(&mut canvas, &view, &grid_frame, scene, overlay, selected, arrows_length(arrows), style);

    if overlay.projection {
        if let Some(a) = selected {
            draw_fan_edges(&mut canvas, &view, scene.centroid, a, overlay.fan_half_angle, arrows_length(arrows));
        }
        let drawn: Vec<&FloorArrow> = arrows
            .iter()
            .filter(|a| overlay.drawing.numbered && Some(a.index) != overlay.drawing.selected)
            .chain(selected)
            .collect();
        for a in &drawn {
            draw_map_arrow(&mut canvas, &view, a, Some(a.index) == overlay.drawing.selected, style);
        }
        // R_t over the arrows' roots, so the object stays visible and the arrows leave from it;
        // the robot over the arrows that point at it.
        paint_footprint(&mut canvas, &view, &grid_frame, scene.footprint);
        draw_robot(&mut canvas, &view, base, style);
        // Placed: the chosen direction's labels first (they are placed first); before, last.
        let mut in_order = drawn.clone();
        if style.labels == LabelLayout::Placed {
            in_order.sort_by_key(|a| Some(a.index) != overlay.drawing.selected);
        }
        labels.extend(
            in_order
                .iter()
                .flat_map(|a| {
                    map_labels(&view, a, Some(a.index) == overlay.drawing.selected, overlay.drawing.numbered, style)
                })
                .map(Label::near),
        );
    }
    // The candidates by index: index 1, the highest weight, is placed first.
    let mut by_index: Vec<&(u32, [f64; 2])> = overlay.candidates.iter().collect();
    if style.labels == LabelLayout::Placed {
        by_index.sort_by_key(|(index, _)| *index);
    }
    for &&(index, p) in &by_index {
        let uv = view.pixel_of_world(p);
        let spec = LabelSpec { text: index.to_string(), at: uv, scale: style.candidate_scale, fill: WHITE, rim: None };
        let shown = match style.labels {
            // A candidate whose point is in the view; its label is pulled inside.
            LabelLayout::Placed => {
                uv[0] >= 0.0 && uv[1] >= 0.0 && uv[0] < view.width as f64 && uv[1] < view.height as f64
            }
            // Before: drawn (cut) while its disc reached into the view.
            LabelLayout::AtPoints => {
                let (w, h) = crate::font::text_size(&spec.text, spec.scale);
                let r = (w.max(h) as f64) / 2.0 + 3.0 * spec.scale as f64;
                !(uv[0] < -r || uv[1] < -r || uv[0] > view.width as f64 + r || uv[1] > view.height as f64 + r)
            }
        };
        if shown {
            labels
                .push(Label { spec, referent: Some(Referent { at: uv, mark_radius: DOT_RADIUS_PX, may_cover: true }) });
        }
    }
    let placed = place_labels(view.width, view.height, &labels, style.labels)?;
    draw_labels(&mut canvas, &placed)?;
    let report = check_labels(&canvas, &placed, &Legibility::default())?;
    if style.labels == LabelLayout::Placed {
        report.require_legible("Obstacle Map+")?;
    }
    Ok(MapRendering { canvas, labels: report })
}

/// An Obstacle Map+ and the check of its labels.
#[derive(Debug, Clone)]
pub struct MapRendering {
    pub canvas: Canvas,
    pub labels: LabelReport,
}

/// The configured arrow length (the longest arrow is never clipped below its start).
fn arrows_length(arrows: &[FloorArrow]) -> f64 {
    arrows.iter().map(|a| a.length_m).fold(0.0, f64::max).max(1.0)
}

#[allow(clippy::too_many_arguments)]
fn paint_background(
    canvas: &mut Canvas,
    view: &LocalGridFrame,
    grid: &GridFrame,
    scene: &ArrowScene<'_>,
    overlay: &MapOverlay<'_>,
    selected: Option<&FloorArrow>,
    fan_radius: f64,
    style: &MapStyle,
) {
    let mut in_footprint = vec![false; grid.len()];
    if overlay.projection {
        for &cell in scene.footprint {
            in_footprint[grid.index(cell)] = true;
        }
    }
    let fan = selected.filter(|_| overlay.projection).map(|a| a.yaw_in_world);
    let c = scene.centroid;
    for v in 0..view.height {
        for u in 0..view.width {
            let p = view.world_of_pixel([u as f64 + 0.5, v as f64 + 0.5]);
            let Some(cell) = grid.cell_of(p[0], p[1]) else { continue };
            let i = grid.index(cell);
            let value = scene.occupancy.cells[i];
            let colour = if in_footprint[i] {
                FOOTPRINT_COLOUR
            } else if value == CELL_FREE {
                FREE_COLOUR
            } else if value == CELL_OCCUPIED {
                OCCUPIED_COLOUR
            } else {
                UNKNOWN_COLOUR
            };
            canvas.blend(u as i64, v as i64, colour, 1.0);
            if let (Some(yaw), true) = (fan, value == CELL_FREE && !in_footprint[i]) {
                let (dx, dy) = (p[0] - c[0], p[1] - c[1]);
                let inside = dx * dx + dy * dy <= fan_radius * fan_radius
                    && wrap_angle(dy.atan2(dx) - yaw).abs() <= overlay.fan_half_angle;
                if inside {
                    canvas.blend(u as i64, v as i64, FAN_COLOUR, style.fan_alpha);
                }
            }
        }
    }
}

fn paint_footprint(
    canvas: &mut Canvas,
    view: &LocalGridFrame,
    grid: &GridFrame,
    footprint: &[dataflow_api::geometry::Cell],
) {
    let mut in_footprint = vec![false; grid.len()];
    for &cell in footprint {
        in_footprint[grid.index(cell)] = true;
    }
    // Only the pixels near the footprint: its bounding box in the view.
    let corners: Vec<[f64; 2]> = footprint.iter().map(|&c| view.pixel_of_world(grid.cell_center(c))).collect();
    let pad = grid.resolution / view.resolution + 1.0;
    let u0 = corners.iter().map(|p| p[0]).fold(f64::INFINITY, f64::min) - pad;
    let u1 = corners.iter().map(|p| p[0]).fold(f64::NEG_INFINITY, f64::max) + pad;
    let v0 = corners.iter().map(|p| p[1]).fold(f64::INFINITY, f64::min) - pad;
    let v1 = corners.iter().map(|p| p[1]).fold(f64::NEG_INFINITY, f64::max) + pad;
    let (u0, u1) = (u0.max(0.0) as u32, (u1.min(view.width as f64 - 1.0)).max(0.0) as u32);
    let (v0, v1) = (v0.max(0.0) as u32, (v1.min(view.height as f64 - 1.0)).max(0.0) as u32);
    for v in v0..=v1 {
        for u in u0..=u1 {
            let p = view.world_of_pixel([u as f64 + 0.5, v as f64 + 0.5]);
            if let Some(cell) = grid.cell_of(p[0], p[1])
                && in_footprint[grid.index(cell)]
            {
                canvas.blend(u as i64, v as i64, FOOTPRINT_COLOUR, 1.0);
            }
        }
    }
}

fn draw_fan_edges(canvas: &mut Canvas, view: &LocalGridFrame, c: [f64; 2], a: &FloorArrow, half: f64, radius: f64) {
    let from = view.pixel_of_world(c);
    for side in [-1.0, 1.0] {
        let yaw = a.yaw_in_world + side * half;
        let to = view.pixel_of_world([c[0] + radius * yaw.cos(), c[1] + radius * yaw.sin()]);
        canvas.thick_line(from, to, 2.0, FAN_COLOUR, false);
    }
    // The arc, as short chords.
    let steps = ((2.0 * half / (PI / 90.0)).ceil() as usize).max(2);
    let mut prev = None;
    for i in 0..=steps {
        let yaw = a.yaw_in_world - half + 2.0 * half * i as f64 / steps as f64;
        let p = view.pixel_of_world([c[0] + radius * yaw.cos(), c[1] + radius * yaw.sin()]);
        if let Some(q) = prev {
            canvas.thick_line(q, p, 2.0, FAN_COLOUR, false);
        }
        prev = Some(p);
    }
}

fn draw_robot(canvas: &mut Canvas, view: &LocalGridFrame, base: &Pose2, style: &MapStyle) {
    let centre = view.pixel_of_world([base.x, base.y]);
    let r = (style.robot_radius_m / view.resolution).max(4.0);
    canvas.fill_disc(centre[0], centre[1], r + 1.5, BLACK, 1.0);
    canvas.fill_disc(centre[0], centre[1], r, ROBOT_COLOUR, 1.0);
    // Heading wedge: the base's own heading, which may differ from the view's (the view is
    // aligned with the heading the arrows were numbered from).
    let ahead = |d: f64, side: f64| {
        view.pixel_of_world([
            base.x + d * base.yaw.cos() - side * base.yaw.sin(),
            base.y + d * base.yaw.sin() + side * base.yaw.cos(),
        ])
    };
    let rm = r * view.resolution;
    let tri = [ahead(rm * 0.9, 0.0), ahead(-rm * 0.5, rm * 0.6), ahead(-rm * 0.5, -rm * 0.6)];
    canvas.fill_polygon(&tri, WHITE, 1.0, |_, _| true);
}

fn draw_map_arrow(canvas: &mut Canvas, view: &LocalGridFrame, a: &FloorArrow, selected: bool, style: &MapStyle) {
    let widen = if selected { 1.6 } else { 1.0 };
    // Over the object (from c_t to where the arrow leaves it) only a thin line, so the object's
    // cells stay visible; the arrow proper starts where it reaches free space.
    let root = view.pixel_of_world(a.start);
    let from = view.pixel_of_world(a.at(a.exit_m));
    canvas.thick_line(root, from, 1.0, a.colour, false);
    let to = view.pixel_of_world(a.end);
    let (dx, dy) = (to[0] - from[0], to[1] - from[1]);
    let len = dx.hypot(dy);
    if len < 1e-6 {
        return;
    }
    let (ux, uy) = (dx / len, dy / len);
    let head = (style.head_length_px * widen).min(len);
    let hw = style.head_width_px * widen / 2.0;
    let base = [to[0] - ux * head, to[1] - uy * head];
    let tri = |grow: f64| {
        [
            [to[0] + ux * 2.0 * grow, to[1] + uy * 2.0 * grow],
            [base[0] - ux * grow - uy * (hw + 2.0 * grow), base[1] - uy * grow + ux * (hw + 2.0 * grow)],
            [base[0] - ux * grow + uy * (hw + 2.0 * grow), base[1] - uy * grow - ux * (hw + 2.0 * grow)],
        ]
    };
    let shaft = style.shaft_px * widen;
    canvas.thick_line(from, base, shaft + 2.0, BLACK, false);
    canvas.fill_polygon(&tri(1.0), BLACK, 1.0, |_, _| true);
    canvas.thick_line(from, base, shaft, a.colour, false);
    canvas.fill_polygon(&tri(0.0), a.colour, 1.0, |_, _| true);
}

/// The labels of one arrow: its number just beyond the tip; for "A", "A" there (one size
/// larger, ringed in the arrow's colour) and the number along the arrow.
fn map_labels(
    view: &LocalGridFrame,
    a: &FloorArrow,
    selected: bool,
    numbered: bool,
    style: &MapStyle,
) -> Vec<LabelSpec> {
    let from = view.pixel_of_world(a.at(a.exit_m));
    let to = view.pixel_of_world(a.end);
    let (dx, dy) = (to[0] - from[0], to[1] - from[1]);
    let len = dx.hypot(dy).max(1e-9);
    let (ux, uy) = (dx / len, dy / len);
    let beyond = |l: LabelSpec| {
        let push = l.radius() + 2.0;
        LabelSpec { at: [to[0] + ux * push, to[1] + uy * push], ..l }
    };
    let number = LabelSpec { text: a.index.to_string(), at: to, scale: style.label_scale, fill: a.colour, rim: None };
    if selected {
        let mut out = vec![beyond(LabelSpec {
            text: "A".into(),
            at: to,
            scale: style.label_scale + 1,
            fill: WHITE,
            rim: Some(a.colour),
        })];
        if numbered {
            out.push(LabelSpec { at: [from[0] + dx * 0.4, from[1] + dy * 0.4], ..number });
        }
        out
    } else {
        vec![beyond(number)]
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::arrows::tests::test_grid;
    use crate::arrows::{ArrowLayoutConfig, layout_arrows};

    #[test]
    fn the_map_is_heading_up_and_centred_on_the_object() {
        let (grid, footprint) = test_grid();
        // Heading +y (yaw 90 deg): world +y is up in the image, world +x (the wall) is right.
        let scene = ArrowScene { centroid: [2.3, 2.5], footprint: &footprint, occupancy: &grid, heading_yaw: PI / 2.0 };
        let arrows = layout_arrows(&scene, &ArrowLayoutConfig::default()).unwrap();
        let base = Pose2 { x: 2.3, y: 1.0, yaw: PI / 2.0 };
        let overlay = MapOverlay {
            projection: true,
            drawing: ArrowDrawing { numbered: true, selected: Some(3) },
            fan_half_angle: PI / 3.0,
            candidates: &[(1, [2.0, 1.5])],
        };
        let style = MapStyle::default();
        let canvas = render_obstacle_map(&scene, &base, &arrows, &overlay, &style).unwrap().canvas;
        let view = style.view(scene.centroid, scene.heading_yaw);
        if std::env::var_os("PROJECTION_DEBUG").is_some() {
            std::fs::write("/tmp/map.png", canvas.encode_png().unwrap()).unwrap();
        }
        // The wall at x = 4.0 is 1.7 m to the right of c_t.
        let wall = view.pixel_of_world([4.02, 4.4]);
        assert_eq!(canvas.get(wall[0] as u32, wall[1] as u32), OCCUPIED_COLOUR);
        assert!(wall[0] > 224.0 + 100.0);
        // A footprint cell between arrows 1 and 2 is green.
        let fp = view.pixel_of_world([2.48, 2.68]);
        assert_eq!(canvas.get(fp[0] as u32, fp[1] as u32), FOOTPRINT_COLOUR);
        // The robot, 1.5 m behind c_t, is drawn straight below the centre.
        let r = view.pixel_of_world([2.3, 1.0]);
        assert!((r[0] - 224.0).abs() < 1e-9 && (r[1] - (224.0 + 1.5 / view.resolution)).abs() < 1e-9);
        assert_eq!(canvas.get(r[0] as u32 + 12, r[1] as u32), ROBOT_COLOUR);
        // Arrow 3 ("A") points to the robot's right = image right = world +x, and the fan
        // (+/-60 deg around it) tints free cells orange: a free cell 15 deg off "A".
        let fan_px = view.pixel_of_world([3.3, 2.23]);
        let c = canvas.get(fan_px[0] as u32, fan_px[1] as u32);
        assert!(c[0] > 240 && c[2] < 200 && c != FREE_COLOUR, "{c:?}");
        // Opposite side (robot's left): untinted.
        let left = view.pixel_of_world([1.3, 2.3]);
        assert_eq!(canvas.get(left[0] as u32, left[1] as u32), FREE_COLOUR);
    }

    #[test]
    fn no_projection_is_the_raw_map_and_bad_inputs_are_errors() {
        let (grid, footprint) = test_grid();
        let scene = ArrowScene { centroid: [2.3, 2.5], footprint: &footprint, occupancy: &grid, heading_yaw: 0.0 };
        let arrows = layout_arrows(&scene, &ArrowLayoutConfig::default()).unwrap();
        let base = Pose2 { x: 1.0, y: 2.5, yaw: 0.0 };
        let raw = MapOverlay {
            projection: false,
            drawing: ArrowDrawing { numbered: false, selected: None },
            fan_half_angle: PI / 3.0,
            candidates: &[],
        };
        let style = MapStyle::default();
        let canvas = render_obstacle_map(&scene, &base, &arrows, &raw, &style).unwrap().canvas;
        let mut colours = std::collections::BTreeSet::new();
        for p in canvas.data.chunks_exact(3) {
            colours.insert([p[0], p[1], p[2]]);
        }
        assert_eq!(colours, [FREE_COLOUR, OCCUPIED_COLOUR, UNKNOWN_COLOUR].into_iter().collect());
        let nan_base = Pose2 { x: f64::NAN, ..base };
        assert!(matches!(
            render_obstacle_map(&scene, &nan_base, &arrows, &raw, &style),
            Err(ProjectionError::NonFinite { .. })
        ));
        let nan_cand = MapOverlay { candidates: &[(3, [f64::INFINITY, 0.0])], ..raw };
        assert!(matches!(
            render_obstacle_map(&scene, &base, &arrows, &nan_cand, &style),
            Err(ProjectionError::NonFinite { .. })
        ));
        let outside = ArrowScene { centroid: [-3.0, 2.5], ..scene };
        assert!(matches!(
            render_obstacle_map(&outside, &base, &arrows, &raw, &style),
            Err(ProjectionError::ObjectOutsideMap { .. })
        ));
        let bad_style = MapStyle { image_px: 0, ..MapStyle::default() };
        assert!(matches!(
            render_obstacle_map(&scene, &base, &arrows, &raw, &bad_style),
            Err(ProjectionError::InvalidConfig(_))
        ));
    }
}
